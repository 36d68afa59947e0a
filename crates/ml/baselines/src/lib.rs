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

pub mod autoencoder;
pub mod card;
pub mod error;
pub mod logpzo;
pub mod nearest;
pub mod pca_kmeans;
pub mod sparc;
mod weights;

use std::fmt;
use std::path::Path;
use std::str::FromStr;

use serde::{Deserialize, Serialize};
use wmwatch_model::{EpisodeSource, TrainData};

pub use autoencoder::{AeConfig, AeRecon, AeZsim, Autoencoder, FrameData, FrameSet};
pub use card::{BaselineCard, CARD_FILE, EpochLoss, InputShape, MethodConfig, WEIGHTS_FILE};
pub use error::{DirError, ScoreError, TrainError};
pub use logpzo::{Logpzo, LogpzoConfig};
pub use nearest::NearestIndex;
pub use pca_kmeans::{PcaKMeans, PcaKMeansConfig};
pub use sparc::{Sparc, SparcConfig, SparcState};

/// A baseline method, by the name `wmwatch train --method` takes.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
#[non_exhaustive]
pub enum Method {
    /// SPARC: spectral arc length of the speed profile.
    Sparc,
    /// PCA K-means: distance to the nearest centroid in PCA space.
    PcaKmeans,
    /// logpZO: flow-matching zero-order score.
    Logpzo,
    /// AE reconstruction error: a convolutional autoencoder's mean squared error on the frames.
    AeRecon,
    /// AE z-sim: the same autoencoder's embedding, distance to the nearest nominal embedding.
    AeZsim,
}

impl Method {
    /// Every method this crate has.
    pub const ALL: [Method; 5] = [Method::Sparc, Method::PcaKmeans, Method::Logpzo, Method::AeRecon, Method::AeZsim];

    /// The name on the command line and in the card: `sparc`, `pca-kmeans`, `logpzo`,
    /// `ae-recon`, `ae-zsim`.
    pub fn name(self) -> &'static str {
        match self {
            Self::Sparc => "sparc",
            Self::PcaKmeans => "pca-kmeans",
            Self::Logpzo => "logpzo",
            Self::AeRecon => "ae-recon",
            Self::AeZsim => "ae-zsim",
        }
    }

    /// Whether the method scores camera images ([`StepInput::images`]) rather than latents.
    pub fn needs_frames(self) -> bool {
        matches!(self, Self::AeRecon | Self::AeZsim)
    }

    /// The score's name in `scores.json` (snake case, like `wm_uncertainty` and `random`).
    pub fn score_name(self) -> &'static str {
        match self {
            Self::Sparc => "sparc",
            Self::PcaKmeans => "pca_kmeans",
            Self::Logpzo => "logpzo",
            Self::AeRecon => "ae_recon",
            Self::AeZsim => "ae_zsim",
        }
    }
}

impl fmt::Display for Method {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

/// A method name that is not one of [`Method::ALL`].
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("unknown baseline method {name:?} (known: sparc, pca-kmeans, logpzo, ae-recon, ae-zsim)")]
pub struct UnknownMethod {
    /// The name given.
    pub name: String,
}

impl FromStr for Method {
    type Err = UnknownMethod;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        Method::ALL.into_iter().find(|m| m.name() == s).ok_or_else(|| UnknownMethod { name: s.to_string() })
    }
}

/// One step as a method sees it.
#[derive(Debug, Clone, Copy)]
pub struct StepInput<'a> {
    /// Latents `[V, C, h, w]`, flattened.
    pub latents: &'a [f32],
    /// Proprioceptive state `[P]`.
    pub state: &'a [f32],
    /// The step's camera images, one per view, RGB `[H, W, 3]` row-major: needed only by the
    /// methods in pixel space ([`Method::needs_frames`]), empty where the caller has none.
    pub images: &'a [Vec<u8>],
}

impl<'a> StepInput<'a> {
    /// A step without images.
    pub fn latent(latents: &'a [f32], state: &'a [f32]) -> Self {
        Self { latents, state, images: &[] }
    }
}

/// A non-conformity score method: fitted on nominal data, scoring one step at a time per robot.
pub trait NonConformity {
    /// One robot's stream (what the method remembers between steps of one episode).
    type State: fmt::Debug + Clone + Send;

    /// The method's card.
    fn card(&self) -> &BaselineCard;

    /// A fresh stream, for a robot's new episode.
    fn new_state(&self) -> Self::State;

    /// Scores the next step of the stream. `None` where the score does not exist yet (an
    /// episode's start).
    fn step(&self, state: &mut Self::State, input: &StepInput<'_>) -> Result<Option<f64>, ScoreError>;

    /// Writes the method directory: `card.json` and, where there are fitted arrays,
    /// `weights.safetensors`.
    fn save(&self, dir: &Path) -> Result<(), DirError>;

    /// The method.
    fn method(&self) -> Method {
        self.card().method()
    }

    /// Trainable (fitted) parameters.
    fn param_count(&self) -> usize {
        self.card().param_count
    }

    /// Scores every step of an episode through a fresh stream: exactly what [`step`](Self::step)
    /// gives live.
    fn score_episode(&self, episode: &dyn EpisodeSource) -> Result<Vec<Option<f64>>, ScoreError> {
        let mut state = self.new_state();
        (0..episode.steps())
            .map(|t| self.step(&mut state, &StepInput::latent(episode.latents(t), episode.state(t))))
            .collect()
    }

    /// Scores every step of an episode given as its inputs (with images, for a method in pixel
    /// space) through a fresh stream.
    fn score_inputs<'a>(
        &self,
        inputs: &mut dyn Iterator<Item = StepInput<'a>>,
    ) -> Result<Vec<Option<f64>>, ScoreError> {
        let mut state = self.new_state();
        inputs.map(|input| self.step(&mut state, &input)).collect()
    }
}

