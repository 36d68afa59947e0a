//! The one interface every baseline implements, [`NonConformity`]: a fitted method scoring one
//! step ([`StepInput`]) at a time per robot from a streaming state; and [`Stored`], how a
//! method comes back from its method directory. Each method's module implements both; the
//! registry (`Baseline`) dispatches to them by name, and `tests/conformance.rs` holds every
//! method to the same contract.

use std::fmt;
use std::path::Path;

use serde::Serialize;
use serde::de::DeserializeOwned;
use wmwatch_model::EpisodeSource;

use crate::card::{BaselineCard, CARD_FILE};
use crate::error::{DirError, ScoreError};
use crate::method::Method;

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

/// A method that a method directory holds: which method it is, the type of its settings, and
/// how it comes back from its card and its fitted arrays.
pub trait Stored: NonConformity + Sized {
    /// The method (what its card names).
    const METHOD: Method;

    /// Its settings, the card's `config.settings`.
    type Config: Serialize + DeserializeOwned;

    /// Comes back from `dir`, whose card (`card`, read already) names [`Self::METHOD`] with
    /// `config`: reads the fitted arrays there, if the method has any.
    fn from_dir(config: Self::Config, card: BaselineCard, dir: &Path) -> Result<Self, DirError>;

    /// Loads a method directory of this method.
    fn load(dir: &Path) -> Result<Self, DirError> {
        from_card(BaselineCard::load(dir)?, dir)
    }
}

/// The method of `card` (read from `dir`), which must be `M`'s.
pub(crate) fn from_card<M: Stored>(card: BaselineCard, dir: &Path) -> Result<M, DirError> {
    let file = || dir.join(CARD_FILE);
    if card.config.method != M::METHOD {
        return Err(DirError::Method { file: file(), expected: M::METHOD, found: card.config.method });
    }
    let config = card.config.settings::<M::Config>().map_err(|source| DirError::Card { file: file(), source })?;
    M::from_dir(config, card, dir)
}
