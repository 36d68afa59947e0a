//! `wmwatch-clip`: what the robot saw around one alarm, as one MCAP file.
//!
//! A clip holds, for one robot and one alarm, the last `pre_s` seconds before the alarm and
//! `post_s` after it: every camera view's frames (`/camera/<view>`, `foxglove.RawImage`, rgb8),
//! the state (`/proprio`) and action (`/action`), each non-conformity score as it arrived
//! (`/score/<name>`), each alarm rule's statistic against its threshold (`/filtered/<rule>`,
//! the triangular-filtered score or the detector's excess, as the alerter computes it), the
//! alarms themselves (`/alarm`) and a line per alarm on `/log` (`foxglove.Log`, for the app's
//! log panel). Every message is JSON under a JSON schema, stamped with the frame's capture time
//! (log time and `timestamp`), so the Foxglove app plots and shows it as it is and any MCAP
//! reader reads it. The clip's own description (robot, alarm, window, shape) is the metadata
//! record `wmwatch.clip` (key `clip`, a JSON object: [`ClipMeta`]).
//!
//! [`write`] writes a clip atomically (a temporary file renamed into place); [`Clip::read`]
//! reads one back. The format is documented in `docs/clips.md`.

use std::collections::BTreeMap;
use std::fs::File;
use std::io::Cursor;
use std::path::{Path, PathBuf};

use base64::Engine;
use base64::engine::general_purpose::STANDARD as B64;
use serde::{Deserialize, Serialize};
use serde_json::{Value, json};
use wmwatch_dataset::format::{TIME, stamp};
use wmwatch_proto::messages::Alarm;

/// Value of [`ClipMeta::format_version`].
pub const FORMAT_VERSION: u32 = 1;
/// Name of the MCAP metadata record describing the clip.
pub const METADATA_NAME: &str = "wmwatch.clip";
/// Key of the clip's description (JSON) in that record.
pub const METADATA_KEY: &str = "clip";
/// MCAP profile written.
pub const PROFILE: &str = "wmwatch-clip";
/// Topic prefix of camera views: `/camera/<camera>`.
pub const CAMERA_PREFIX: &str = "/camera/";
/// Topic of the state.
pub const STATE_TOPIC: &str = "/proprio";
/// Topic of the action.
pub const ACTION_TOPIC: &str = "/action";
/// Topic prefix of the raw scores: `/score/<name>`.
pub const SCORE_PREFIX: &str = "/score/";
/// Topic prefix of the rules' statistics: `/filtered/<rule>`.
pub const FILTERED_PREFIX: &str = "/filtered/";
/// Topic of the alarms.
pub const ALARM_TOPIC: &str = "/alarm";
/// Topic of the alarm log lines (`foxglove.Log`).
pub const LOG_TOPIC: &str = "/log";

/// What a clip shows: the robot, the alarm it was cut for, the window and the frames' shape.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ClipMeta {
    /// [`FORMAT_VERSION`].
    pub format_version: u32,
    /// Fleet.
    pub fleet: String,
    /// Robot.
    pub robot: String,
    /// Episode of the alarm.
    pub episode: String,
    /// The alarm's sequence number in the alerter's journal (the clip's name).
    pub alarm_seq: u64,
    /// The rule that raised it (its score or detector name).
    pub rule: String,
    /// Step of the alarm within the episode.
    pub alarm_step: u64,
    /// Capture time of the frame at the alarm, ns since the Unix epoch.
    pub alarm_capture_ns: u64,
    /// The rule's statistic at the alarm, and its threshold.
    pub filtered: f64,
    /// The threshold.
    pub threshold: f64,
    /// Seconds kept before the alarm.
    pub pre_s: f64,
    /// Seconds kept after it.
    pub post_s: f64,
    /// Camera names, in view order.
    pub cameras: Vec<String>,
    /// Frame width, px.
    pub width: u32,
    /// Frame height, px.
    pub height: u32,
    /// State dimension.
    pub state_dim: u32,
    /// Action dimension.
    pub action_dim: u32,
    /// Frames in the clip.
    pub frames: u64,
    /// Score samples in the clip.
    pub scores: u64,
    /// Whether the whole window was there: `false` when frames before the alarm had already
    /// left the ring buffer (memory bound, or the recorder started late) or the stream ended
    /// before `post_s` had passed.
    pub complete: bool,
    /// The model that scored (hash), 0 when no score was seen.
    pub model: u64,
}

