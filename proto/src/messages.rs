//! Messages that travel over Zenoh.
//!
//! Each message is a plain struct with a [`MessageKind`] and a [`WireMessage::validate`] that
//! the codec runs on both sides. Fields are encoded in declaration order (see [`crate::codec`]
//! for the byte rules); reordering or retyping a field is a wire-version bump.

use serde::{Deserialize, Serialize};

use crate::ids::{EpisodeId, RobotId};
use crate::latent::{LATENT_LAYOUT_VERSION, LatentHeader, LatentShape, LatentView};
use crate::shm::{FrameShape, FrameView, ShapeError, ShmId};

/// The kind byte of the envelope. May grow; numbers are never reused.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
#[repr(u8)]
#[non_exhaustive]
pub enum MessageKind {
    /// [`Frame`].
    Frame = 1,
    /// [`StreamStatus`].
    StreamStatus = 2,
    /// [`AlarmV1`]: an alarm before [`Alarm::journaled`]. Read from journals written before
    /// it; never sent.
    AlarmV1 = 4,
    /// [`Alarm`], version 2: with `journaled` at the end. Kind 4 was version 1 ([`AlarmV1`]);
    /// a reader of either version refuses the other with a wrong-kind error.
    Alarm = 7,
    /// [`ScoreSample`], version 2: the model hash as a number, the ensemble size, and the
    /// scores of [`crate::latent::SCORE_ORDER`]. Kind 3 was version 1 (a hex string hash, two
    /// scores); it is never reused, so a reader of either version refuses the other with a
    /// wrong-kind error rather than misreading it.
    ScoreSample = 5,
    /// [`LatentSample`], version 2: the latents as one byte string (a `u64` byte count, then
    /// the floats' IEEE-754 little-endian bytes), which encodes and decodes as a copy rather
    /// than float by float. Kind 6 was version 1 (the latents as a `Vec<f32>`: an element
    /// count, then the floats); it is never reused, so a reader of either version refuses the
    /// other with a wrong-kind error.
    LatentSample = 8,
}

