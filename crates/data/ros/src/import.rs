//! A rosbag2 bag as one wmwatch episode (`wmwatch dataset import-rosbag`; `docs/rosbag.md`).
//!
//! The bag is read once, message by message ([`crate::bag`]); each asked topic's messages are
//! decoded ([`TopicDecoder`]), pushed onto one [`StepClock`] (cameras first, then the state,
//! then the action), and each step the clock produces is written to an [`EpisodeWriter`]. A
//! message that cannot be used is counted by reason and dropped; a bag where more than
//! [`ImportOptions::max_bad_fraction`] of some topic's messages are bad fails as a whole.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::time::Duration;

use wmwatch_dataset::writer::WriteError;
use wmwatch_dataset::{EpisodeMeta, EpisodeWriter, ImageEncoding, Label};
use wmwatch_proto::{CameraId, EpisodeId, RobotId};

use crate::align::{AlignPolicy, ClockError, Gap, PushError, StepClock};
use crate::bag::{Bag, BagError, CutShort, Topics};
use crate::image::ImageSize;
use crate::topic::{DecodeError, SampleValue, TopicDecoder, TopicError};
use crate::vector::VectorSpec;

/// `TOPIC[=ID]`: a camera topic and the camera id it becomes (default: the topic with `/`
/// turned into `_`, e.g. `/camera/front/image_raw` → `camera_front_image_raw`).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct CameraSpec {
    /// The ROS topic.
    pub topic: String,
    /// The wmwatch camera id.
    pub id: CameraId,
}

impl std::str::FromStr for CameraSpec {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        let (topic, id) = match s.split_once('=') {
            Some((t, id)) => (t.trim(), Some(id.trim())),
            None => (s.trim(), None),
        };
        if topic.is_empty() || topic.contains([' ', ',', ':']) {
            return Err(format!("camera {s:?}: expected TOPIC[=ID], e.g. /camera/front/image_raw=front"));
        }
        let id = match id {
            Some(id) => id.to_string(),
            None => {
                let mut id: String = topic
                    .trim_start_matches('/')
                    .chars()
                    .map(|c| if c.is_ascii_alphanumeric() || c == '-' || c == '.' { c } else { '_' })
                    .collect();
                id.truncate(wmwatch_proto::ids::MAX_ID_LEN);
                id
            }
        };
        let id = CameraId::new(id.as_str()).map_err(|e| format!("camera {s:?}: id {id:?}: {e}"))?;
        Ok(Self { topic: topic.into(), id })
    }
}

/// Which time a message is placed at on the step clock.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum StampSource {
    /// The message's `header.stamp` (acquisition time); messages without a header
    /// (`*MultiArray`) use their log time.
    #[default]
    Header,
    /// The bag's log time (when rosbag2 received the message).
    Log,
}

impl std::str::FromStr for StampSource {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        match s {
            "header" => Ok(Self::Header),
            "log" => Ok(Self::Log),
            _ => Err(format!("stamp source {s:?}: expected header or log")),
        }
    }
}

/// What to import from each bag.
#[derive(Debug, Clone)]
pub struct ImportOptions {
    /// Camera topics, in the episode's camera order.
    pub cameras: Vec<CameraSpec>,
    /// The proprioceptive state.
    pub state: VectorSpec,
    /// The action.
    pub action: VectorSpec,
    /// Steps per second.
    pub fps: f64,
    /// Size of every camera image in the episode.
    pub size: ImageSize,
    /// How each step picks each topic's message.
    pub policy: AlignPolicy,
    /// A step whose chosen message on some topic is farther than this is skipped as a gap.
    pub max_gap: Duration,
    /// Header stamps or log times.
    pub stamp: StampSource,
    /// A topic with a larger fraction of unusable messages fails the bag.
    pub max_bad_fraction: f64,
}

