//! Reading an episode, strictly and specifically.
//!
//! A step is the set of messages that share one `log_time`: one image per camera channel, one
//! state and one action. Problems are reported with the file, the channel and the index of the
//! message in the file; a malformed step is reported and skipped, and the steps after it are
//! still read. A truncated file yields its complete steps and then a [`EpisodeError::Truncated`].

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use base64::Engine;
use base64::engine::general_purpose::STANDARD as B64;
use serde::Deserialize;

use crate::format::*;
use crate::meta::{EpisodeMeta, MetaError};

/// What is wrong with one message.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum MessageProblem {
    /// The JSON does not parse as the channel's schema.
    #[error("not a valid {schema} JSON message: {source}")]
    Json {
        /// Schema name.
        schema: &'static str,
        /// The parser's error.
        source: serde_json::Error,
    },
    /// `data` is not base64.
    #[error("data is not base64: {source}")]
    Base64 {
        /// The decoder's error.
        source: base64::DecodeError,
    },
    /// The PNG does not decode.
    #[error("PNG does not decode: {source}")]
    Png {
        /// The decoder's error.
        source: png::DecodingError,
    },
    /// A compressed image in a format other than PNG.
    #[error("image format {format:?} is not supported (only \"png\")")]
    ImageFormat {
        /// The format found.
        format: String,
    },
    /// A raw image in an encoding other than `rgb8`.
    #[error("raw image encoding {encoding:?} is not supported (only \"rgb8\")")]
    RawEncoding {
        /// The encoding found.
        encoding: String,
    },
    /// A PNG colour type other than RGB8 or RGBA8.
    #[error("PNG is {color:?} at {depth:?}; only 8-bit RGB or RGBA is accepted")]
    PngColor {
        /// Colour type.
        color: png::ColorType,
        /// Bit depth.
        depth: png::BitDepth,
    },
    /// The image is not the size the metadata declares.
    #[error("image is {width}x{height}, the episode declares {want_width}x{want_height}")]
    ImageSize {
        /// Width found.
        width: u32,
        /// Height found.
        height: u32,
        /// Declared width.
        want_width: u32,
        /// Declared height.
        want_height: u32,
    },
    /// The raw image's `data` length does not match width, height and step.
    #[error("raw image data is {found} bytes, width/height/step give {expected}")]
    RawLength {
        /// Bytes expected.
        expected: usize,
        /// Bytes found.
        found: usize,
    },
    /// A vector has the wrong number of values.
    #[error("{found} values, the episode declares {expected}")]
    VectorLength {
        /// Declared.
        expected: usize,
        /// Found.
        found: usize,
    },
    /// A value is NaN or infinite.
    #[error("value [{index}] is not finite")]
    NonFinite {
        /// Index in the vector.
        index: usize,
    },
    /// A channel that is not part of the format (and not ignorable).
    #[error("channel has message encoding {encoding:?}, expected \"json\"")]
    Encoding {
        /// Encoding found.
        encoding: String,
    },
}