/// A message's sizes or values break its limits.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[non_exhaustive]
pub enum ValidationError {
    /// The declared frame shape is out of range.
    #[error(transparent)]
    Shape(#[from] ShapeError),
    /// A vector's length does not match what the shape declares.
    #[error("{field} has {found} elements, the shape declares {expected}")]
    LengthMismatch {
        /// The field.
        field: &'static str,
        /// Declared length.
        expected: usize,
        /// Actual length.
        found: usize,
    },
    /// A float is NaN or infinite.
    #[error("{field}[{index}] is not finite")]
    NonFinite {
        /// The field.
        field: &'static str,
        /// Element index (0 for scalars).
        index: usize,
    },
    /// A quantity that cannot be negative is.
    #[error("{field} is negative")]
    Negative {
        /// The field.
        field: &'static str,
    },
    /// A name is empty, too long, or has characters outside `[a-z0-9_]`.
    #[error("{field} {value:?} must be 1..=64 of a-z 0-9 _")]
    BadName {
        /// The field.
        field: &'static str,
        /// The value (truncated).
        value: String,
    },
    /// A count that must be at least 1 is 0.
    #[error("{field} must be at least 1")]
    Zero {
        /// The field.
        field: &'static str,
    },
    /// Too many entries.
    #[error("{field} has {found} entries, at most {max}")]
    TooMany {
        /// The field.
        field: &'static str,
        /// Entries.
        found: usize,
        /// Limit.
        max: usize,
    },
}

/// Most scores in one [`ScoreSample`].
pub const MAX_SCORES: usize = 16;

fn name(field: &'static str, value: &str) -> Result<(), ValidationError> {
    let ok = (1..=64).contains(&value.len())
        && value.bytes().all(|b| b.is_ascii_lowercase() || b.is_ascii_digit() || b == b'_');
    if ok { Ok(()) } else { Err(ValidationError::BadName { field, value: value.chars().take(64).collect() }) }
}

fn finite64(field: &'static str, v: f64) -> Result<(), ValidationError> {
    if v.is_finite() { Ok(()) } else { Err(ValidationError::NonFinite { field, index: 0 }) }
}

/// A message type with an envelope kind and limits.
pub trait WireMessage {
    /// The envelope kind byte.
    const KIND: MessageKind;
    /// Checks sizes and values; run before encoding and after decoding.
    fn validate(&self) -> Result<(), ValidationError>;
    /// Expected body size, to size the output buffer.
    fn size_hint(&self) -> usize {
        64
    }
}

fn finite(field: &'static str, values: &[f32]) -> Result<(), ValidationError> {
    match crate::finite::first_non_finite(values) {
        Some(index) => Err(ValidationError::NonFinite { field, index }),
        None => Ok(()),
    }
}

fn length(field: &'static str, expected: usize, found: usize) -> Result<(), ValidationError> {
    if expected == found { Ok(()) } else { Err(ValidationError::LengthMismatch { field, expected, found }) }
}

/// One multi-view frame, for the Zenoh path (a remote robot, a replay, a remote inspector).
///
/// The same content as the shared-memory frame: `images` is `views` images of
/// `height x width` RGB u8, view-major, HWC.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Frame {
    /// Robot that captured it.
    pub robot: RobotId,
    /// Episode it belongs to.
    pub episode: EpisodeId,
    /// Stream sequence number.
    pub sequence: u64,
    /// Step within the episode.
    pub step: u64,
    /// Capture time, ns since the Unix epoch.
    pub capture_time_ns: u64,
    /// Dimensions.
    pub shape: FrameShape,
    /// Pixels (`shape.images_len()` bytes).
    #[serde(with = "serde_bytes")]
    pub images: Vec<u8>,
    /// Proprioceptive state (`shape.state_dim` floats).
    pub state: Vec<f32>,
    /// Action (`shape.action_dim` floats).
    pub action: Vec<f32>,
}

impl Frame {
    /// Copies a shared-memory frame into an owned message (for forwarding to Zenoh).
    pub fn from_view(view: &FrameView<'_>) -> Self {
        let h = view.header();
        let shape = view.shape();
        Frame {
            robot: h.robot().expect("FrameView validated the robot id"),
            episode: h.episode().expect("FrameView validated the episode id"),
            sequence: h.sequence,
            step: h.step,
            capture_time_ns: h.capture_time_ns,
            shape,
            images: view.payload()[..shape.images_len()].to_vec(),
            state: view.state().collect(),
            action: view.action().collect(),
        }
    }
}

impl WireMessage for Frame {
    const KIND: MessageKind = MessageKind::Frame;

    fn validate(&self) -> Result<(), ValidationError> {
        self.shape.validate()?;
        length("images", self.shape.images_len(), self.images.len())?;
        length("state", self.shape.state_dim as usize, self.state.len())?;
        length("action", self.shape.action_dim as usize, self.action.len())?;
        finite("state", &self.state)?;
        finite("action", &self.action)
    }

    fn size_hint(&self) -> usize {
        256 + self.images.len() + 4 * (self.state.len() + self.action.len())
    }
}