/// Any method, chosen at run time.
#[derive(Debug)]
#[non_exhaustive]
pub enum Baseline {
    /// SPARC.
    Sparc(Sparc),
    /// PCA K-means.
    PcaKmeans(PcaKMeans),
    /// logpZO.
    Logpzo(Logpzo),
    /// AE reconstruction error.
    AeRecon(AeRecon),
    /// AE z-sim.
    AeZsim(AeZsim),
}

/// A stream of any method (made by [`Baseline::new_state`]).
#[derive(Debug, Clone)]
#[non_exhaustive]
pub enum BaselineState {
    /// SPARC's window of speeds.
    Sparc(SparcState),
    /// A method that scores each step on its own.
    Stateless(Method),
}

impl Baseline {
    /// Trains the method `config` names on the nominal `data`; `progress` hears of each epoch
    /// of an iterative method.
    pub fn train(
        config: &MethodConfig,
        data: &TrainData,
        progress: &mut dyn FnMut(&EpochLoss),
    ) -> Result<Self, TrainError> {
        Ok(match config {
            MethodConfig::Sparc(c) => Self::Sparc(Sparc::train(c, data)?),
            MethodConfig::PcaKmeans(c) => Self::PcaKmeans(PcaKMeans::train(c, data)?),
            MethodConfig::Logpzo(c) => Self::Logpzo(Logpzo::train(c, data, progress)?),
            MethodConfig::AeRecon(_) | MethodConfig::AeZsim(_) => {
                return Err(TrainError::NeedsFrames { method: config.method() });
            }
        })
    }

    /// Trains a method in pixel space ([`Method::needs_frames`]) on the nominal `frames`;
    /// `progress` hears of each epoch.
    pub fn train_on_frames(
        config: &MethodConfig,
        frames: &FrameData,
        progress: &mut dyn FnMut(&EpochLoss),
    ) -> Result<Self, TrainError> {
        Ok(match config {
            MethodConfig::AeRecon(c) => Self::AeRecon(AeRecon::train(c, frames, progress)?),
            MethodConfig::AeZsim(c) => Self::AeZsim(AeZsim::train(c, frames, progress)?),
            _ => return Err(TrainError::NeedsLatents { method: config.method() }),
        })
    }

    /// Loads a method directory, whichever method its card names.
    pub fn load(dir: &Path) -> Result<Self, DirError> {
        let card = BaselineCard::load(dir)?;
        Ok(match card.config.clone() {
            MethodConfig::Sparc(c) => Self::Sparc(Sparc::from_card(c, card)),
            MethodConfig::PcaKmeans(c) => Self::PcaKmeans(PcaKMeans::load_with(c, card, dir)?),
            MethodConfig::Logpzo(c) => Self::Logpzo(Logpzo::load_with(c, card, dir)?),
            MethodConfig::AeRecon(c) => Self::AeRecon(AeRecon::load_with(c, card, dir)?),
            MethodConfig::AeZsim(c) => Self::AeZsim(AeZsim::load_with(c, card, dir)?),
        })
    }
}

impl NonConformity for Baseline {
    type State = BaselineState;

    fn card(&self) -> &BaselineCard {
        match self {
            Self::Sparc(m) => m.card(),
            Self::PcaKmeans(m) => m.card(),
            Self::Logpzo(m) => m.card(),
            Self::AeRecon(m) => m.card(),
            Self::AeZsim(m) => m.card(),
        }
    }

    fn new_state(&self) -> BaselineState {
        match self {
            Self::Sparc(m) => BaselineState::Sparc(m.new_state()),
            Self::PcaKmeans(_) => BaselineState::Stateless(Method::PcaKmeans),
            Self::Logpzo(_) => BaselineState::Stateless(Method::Logpzo),
            Self::AeRecon(_) => BaselineState::Stateless(Method::AeRecon),
            Self::AeZsim(_) => BaselineState::Stateless(Method::AeZsim),
        }
    }

    fn step(&self, state: &mut BaselineState, input: &StepInput<'_>) -> Result<Option<f64>, ScoreError> {
        match (self, state) {
            (Self::Sparc(m), BaselineState::Sparc(s)) => m.step(s, input),
            (Self::PcaKmeans(m), BaselineState::Stateless(Method::PcaKmeans)) => m.step(&mut (), input),
            (Self::Logpzo(m), BaselineState::Stateless(Method::Logpzo)) => m.step(&mut (), input),
            (Self::AeRecon(m), BaselineState::Stateless(Method::AeRecon)) => m.step(&mut (), input),
            (Self::AeZsim(m), BaselineState::Stateless(Method::AeZsim)) => m.step(&mut (), input),
            (m, s) => Err(ScoreError::ForeignState { method: m.method(), state: format!("{s:?}") }),
        }
    }

    fn save(&self, dir: &Path) -> Result<(), DirError> {
        match self {
            Self::Sparc(m) => m.save(dir),
            Self::PcaKmeans(m) => m.save(dir),
            Self::Logpzo(m) => m.save(dir),
            Self::AeRecon(m) => m.save(dir),
            Self::AeZsim(m) => m.save(dir),
        }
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
