//! Recordings and data sets.
//!
//! An **episode** is one MCAP file (format: [`format`], documented for outside writers in
//! `docs/episode-format.md`): one Foxglove image channel per camera, proprioception and
//! actions as JSON messages, and the label, fault and seed in an MCAP metadata record. A
//! **data set** is a folder of episodes with a `manifest.json` that assigns each to a split
//! ([`manifest`]).
//!
//! Reading is strict and specific: every problem names the file, the channel and the message
//! index, and a bad step is reported without hiding the good ones ([`reader`]).

pub mod format;
pub mod manifest;
pub mod meta;
pub mod reader;
pub mod summary;
pub mod writer;

/// The latent cache, a crate of its own (no MCAP in its dependencies), here under its old path.
pub use wmwatch_latents as latent_cache;

pub use manifest::{Dataset, DatasetError, EpisodeEntry, Manifest, Split};
pub use meta::{EpisodeMeta, Label};
pub use reader::{EpisodeError, EpisodeReader, Step};
pub use writer::{EpisodeWriter, ImageEncoding};