/// One frame's latents over Zenoh (`wmwatch/<fleet>/<robot>/latents`): what the tokenizer
/// writes into shared memory for a scorer on its host, for a scorer on another host.
///
/// The content of a shared-memory latent sample ([`crate::latent`]): the header's fields and
/// the payload split into its three parts. [`LatentSample::to_shm`] gives back the header and
/// payload, so a scorer checks both paths' latents with the one [`LatentView::parse`].
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct LatentSample {
    /// Robot that captured the frame.
    pub robot: RobotId,
    /// Episode it belongs to.
    pub episode: EpisodeId,
    /// The frame's sequence number in its robot's stream.
    pub sequence: u64,
    /// Step within the episode.
    pub step: u64,
    /// Capture time of the frame, ns since the Unix epoch.
    pub capture_time_ns: u64,
    /// FNV-1a 64 of the encoder model's bytes.
    pub encoder_hash: u64,
    /// Bit set; bit 0 = first frame of an episode.
    pub flags: u32,
    /// Dimensions.
    pub shape: LatentShape,
    /// `shape.latents_len()` floats, view-major, each `[C, h, w]`; on the wire one byte string
    /// of their little-endian bytes ([`f32_bytes`]).
    #[serde(with = "f32_bytes")]
    pub latents: Vec<f32>,
    /// Proprioceptive state (`shape.state_dim` floats).
    pub state: Vec<f32>,
    /// Action (`shape.action_dim` floats).
    pub action: Vec<f32>,
}

impl LatentSample {
    /// Copies a checked latent sample (shared memory) into an owned message.
    pub fn from_view(view: &LatentView<'_>) -> Self {
        let h = view.header();
        LatentSample {
            robot: h.robot().expect("LatentView validated the robot id"),
            episode: h.episode().expect("LatentView validated the episode id"),
            sequence: h.sequence,
            step: h.step,
            capture_time_ns: h.capture_time_ns,
            encoder_hash: h.encoder_hash,
            flags: h.flags,
            shape: view.shape(),
            latents: view.latents().to_vec(),
            state: view.state().to_vec(),
            action: view.action().to_vec(),
        }
    }

    /// The shared-memory header and payload of the same latents (`publish_mono_ns` and
    /// `frame_publish_mono_ns` are 0: monotonic clocks do not cross hosts).
    pub fn to_shm(&self) -> (LatentHeader, Vec<f32>) {
        let mut h = LatentHeader {
            sequence: self.sequence,
            step: self.step,
            capture_time_ns: self.capture_time_ns,
            encoder_hash: self.encoder_hash,
            layout_version: LATENT_LAYOUT_VERSION,
            flags: self.flags,
            robot: ShmId::new(self.robot.as_str()),
            episode: ShmId::new(self.episode.as_str()),
            ..LatentHeader::default()
        };
        h.set_shape(self.shape);
        let mut payload = Vec::with_capacity(self.shape.payload_len());
        payload.extend_from_slice(&self.latents);
        payload.extend_from_slice(&self.state);
        payload.extend_from_slice(&self.action);
        (h, payload)
    }
}

impl WireMessage for LatentSample {
    const KIND: MessageKind = MessageKind::LatentSample;

    fn validate(&self) -> Result<(), ValidationError> {
        self.shape.validate()?;
        length("latents", self.shape.latents_len(), self.latents.len())?;
        length("state", self.shape.state_dim as usize, self.state.len())?;
        length("action", self.shape.action_dim as usize, self.action.len())?;
        finite("latents", &self.latents)?;
        finite("state", &self.state)?;
        finite("action", &self.action)
    }

    fn size_hint(&self) -> usize {
        256 + 4 * (self.latents.len() + self.state.len() + self.action.len())
    }
}

/// A float vector as one byte string: a `u64` byte count (four per float), then each float's
/// IEEE-754 little-endian bytes. For a payload of thousands of floats (a step's latents) this
/// is a copy each way, where a `Vec<f32>` is encoded and decoded float by float (the codec
/// bench: `cargo bench -p wmwatch-benches --bench codec`). A byte count that is not a multiple
/// of four does not decode.
pub mod f32_bytes {
    use serde::de::{self, Deserializer, Visitor};
    use serde::ser::Serializer;

    /// Serializes `values` as the byte string of their little-endian bytes.
    pub fn serialize<S: Serializer>(values: &[f32], s: S) -> Result<S::Ok, S::Error> {
        let mut bytes = vec![0u8; values.len() * 4];
        for (out, v) in bytes.chunks_exact_mut(4).zip(values) {
            out.copy_from_slice(&v.to_le_bytes());
        }
        s.serialize_bytes(&bytes)
    }