/// One step's frame: every view's pixels, the state and the action.
#[derive(Debug, Clone, PartialEq)]
pub struct ClipFrame {
    /// Step within the episode.
    pub step: u64,
    /// Capture time, ns since the Unix epoch.
    pub capture_time_ns: u64,
    /// RGB8 pixels (H x W x 3), one per view.
    pub images: Vec<Vec<u8>>,
    /// State.
    pub state: Vec<f32>,
    /// Action.
    pub action: Vec<f32>,
}

/// One rule's statistic at one step.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Filtered {
    /// The rule.
    pub rule: String,
    /// Its statistic.
    pub value: f64,
    /// Its threshold.
    pub threshold: f64,
}

/// One step's scores as the scorer sent them, and the rules' statistics.
#[derive(Debug, Clone, PartialEq)]
pub struct ClipScore {
    /// Step within the episode.
    pub step: u64,
    /// Capture time of the frame scored, ns since the Unix epoch.
    pub capture_time_ns: u64,
    /// Each score by name, in the scorer's order.
    pub scores: Vec<(String, f64)>,
    /// Each rule's statistic.
    pub filtered: Vec<Filtered>,
}

/// A whole clip in memory.
#[derive(Debug, Clone, PartialEq)]
pub struct Clip {
    /// What it shows.
    pub meta: ClipMeta,
    /// Frames, by capture time.
    pub frames: Vec<ClipFrame>,
    /// Scores, by capture time.
    pub scores: Vec<ClipScore>,
    /// Alarms within the window (the clip's own first), by capture time.
    pub alarms: Vec<Alarm>,
}

/// Why a clip could not be written or read.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum ClipError {
    /// The file could not be created, written, renamed or read.
    #[error("{}: {source}", file.display())]
    Io {
        /// The file.
        file: PathBuf,
        /// The cause.
        source: std::io::Error,
    },
    /// The MCAP layer failed.
    #[error("{}: {source}", file.display())]
    Mcap {
        /// The file.
        file: PathBuf,
        /// The cause.
        source: mcap::McapError,
    },
    /// The file is MCAP but not a clip, or a message of it is not what its topic says.
    #[error("{}: {what}", file.display())]
    Format {
        /// The file.
        file: PathBuf,
        /// What is wrong.
        what: String,
    },
    /// A frame does not have the clip's shape.
    #[error("{}: step {step}: {field} has {found} values, the clip declares {expected}", file.display())]
    Shape {
        /// The file.
        file: PathBuf,
        /// The step.
        step: u64,
        /// Which part.
        field: &'static str,
        /// Declared.
        expected: usize,
        /// Given.
        found: usize,
    },
}

fn vector_schema(title: &str) -> String {
    format!(
        r#"{{"title":"{title}","type":"object","properties":{{"timestamp":{TIME},"step":{{"type":"integer","minimum":0}},"values":{{"type":"array","items":{{"type":"number"}}}}}}}}"#
    )
}

fn score_schema() -> String {
    format!(
        r#"{{"title":"wmwatch.Score","type":"object","properties":{{"timestamp":{TIME},"step":{{"type":"integer","minimum":0}},"value":{{"type":"number"}}}}}}"#
    )
}

fn filtered_schema() -> String {
    format!(
        r#"{{"title":"wmwatch.Filtered","type":"object","properties":{{"timestamp":{TIME},"step":{{"type":"integer","minimum":0}},"value":{{"type":"number"}},"threshold":{{"type":"number"}},"exceeded":{{"type":"boolean"}}}}}}"#
    )
}

