//! The errors of training, loading and scoring a baseline.

use std::path::PathBuf;

use crate::method::Method;

/// Why a baseline cannot be trained.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum TrainError {
    /// A setting is out of range.
    #[error("{method} config: {field} {why}")]
    Config {
        /// The method.
        method: &'static str,
        /// The setting.
        field: &'static str,
        /// What is wrong with it.
        why: String,
    },
    /// The training episodes hold no steps to fit on.
    #[error("{method}: the training episodes hold {found} usable steps, at least {needed} are needed")]
    NotEnoughData {
        /// The method.
        method: &'static str,
        /// Steps needed.
        needed: usize,
        /// Steps found.
        found: usize,
    },
    /// The episodes' shapes differ from one another.
    #[error("episode {index} of the {split} split has {what} {found}, the first training episode {expected}")]
    MixedShapes {
        /// `train` or `val`.
        split: &'static str,
        /// The episode's position in its split.
        index: usize,
        /// `latent length` or `state dimension`.
        what: &'static str,
        /// The first training episode's.
        expected: usize,
        /// This episode's.
        found: usize,
    },
    /// A method in pixel space was given latents only.
    #[error("{method} scores camera frames: train it on the data set's frames")]
    NeedsFrames {
        /// The method.
        method: Method,
    },
    /// A method on latents was given frames.
    #[error("{method} scores latents: train it on the latent cache")]
    NeedsLatents {
        /// The method.
        method: Method,
    },
    /// linfa's PCA failed.
    #[error("PCA: {0}")]
    Pca(#[from] linfa_reduction::ReductionError),
    /// linfa's K-means failed.
    #[error("K-means: {0}")]
    KMeans(#[from] linfa_clustering::KMeansError),
    /// A tensor operation failed.
    #[error("tensor operation: {0}")]
    Candle(#[from] candle_core::Error),
}

/// Why a step cannot be scored.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum ScoreError {
    /// The step's latents or state have another length than the method was trained on.
    #[error("{what} has {found} values, the method was trained on {expected}")]
    Shape {
        /// `latents` or `state`.
        what: &'static str,
        /// Trained on.
        expected: usize,
        /// Given.
        found: usize,
    },
    /// A stream made by another method was passed to the registry's `Baseline::step`.
    #[error("a {method} step was given another method's stream ({state})")]
    ForeignState {
        /// The method scoring.
        method: Method,
        /// The stream given.
        state: String,
    },
    /// A tensor operation failed.
    #[error("tensor operation: {0}")]
    Candle(#[from] candle_core::Error),
}

/// Why a method directory cannot be written or read.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum DirError {
    /// A file cannot be read or written.
    #[error("{}: {source}", file.display())]
    Io {
        /// The file.
        file: PathBuf,
        /// The cause.
        source: std::io::Error,
    },
    /// The card does not parse.
    #[error("{}: not a baseline card: {source}", file.display())]
    Card {
        /// The file.
        file: PathBuf,
        /// The cause.
        source: serde_json::Error,
    },
    /// The card names another method than the one loading it.
    #[error("{}: a card of {found}, not of {expected}", file.display())]
    Method {
        /// The file.
        file: PathBuf,
        /// The method loading it.
        expected: Method,
        /// The method the card names.
        found: Method,
    },
    /// The card's format version is not one this build reads.
    #[error("{}: card format version {found}, this build reads {expected}", file.display())]
    Version {
        /// The file.
        file: PathBuf,
        /// Read by this build.
        expected: u32,
        /// Found.
        found: u32,
    },
    /// The weights file cannot be read or written, or lacks a tensor, or has one of the wrong shape.
    #[error("{}: {what}", file.display())]
    Weights {
        /// The file.
        file: PathBuf,
        /// What is wrong.
        what: String,
    },
}