/// Why an episode, or one of its steps, could not be read.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum EpisodeError {
    /// The file could not be read.
    #[error("{}: {source}", file.display())]
    Io {
        /// The file.
        file: PathBuf,
        /// The cause.
        source: std::io::Error,
    },
    /// The file is not MCAP, or its start is corrupt.
    #[error("{}: not a readable MCAP file: {source}", file.display())]
    NotMcap {
        /// The file.
        file: PathBuf,
        /// The cause.
        source: mcap::McapError,
    },
    /// There is no `wmwatch.episode` metadata record.
    #[error("{}: no \"{METADATA_NAME}\" metadata record (see docs/episode-format.md)", file.display())]
    NoMetadata {
        /// The file.
        file: PathBuf,
    },
    /// The metadata record is malformed.
    #[error("{}: {source}", file.display())]
    Metadata {
        /// The file.
        file: PathBuf,
        /// What is wrong.
        source: MetaError,
    },
    /// A channel the metadata requires is absent from the file.
    #[error("{}: missing channel {topic:?}", file.display())]
    MissingChannel {
        /// The file.
        file: PathBuf,
        /// The topic.
        topic: String,
    },
    /// The file ends early or is corrupt after this many messages.
    #[error("{}: truncated or corrupt after message {after_message}: {source}", file.display())]
    Truncated {
        /// The file.
        file: PathBuf,
        /// Messages read before the problem.
        after_message: usize,
        /// The cause.
        source: mcap::McapError,
    },
    /// One message is malformed; its step is skipped.
    #[error("{}: channel {topic:?} message {message_index}: {problem}", file.display())]
    BadMessage {
        /// The file.
        file: PathBuf,
        /// The channel's topic.
        topic: String,
        /// Index of the message in the file (0-based, all channels).
        message_index: usize,
        /// What is wrong.
        problem: MessageProblem,
    },
    /// A step lacks a message on a channel, or has two.
    #[error("{}: step at log_time {log_time} (step {step}) has {count} messages on {topic:?}, expected 1", file.display())]
    IncompleteStep {
        /// The file.
        file: PathBuf,
        /// Step index among the steps read so far.
        step: u64,
        /// The step's log_time.
        log_time: u64,
        /// The channel.
        topic: String,
        /// Messages found on it.
        count: usize,
    },
}

impl EpisodeError {
    /// A short label for metrics and summaries.
    pub fn reason(&self) -> &'static str {
        match self {
            EpisodeError::Io { .. } => "io",
            EpisodeError::NotMcap { .. } => "not_mcap",
            EpisodeError::NoMetadata { .. } | EpisodeError::Metadata { .. } => "metadata",
            EpisodeError::MissingChannel { .. } => "missing_channel",
            EpisodeError::Truncated { .. } => "truncated",
            EpisodeError::BadMessage { problem, .. } => match problem {
                MessageProblem::ImageSize { .. }
                | MessageProblem::RawLength { .. }
                | MessageProblem::VectorLength { .. } => "wrong_size",
                MessageProblem::NonFinite { .. } => "non_finite",
                _ => "corrupt",
            },
            EpisodeError::IncompleteStep { .. } => "incomplete_step",
        }
    }

    /// Whether the rest of the episode can still be read after this error.
    pub fn is_step_local(&self) -> bool {
        matches!(self, EpisodeError::BadMessage { .. } | EpisodeError::IncompleteStep { .. })
    }
}

/// One step of an episode.
#[derive(Debug, Clone, PartialEq)]
pub struct Step {
    /// Index among the episode's well-formed and malformed steps (0-based).
    pub index: u64,
    /// log_time, ns.
    pub time_ns: u64,
    /// One RGB image (H*W*3, HWC) per camera, in the metadata's order.
    pub images: Vec<Vec<u8>>,
    /// Proprioceptive state.
    pub state: Vec<f32>,
    /// Action.
    pub action: Vec<f32>,
}

/// An opened episode: its metadata is read and checked; steps are read on demand.
#[derive(Debug)]
pub struct EpisodeReader {
    file: PathBuf,
    bytes: Vec<u8>,
    meta: EpisodeMeta,
}

#[derive(Deserialize)]
struct Compressed {
    data: String,
    format: String,
}

#[derive(Deserialize)]
struct Raw {
    width: u32,
    height: u32,
    encoding: String,
    step: u32,
    data: String,
}

#[derive(Deserialize)]
struct Vector {
    values: Vec<Option<f64>>,
}

/// Index of the first `NaN`/`Infinity` token in the `values` array of non-standard JSON (as
/// Python's `json.dumps` writes by default), counted by the commas before it.
fn non_finite_token(data: &[u8]) -> Option<usize> {
    let text = std::str::from_utf8(data).ok()?;
    let start = text.find("\"values\"")?;
    let array = &text[start..];
    let open = array.find('[')?;
    let at = ["NaN", "Infinity"].iter().filter_map(|t| array.find(t)).min()?;
    (at > open).then(|| array[open..at].matches(',').count())
}