fn alarm_schema() -> String {
    format!(
        r#"{{"title":"wmwatch.Alarm","type":"object","properties":{{"timestamp":{TIME},"seq":{{"type":"integer"}},"kind":{{"type":"string"}},"robot":{{"type":"string"}},"episode":{{"type":"string"}},"score":{{"type":"string"}},"filtered":{{"type":"number"}},"threshold":{{"type":"number"}},"alpha":{{"type":"number"}},"step":{{"type":"integer"}},"capture_time_ns":{{"type":"integer"}},"time_ns":{{"type":"integer"}},"journaled":{{"type":"boolean"}}}}}}"#
    )
}

/// `foxglove.Log`, as Foxglove defines it (level 1 debug .. 5 fatal).
fn log_schema() -> String {
    format!(
        r#"{{"title":"foxglove.Log","description":"A log message","type":"object","properties":{{"timestamp":{TIME},"level":{{"type":"integer","minimum":0,"maximum":5}},"message":{{"type":"string"}},"name":{{"type":"string"}},"file":{{"type":"string"}},"line":{{"type":"integer","minimum":0}}}}}}"#
    )
}

/// Writes `clip` to `path` atomically: into `<path>.tmp`, synced, then renamed, so a reader
/// never sees half a clip. Returns the bytes written.
pub fn write(path: &Path, clip: &Clip) -> Result<u64, ClipError> {
    let bytes = encode(path, clip)?;
    write_file(path, &bytes)?;
    Ok(bytes.len() as u64)
}

/// Writes a clip's `bytes` (from [`encode`]) to `path` atomically, as [`write`] does.
pub fn write_file(path: &Path, bytes: &[u8]) -> Result<(), ClipError> {
    let io = |file: &Path| {
        let file = file.to_path_buf();
        move |source| ClipError::Io { file, source }
    };
    let tmp = path.with_extension("mcap.tmp");
    let mut file = File::create(&tmp).map_err(io(&tmp))?;
    let written = std::io::Write::write_all(&mut file, bytes).and_then(|()| file.sync_all());
    if let Err(e) = written {
        let _ = std::fs::remove_file(&tmp);
        return Err(ClipError::Io { file: tmp, source: e });
    }
    drop(file);
    std::fs::rename(&tmp, path).map_err(io(path))
}

