//! Shared-memory latent payloads: what the tokenizer hands the scorer on one host.
//!
//! One iceoryx2 sample per frame: a fixed-size [`LatentHeader`] user header and an `[f32]`
//! payload, written in place by the tokenizer:
//!
//! ```text
//! element offset          length       content
//! 0                       V*C*h*w      latents, view-major, each [C, h, w] (C = 16)
//! V*C*h*w                 P            proprioceptive state (passed through)
//! V*C*h*w + P             A            action (passed through)
//! ```
//!
//! The payload holds exactly [`LatentShape::payload_len`] floats; every one must be finite.

#[cfg(feature = "shm")]
use iceoryx2::prelude::ZeroCopySend;

use crate::ids::{EpisodeId, IdError, RobotId};
use crate::shm::{MAX_ACTION_DIM, MAX_STATE_DIM, MAX_VIEWS, ShapeError, ShmId};

/// Version of the latent layout; bump on any change to [`LatentHeader`] or the payload.
pub const LATENT_LAYOUT_VERSION: u32 = 1;
/// Most latent channels (Cosmos: 16).
pub const MAX_CHANNELS: u32 = 64;
/// Largest latent side (a 2048 px image through an 8x encoder).
pub const MAX_LATENT_SIDE: u32 = 256;

/// Dimensions of one step's latents.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LatentShape {
    /// Views V.
    pub views: u32,
    /// Channels C.
    pub channels: u32,
    /// Latent height h.
    pub height: u32,
    /// Latent width w.
    pub width: u32,
    /// State dimension P.
    pub state_dim: u32,
    /// Action dimension A.
    pub action_dim: u32,
}

impl LatentShape {
    /// Checks every dimension against its limit.
    pub fn validate(&self) -> Result<(), ShapeError> {
        let check = |field, value: u32, min: u32, max: u32| {
            if (min..=max).contains(&value) {
                Ok(())
            } else {
                Err(ShapeError { field, value: value.into(), min: min.into(), max: max.into() })
            }
        };
        check("views", self.views, 1, MAX_VIEWS)?;
        check("channels", self.channels, 1, MAX_CHANNELS)?;
        check("latent height", self.height, 1, MAX_LATENT_SIDE)?;
        check("latent width", self.width, 1, MAX_LATENT_SIDE)?;
        check("state_dim", self.state_dim, 0, MAX_STATE_DIM)?;
        check("action_dim", self.action_dim, 0, MAX_ACTION_DIM)
    }

    /// Floats of one view's latent map.
    pub fn view_len(&self) -> usize {
        self.channels as usize * self.height as usize * self.width as usize
    }

    /// Floats of all views' latents.
    pub fn latents_len(&self) -> usize {
        self.views as usize * self.view_len()
    }

    /// Exact payload length in floats.
    pub fn payload_len(&self) -> usize {
        self.latents_len() + self.state_dim as usize + self.action_dim as usize
    }

    /// The longest payload any valid shape has, for sizing slots.
    pub fn max_payload_len(views: u32, channels: u32, height: u32, width: u32) -> usize {
        LatentShape { views, channels, height, width, state_dim: MAX_STATE_DIM, action_dim: MAX_ACTION_DIM }
            .payload_len()
    }
}

/// The iceoryx2 user header of a latent sample. Fixed size, `#[repr(C)]`.
#[derive(Debug, Clone, Copy, Default)]
#[cfg_attr(feature = "shm", derive(ZeroCopySend))]
#[cfg_attr(feature = "shm", type_name("wmwatch.LatentHeader.v1"))]
#[repr(C)]
pub struct LatentHeader {
    /// The frame's sequence number in its robot's stream (gaps mean frames were lost upstream
    /// or here).
    pub sequence: u64,
    /// Step within the episode.
    pub step: u64,
    /// Capture time of the frame, ns since the Unix epoch.
    pub capture_time_ns: u64,
    /// When ingest published the frame, CLOCK_MONOTONIC ns.
    pub frame_publish_mono_ns: u64,
    /// When the tokenizer published these latents, CLOCK_MONOTONIC ns.
    pub publish_mono_ns: u64,
    /// FNV-1a 64 of the encoder model's bytes: the scorer refuses latents of another encoder.
    pub encoder_hash: u64,
    /// Must be [`LATENT_LAYOUT_VERSION`].
    pub layout_version: u32,
    /// Bit set; bit 0 = first frame of an episode (as in the frame).
    pub flags: u32,
    /// Views V.
    pub views: u32,
    /// Channels C.
    pub channels: u32,
    /// Latent height h.
    pub height: u32,
    /// Latent width w.
    pub width: u32,
    /// State dimension P.
    pub state_dim: u32,
    /// Action dimension A.
    pub action_dim: u32,
    /// Robot id.
    pub robot: ShmId,
    /// Episode id.
    pub episode: ShmId,
}

impl LatentHeader {
    /// The shape the header declares.
    pub fn shape(&self) -> LatentShape {
        LatentShape {
            views: self.views,
            channels: self.channels,
            height: self.height,
            width: self.width,
            state_dim: self.state_dim,
            action_dim: self.action_dim,
        }
    }