/// The label of an imported episode.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct EpisodeLabel {
    /// Nominal or failure.
    pub label: Label,
    /// `none` for nominal.
    pub fault_mode: String,
    /// The step at which the fault begins.
    pub fault_onset_step: Option<u64>,
    /// Whether the task succeeded.
    pub success: Option<bool>,
}

/// One topic's counts in an import.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct TopicStats {
    /// The topic.
    pub topic: String,
    /// Messages read.
    pub messages: u64,
    /// Messages placed on the clock.
    pub used: u64,
    /// Messages dropped, by reason (`malformed_cdr`, `bad_image`, `bad_vector`, `bad_stamp`,
    /// `out_of_order`).
    pub skipped: BTreeMap<&'static str, u64>,
    /// The first few skip messages, each naming the topic and message index.
    pub first_errors: Vec<String>,
    /// A camera whose images change size.
    pub resolution_change: Option<crate::topic::ResolutionChange>,
}

impl TopicStats {
    /// Messages dropped, all reasons.
    pub fn bad(&self) -> u64 {
        self.skipped.values().sum()
    }
}

/// Consecutive steps skipped because one topic had no message near enough.
#[derive(Debug, Clone, PartialEq)]
pub struct GapRange {
    /// The topic.
    pub topic: String,
    /// First skipped step index on the clock.
    pub first_step: u64,
    /// Last skipped step index.
    pub last_step: u64,
    /// Time of the first, s after `t0`.
    pub from_s: f64,
    /// Time of the last, s after `t0`.
    pub to_s: f64,
}

/// What importing one bag did.
#[derive(Debug, Clone)]
pub struct ImportReport {
    /// The bag's name.
    pub bag: String,
    /// The episode file written.
    pub file: PathBuf,
    /// Its metadata.
    pub meta: EpisodeMeta,
    /// Steps written.
    pub steps: u64,
    /// Steps skipped in gaps.
    pub gap_steps: u64,
    /// The gaps, per topic.
    pub gaps: Vec<GapRange>,
    /// Per asked topic (cameras, state, action, in that order).
    pub topics: Vec<TopicStats>,
    /// Messages of other topics (ignored).
    pub other_messages: u64,
    /// Files cut short (a recorder killed mid-way): the whole steps before each cut were kept.
    pub cut_short: Vec<CutShort>,
    /// `t0`, ns.
    pub t0_ns: u64,
    /// From `t0` to the last step written, s.
    pub duration_s: f64,
}

