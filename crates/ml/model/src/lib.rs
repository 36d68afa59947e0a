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
mod bf16;
pub mod card;
pub mod config;
pub mod data;
mod engine;
pub mod ensemble;
pub mod error;
pub mod fastmath;
mod fused;
pub mod loss;
pub mod members;
pub mod model;
pub mod net;
pub mod nominal;
pub mod nominal_fit;
mod params;
pub mod preset;
pub mod score;
pub mod shard;
pub mod synthetic;
pub mod train;
pub mod train_config;

pub use candle_core::Device;
pub use card::{EpochRecord, ModelCard, StopReason};
pub use config::WorldModelConfig;
pub use data::{DataShape, EpisodeSource, MemoryEpisode, TrainData};
pub use ensemble::{Ensemble, EnsembleCard, MemberEntry, model_hash};
pub use error::{ConfigError, ModelError, TrainError};
pub use loss::{LossTerms, PixelDecoder, VarianceLoss};
pub use members::{MemberEvent, member_dir_name, train_ensemble};
pub use model::{Prediction, WorldModel};
pub use net::MemberPredictions;
pub use nominal::NominalStats;
pub use preset::{Preset, PresetValues};
pub use score::{
    FORWARD_ROWS, MEASUREMENT_NAMES, SCORE_NAMES, ScoreState, StepInput, StepScores, score_batch, score_episode,
};
pub use shard::{MAX_SCORING_THREADS, ScoringThreads};
pub use train::{Curriculum, FedBackState, TrainConfig, TrainEvent, TrainOutcome, Trainer, train};

/// Makes glibc's allocator keep memory it gets back instead of returning it to the kernel
/// (trim threshold 256 MiB, allocations below 32 MiB from the heap). Each candle op allocates
/// its output; with the default dynamic thresholds a scoring step's activations were handed
/// back at the end of every step and page-faulted in again at the next (~150 faults a step).
/// Measured in the world-model bench (README). Process-wide: call it at the top of a scoring
/// process's `main`. Returns whether both settings took (always false off glibc).
pub fn retain_freed_memory() -> bool {
    #[cfg(all(target_os = "linux", target_env = "gnu"))]
    {
        // SAFETY: mallopt only changes allocator parameters; it takes the arena lock itself.
        unsafe {
            libc::mallopt(libc::M_TRIM_THRESHOLD, 256 << 20) == 1
                && libc::mallopt(libc::M_MMAP_THRESHOLD, 32 << 20) == 1
        }
    }
    #[cfg(not(all(target_os = "linux", target_env = "gnu")))]
    {
        false
    }
}

/// The device to run on: CUDA device 0 when built with the `cuda` feature and one is present,
/// else the CPU. (Bit-reproducible training is promised on the CPU only.)
pub fn best_device() -> Device {
    #[cfg(feature = "cuda")]
    if let Ok(d) = Device::new_cuda(0) {
        return d;
    }
    Device::Cpu
}

#[cfg(test)]
mod tests {
    #[test]
    #[cfg(all(target_os = "linux", target_env = "gnu"))]
    fn glibc_takes_the_allocator_settings() {
        assert!(super::retain_freed_memory());
    }
}