    /// Deserializes a byte string of little-endian floats.
    pub fn deserialize<'de, D: Deserializer<'de>>(d: D) -> Result<Vec<f32>, D::Error> {
        d.deserialize_bytes(FloatBytes)
    }

    struct FloatBytes;

    impl Visitor<'_> for FloatBytes {
        type Value = Vec<f32>;

        fn expecting(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
            f.write_str("a byte string of little-endian f32s")
        }

        fn visit_bytes<E: de::Error>(self, bytes: &[u8]) -> Result<Vec<f32>, E> {
            if !bytes.len().is_multiple_of(4) {
                return Err(E::invalid_length(bytes.len(), &"a multiple of 4 bytes"));
            }
            Ok(bytes.chunks_exact(4).map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]])).collect())
        }
    }
}

/// Once a second, per robot stream: what a publishing service has done so far.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct StreamStatus {
    /// The robot.
    pub robot: RobotId,
    /// Time of the report, ns since the Unix epoch.
    pub time_ns: u64,
    /// Frames published since start.
    pub frames_published: u64,
    /// Payload bytes published since start.
    pub bytes_published: u64,
    /// Frames dropped since start, for any reason.
    pub frames_dropped: u64,
    /// Frames per second over the last report interval.
    pub rate_hz: f64,
    /// How far the source is behind its schedule, in seconds (0 when on time).
    pub source_lag_seconds: f64,
}

impl WireMessage for StreamStatus {
    const KIND: MessageKind = MessageKind::StreamStatus;

    fn validate(&self) -> Result<(), ValidationError> {
        for (field, v) in [("rate_hz", self.rate_hz), ("source_lag_seconds", self.source_lag_seconds)] {
            if !v.is_finite() {
                return Err(ValidationError::NonFinite { field, index: 0 });
            }
            if v < 0.0 {
                return Err(ValidationError::Negative { field });
            }
        }
        Ok(())
    }
}

/// One named non-conformity score of one step.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Score {
    /// Score name: `wm_uncertainty`, `wm_prediction_error`, ...
    pub name: String,
    /// Its value.
    pub value: f64,
}

/// Every configured non-conformity score of one robot's step, from the scorer.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ScoreSample {
    /// Robot.
    pub robot: RobotId,
    /// Episode.
    pub episode: EpisodeId,
    /// The frame's sequence number in the robot's stream.
    pub sequence: u64,
    /// Step within the episode.
    pub step: u64,
    /// Capture time of the frame, ns since the Unix epoch.
    pub capture_time_ns: u64,
    /// When the scorer produced the scores, ns since the Unix epoch.
    pub scored_time_ns: u64,
    /// Identity of the model that scored (FNV-1a 64 of its weights, `wmwatch_model::model_hash`).
    pub model: u64,
    /// Ensemble members the scores come from (1: one model, the paper's setting; the WM
    /// uncertainty is then the mean predicted sigma, else the mixture's standard deviation).
    pub members: u32,
    /// The scores.
    pub scores: Vec<Score>,
}

impl ScoreSample {
    /// A score by name.
    pub fn get(&self, name: &str) -> Option<f64> {
        self.scores.iter().find(|s| s.name == name).map(|s| s.value)
    }
}

impl WireMessage for ScoreSample {
    const KIND: MessageKind = MessageKind::ScoreSample;

    fn validate(&self) -> Result<(), ValidationError> {
        if self.scores.len() > MAX_SCORES {
            return Err(ValidationError::TooMany { field: "scores", found: self.scores.len(), max: MAX_SCORES });
        }
        if self.members == 0 {
            return Err(ValidationError::Zero { field: "members" });
        }
        for (i, s) in self.scores.iter().enumerate() {
            name("scores.name", &s.name)?;
            if !s.value.is_finite() {
                return Err(ValidationError::NonFinite { field: "scores.value", index: i });
            }
        }
        Ok(())
    }
}

