//! The model card: what a model directory holds and how it came to be (config, training
//! settings, data and encoder identity, the history of every epoch). Reading and writing it,
//! and the directory's other files, are in [`io`].

pub mod io;

use std::collections::BTreeMap;

use serde::{Deserialize, Serialize};
use wmwatch_latents::EncoderIdentity;

use crate::config::WorldModelConfig;
use crate::error::ModelError;
use crate::loss::LossTerms;
use crate::train_config::TrainConfig;

pub use io::{CARD_FILE, LAST_WEIGHTS_FILE, OPTIMIZER_FILE, WEIGHTS_FILE, checkpoint_files, has_checkpoint};

/// `pixel_term` when no pixel decoder took part in training.
pub const PIXEL_TERM_OMITTED: &str = "omitted (no decoder)";

/// One epoch of training.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct EpochRecord {
    /// Epoch, from 0.
    pub epoch: u32,
    /// Curriculum horizon (rollout steps) trained with.
    pub horizon: usize,
    /// Training windows used.
    pub samples: usize,
    /// Training windows available at this horizon.
    pub windows: usize,
    /// Mean training loss per term.
    pub train: LossTerms,
    /// Validation loss per term, at horizon 1 (the one-step prediction the scores use).
    pub val: LossTerms,
    /// Wall-clock seconds of the epoch (training and validation).
    pub seconds: f64,
}

/// Why training stopped.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case", deny_unknown_fields)]
#[non_exhaustive]
pub enum StopReason {
    /// `max_epochs` reached.
    MaxEpochs {
        /// Epochs trained.
        epochs: u32,
    },
    /// The validation loss did not improve for `patience` epochs.
    EarlyStopped {
        /// The best epoch.
        best_epoch: u32,
        /// Epochs waited.
        patience: u32,
    },
}

/// What a model directory holds and how it came to be.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ModelCard {
    /// Card format version, 1.
    pub format_version: u32,
    /// The model's shape.
    pub config: WorldModelConfig,
    /// The training settings (of the latest run, when resumed).
    pub train: TrainConfig,
    /// The data set's identity, as the caller gave it.
    pub dataset: String,
    /// The encoder whose latents the model was trained on.
    pub encoder: EncoderIdentity,
    /// Trainable parameters.
    pub param_count: usize,
    /// Fixed parameters (a randomized prior's), not trained and not in `param_count`.
    #[serde(default)]
    pub fixed_param_count: usize,
    /// Trainable parameters per part.
    pub param_breakdown: BTreeMap<String, usize>,
    /// The loss and its weights, in words.
    pub loss: String,
    /// The pixel perceptual term: a decoder's name, or [`PIXEL_TERM_OMITTED`].
    pub pixel_term: String,
    /// Where this training departs from the paper's (scaled to the machine, or left out).
    pub scaled: Vec<String>,
    /// Every epoch so far.
    pub epochs: Vec<EpochRecord>,
    /// Epoch with the lowest validation loss (whose weights are `model.safetensors`).
    pub best_epoch: Option<u32>,
    /// That loss.
    pub best_val_loss: Option<f64>,
    /// Seconds spent training, over all runs.
    pub training_seconds: f64,
    /// Why training stopped, once it has.
    pub stopped: Option<StopReason>,
}

impl ModelCard {
    /// Refuses data from another encoder than the card's.
    pub fn check_encoder(&self, found: &EncoderIdentity) -> Result<(), ModelError> {
        if *found != self.encoder {
            return Err(ModelError::EncoderMismatch {
                expected: Box::new(self.encoder.clone()),
                found: Box::new(found.clone()),
            });
        }
        Ok(())
    }
}
