//! The paper's baselines (Table I) as non-conformity scores behind one interface,
//! [`NonConformity`]: each is trained on the nominal train/val episodes (the latent cache's, as
//! [`wmwatch_model::TrainData`], the world model's own training input, or their camera frames,
//! as [`FrameData`], for the methods in pixel space), saved to and loaded from a method directory
//! with a [`BaselineCard`], and scores one step ([`StepInput`]) at a time per robot from a
//! streaming state. [`NonConformity::score_episode`] and [`NonConformity::score_inputs`] run a
//! whole episode through that same streaming path, so offline scores equal live ones by
//! construction.
//!
//! - [`sparc`]: SPARC, the spectral arc length of the speed profile (Balasubramanian et al. 2015);
//! - [`pca_kmeans`]: PCA of the latents, K-means, distance to the nearest centroid (linfa);
//! - [`logpzo`]: logpZO (Xu et al. 2025, FAIL-Detect), flow matching on the step's embedding;
//! - [`autoencoder`]: AE reconstruction error and AE z-sim, a convolutional autoencoder on the
//!   frames;
//! - [`nearest`]: an exact nearest-neighbour index (AE z-sim's safe set, PCA K-means' centroids).
//!
//! Every score is oriented like the world model's: higher means more anomalous. A score is
//! `None` only at an episode's start, where it does not exist yet (SPARC before a speed does).
//! [`Baseline`] holds any method by name ([`Method`]) for callers that choose at run time: the
//! CLI (`wmwatch baseline train`, `score`/`calibrate`/`eval --baseline`, `eval --methods all`)
//! and the scorer service, which runs them beside the world model (with the frames of shared
//! memory for the methods in pixel space).
//!
//! The layers, each importing only those below it: [`Method`] names; the errors; the card;
//! the trait ([`NonConformity`], with [`Stored`] for loading); each method's module; the
//! registry ([`MethodConfig`], [`Baseline`]), the one module that knows every method, which no
//! method imports. `tests/conformance.rs` runs one suite, generic over the trait, on each.

pub mod autoencoder;
pub mod card;
pub mod error;
pub mod logpzo;
mod method;
pub mod nearest;
mod nonconformity;
pub mod pca_kmeans;
mod registry;
pub mod sparc;
mod weights;

pub use autoencoder::{AeConfig, AeRecon, AeZsim, Autoencoder, FrameData, FrameSet};
pub use card::{BaselineCard, CARD_FILE, CardConfig, EpochLoss, InputShape, WEIGHTS_FILE};
pub use error::{DirError, ScoreError, TrainError};
pub use logpzo::{Logpzo, LogpzoConfig};
pub use method::{Method, UnknownMethod};
pub use nearest::NearestIndex;
pub use nonconformity::{NonConformity, StepInput, Stored};
pub use pca_kmeans::{PcaKMeans, PcaKMeansConfig};
pub use registry::{Baseline, BaselineState, MethodConfig, SettingError};
pub use sparc::{Sparc, SparcConfig, SparcState};