impl EpisodeReader {
    /// Reads `path` and its metadata record; checks that every declared channel exists.
    pub fn open(path: &Path) -> Result<Self, EpisodeError> {
        let file = path.to_path_buf();
        let bytes = std::fs::read(path).map_err(|source| EpisodeError::Io { file: file.clone(), source })?;
        Self::from_bytes(file, bytes)
    }

    /// Like [`EpisodeReader::open`] for bytes already in memory; `file` names them in errors.
    pub fn from_bytes(file: PathBuf, bytes: Vec<u8>) -> Result<Self, EpisodeError> {
        let mut meta_map: Option<BTreeMap<String, String>> = None;
        let mut topics = std::collections::BTreeSet::new();
        let reader = mcap::read::LinearReader::new(&bytes)
            .map_err(|source| EpisodeError::NotMcap { file: file.clone(), source })?;
        let mut first_error = None;
        for record in reader {
            match record {
                Ok(mcap::records::Record::Metadata(m)) if m.name == METADATA_NAME && meta_map.is_none() => {
                    meta_map = Some(m.metadata)
                }
                Ok(mcap::records::Record::Channel(c)) => {
                    topics.insert(c.topic);
                }
                Ok(mcap::records::Record::Chunk { .. }) => {}
                Ok(_) => {}
                Err(e) => {
                    first_error = Some(e);
                    break;
                }
            }
        }
        // Channels inside chunks are not top-level records: take them from the summary, or,
        // in a file without one (truncated), from the messages that can be read.
        match mcap::Summary::read(&bytes) {
            Ok(Some(summary)) => topics.extend(summary.channels.values().map(|c| c.topic.clone())),
            _ => {
                for m in mcap::MessageStream::new(&bytes).into_iter().flatten().map_while(Result::ok) {
                    topics.insert(m.channel.topic.clone());
                }
            }
        }
        let Some(map) = meta_map else {
            return Err(match first_error {
                Some(source) if topics.is_empty() => EpisodeError::NotMcap { file, source },
                _ => EpisodeError::NoMetadata { file },
            });
        };
        let meta =
            EpisodeMeta::from_map(&map).map_err(|source| EpisodeError::Metadata { file: file.clone(), source })?;
        let mut required: Vec<String> = meta.cameras.iter().map(|c| format!("{CAMERA_PREFIX}{c}")).collect();
        required.push(STATE_TOPIC.into());
        required.push(ACTION_TOPIC.into());
        for topic in required {
            if !topics.contains(&topic) {
                return Err(EpisodeError::MissingChannel { file, topic });
            }
        }
        Ok(Self { file, bytes, meta })
    }

    /// The metadata.
    pub fn meta(&self) -> &EpisodeMeta {
        &self.meta
    }

    /// The file.
    pub fn file(&self) -> &Path {
        &self.file
    }

