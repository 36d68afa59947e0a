//! Errors: one small enum per operation, with structured fields.

use std::path::PathBuf;

/// A [`crate::WorldModelConfig`] whose fields contradict each other.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[non_exhaustive]
pub enum ConfigError {
    /// A size that must be at least 1 is 0.
    #[error("world model config: {field} must be at least 1")]
    Zero {
        /// The field.
        field: &'static str,
    },
    /// The patch size does not divide the latent map.
    #[error("world model config: patch {patch} must divide the latent map {height}x{width}")]
    PatchDoesNotDivide {
        /// Patch size.
        patch: usize,
        /// Latent height.
        height: usize,
        /// Latent width.
        width: usize,
    },
    /// No block would attend across steps.
    #[error(
        "world model config: step_local_blocks {step_local} must be less than blocks {blocks} (at least one block attends across steps)"
    )]
    StepLocalBlocks {
        /// Step-local blocks asked for.
        step_local: usize,
        /// Blocks.
        blocks: usize,
    },
    /// The heads do not divide the model width.
    #[error("world model config: heads {heads} must divide d_model {d_model}")]
    HeadsDoNotDivide {
        /// Width.
        d_model: usize,
        /// Heads.
        heads: usize,
    },
    /// The log-sigma bounds are not finite with min < max.
    #[error("world model config: log-sigma bounds must be finite with min < max, got [{min}, {max}]")]
    LogSigmaBounds {
        /// Lower bound.
        min: f32,
        /// Upper bound.
        max: f32,
    },
    /// Standardisation statistics of the wrong length, or not finite (std > 0).
    #[error("{what} must both hold {expected} finite values (std > 0) or be empty; found {mean} and {std}")]
    Standardisation {
        /// Which pair: `latent_mean/latent_std`, `state_mean/state_std` or `action_mean/action_std`.
        what: &'static str,
        /// Entries expected (`views * channels`, P or A).
        expected: usize,
        /// Means given.
        mean: usize,
        /// Standard deviations given.
        std: usize,
    },
}

/// Building, loading, saving or running a [`crate::WorldModel`].
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum ModelError {
    /// A scoring thread count out of range, or a pool the system refused
    /// ([`crate::shard::ScoringThreads`]).
    #[error("scoring threads: {0}")]
    Threads(String),
    /// Scoring in bf16 asked for where it cannot run ([`crate::Ensemble::with_bf16`]).
    #[error("bf16 scoring: {0}")]
    Bf16(String),
    /// The configuration is invalid.
    #[error(transparent)]
    Config(#[from] ConfigError),
    /// Data, a tensor file or a caller's input has another shape than the model's config.
    #[error("shape mismatch in {what}: the model expects {expected:?}, found {found:?}")]
    ShapeMismatch {
        /// What was compared, e.g. `latent [C, h, w]`, `state_dim`, or a tensor's name.
        what: String,
        /// What the model's config implies.
        expected: Vec<usize>,
        /// What was found.
        found: Vec<usize>,
    },
    /// A tensor the model needs is missing from a weights file.
    #[error("{}: no tensor {name}", file.display())]
    MissingTensor {
        /// The file.
        file: PathBuf,
        /// The tensor.
        name: String,
    },
    /// A file could not be read or written.
    #[error("{}: {source}", file.display())]
    Io {
        /// The file.
        file: PathBuf,
        /// The cause.
        source: std::io::Error,
    },
    /// A model card (`model.json`) does not parse.
    #[error("{}: bad model card: {source}", file.display())]
    Card {
        /// The file.
        file: PathBuf,
        /// The cause.
        source: serde_json::Error,
    },
    /// A safetensors file is malformed or holds another dtype than f32.
    #[error("{}: bad safetensors file: {what}", file.display())]
    Safetensors {
        /// The file.
        file: PathBuf,
        /// What is wrong.
        what: String,
    },
    /// The model was trained on latents of another encoder than the caller's.
    #[error(
        "model trained on latents of encoder {expected}, the data are latents of {found}; use a cache of the model's encoder (wmwatch encode --encoder)"
    )]
    EncoderMismatch {
        /// The model card's encoder.
        expected: Box<wmwatch_latents::EncoderIdentity>,
        /// The caller's.
        found: Box<wmwatch_latents::EncoderIdentity>,
    },
    /// An `ensemble.json` that lists no member.
    #[error("{}: the ensemble lists no member", file.display())]
    EmptyEnsemble {
        /// The file.
        file: PathBuf,
    },
    /// An ensemble member whose config (shape or standardisation) differs from the first's.
    #[error("ensemble member {member} has another config than member 0")]
    MemberConfig {
        /// The member's index.
        member: usize,
    },
    /// Nominal statistics fitted for another ensemble (members, width or latent size).
    #[error("nominal statistics: {what} is {found}, the model has {expected}")]
    NominalShape {
        /// Which size.
        what: &'static str,
        /// The model's.
        expected: usize,
        /// The statistics'.
        found: usize,
    },
    /// A tensor operation failed (a bug, or out of memory).
    #[error("tensor operation: {0}")]
    Tensor(#[from] candle_core::Error),
}

/// Training a world model.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum TrainError {
    /// The model, its files or the data's shapes.
    #[error(transparent)]
    Model(#[from] ModelError),
    /// A split has no window long enough for the history and horizon.
    #[error("the {split} split has no episode of at least {needed} steps (horizon {horizon})")]
    NoWindows {
        /// `train` or `val`.
        split: &'static str,
        /// Steps needed: horizon + 1.
        needed: usize,
        /// The horizon.
        horizon: usize,
    },
    /// The checkpoint folder already holds a checkpoint and resuming was not asked for.
    #[error("{}: already holds a checkpoint; set resume or choose another folder", dir.display())]
    CheckpointExists {
        /// The folder.
        dir: PathBuf,
    },
    /// Resuming with a model config other than the checkpoint's.
    #[error("{}: the checkpoint's model config differs from the one given", dir.display())]
    ConfigChanged {
        /// The checkpoint folder.
        dir: PathBuf,
    },
    /// The loss became NaN or infinite.
    #[error("loss is not finite at epoch {epoch}, batch {batch}: lower the learning rate")]
    NonFinite {
        /// Epoch (0-based).
        epoch: u32,
        /// Batch within it.
        batch: usize,
    },
    /// A bad training setting.
    #[error("train config: {field} {problem}")]
    BadSetting {
        /// The field.
        field: &'static str,
        /// What is wrong with it.
        problem: &'static str,
    },
}

impl From<candle_core::Error> for TrainError {
    fn from(e: candle_core::Error) -> Self {
        Self::Model(ModelError::Tensor(e))
    }
}