    /// Sets the shape fields.
    pub fn set_shape(&mut self, s: LatentShape) {
        (self.views, self.channels, self.height, self.width) = (s.views, s.channels, s.height, s.width);
        (self.state_dim, self.action_dim) = (s.state_dim, s.action_dim);
    }

    /// The robot id, validated.
    pub fn robot(&self) -> Result<RobotId, LatentError> {
        parse_id(&self.robot, "robot", RobotId::new)
    }

    /// The episode id, validated.
    pub fn episode(&self) -> Result<EpisodeId, LatentError> {
        parse_id(&self.episode, "episode", EpisodeId::new)
    }
}

fn parse_id<T>(
    id: &ShmId,
    field: &'static str,
    f: impl FnOnce(String) -> Result<T, IdError>,
) -> Result<T, LatentError> {
    let s = std::str::from_utf8(id.as_bytes())
        .map_err(|_| LatentError::BadId { field, source: IdError::Empty { kind: field } })?;
    f(s.to_owned()).map_err(|source| LatentError::BadId { field, source })
}

/// Checks a sample's robot and episode ids without allocating (every sample goes through it).
fn check_ids(robot: &ShmId, episode: &ShmId) -> Result<(), LatentError> {
    let bad = |field| move |source| LatentError::BadId { field, source };
    robot.checked("robot", RobotId::check).map_err(bad("robot"))?;
    episode.checked("episode", EpisodeId::check).map_err(bad("episode"))?;
    Ok(())
}

/// Why a latent sample was refused.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[non_exhaustive]
pub enum LatentError {
    /// Unknown layout version.
    #[error("latent layout version {found}, expected {LATENT_LAYOUT_VERSION}")]
    LayoutVersion {
        /// The version found.
        found: u32,
    },
    /// A declared dimension is out of range.
    #[error(transparent)]
    Shape(#[from] ShapeError),
    /// The declared shape needs another number of floats than the slot holds.
    #[error("latent sample declares {declared} floats but holds {slot}")]
    SizeMismatch {
        /// Floats the shape needs.
        declared: usize,
        /// Floats in the sample.
        slot: usize,
    },
    /// An id is invalid.
    #[error("latent {field} id is invalid: {source}")]
    BadId {
        /// `robot` or `episode`.
        field: &'static str,
        /// What is wrong.
        source: IdError,
    },
    /// A value is NaN or infinite.
    #[error("latent payload [{index}] is {value} (not finite)")]
    NonFinite {
        /// Element index.
        index: usize,
        /// The value.
        value: f32,
    },
}

impl LatentError {
    /// A short label for metrics.
    pub fn reason(&self) -> &'static str {
        match self {
            LatentError::LayoutVersion { .. } => "layout_version",
            LatentError::Shape(_) => "bad_shape",
            LatentError::SizeMismatch { .. } => "size_mismatch",
            LatentError::BadId { .. } => "bad_id",
            LatentError::NonFinite { .. } => "non_finite",
        }
    }
}

/// Proof that a latent sample passed [`LatentView::parse`], which alone makes one ([`LatentView::checked`]).
/// A received sample keeps it (it cannot hold a view of itself) and rebuilds its view with
/// [`LatentView::from_checked`] without checking the sample again.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct CheckedLatents {
    shape: LatentShape,
}

/// A validated, borrowed view of a latent sample.
#[derive(Debug, Clone, Copy)]
pub struct LatentView<'a> {
    header: &'a LatentHeader,
    shape: LatentShape,
    payload: &'a [f32],
}

impl<'a> LatentView<'a> {
    /// Validates version, shape, exact size, ids and finiteness.
    pub fn parse(header: &'a LatentHeader, payload: &'a [f32]) -> Result<Self, LatentError> {
        if header.layout_version != LATENT_LAYOUT_VERSION {
            return Err(LatentError::LayoutVersion { found: header.layout_version });
        }
        let shape = header.shape();
        shape.validate()?;
        if shape.payload_len() != payload.len() {
            return Err(LatentError::SizeMismatch { declared: shape.payload_len(), slot: payload.len() });
        }
        check_ids(&header.robot, &header.episode)?;
        if let Some(index) = crate::finite::first_non_finite(payload) {
            return Err(LatentError::NonFinite { index, value: payload[index] });
        }
        Ok(Self { header, shape, payload })
    }

    /// The proof that this view was checked.
    pub fn checked(&self) -> CheckedLatents {
        CheckedLatents { shape: self.shape }
    }

    /// The view of a sample that [`Self::parse`] accepted, in O(1). Panics if `header` and
    /// `payload` do not have the shape and size of the checked sample.
    pub fn from_checked(header: &'a LatentHeader, payload: &'a [f32], checked: CheckedLatents) -> Self {
        let shape = checked.shape;
        assert!(header.shape() == shape && payload.len() == shape.payload_len(), "not the sample that was checked");
        Self { header, shape, payload }
    }