    /// Every step, in order: `Ok(step)`, or an error for a malformed step (reading goes on)
    /// or for a truncated file (reading stops).
    pub fn steps(&self) -> impl Iterator<Item = Result<Step, EpisodeError>> + '_ {
        StepIter::new(self)
    }

    /// The steps that read cleanly, and the errors met on the way.
    pub fn read_all(&self) -> (Vec<Step>, Vec<EpisodeError>) {
        let (mut ok, mut errs) = (Vec::new(), Vec::new());
        for s in self.steps() {
            match s {
                Ok(s) => ok.push(s),
                Err(e) => errs.push(e),
            }
        }
        (ok, errs)
    }

    fn decode_image(&self, data: &[u8]) -> Result<Vec<u8>, MessageProblem> {
        let m = &self.meta;
        let size_check = |width: u32, height: u32| {
            if (width, height) == (m.image_width, m.image_height) {
                Ok(())
            } else {
                Err(MessageProblem::ImageSize { width, height, want_width: m.image_width, want_height: m.image_height })
            }
        };
        // Try the compressed form first, then the raw one.
        if let Ok(c) = serde_json::from_slice::<Compressed>(data) {
            if c.format != "png" {
                return Err(MessageProblem::ImageFormat { format: c.format });
            }
            let png_bytes = B64.decode(c.data.as_bytes()).map_err(|source| MessageProblem::Base64 { source })?;
            let decoder = png::Decoder::new(std::io::Cursor::new(&png_bytes));
            let mut reader = decoder.read_info().map_err(|source| MessageProblem::Png { source })?;
            let info = reader.info();
            let (w, h, color, depth) = (info.width, info.height, info.color_type, info.bit_depth);
            size_check(w, h)?;
            if depth != png::BitDepth::Eight || !matches!(color, png::ColorType::Rgb | png::ColorType::Rgba) {
                return Err(MessageProblem::PngColor { color, depth });
            }
            let mut buf = vec![0; reader.output_buffer_size().unwrap_or(0)];
            let out = reader.next_frame(&mut buf).map_err(|source| MessageProblem::Png { source })?;
            buf.truncate(out.buffer_size());
            if color == png::ColorType::Rgba {
                buf = buf.chunks_exact(4).flat_map(|p| [p[0], p[1], p[2]]).collect();
            }
            return Ok(buf);
        }
        let r: Raw = serde_json::from_slice(data).map_err(|source| MessageProblem::Json {
            schema: "foxglove.CompressedImage or foxglove.RawImage",
            source,
        })?;
        if r.encoding != "rgb8" {
            return Err(MessageProblem::RawEncoding { encoding: r.encoding });
        }
        size_check(r.width, r.height)?;
        let px = B64.decode(r.data.as_bytes()).map_err(|source| MessageProblem::Base64 { source })?;
        let expected = r.step as usize * r.height as usize;
        if px.len() != expected || (r.step as usize) < r.width as usize * 3 {
            return Err(MessageProblem::RawLength { expected, found: px.len() });
        }
        let row = r.width as usize * 3;
        Ok(px.chunks_exact(r.step as usize).flat_map(|line| line[..row].iter().copied()).collect())
    }

    fn decode_vector(&self, data: &[u8], schema: &'static str, dim: u32) -> Result<Vec<f32>, MessageProblem> {
        let v: Vector = match serde_json::from_slice(data) {
            Ok(v) => v,
            Err(source) => {
                return Err(match non_finite_token(data) {
                    Some(index) => MessageProblem::NonFinite { index },
                    None => MessageProblem::Json { schema, source },
                });
            }
        };
        if v.values.len() != dim as usize {
            return Err(MessageProblem::VectorLength { expected: dim as usize, found: v.values.len() });
        }
        // JSON has no NaN: writers that follow the standard write null for it.
        let finite = |x: &Option<f64>| x.is_some_and(|x| x.is_finite() && x.abs() <= f32::MAX as f64);
        if let Some(index) = v.values.iter().position(|x| !finite(x)) {
            return Err(MessageProblem::NonFinite { index });
        }
        Ok(v.values.into_iter().map(|x| x.unwrap_or_default() as f32).collect())
    }
}

/// One message of a step being gathered.
struct PendingMessage {
    topic: String,
    index: usize,
    data: Vec<u8>,
    encoding: String,
}

struct Pending {
    log_time: u64,
    messages: Vec<PendingMessage>,
}

struct StepIter<'a> {
    ep: &'a EpisodeReader,
    stream: Option<mcap::MessageStream<'a>>,
    message_index: usize,
    pending: Option<Pending>,
    step: u64,
    done: bool,
    queued: std::collections::VecDeque<Result<Step, EpisodeError>>,
}

impl<'a> StepIter<'a> {
    fn new(ep: &'a EpisodeReader) -> Self {
        let mut queued = std::collections::VecDeque::new();
        let stream = match mcap::MessageStream::new(&ep.bytes) {
            Ok(s) => Some(s),
            Err(source) => {
                queued.push_back(Err(EpisodeError::Truncated { file: ep.file.clone(), after_message: 0, source }));
                None
            }
        };
        Self { ep, stream, message_index: 0, pending: None, step: 0, done: false, queued }
    }

