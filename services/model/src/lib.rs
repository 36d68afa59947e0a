//! The wmwatch world model (the paper's "Training the World Model" and "Non-conformity
//! scores"): a small probabilistic transformer over the latent maps of a frozen image encoder,
//! fused with proprioceptive state and action, that predicts a Gaussian over the next latent
//! map and the next state; its training loop with the paper's loss and curriculum; and the
//! WM uncertainty and WM prediction error scores, streaming per robot, batched across robots,
//! and offline per episode.
//!
//! Plain library code: no sockets, no threads of its own, no files except where a function
//! takes a path. Runs on candle's CPU backend; the `cuda` feature turns on candle's CUDA.
//!
//! ```no_run
//! use wmwatch_model::{WorldModel, WorldModelConfig};
//! let model = WorldModel::new(WorldModelConfig::default(), 0, &candle_core::Device::Cpu)?;
//! println!("{} parameters", model.config().param_count());
//! # Ok::<(), wmwatch_model::ModelError>(())
//! ```

pub mod adamw;
pub mod card;
pub mod config;
pub mod data;
pub mod error;
pub mod loss;
pub mod model;
mod params;
pub mod score;
pub mod synthetic;
pub mod train;

pub use candle_core::Device;
pub use card::{EpochRecord, ModelCard, StopReason};
pub use config::WorldModelConfig;
pub use data::{DataShape, EpisodeSource, MemoryEpisode, TrainData};
pub use error::{ConfigError, ModelError, TrainError};
pub use loss::{LossTerms, PixelDecoder};
pub use model::{Prediction, WorldModel};
pub use score::{FORWARD_ROWS, ScoreState, StepInput, StepScores, score_batch, score_episode};
pub use train::{Curriculum, FedBackState, TrainConfig, TrainEvent, TrainOutcome, Trainer, train};

/// The device to run on: CUDA device 0 when built with the `cuda` feature and one is present,
/// else the CPU. (Bit-reproducible training is promised on the CPU only.)
pub fn best_device() -> Device {
    #[cfg(feature = "cuda")]
    if let Ok(d) = Device::new_cuda(0) {
        return d;
    }
    Device::Cpu
}
