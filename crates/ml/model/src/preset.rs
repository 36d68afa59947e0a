//! Training presets: the named sets of defaults `wmwatch train --preset` starts from, in one
//! place, so that the default detector's recipe is library data rather than a CLI table.

use serde::{Deserialize, Serialize};

/// A named set of training defaults.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Preset {
    /// The default detector (docs/pusht/ablation.md): 5 members of width 64 with a randomized
    /// prior of scale 1, horizon 1, lr 2e-3, 16 epochs of 4096 windows, 512 validation windows.
    Detector,
    /// The paper's setting: one model of width 128, no prior, lr 3e-4, curriculum to horizon 32,
    /// up to 200 epochs of every window.
    Paper,
}

/// The values a preset gives the settings it covers.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PresetValues {
    /// Most epochs.
    pub epochs: u32,
    /// Training windows per epoch (none: all).
    pub samples_per_epoch: Option<usize>,
    /// Validation windows (none: all).
    pub val_samples: Option<usize>,
    /// AdamW learning rate.
    pub lr: f64,
    /// Largest horizon of the curriculum.
    pub max_horizon: usize,
    /// Transformer width.
    pub d_model: usize,
    /// Ensemble members.
    pub members: usize,
    /// Scale of the randomized prior (0: none).
    pub prior_scale: f32,
}

impl Preset {
    /// The preset's values.
    pub fn values(self) -> PresetValues {
        match self {
            Preset::Detector => PresetValues {
                epochs: 16,
                samples_per_epoch: Some(4096),
                val_samples: Some(512),
                lr: 2e-3,
                max_horizon: 1,
                d_model: 64,
                members: 5,
                prior_scale: 1.0,
            },
            Preset::Paper => PresetValues {
                epochs: 200,
                samples_per_epoch: None,
                val_samples: None,
                lr: 3e-4,
                max_horizon: 32,
                d_model: 128,
                members: 1,
                prior_scale: 0.0,
            },
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::WorldModelConfig;

    #[test]
    fn the_detector_is_the_shipped_recipe_and_the_paper_the_papers() {
        let d = Preset::Detector.values();
        assert_eq!((d.members, d.d_model, d.max_horizon, d.epochs), (5, 64, 1, 16));
        assert_eq!((d.samples_per_epoch, d.val_samples, d.lr, d.prior_scale), (Some(4096), Some(512), 2e-3, 1.0));
        // The paper: one model of its width (about 0.57 M parameters at 128 px, 16 channels).
        let p = Preset::Paper.values();
        assert_eq!((p.members, p.d_model, p.max_horizon, p.prior_scale), (1, 128, 32, 0.0));
        let paper = WorldModelConfig { d_model: p.d_model, ..WorldModelConfig::default() };
        assert!((500_000..650_000).contains(&paper.param_count()), "{}", paper.param_count());
    }
}