/// The bytes of `clip` as an MCAP file, in memory (so that their size is known before any of
/// them is on disk); `path` names the clip in errors.
pub fn encode(path: &Path, clip: &Clip) -> Result<Vec<u8>, ClipError> {
    let mc = |source| ClipError::Mcap { file: path.to_path_buf(), source };
    let meta = &clip.meta;
    let (w, h) = (meta.width as usize, meta.height as usize);
    for f in &clip.frames {
        let shape = |field, expected: usize, found: usize| {
            if expected == found {
                Ok(())
            } else {
                Err(ClipError::Shape { file: path.to_path_buf(), step: f.step, field, expected, found })
            }
        };
        shape("images", meta.cameras.len(), f.images.len())?;
        for img in &f.images {
            shape("image bytes", w * h * 3, img.len())?;
        }
        shape("state", meta.state_dim as usize, f.state.len())?;
        shape("action", meta.action_dim as usize, f.action.len())?;
    }
    let mut writer = mcap::WriteOptions::new()
        .profile(PROFILE)
        .library("wmwatch-clip")
        .compression(Some(mcap::Compression::Zstd))
        .chunk_size(Some(wmwatch_dataset::writer::CHUNK_SIZE))
        .create(Cursor::new(Vec::new()))
        .map_err(mc)?;
    let described = serde_json::to_string(meta).expect("a clip's description serialises");
    let mut record = BTreeMap::new();
    record.insert(METADATA_KEY.to_string(), described);
    writer.write_metadata(&mcap::records::Metadata { name: METADATA_NAME.into(), metadata: record }).map_err(mc)?;

    let none = BTreeMap::new();
    let json_schema = |writer: &mut mcap::Writer<Cursor<Vec<u8>>>, name: &str, text: String| {
        writer.add_schema(name, "jsonschema", text.as_bytes())
    };
    let image =
        json_schema(&mut writer, "foxglove.RawImage", wmwatch_dataset::format::raw_image_schema()).map_err(mc)?;
    let cameras = meta
        .cameras
        .iter()
        .map(|c| writer.add_channel(image, &format!("{CAMERA_PREFIX}{c}"), "json", &none))
        .collect::<Result<Vec<_>, _>>()
        .map_err(mc)?;
    let s = json_schema(&mut writer, "wmwatch.Proprioception", vector_schema("wmwatch.Proprioception")).map_err(mc)?;
    let state = writer.add_channel(s, STATE_TOPIC, "json", &none).map_err(mc)?;
    let a = json_schema(&mut writer, "wmwatch.Action", vector_schema("wmwatch.Action")).map_err(mc)?;
    let action = writer.add_channel(a, ACTION_TOPIC, "json", &none).map_err(mc)?;
    let score_s = json_schema(&mut writer, "wmwatch.Score", score_schema()).map_err(mc)?;
    let filtered_s = json_schema(&mut writer, "wmwatch.Filtered", filtered_schema()).map_err(mc)?;
    let alarm_s = json_schema(&mut writer, "wmwatch.Alarm", alarm_schema()).map_err(mc)?;
    let alarm = writer.add_channel(alarm_s, ALARM_TOPIC, "json", &none).map_err(mc)?;
    let log_s = json_schema(&mut writer, "foxglove.Log", log_schema()).map_err(mc)?;
    let log = writer.add_channel(log_s, LOG_TOPIC, "json", &none).map_err(mc)?;
    let mut score_channels: BTreeMap<String, u16> = BTreeMap::new();
    let mut filtered_channels: BTreeMap<String, u16> = BTreeMap::new();

    // Every message in capture-time order: frames, then scores, then alarms of one instant.
    let mut events: Vec<(u64, u8, usize)> = Vec::new();
    events.extend(clip.frames.iter().enumerate().map(|(i, f)| (f.capture_time_ns, 0, i)));
    events.extend(clip.scores.iter().enumerate().map(|(i, s)| (s.capture_time_ns, 1, i)));
    events.extend(clip.alarms.iter().enumerate().map(|(i, a)| (a.capture_time_ns, 2, i)));
    events.sort();
    let mut sequence = 0u32;
    let mut put = |writer: &mut mcap::Writer<Cursor<Vec<u8>>>, channel: u16, time: u64, msg: Value| {
        let header = mcap::records::MessageHeader { channel_id: channel, sequence, log_time: time, publish_time: time };
        sequence = sequence.wrapping_add(1);
        writer.write_to_known_channel(&header, msg.to_string().as_bytes())
    };
    for (time, kind, i) in events {
        match kind {
            0 => {
                let f = &clip.frames[i];
                for ((cam, img), &channel) in meta.cameras.iter().zip(&f.images).zip(&cameras) {
                    let msg = json!({
                        "timestamp": stamp(time), "frame_id": cam, "width": meta.width, "height": meta.height,
                        "encoding": "rgb8", "step": meta.width * 3, "data": B64.encode(img),
                    });
                    put(&mut writer, channel, time, msg).map_err(mc)?;
                }
                for (channel, values) in [(state, &f.state), (action, &f.action)] {
                    put(
                        &mut writer,
                        channel,
                        time,
                        json!({ "timestamp": stamp(time), "step": f.step, "values": values }),
                    )
                    .map_err(mc)?;
                }
            }
            1 => {
                let s = &clip.scores[i];
                for (name, value) in &s.scores {
                    let channel = match score_channels.get(name) {
                        Some(&c) => c,
                        None => {
                            let c = writer
                                .add_channel(score_s, &format!("{SCORE_PREFIX}{name}"), "json", &none)
                                .map_err(mc)?;
                            score_channels.insert(name.clone(), c);
                            c
                        }
                    };
                    put(
                        &mut writer,
                        channel,
                        time,
                        json!({ "timestamp": stamp(time), "step": s.step, "value": value }),
                    )
                    .map_err(mc)?;
                }
                for f in &s.filtered {
                    let channel = match filtered_channels.get(&f.rule) {
                        Some(&c) => c,
                        None => {
                            let topic = format!("{FILTERED_PREFIX}{}", f.rule);
                            let c = writer.add_channel(filtered_s, &topic, "json", &none).map_err(mc)?;
                            filtered_channels.insert(f.rule.clone(), c);
                            c
                        }
                    };
                    let msg = json!({
                        "timestamp": stamp(time), "step": s.step, "value": f.value, "threshold": f.threshold,
                        "exceeded": f.value > f.threshold,
                    });
                    put(&mut writer, channel, time, msg).map_err(mc)?;
                }
            }
            _ => {
                let a = &clip.alarms[i];
                let mut msg = serde_json::to_value(a).expect("an alarm serialises");
                msg["timestamp"] = stamp(time);
                put(&mut writer, alarm, time, msg).map_err(mc)?;
                let line = format!(
                    "alarm {} {} on {}: {} {:.3} against threshold {:.3} at step {} (episode {})",
                    a.seq,
                    a.kind.as_str(),
                    a.robot,
                    a.score,
                    a.filtered,
                    a.threshold,
                    a.step,
                    a.episode
                );
                let level = if a.kind == wmwatch_proto::messages::AlarmKind::Raised { 4 } else { 2 };
                let msg = json!({
                    "timestamp": stamp(time), "level": level, "message": line, "name": "wmwatch-alerter",
                    "file": "", "line": 0,
                });
                put(&mut writer, log, time, msg).map_err(mc)?;
            }
        }
    }
    writer.finish().map_err(mc)?;
    Ok(writer.into_inner().into_inner())
}