    /// The header.
    pub fn header(&self) -> &'a LatentHeader {
        self.header
    }

    /// The shape.
    pub fn shape(&self) -> LatentShape {
        self.shape
    }

    /// All views' latents, `[V, C, h, w]` flattened.
    pub fn latents(&self) -> &'a [f32] {
        &self.payload[..self.shape.latents_len()]
    }

    /// The state.
    pub fn state(&self) -> &'a [f32] {
        let l = self.shape.latents_len();
        &self.payload[l..l + self.shape.state_dim as usize]
    }

    /// The action.
    pub fn action(&self) -> &'a [f32] {
        &self.payload[self.shape.latents_len() + self.shape.state_dim as usize..]
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn header(shape: LatentShape) -> LatentHeader {
        let mut h = LatentHeader {
            layout_version: LATENT_LAYOUT_VERSION,
            robot: ShmId::new("r"),
            episode: ShmId::new("e"),
            ..Default::default()
        };
        h.set_shape(shape);
        h
    }

    #[test]
    fn a_checked_sample_rebuilds_its_view_and_no_other() {
        let s = LatentShape { views: 1, channels: 16, height: 2, width: 3, state_dim: 2, action_dim: 1 };
        let p: Vec<f32> = (0..s.payload_len()).map(|i| i as f32).collect();
        let h = header(s);
        let checked = LatentView::parse(&h, &p).unwrap().checked();
        let v = LatentView::from_checked(&h, &p, checked);
        assert_eq!((v.shape(), v.state(), v.action()), (s, &[96.0, 97.0][..], &[98.0][..]));
        let other = std::panic::catch_unwind(|| LatentView::from_checked(&h, &p[..10], checked));
        assert!(other.is_err(), "a payload of another size is not the checked sample");
    }

    #[test]
    fn parse_splits_the_payload_and_refuses_bad_samples() {
        let s = LatentShape { views: 2, channels: 16, height: 2, width: 3, state_dim: 2, action_dim: 1 };
        assert_eq!((s.view_len(), s.latents_len(), s.payload_len()), (96, 192, 195));
        let mut p: Vec<f32> = (0..195).map(|i| i as f32).collect();
        let h = header(s);
        let v = LatentView::parse(&h, &p).unwrap();
        assert_eq!((v.state(), v.action()), (&[192.0, 193.0][..], &[194.0][..]));
        p[7] = f32::NAN;
        assert_eq!(LatentView::parse(&h, &p).unwrap_err().reason(), "non_finite");
        assert_eq!(LatentView::parse(&h, &p[..10]).unwrap_err().reason(), "size_mismatch");
        let mut bad = h;
        bad.channels = 0;
        assert_eq!(LatentView::parse(&bad, &p).unwrap_err().reason(), "bad_shape");
    }
}

/// The iceoryx2 user header of a score sample (scorer to a co-located alerter). The payload
/// is `[f64]`, one value per score, in the order [`SCORE_ORDER`]; a score that does not exist
/// at this step (the prediction error at an episode's first step) is NaN there and its bit in
/// `present` is clear.
#[derive(Debug, Clone, Copy, Default)]
#[cfg_attr(feature = "shm", derive(ZeroCopySend))]
#[cfg_attr(feature = "shm", type_name("wmwatch.ScoreHeader.v3"))]
#[repr(C)]
pub struct ScoreHeader {
    /// The frame's sequence number.
    pub sequence: u64,
    /// Step within the episode.
    pub step: u64,
    /// Capture time of the frame, ns since the Unix epoch.
    pub capture_time_ns: u64,
    /// When the scorer published, CLOCK_MONOTONIC ns.
    pub publish_mono_ns: u64,
    /// FNV-1a 64 of the model's weights.
    pub model_hash: u64,
    /// Must be [`LATENT_LAYOUT_VERSION`].
    pub layout_version: u32,
    /// Bit i set: score i is present.
    pub present: u32,
    /// Robot id.
    pub robot: ShmId,
    /// Episode id.
    pub episode: ShmId,
}

/// Names of the scores in a score sample's payload, in order (version 3 of the score header:
/// version 2 had the first six, version 1 the first two). A score the model does not provide (the ensemble and
/// nominal-statistics scores of a single model without statistics) is never present.
pub const SCORE_ORDER: [&str; 7] = [
    "wm_uncertainty",
    "wm_prediction_error",
    "wm_disagreement",
    "wm_surprise",
    "wm_feature_distance",
    "wm_sigma_deviation",
    "wm_uncertainty_phase",
];

/// Checks a score sample: version, length, ids, present values finite.
pub fn check_scores(header: &ScoreHeader, payload: &[f64]) -> Result<(), LatentError> {
    if header.layout_version != LATENT_LAYOUT_VERSION {
        return Err(LatentError::LayoutVersion { found: header.layout_version });
    }
    if payload.len() != SCORE_ORDER.len() {
        return Err(LatentError::SizeMismatch { declared: SCORE_ORDER.len(), slot: payload.len() });
    }
    check_ids(&header.robot, &header.episode)?;
    for (i, v) in payload.iter().enumerate() {
        if header.present & (1 << i) != 0 && !v.is_finite() {
            return Err(LatentError::NonFinite { index: i, value: *v as f32 });
        }
    }
    Ok(())
}