    fn finish_step(&mut self, p: Pending) -> Result<Step, EpisodeError> {
        let ep = self.ep;
        let index = self.step;
        self.step += 1;
        let mut by_topic: BTreeMap<&str, Vec<&PendingMessage>> = BTreeMap::new();
        for m in &p.messages {
            by_topic.entry(m.topic.as_str()).or_default().push(m);
        }
        let one = |topic: &str| -> Result<(usize, &[u8], &str), EpisodeError> {
            match by_topic.get(topic).map(Vec::as_slice) {
                Some([m]) => Ok((m.index, m.data.as_slice(), m.encoding.as_str())),
                other => Err(EpisodeError::IncompleteStep {
                    file: ep.file.clone(),
                    step: index,
                    log_time: p.log_time,
                    topic: topic.to_string(),
                    count: other.map_or(0, <[_]>::len),
                }),
            }
        };
        let bad = |topic: &str, message_index: usize, problem| EpisodeError::BadMessage {
            file: ep.file.clone(),
            topic: topic.to_string(),
            message_index,
            problem,
        };
        let check_encoding = |topic: &str, i: usize, enc: &str| {
            if enc == MESSAGE_ENCODING {
                Ok(())
            } else {
                Err(bad(topic, i, MessageProblem::Encoding { encoding: enc.into() }))
            }
        };
        let mut images = Vec::with_capacity(ep.meta.cameras.len());
        for cam in &ep.meta.cameras {
            let topic = format!("{CAMERA_PREFIX}{cam}");
            let (i, data, enc) = one(&topic)?;
            check_encoding(&topic, i, enc)?;
            images.push(ep.decode_image(data).map_err(|p| bad(&topic, i, p))?);
        }
        let (i, data, enc) = one(STATE_TOPIC)?;
        check_encoding(STATE_TOPIC, i, enc)?;
        let state = ep.decode_vector(data, STATE_SCHEMA, ep.meta.state_dim).map_err(|p| bad(STATE_TOPIC, i, p))?;
        let (i, data, enc) = one(ACTION_TOPIC)?;
        check_encoding(ACTION_TOPIC, i, enc)?;
        let action = ep.decode_vector(data, ACTION_SCHEMA, ep.meta.action_dim).map_err(|p| bad(ACTION_TOPIC, i, p))?;
        Ok(Step { index, time_ns: p.log_time, images, state, action })
    }
}

impl Iterator for StepIter<'_> {
    type Item = Result<Step, EpisodeError>;

    fn next(&mut self) -> Option<Self::Item> {
        loop {
            if let Some(q) = self.queued.pop_front() {
                return Some(q);
            }
            if self.done {
                return None;
            }
            let next = self.stream.as_mut().and_then(Iterator::next);
            match next {
                Some(Ok(m)) => {
                    let i = self.message_index;
                    self.message_index += 1;
                    let topic = m.channel.topic.clone();
                    let known = topic.starts_with(CAMERA_PREFIX) || topic == STATE_TOPIC || topic == ACTION_TOPIC;
                    if !known {
                        continue; // other channels (annotations, logs) are allowed and ignored
                    }
                    let entry = PendingMessage {
                        topic,
                        index: i,
                        data: m.data.into_owned(),
                        encoding: m.channel.message_encoding.clone(),
                    };
                    match &mut self.pending {
                        Some(p) if p.log_time == m.log_time => p.messages.push(entry),
                        _ => {
                            let prev = self.pending.replace(Pending { log_time: m.log_time, messages: vec![entry] });
                            if let Some(p) = prev {
                                let r = self.finish_step(p);
                                return Some(r);
                            }
                        }
                    }
                }
                Some(Err(source)) => {
                    self.done = true;
                    // The last step before the break may be incomplete: report it only if whole.
                    if let Some(Ok(step)) = self.pending.take().map(|p| self.finish_step(p)) {
                        self.queued.push_back(Ok(step));
                    }
                    self.queued.push_back(Err(EpisodeError::Truncated {
                        file: self.ep.file.clone(),
                        after_message: self.message_index,
                        source,
                    }));
                }
                None => {
                    self.done = true;
                    if let Some(p) = self.pending.take() {
                        let r = self.finish_step(p);
                        return Some(r);
                    }
                }
            }
        }
    }
}
