//! The baseline card (`card.json`): what a method directory holds and how it came to be,
//! mirroring the world model's [`wmwatch_model::ModelCard`]: method and config, data set and
//! encoder identity, input shape, parameter count, training time and history.
//!
//! ```text
//! DIR/card.json            BaselineCard
//! DIR/weights.safetensors  the fitted arrays (PCA K-means, logpZO); absent for SPARC
//! ```

use std::collections::BTreeMap;
use std::path::Path;

use serde::de::DeserializeOwned;
use serde::{Deserialize, Serialize};
use wmwatch_latents::EncoderIdentity;
use wmwatch_model::{EpisodeSource, TrainData};

use crate::error::{DirError, ScoreError, TrainError};
use crate::method::Method;

/// File name of the card in a method directory.
pub const CARD_FILE: &str = "card.json";
/// File name of the fitted arrays in a method directory.
pub const WEIGHTS_FILE: &str = "weights.safetensors";
/// The card format this build writes and reads.
pub const CARD_FORMAT_VERSION: u32 = 1;

/// A method and its settings, as the card holds them: `{"method": "sparc", "settings": {...}}`.
/// The settings are the method's own settings type (`SparcConfig`, ...), which reads them back
/// ([`CardConfig::settings`]); the card itself knows no method's settings.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CardConfig {
    /// The method.
    pub method: Method,
    /// Its settings.
    pub settings: serde_json::Value,
}

impl CardConfig {
    /// `method` with `settings`.
    pub fn new(method: Method, settings: &impl Serialize) -> Self {
        let settings = serde_json::to_value(settings).expect("settings serialise: their keys are field names");
        Self { method, settings }
    }

    /// The settings as the method's settings type.
    pub fn settings<S: DeserializeOwned>(&self) -> Result<S, serde_json::Error> {
        S::deserialize(&self.settings)
    }
}

/// What one step's input looks like: what a method was trained on and will score.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct InputShape {
    /// Floats of one step's latents, `V * C * h * w`.
    pub latent_len: usize,
    /// The latents' layout `[V, C, h, w]` (its product is `latent_len`).
    pub latent: [usize; 4],
    /// The camera images `[V, H, W]` (RGB) of a method in pixel space; absent otherwise.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub image: Option<[usize; 3]>,
    /// State dimension P.
    pub state_dim: usize,
}

impl InputShape {
    /// Refuses a step of another shape.
    pub fn check(&self, latents: &[f32], state: &[f32]) -> Result<(), ScoreError> {
        if latents.len() != self.latent_len {
            return Err(ScoreError::Shape { what: "latents", expected: self.latent_len, found: latents.len() });
        }
        if state.len() != self.state_dim {
            return Err(ScoreError::Shape { what: "state", expected: self.state_dim, found: state.len() });
        }
        Ok(())
    }
}

/// One epoch of an iteratively trained method (logpZO).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct EpochLoss {
    /// Epoch, from 0.
    pub epoch: u32,
    /// Mean training loss.
    pub train: f64,
    /// Validation loss (fixed draws, so epochs compare).
    pub val: f64,
    /// Wall-clock seconds of the epoch.
    pub seconds: f64,
}

/// What a method directory holds and how it came to be.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct BaselineCard {
    /// Card format version, [`CARD_FORMAT_VERSION`].
    pub format_version: u32,
    /// The method and its settings.
    pub config: CardConfig,
    /// The data set's identity, as the training data gave it.
    pub dataset: String,
    /// The encoder whose latents the method was trained on.
    pub encoder: EncoderIdentity,
    /// The step input the method scores.
    pub input: InputShape,
    /// Trainable (fitted) parameters: network weights, or fitted statistics (PCA mean and
    /// components, centroids); 0 for a method with nothing fitted.
    pub param_count: usize,
    /// Training steps (episode steps) the method was fitted on.
    pub train_steps: usize,
    /// Validation steps.
    pub val_steps: usize,
    /// Seconds spent training.
    pub training_seconds: f64,
    /// Per-epoch losses (iterative methods only; empty otherwise).
    pub epochs: Vec<EpochLoss>,
    /// Numbers the method reports about its fit (e.g. `explained_variance_ratio`,
    /// `best_val_loss`, `val_mean_score`).
    pub summary: BTreeMap<String, f64>,
    /// Where the method departs from the paper's or the reference implementation's, in words.
    pub departures: Vec<String>,
}

impl BaselineCard {
    /// The method.
    pub fn method(&self) -> Method {
        self.config.method
    }

    /// Writes `dir/card.json` (creating `dir`).
    pub fn save(&self, dir: &Path) -> Result<(), DirError> {
        std::fs::create_dir_all(dir).map_err(|source| DirError::Io { file: dir.to_path_buf(), source })?;
        let file = dir.join(CARD_FILE);
        let text = serde_json::to_vec_pretty(self).expect("a card serialises: its map keys are strings");
        std::fs::write(&file, text).map_err(|source| DirError::Io { file, source })
    }

    /// Reads `dir/card.json`.
    pub fn load(dir: &Path) -> Result<Self, DirError> {
        let file = dir.join(CARD_FILE);
        let text = std::fs::read(&file).map_err(|source| DirError::Io { file: file.clone(), source })?;
        let card: Self =
            serde_json::from_slice(&text).map_err(|source| DirError::Card { file: file.clone(), source })?;
        if card.format_version != CARD_FORMAT_VERSION {
            return Err(DirError::Version { file, expected: CARD_FORMAT_VERSION, found: card.format_version });
        }
        Ok(card)
    }
}

/// The step input shape of the training data, checked to be the same in every episode.
pub(crate) fn input_shape(data: &TrainData, method: &'static str) -> Result<InputShape, TrainError> {
    let first = data.train.first().ok_or(TrainError::NotEnoughData { method, needed: 1, found: 0 })?;
    let s = first.shape();
    let [c, h, w] = s.latent;
    let shape =
        InputShape { latent_len: s.latent_len(), latent: [s.views, c, h, w], state_dim: s.state_dim, image: None };
    for (split, episodes) in [("train", &data.train), ("val", &data.val)] {
        for (index, e) in episodes.iter().enumerate() {
            let s = e.shape();
            for (what, expected, found) in
                [("latent length", shape.latent_len, s.latent_len()), ("state dimension", shape.state_dim, s.state_dim)]
            {
                if expected != found {
                    return Err(TrainError::MixedShapes { split, index, what, expected, found });
                }
            }
        }
    }
    Ok(shape)
}

/// Steps in a split.
pub(crate) fn steps_in(episodes: &[Box<dyn EpisodeSource>]) -> usize {
    episodes.iter().map(|e| e.steps()).sum()
}