/// Why a bag was not imported.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum ImportError {
    /// The bag could not be opened or read.
    #[error(transparent)]
    Bag(#[from] BagError),
    /// An asked topic is not in the bag.
    #[error("{}: topic {topic} is not in the bag; it has {}", bag.display(), available.join(", "))]
    MissingTopic {
        /// The bag.
        bag: PathBuf,
        /// The topic.
        topic: String,
        /// The topics it has.
        available: Vec<String>,
    },
    /// An asked topic has no messages.
    #[error("{}: topic {topic} has no messages{}", bag.display(), cut_note(cut_short.as_ref()))]
    NoMessages {
        /// The bag.
        bag: PathBuf,
        /// The topic.
        topic: String,
        /// The first of the bag's files that was cut short, if any.
        cut_short: Option<CutShort>,
    },
    /// The files hold another number of an asked topic's messages than their summaries count.
    #[error(
        "{}: topic {topic}: {read} messages read, but the MCAP summary counts {summary}: the bag is damaged",
        bag.display()
    )]
    Counts {
        /// The bag.
        bag: PathBuf,
        /// The topic.
        topic: String,
        /// Messages read.
        read: u64,
        /// Messages the summaries' statistics count.
        summary: u64,
    },
    /// A topic's messages are not CDR.
    #[error("{}: topic {topic} has message encoding {encoding:?}, not cdr", bag.display())]
    MessageEncoding {
        /// The bag.
        bag: PathBuf,
        /// The topic.
        topic: String,
        /// Its encoding.
        encoding: String,
    },
    /// A topic's type does not fit its role (unknown type, image as action, ...).
    #[error("{}: {source}", bag.display())]
    Topic {
        /// The bag.
        bag: PathBuf,
        /// The problem.
        source: TopicError,
    },
    /// A message that makes the topic unusable (an image encoding wmwatch does not read).
    #[error("{}: {source}", bag.display())]
    Message {
        /// The bag.
        bag: PathBuf,
        /// The message.
        source: DecodeError,
    },
    /// Too many of a topic's messages were unusable.
    #[error(
        "{}: topic {topic}: {bad} of {total} messages unusable (more than {:.0}%); first: {first}",
        bag.display(), max_fraction * 100.0
    )]
    TooManyBad {
        /// The bag.
        bag: PathBuf,
        /// The topic.
        topic: String,
        /// Unusable messages.
        bad: u64,
        /// All messages.
        total: u64,
        /// The threshold.
        max_fraction: f64,
        /// The first error.
        first: String,
    },
    /// The state or action is longer than an episode holds.
    #[error("{}: topic {topic}: {dim} values per message, an episode holds at most {max}", bag.display())]
    Dim {
        /// The bag.
        bag: PathBuf,
        /// The topic.
        topic: String,
        /// Values.
        dim: usize,
        /// The limit.
        max: u32,
    },
    /// No step could be made.
    #[error("{}: no steps: {reason}", bag.display())]
    NoSteps {
        /// The bag.
        bag: PathBuf,
        /// Why.
        reason: String,
    },
    /// The options are invalid (e.g. fps).
    #[error("{0}")]
    Clock(#[from] ClockError),
    /// The episode could not be written.
    #[error(transparent)]
    Write(#[from] WriteError),
}

/// ` (FILE has no footer: cut short at byte N)`, for an error about a bag cut short.
fn cut_note(c: Option<&CutShort>) -> String {
    c.map(|c| format!(" ({} has no footer: cut short at byte {})", c.file.display(), c.at)).unwrap_or_default()
}

/// How many skip messages a topic's stats keep.
const FIRST_ERRORS: usize = 3;

/// One stream of the clock: its topic's decoder and counts (the topic is `stats.topic`).
struct Stream {
    role: Role,
    decoder: Option<TopicDecoder>,
    stats: TopicStats,
}

#[derive(Clone)]
enum Role {
    Camera,
    Vector(VectorSpec),
}

impl Stream {
    fn skip(&mut self, reason: &'static str, text: String) {
        tracing::debug!(%text, "skipped a message");
        *self.stats.skipped.entry(reason).or_default() += 1;
        if self.stats.first_errors.len() < FIRST_ERRORS {
            self.stats.first_errors.push(text);
        }
    }

    fn build(&mut self, bag: &Path, ros_type: &str, size: ImageSize) -> Result<(), ImportError> {
        let topic_err = |source| ImportError::Topic { bag: bag.to_path_buf(), source };
        self.decoder = Some(match &self.role {
            Role::Camera => TopicDecoder::camera(&self.stats.topic, ros_type, size).map_err(topic_err)?,
            Role::Vector(spec) => TopicDecoder::vector(spec, ros_type).map_err(topic_err)?,
        });
        Ok(())
    }
}

/// Checks the asked topics against the bag's summary, where it has one.
fn check_topics(bag: &Path, topics: &Topics, streams: &[Stream]) -> Result<(), ImportError> {
    for s in streams {
        match topics.get(&s.stats.topic) {
            None if topics.complete => {
                return Err(ImportError::MissingTopic {
                    bag: bag.to_path_buf(),
                    topic: s.stats.topic.clone(),
                    available: topics.names(),
                });
            }
            None => {}
            Some(t) if t.messages == Some(0) => {
                return Err(ImportError::NoMessages {
                    bag: bag.to_path_buf(),
                    topic: s.stats.topic.clone(),
                    cut_short: None,
                });
            }
            Some(t) if t.message_encoding != "cdr" => {
                return Err(ImportError::MessageEncoding {
                    bag: bag.to_path_buf(),
                    topic: s.stats.topic.clone(),
                    encoding: t.message_encoding.clone(),
                });
            }
            Some(_) => {}
        }
    }
    Ok(())
}

/// Gaps merged into runs per topic.
fn add_gap(gaps: &mut Vec<GapRange>, gap: &Gap, t0: u64) {
    let at = (gap.time_ns - t0) as f64 / 1e9;
    for s in &gap.streams {
        match gaps.iter_mut().rev().find(|g| g.topic == s.name) {
            Some(g) if g.last_step + 1 == gap.index => {
                g.last_step = gap.index;
                g.to_s = at;
            }
            _ => gaps.push(GapRange {
                topic: s.name.clone(),
                first_step: gap.index,
                last_step: gap.index,
                from_s: at,
                to_s: at,
            }),
        }
    }
}

/// Imports `bag` as the episode `id` at `out` (an `.mcap` path; written via `out.mcap.tmp`
/// and renamed at the end). `progress` is called now and then with the bytes read so far.
pub fn import_bag(
    bag: &Bag,
    opts: &ImportOptions,
    ids: (EpisodeId, Option<RobotId>),
    label: &EpisodeLabel,
    out: &Path,
    progress: &mut dyn FnMut(u64),
) -> Result<ImportReport, ImportError> {
    let result = import(bag, opts, ids, label, out, progress);
    if result.is_err() {
        // Best effort: the episode writer's partial file has no use.
        let _ = std::fs::remove_file(out.with_extension("mcap.tmp"));
    }
    result
}

/// [`import_bag`] without the clean-up of the partial file.
fn import(
    bag: &Bag,
    opts: &ImportOptions,
    (id, robot): (EpisodeId, Option<RobotId>),
    label: &EpisodeLabel,
    out: &Path,
    progress: &mut dyn FnMut(u64),
) -> Result<ImportReport, ImportError> {
    let bag_path = bag.path.as_path();
    let mut streams: Vec<Stream> = opts
        .cameras
        .iter()
        .map(|c| (c.topic.clone(), Role::Camera))
        .chain([
            (opts.state.topic.clone(), Role::Vector(opts.state.clone())),
            (opts.action.topic.clone(), Role::Vector(opts.action.clone())),
        ])
        .map(|(topic, role)| Stream { stats: TopicStats { topic, ..Default::default() }, role, decoder: None })
        .collect();
    let n_cams = opts.cameras.len();
    let topics = bag.topics()?;
    check_topics(bag_path, &topics, &streams)?;
    for s in &mut streams {
        if let Some(t) = topics.get(&s.stats.topic) {
            s.build(bag_path, &t.ros_type, opts.size)?;
        }
    }
    let mut by_topic: BTreeMap<String, Vec<usize>> = BTreeMap::new();
    for (i, s) in streams.iter().enumerate() {
        by_topic.entry(s.stats.topic.clone()).or_default().push(i);
    }
    let names: Vec<String> = streams.iter().map(|s| s.stats.topic.clone()).collect();
    let mut clock: StepClock<Arc<SampleValue>> = StepClock::new(names, opts.fps, opts.policy, opts.max_gap)?;

    // The episode file and its metadata, from the first step on.
    let mut episode: Option<(EpisodeWriter, EpisodeMeta)> = None;
    let mut gaps = Vec::new();
    let mut gap_steps = 0u64;
    let mut last_step_ns = None;
    let mut other_messages = 0u64;
    let mut messages = bag.messages();
    let mut n = 0u64;

    // Writes or records every step the clock has ready.
    let mut drain = |clock: &mut StepClock<Arc<SampleValue>>| -> Result<(), ImportError> {
        while let Some(step) = clock.pop() {
            let t0 = clock.t0().expect("a step implies t0");
            let step = match step {
                Ok(step) => step,
                Err(gap) => {
                    gap_steps += 1;
                    add_gap(&mut gaps, &gap, t0);
                    continue;
                }
            };
            fn vec_of(v: &SampleValue) -> &[f32] {
                match v {
                    SampleValue::Vector(v) => v,
                    SampleValue::Rgb(_) => unreachable!("vector streams hold vectors"),
                }
            }
            let (state, action) = (vec_of(&step.values[n_cams]), vec_of(&step.values[n_cams + 1]));
            if episode.is_none() {
                for (topic, dim, max) in [
                    (&opts.state.topic, state.len(), wmwatch_proto::shm::MAX_STATE_DIM),
                    (&opts.action.topic, action.len(), wmwatch_proto::shm::MAX_ACTION_DIM),
                ] {
                    if dim > max as usize {
                        return Err(ImportError::Dim { bag: bag_path.to_path_buf(), topic: topic.clone(), dim, max });
                    }
                }
                let m = EpisodeMeta {
                    episode_id: id.clone(),
                    label: label.label,
                    fault_mode: label.fault_mode.clone(),
                    fault_onset_step: label.fault_onset_step,
                    fault_strength: None,
                    first_evidence_step: None,
                    start_delay_steps: None,
                    pace: None,
                    seed: None,
                    fps: opts.fps,
                    cameras: opts.cameras.iter().map(|c| c.id.clone()).collect(),
                    image_width: opts.size.width,
                    image_height: opts.size.height,
                    state_dim: state.len() as u32,
                    action_dim: action.len() as u32,
                    success: label.success,
                    robot: robot.clone(),
                    source: Some(format!("wmwatch import-rosbag {}: {}", env!("CARGO_PKG_VERSION"), bag.name)),
                };
                episode = Some((EpisodeWriter::create(out, &m, ImageEncoding::Png)?, m));
            }
            let images: Vec<&[u8]> = step.values[..n_cams]
                .iter()
                .map(|v| match v.as_ref() {
                    SampleValue::Rgb(px) => px.as_slice(),
                    SampleValue::Vector(_) => unreachable!("camera streams hold images"),
                })
                .collect();
            let (writer, _) = episode.as_mut().expect("created above");
            writer.write_step(step.time_ns, &images, state, action)?;
            last_step_ns = Some(step.time_ns);
        }
        Ok(())
    };

    while let Some(msg) = messages.next() {
        n += 1;
        if n.is_multiple_of(64) {
            progress(messages.bytes_read());
        }
        // A corrupt file fails the bag: what it holds after the damage cannot be trusted, nor
        // can the steps it would leave out.
        let msg = msg?;
        let Some(indices) = by_topic.get(&*msg.topic) else {
            other_messages += 1;
            continue;
        };
        for &i in indices {
            let s = &mut streams[i];
            s.stats.messages += 1;
            if s.decoder.is_none() {
                if &*msg.message_encoding != "cdr" {
                    return Err(ImportError::MessageEncoding {
                        bag: bag_path.to_path_buf(),
                        topic: s.stats.topic.clone(),
                        encoding: msg.message_encoding.to_string(),
                    });
                }
                s.build(bag_path, &msg.ros_type, opts.size)?;
            }
            let decoder = s.decoder.as_mut().expect("built above");
            let sample = match decoder.decode(&msg.data) {
                Ok(sample) => {
                    if let (None, Some(c)) = (&s.stats.resolution_change, decoder.resolution_change()) {
                        // Once per topic: the resize to --size stays, the summary counts them.
                        tracing::warn!(
                            topic = %s.stats.topic,
                            at_message = c.index,
                            from = %format_args!("{}x{}", c.first.0, c.first.1),
                            to = %format_args!("{}x{}", c.to.0, c.to.1),
                            "camera resolution changed; every image is still resized to --size"
                        );
                        s.stats.resolution_change = Some(c.clone());
                    }
                    sample
                }
                Err(e) if e.kind.reason() == "unknown_encoding" => {
                    return Err(ImportError::Message { bag: bag_path.to_path_buf(), source: e });
                }
                Err(e) => {
                    s.skip(e.kind.reason(), e.to_string());
                    continue;
                }
            };
            let index = decoder.messages() - 1;
            let t = match (opts.stamp, sample.stamp_ns) {
                (StampSource::Header, Some(0)) => {
                    s.skip(
                        "bad_stamp",
                        format!("topic {}, message {index}: header stamp is 0 (unset); use --stamp log", s.stats.topic),
                    );
                    continue;
                }
                (StampSource::Header, Some(t)) => t,
                _ => msg.log_time,
            };
            match clock.push(i, t, Arc::new(sample.value)) {
                Ok(()) => s.stats.used += 1,
                Err(e @ (PushError::OutOfOrder { .. } | PushError::Late { .. })) => {
                    s.skip("out_of_order", format!("topic {}, message {index}: {e}", s.stats.topic));
                }
                Err(e @ PushError::UnknownStream { .. }) => unreachable!("stream indices come from the clock: {e}"),
            }
        }
        drain(&mut clock)?;
    }
    progress(messages.bytes_read());
    clock.finish();
    drain(&mut clock)?;

    for s in streams.iter() {
        if s.stats.messages == 0 {
            return Err(ImportError::NoMessages {
                bag: bag_path.to_path_buf(),
                topic: s.stats.topic.clone(),
                cut_short: messages.cut_short().first().cloned(),
            });
        }
        // A record damaged into another kind (a chunk's opcode flipped) is skipped unread;
        // the summaries' counts tell.
        if let Some(summary) = topics.get(&s.stats.topic).and_then(|t| t.messages)
            && summary != s.stats.messages
        {
            return Err(ImportError::Counts {
                bag: bag_path.to_path_buf(),
                topic: s.stats.topic.clone(),
                read: s.stats.messages,
                summary,
            });
        }
        let bad = s.stats.bad();
        if bad as f64 > opts.max_bad_fraction * s.stats.messages as f64 {
            return Err(ImportError::TooManyBad {
                bag: bag_path.to_path_buf(),
                topic: s.stats.topic.clone(),
                bad,
                total: s.stats.messages,
                max_fraction: opts.max_bad_fraction,
                first: s.stats.first_errors.first().cloned().unwrap_or_default(),
            });
        }
    }
    let Some((writer, meta)) = episode else {
        let reason = match clock.t0() {
            None => {
                let silent: Vec<&str> =
                    streams.iter().filter(|s| s.stats.used == 0).map(|s| s.stats.topic.as_str()).collect();
                format!("no usable message on {}", silent.join(", "))
            }
            Some(_) if gap_steps > 0 => format!("all {gap_steps} steps were gaps"),
            Some(_) => "the topics do not overlap in time".into(),
        };
        let reason = reason + &cut_note(messages.cut_short().first());
        return Err(ImportError::NoSteps { bag: bag_path.to_path_buf(), reason });
    };
    let steps = writer.steps();
    let file = writer.finish()?;
    let t0_ns = clock.t0().expect("steps were written");
    Ok(ImportReport {
        bag: bag.name.clone(),
        file,
        meta,
        steps,
        gap_steps,
        gaps,
        topics: streams
            .iter()
            .map(|s| TopicStats {
                resolution_change: s.decoder.as_ref().and_then(|d| d.resolution_change().cloned()),
                ..s.stats.clone()
            })
            .collect(),
        other_messages,
        cut_short: messages.cut_short().to_vec(),
        t0_ns,
        duration_s: last_step_ns.map_or(0.0, |t| (t - t0_ns) as f64 / 1e9),
    })
}

#[cfg(test)]
mod tests;