/// The frame of capture time `time`, made empty if it is the first message of it.
fn frame_at(frames: &mut BTreeMap<u64, ClipFrame>, time: u64, views: usize) -> &mut ClipFrame {
    frames.entry(time).or_insert_with(|| ClipFrame {
        step: 0,
        capture_time_ns: time,
        images: vec![Vec::new(); views],
        state: Vec::new(),
        action: Vec::new(),
    })
}

fn time_of(msg: &Value) -> Option<u64> {
    let t = msg.get("timestamp")?;
    t.get("sec")?.as_u64()?.checked_mul(1_000_000_000)?.checked_add(t.get("nsec")?.as_u64()?)
}

impl Clip {
    /// Reads the clip at `path`.
    pub fn read(path: &Path) -> Result<Clip, ClipError> {
        let bytes = std::fs::read(path).map_err(|source| ClipError::Io { file: path.to_path_buf(), source })?;
        Self::from_bytes(path, &bytes)
    }

    /// Reads a clip from its bytes (`path` names it in errors).
    pub fn from_bytes(path: &Path, bytes: &[u8]) -> Result<Clip, ClipError> {
        let bad = |what: String| ClipError::Format { file: path.to_path_buf(), what };
        let mc = |source| ClipError::Mcap { file: path.to_path_buf(), source };
        let summary = mcap::Summary::read(bytes).map_err(mc)?.ok_or_else(|| bad("no summary section".into()))?;
        let mut meta = None;
        for index in &summary.metadata_indexes {
            if index.name == METADATA_NAME {
                let record = mcap::read::metadata(bytes, index).map_err(mc)?;
                let text = record
                    .metadata
                    .get(METADATA_KEY)
                    .ok_or_else(|| bad(format!("{METADATA_NAME} has no {METADATA_KEY:?}")))?;
                meta = Some(serde_json::from_str::<ClipMeta>(text).map_err(|e| bad(format!("{METADATA_NAME}: {e}")))?);
            }
        }
        let meta = meta.ok_or_else(|| bad(format!("no {METADATA_NAME} metadata: not a clip")))?;
        if meta.format_version != FORMAT_VERSION {
            return Err(bad(format!("clip format version {} (this reads {FORMAT_VERSION})", meta.format_version)));
        }
        let views = meta.cameras.len();
        // By capture time: the frame being assembled, and the scores of one sample.
        let mut frames: BTreeMap<u64, ClipFrame> = BTreeMap::new();
        let mut scores: BTreeMap<u64, ClipScore> = BTreeMap::new();
        let mut alarms = Vec::new();
        for m in mcap::MessageStream::new(bytes).map_err(mc)? {
            let m = m.map_err(mc)?;
            let topic = m.channel.topic.as_str();
            let msg: Value = serde_json::from_slice(&m.data).map_err(|e| bad(format!("{topic}: {e}")))?;
            let time = m.log_time;
            let field = |name: &str| msg.get(name).ok_or_else(|| bad(format!("{topic} at {time}: no {name:?}")));
            let step = || {
                field("step").and_then(|v| v.as_u64().ok_or_else(|| bad(format!("{topic}: step is not an integer"))))
            };
            if let Some(cam) = topic.strip_prefix(CAMERA_PREFIX) {
                let v = meta
                    .cameras
                    .iter()
                    .position(|c| c == cam)
                    .ok_or_else(|| bad(format!("{topic}: not a camera of the clip")))?;
                let data = field("data")?.as_str().ok_or_else(|| bad(format!("{topic}: data is not a string")))?;
                frame_at(&mut frames, time, views).images[v] =
                    B64.decode(data).map_err(|e| bad(format!("{topic}: data: {e}")))?;
            } else if topic == STATE_TOPIC || topic == ACTION_TOPIC {
                let values: Vec<f32> = serde_json::from_value(field("values")?.clone())
                    .map_err(|e| bad(format!("{topic}: values: {e}")))?;
                let step = step()?;
                let f = frame_at(&mut frames, time, views);
                f.step = step;
                if topic == STATE_TOPIC {
                    f.state = values;
                } else {
                    f.action = values;
                }
            } else if let Some(name) = topic.strip_prefix(SCORE_PREFIX) {
                let value = field("value")?.as_f64().ok_or_else(|| bad(format!("{topic}: value is not a number")))?;
                let step = step()?;
                let s = scores.entry(time).or_insert_with(|| ClipScore {
                    step,
                    capture_time_ns: time,
                    scores: Vec::new(),
                    filtered: Vec::new(),
                });
                s.scores.push((name.to_string(), value));
            } else if let Some(rule) = topic.strip_prefix(FILTERED_PREFIX) {
                let number =
                    |name: &str| field(name)?.as_f64().ok_or_else(|| bad(format!("{topic}: {name} is not a number")));
                let (value, threshold, step) = (number("value")?, number("threshold")?, step()?);
                let s = scores.entry(time).or_insert_with(|| ClipScore {
                    step,
                    capture_time_ns: time,
                    scores: Vec::new(),
                    filtered: Vec::new(),
                });
                s.filtered.push(Filtered { rule: rule.to_string(), value, threshold });
            } else if topic == ALARM_TOPIC {
                let mut msg = msg.clone();
                if let Some(o) = msg.as_object_mut() {
                    o.remove("timestamp");
                }
                alarms.push(serde_json::from_value::<Alarm>(msg).map_err(|e| bad(format!("{topic}: {e}")))?);
            } else if topic != LOG_TOPIC {
                return Err(bad(format!("unknown topic {topic}")));
            }
            if time_of(&msg).is_some_and(|t| t != time) {
                return Err(bad(format!("{topic}: timestamp differs from the log time {time}")));
            }
        }
        let frames: Vec<ClipFrame> = frames.into_values().collect();
        for f in &frames {
            if let Some(v) = f.images.iter().position(|i| i.is_empty()) {
                return Err(bad(format!("step {}: no image of view {}", f.step, meta.cameras[v])));
            }
        }
        Ok(Clip { meta, frames, scores: scores.into_values().collect(), alarms })
    }

    /// The frame at the alarm's step, if the clip has it.
    pub fn alarm_frame(&self) -> Option<&ClipFrame> {
        self.frames.iter().find(|f| f.step == self.meta.alarm_step && f.capture_time_ns == self.meta.alarm_capture_ns)
    }
}

#[cfg(test)]
mod tests;