/// What an alarm message announces.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
#[non_exhaustive]
pub enum AlarmKind {
    /// The filtered score crossed the threshold: the robot left nominal behaviour.
    Raised,
    /// The filtered score stayed below the threshold for the configured time after an alarm.
    Cleared,
}

impl AlarmKind {
    /// The kind's name in lower case, as in its serde form (`raised`, `cleared`).
    pub const fn as_str(self) -> &'static str {
        match self {
            Self::Raised => "raised",
            Self::Cleared => "cleared",
        }
    }
}

/// An alarm (or its clearing) for one robot, episode and score.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Alarm {
    /// Sequence number in the alerter's journal, from 1, +1 per message, never reused; except
    /// that an alerter restarted before it journalled anything after an alarm that was not
    /// journalled (`journaled: false`) numbers on from its journal, giving that number again
    /// (`time_ns` tells the two apart).
    pub seq: u64,
    /// Raised or cleared.
    pub kind: AlarmKind,
    /// Robot.
    pub robot: RobotId,
    /// Episode.
    pub episode: EpisodeId,
    /// Score name.
    pub score: String,
    /// The filtered (triangular-filter) score at the crossing.
    pub filtered: f64,
    /// The conformal threshold.
    pub threshold: f64,
    /// The threshold's alpha.
    pub alpha: f64,
    /// Step of the crossing within the episode.
    pub step: u64,
    /// Capture time of the frame at the crossing, ns since the Unix epoch.
    pub capture_time_ns: u64,
    /// When the alerter decided, ns since the Unix epoch.
    pub time_ns: u64,
    /// Whether the alarm is in the alerter's journal on disk. `false` when the journal could
    /// not be written (a full disk): the alarm is published all the same, but a restarted
    /// alerter will not have it in its history.
    pub journaled: bool,
}

impl WireMessage for Alarm {
    const KIND: MessageKind = MessageKind::Alarm;

    fn validate(&self) -> Result<(), ValidationError> {
        alarm_values(&self.score, self.filtered, self.threshold, self.alpha)
    }
}

fn alarm_values(score: &str, filtered: f64, threshold: f64, alpha: f64) -> Result<(), ValidationError> {
    name("score", score)?;
    finite64("filtered", filtered)?;
    finite64("threshold", threshold)?;
    if !(alpha > 0.0 && alpha < 1.0) {
        return Err(ValidationError::NonFinite { field: "alpha", index: 0 });
    }
    Ok(())
}

/// An [`Alarm`] of wire version 1 (kind 4): the same fields without `journaled`. Alerters
/// before version 2 journalled these; they are read back as alarms that were journalled.
/// Its fields are those of [`Alarm`], documented there.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct AlarmV1 {
    pub seq: u64,
    pub kind: AlarmKind,
    pub robot: RobotId,
    pub episode: EpisodeId,
    pub score: String,
    pub filtered: f64,
    pub threshold: f64,
    pub alpha: f64,
    pub step: u64,
    pub capture_time_ns: u64,
    pub time_ns: u64,
}

impl WireMessage for AlarmV1 {
    const KIND: MessageKind = MessageKind::AlarmV1;

    fn validate(&self) -> Result<(), ValidationError> {
        alarm_values(&self.score, self.filtered, self.threshold, self.alpha)
    }
}

impl From<AlarmV1> for Alarm {
    /// A version-1 alarm was only ever published once it was in the journal.
    fn from(old: AlarmV1) -> Self {
        let AlarmV1 { seq, kind, robot, episode, score, filtered, threshold, alpha, step, capture_time_ns, time_ns } =
            old;
        Alarm {
            seq,
            kind,
            robot,
            episode,
            score,
            filtered,
            threshold,
            alpha,
            step,
            capture_time_ns,
            time_ns,
            journaled: true,
        }
    }
}
