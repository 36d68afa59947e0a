//! Frame sources: the plug-in point of the ingest service.
//!
//! A [`FrameSource`] writes one frame at a time straight into a loaned shared-memory slot. The
//! ingest loop owns pacing, publishing and accounting; a source only draws.
//!
//! - this module: the [`FrameSource`] trait and its errors;
//! - [`build`]: the source a stream's config names;
//! - [`pattern`]: the moving-pattern generator behind the WR1-shaped load source.
//!
//! The simulator ([`crate::sim`]) and recording replay ([`crate::replay`]) implement the same
//! trait.

mod build;
pub mod pattern;

use wmwatch_proto::shm::{FrameShape, FrameWriter};
use wmwatch_shm::frames::FrameMeta;

pub use build::build;
pub use pattern::PatternSource;

/// A boxed error from a source.
pub type BoxError = Box<dyn std::error::Error + Send + Sync>;

/// Why a source produced no frame.
#[derive(Debug, thiserror::Error)]
pub enum SourceError {
    /// This one input is bad (a corrupt record, a wrong-size image, NaN in a state vector):
    /// drop it, count it under `reason`, and go on with the next.
    #[error("bad input ({reason}): {source}")]
    BadInput {
        /// Metrics label, e.g. `wrong_size`, `non_finite`, `corrupt`.
        reason: &'static str,
        /// What was wrong, naming the file, channel or index.
        source: BoxError,
    },
    /// The source cannot go on.
    #[error("source failed: {source}")]
    Fatal {
        /// The cause.
        source: BoxError,
    },
}

/// Something that produces frames for one robot stream.
pub trait FrameSource: Send {
    /// The shape of every frame it writes.
    fn shape(&self) -> FrameShape;

    /// The rate the source runs at when the stream's config gives none.
    fn native_fps(&self) -> f64;

    /// Writes the next frame into `out`: every byte of every view via `out.view_mut(v)`, then
    /// `out.write_vectors(state, action)`. Returns `Ok(None)` when there are no more frames.
    fn fill(&mut self, out: &mut FrameWriter<'_>) -> Result<Option<FrameMeta>, SourceError>;
}
