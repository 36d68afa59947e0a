//! The model directory on disk: its files, the card read and written, the weights saved and
//! loaded.
//!
//! ```text
//! DIR/model.json            the model card (ModelCard): config, training, data identity, history
//! DIR/model.safetensors     weights of the best validation epoch (what scoring loads)
//! DIR/last.safetensors      weights after the last completed epoch (what resuming loads)
//! DIR/optimizer.safetensors AdamW moments m.<name>, v.<name>; metadata `step`
//! ```
//!
//! `model.json` is written last, so a folder with a card has the files the card describes.

use std::path::{Path, PathBuf};

use candle_core::Device;

use super::ModelCard;
use crate::config::WorldModelConfig;
use crate::error::ModelError;
use crate::model::WorldModel;
use crate::params;

/// File name of the model card.
pub const CARD_FILE: &str = "model.json";
/// File name of the best weights.
pub const WEIGHTS_FILE: &str = "model.safetensors";
/// File name of the last epoch's weights.
pub const LAST_WEIGHTS_FILE: &str = "last.safetensors";
/// File name of the optimizer state.
pub const OPTIMIZER_FILE: &str = "optimizer.safetensors";

impl ModelCard {
    /// Reads `dir/model.json`.
    pub fn read(dir: &Path) -> Result<Self, ModelError> {
        let file = dir.join(CARD_FILE);
        let text = std::fs::read(&file).map_err(|source| ModelError::Io { file: file.clone(), source })?;
        serde_json::from_slice(&text).map_err(|source| ModelError::Card { file, source })
    }

    /// Writes `dir/model.json` (through a temporary file and a rename).
    pub fn write(&self, dir: &Path) -> Result<(), ModelError> {
        let file = dir.join(CARD_FILE);
        let tmp = dir.join(format!("{CARD_FILE}.tmp"));
        let text = serde_json::to_vec_pretty(self).expect("a card serialises");
        std::fs::write(&tmp, text).map_err(|source| ModelError::Io { file: tmp.clone(), source })?;
        std::fs::rename(&tmp, &file).map_err(|source| ModelError::Io { file, source })
    }
}

/// Whether `dir` holds a model card.
pub fn has_checkpoint(dir: &Path) -> bool {
    dir.join(CARD_FILE).is_file()
}

impl WorldModel {
    /// Writes the weights to a safetensors file.
    pub fn save_weights(&self, path: &Path) -> Result<(), ModelError> {
        let tensors = self
            .specs()
            .iter()
            .zip(self.tensors())
            .map(|(s, t)| Ok((s.name.clone(), s.shape.clone(), params::to_vec(t)?)))
            .collect::<Result<Vec<_>, ModelError>>()?;
        let meta = std::collections::HashMap::from([("format".to_string(), "wmwatch-world-model-1".to_string())]);
        params::write_f32(path, &tensors, meta)
    }

    /// Reads weights for `config` from a safetensors file, checking every tensor's shape.
    pub fn load_weights(config: WorldModelConfig, path: &Path, device: &Device) -> Result<Self, ModelError> {
        config.validate()?;
        let (mut stored, _) = params::read_f32(path)?;
        let tensors = params::tensors_for(path, &config.param_specs(), "", &mut stored, device)?;
        Self::from_tensors(config, tensors, device)
    }

    /// Loads a model directory's best weights and card, on the CPU.
    pub fn load(dir: &Path) -> Result<(Self, ModelCard), ModelError> {
        Self::load_on(dir, &Device::Cpu)
    }

    /// Loads a model directory's best weights and card onto `device`.
    pub fn load_on(dir: &Path, device: &Device) -> Result<(Self, ModelCard), ModelError> {
        let card = ModelCard::read(dir)?;
        let model = Self::load_weights(card.config.clone(), &dir.join(WEIGHTS_FILE), device)?;
        Ok((model, card))
    }

    /// Writes a model directory with just these weights and a card (no optimizer state).
    pub fn save(&self, dir: &Path, card: &ModelCard) -> Result<(), ModelError> {
        std::fs::create_dir_all(dir).map_err(|source| ModelError::Io { file: dir.to_path_buf(), source })?;
        self.save_weights(&dir.join(WEIGHTS_FILE))?;
        card.write(dir)
    }
}

/// Paths of a model directory's files.
pub fn checkpoint_files(dir: &Path) -> [PathBuf; 4] {
    [CARD_FILE, WEIGHTS_FILE, LAST_WEIGHTS_FILE, OPTIMIZER_FILE].map(|f| dir.join(f))
}
