//! The offline pipeline over a data set, as library code that `wmwatch score`, `calibrate`,
//! `eval`, `train` and `baseline train` drive:
//!
//! - [`encode`]: a data set encoded once into a latent cache;
//! - [`NominalData`]: a data set's nominal train and val episodes from its latent cache, what the
//!   world model and the baselines are fitted on;
//! - [`score_dataset`]: every episode of some splits scored with the world model, offline,
//!   through the scorer's own code, into a [`ScoreFile`](wmwatch_eval::ScoreFile);
//! - [`baselines`]: the paper's baselines trained on the nominal data (from the latents, or from
//!   the frames for the methods in pixel space) and their series added to a scores file;
//! - [`wm_cost`] and [`Timing`]: what a method costs per scoring step;
//! - [`figures`]: the world model's training figures (loss curves).
//!
//! No threads of its own beyond [`score_dataset`]'s scoped workers, no printing: a caller that
//! wants a progress bar passes a [`Progress`].

pub mod baselines;
pub mod encode;
pub mod figures;
mod nominal;
mod progress;
mod score;

#[cfg(test)]
mod fixture;

pub use nominal::{NominalData, NominalError};
pub use progress::{Progress, Silent};
pub use score::{ScoreDatasetError, Timing, model_hash, random_timing, score_dataset, score_episode, wm_cost};
