//! Training settings: the optimiser, the curriculum, what a rollout feeds back, the variance
//! loss, checkpoints. Apart from [`crate::train`] so that a model card can record them without
//! depending on the training loop.

use std::path::PathBuf;

use serde::{Deserialize, Serialize};

use crate::adamw::AdamWConfig;
use crate::config::WorldModelConfig;
use crate::error::TrainError;
use crate::loss::VarianceLoss;

/// The rollout horizon schedule.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct Curriculum {
    /// Horizon of the first epochs (the paper: 1).
    pub start_horizon: usize,
    /// Epochs between doublings (the paper: 16).
    pub double_every: u32,
    /// Largest horizon (the paper: 32).
    pub max_horizon: usize,
}

impl Default for Curriculum {
    fn default() -> Self {
        Self { start_horizon: 1, double_every: 16, max_horizon: 32 }
    }
}

impl Curriculum {
    /// The horizon of epoch `epoch` (from 0).
    pub fn horizon(&self, epoch: u32) -> usize {
        let doublings = (epoch / self.double_every.max(1)).min(31);
        self.start_horizon.saturating_mul(1 << doublings).min(self.max_horizon)
    }
}

/// What state goes with a rolled-out (predicted) latent into the next window.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum FedBackState {
    /// The model's own predicted state (an open-loop rollout).
    #[default]
    Predicted,
    /// The recorded state of that step (proprioception teacher-forced).
    True,
}

/// Training settings.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct TrainConfig {
    /// The model to train; when resuming, it must equal the checkpoint's.
    pub model: WorldModelConfig,
    /// Seed of the initial weights and of each epoch's window order.
    pub seed: u64,
    /// Windows per batch.
    pub batch_size: usize,
    /// AdamW learning rate (constant).
    pub lr: f64,
    /// AdamW decoupled weight decay (Linear weight matrices only).
    pub weight_decay: f64,
    /// AdamW first-moment decay.
    pub adam_beta1: f64,
    /// AdamW second-moment decay.
    pub adam_beta2: f64,
    /// AdamW epsilon.
    pub adam_eps: f64,
    /// Clip the global gradient norm to this (none: no clipping).
    pub grad_clip: Option<f64>,
    /// Epochs at most (counting those of a resumed checkpoint).
    pub max_epochs: u32,
    /// Cap on training windows per epoch, drawn at random each epoch (none: all of them).
    pub samples_per_epoch: Option<usize>,
    /// Cap on validation windows, a fixed evenly spaced subset (none: all of them).
    pub val_samples: Option<usize>,
    /// Stop after this many epochs without a lower validation loss.
    pub patience: u32,
    /// The horizon schedule.
    pub curriculum: Curriculum,
    /// What state is fed back in the autoregressive rollout.
    pub fed_back_state: FedBackState,
    /// How the NLL term trains mean and variance. A card written before this setting existed
    /// trained with the paper's coupled NLL, hence that default when the field is absent.
    #[serde(default = "coupled")]
    pub variance_loss: VarianceLoss,
    /// Where to write a checkpoint after every epoch (none: no files).
    pub checkpoint_dir: Option<PathBuf>,
    /// Continue from the checkpoint in `checkpoint_dir` if there is one; without this, an
    /// existing checkpoint there is an error rather than overwritten.
    pub resume: bool,
}

fn coupled() -> VarianceLoss {
    VarianceLoss::Coupled
}

impl Default for TrainConfig {
    fn default() -> Self {
        let o = AdamWConfig::default();
        Self {
            model: WorldModelConfig::default(),
            seed: 0,
            batch_size: 64,
            lr: o.lr,
            weight_decay: o.weight_decay,
            adam_beta1: o.beta1,
            adam_beta2: o.beta2,
            adam_eps: o.eps,
            grad_clip: Some(1.0),
            max_epochs: 200,
            samples_per_epoch: None,
            val_samples: None,
            patience: 10,
            curriculum: Curriculum::default(),
            fed_back_state: FedBackState::Predicted,
            variance_loss: VarianceLoss::Coupled,
            checkpoint_dir: None,
            resume: false,
        }
    }
}

impl TrainConfig {
    pub(crate) fn adamw(&self) -> AdamWConfig {
        AdamWConfig {
            lr: self.lr,
            beta1: self.adam_beta1,
            beta2: self.adam_beta2,
            eps: self.adam_eps,
            weight_decay: self.weight_decay,
        }
    }

    pub(crate) fn validate(&self) -> Result<(), TrainError> {
        let bad = |field, problem| Err(TrainError::BadSetting { field, problem });
        if self.batch_size == 0 {
            return bad("batch_size", "must be at least 1");
        }
        if !(self.lr.is_finite() && self.lr > 0.0) {
            return bad("lr", "must be positive");
        }
        if self.curriculum.start_horizon == 0 || self.curriculum.max_horizon < self.curriculum.start_horizon {
            return bad("curriculum", "needs 1 <= start_horizon <= max_horizon");
        }
        if self.samples_per_epoch == Some(0) || self.val_samples == Some(0) {
            return bad("samples_per_epoch/val_samples", "must be at least 1 when set");
        }
        Ok(())
    }
}
