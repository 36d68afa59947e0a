//! The paper's non-conformity scores from the world model, one value per step.
//!
//! - **WM uncertainty** at step `t`: the mean of `sigma` over every element `[V, C, h, w]` of
//!   the distribution the model predicts for step `t+1` from the window ending at `t` (which
//!   includes the action taken at `t`).
//! - **WM prediction error** at step `t`: the latent MSE between the mean `mu` predicted for
//!   step `t` (at `t-1`) and the latents observed at `t`. It is `None` at an episode's first
//!   step, where nothing was predicted.
//!
//! Episode start: before `H` steps exist, the window is padded by repeating the episode's
//! first step (the same padding the model is trained with), so every step has a score.
//!
//! [`ScoreState`] is one robot's stream; [`score_batch`] scores many robots at once (in forward
//! passes of at most [`FORWARD_ROWS`]);
//! [`ScoreState::push`] and [`score_episode`] are [`score_batch`] with one robot, so offline
//! and online scores come from the same code.

use std::collections::VecDeque;

use candle_core::Tensor;

use crate::data::EpisodeSource;
use crate::error::ModelError;
use crate::model::WorldModel;

/// One step's scores.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StepScores {
    /// The step.
    pub step: u64,
    /// WM uncertainty: mean predicted sigma for the next step's latents.
    pub uncertainty: f32,
    /// WM prediction error: latent MSE of this step's prediction (made at the previous step);
    /// `None` at the first step of an episode or after a gap.
    pub prediction_error: Option<f32>,
}

/// One robot's step as the scorer receives it.
#[derive(Debug, Clone, Copy)]
pub struct StepInput<'a> {
    /// The episode; a new id starts a new window.
    pub episode_id: &'a str,
    /// The step within the episode; one that does not follow the previous step starts a new
    /// window too (as at an episode's start).
    pub step: u64,
    /// The step's latents, `[V, C, h, w]` flattened.
    pub latents: &'a [f32],
    /// The step's proprioceptive state `[P]`.
    pub state: &'a [f32],
    /// The action taken at this step `[A]`.
    pub action: &'a [f32],
}

/// One robot's scoring stream: the history window and the last prediction.
#[derive(Debug, Clone, Default)]
pub struct ScoreState {
    episode: Option<String>,
    last_step: Option<u64>,
    /// Up to H steps, oldest first, as step embeddings `[N, d]` ([`WorldModel::embed_steps`]):
    /// each step is embedded once, not once for each of the H windows it is in.
    window: VecDeque<Vec<f32>>,
    /// `mu` predicted for the next step, token layout.
    predicted: Option<Vec<f32>>,
}

impl ScoreState {
    /// An empty stream.
    pub fn new() -> Self {
        Self::default()
    }

    /// Forgets the window (the next push starts as at an episode's start).
    pub fn reset(&mut self) {
        *self = Self::default();
    }

    /// The latents predicted for the step after the last one pushed, `[V, C, h, w]`.
    pub fn predicted_latents(&self, model: &WorldModel) -> Option<Vec<f32>> {
        self.predicted.as_ref().map(|t| model.unpatchify(t))
    }

    /// Scores one step of this robot (one forward pass with batch 1).
    pub fn push(&mut self, model: &WorldModel, input: StepInput<'_>) -> Result<StepScores, ModelError> {
        Ok(score_batch(model, &mut [self], &[input])?[0])
    }

    /// Takes in a step's tokens; restarts the window if the step does not follow the last one,
    /// and returns the prediction error against the last prediction, if any.
    fn begin_step(&mut self, input: &StepInput<'_>, tokens: &[f32]) -> Option<f32> {
        let follows = self.episode.as_deref() == Some(input.episode_id)
            && self.last_step.is_some_and(|s| s.checked_add(1) == Some(input.step));
        if !follows {
            self.reset();
            self.episode = Some(input.episode_id.to_string());
        }
        self.last_step = Some(input.step);
        self.predicted.take().map(|mu| {
            let sum: f64 = mu.iter().zip(tokens).map(|(m, z)| f64::from(m - z).powi(2)).sum();
            (sum / tokens.len() as f64) as f32
        })
    }

    /// Appends the step's embedding to the window; at an episode's start the window is padded
    /// with it (the first step repeated, as the model is trained).
    fn push_embedding(&mut self, embedding: &[f32], hist: usize) {
        if self.window.is_empty() {
            for _ in 0..hist - 1 {
                self.window.push_back(embedding.to_vec());
            }
        }
        self.window.push_back(embedding.to_vec());
        while self.window.len() > hist {
            self.window.pop_front();
        }
    }
}

/// Checks one input's sizes against the model.
fn check_input(model: &WorldModel, input: &StepInput<'_>) -> Result<(), ModelError> {
    let c = model.config();
    for (what, expected, found) in [
        ("step latents [V C h w]", c.latent_len(), input.latents.len()),
        ("step state [P]", c.state_dim, input.state.len()),
        ("step action [A]", c.action_dim, input.action.len()),
    ] {
        if expected != found {
            return Err(ModelError::ShapeMismatch { what: what.into(), expected: vec![expected], found: vec![found] });
        }
    }
    Ok(())
}

/// Most windows in one forward pass of [`score_batch`]; chosen by the sweep in the README's
/// world-model bench.
pub const FORWARD_ROWS: usize = 8;

/// Scores one step for each of many robots, in forward passes of up to [`FORWARD_ROWS`]
/// windows: `states[i]` takes `inputs[i]`. Returns the scores in the same order. A row's result
/// does not depend on the other rows.
pub fn score_batch(
    model: &WorldModel,
    states: &mut [&mut ScoreState],
    inputs: &[StepInput<'_>],
) -> Result<Vec<StepScores>, ModelError> {
    if states.len() != inputs.len() {
        return Err(ModelError::ShapeMismatch {
            what: "score states vs inputs".into(),
            expected: vec![states.len()],
            found: vec![inputs.len()],
        });
    }
    if inputs.is_empty() {
        return Ok(Vec::new());
    }
    for input in inputs {
        check_input(model, input)?;
    }
    let c = model.config();
    let (hist, n, f, d) = (c.history, c.tokens_per_step(), c.token_features(), c.d_model);
    let sa_dim = c.state_dim + c.action_dim;
    let dev = model.device();
    let l = n * f;
    let mut out = Vec::with_capacity(inputs.len());
    // Forward passes of at most FORWARD_ROWS windows: beyond that the activations leave the
    // cache and a robot costs more, not less (see the README's world-model bench).
    for (states, inputs) in states.chunks_mut(FORWARD_ROWS).zip(inputs.chunks(FORWARD_ROWS)) {
        let rows = inputs.len();
        let mut tokens = Vec::with_capacity(rows * l);
        let mut sa = Vec::with_capacity(rows * sa_dim);
        let mut errors = Vec::with_capacity(rows);
        for (st, input) in states.iter_mut().zip(inputs) {
            let from = tokens.len();
            model.patchify_into(input.latents, &mut tokens);
            errors.push(st.begin_step(input, &tokens[from..]));
            model.state_action_into(input.state, input.action, &mut sa);
        }
        let tokens = Tensor::from_vec(tokens, (rows, n, f), dev)?;
        let sa = Tensor::from_vec(sa, (rows, sa_dim), dev)?;
        let embedded = model.embed_steps(&tokens, &sa)?.flatten_all()?.to_vec1::<f32>()?;
        let mut windows: Vec<f32> = Vec::with_capacity(rows * hist * n * d);
        for (st, e) in states.iter_mut().zip(embedded.chunks_exact(n * d)) {
            st.push_embedding(e, hist);
            windows.extend(st.window.iter().flatten().copied());
        }
        let pred = model.forward_embedded(&Tensor::from_vec(windows, (rows, hist, n, d), dev)?, &tokens, &sa)?;
        let mu = pred.mu.flatten_all()?.to_vec1::<f32>()?;
        let sigma = pred.sigma.flatten_all()?.to_vec1::<f32>()?;
        for (i, (st, input)) in states.iter_mut().zip(inputs).enumerate() {
            let s: f64 = sigma[i * l..(i + 1) * l].iter().map(|&v| f64::from(v)).sum();
            st.predicted = Some(mu[i * l..(i + 1) * l].to_vec());
            out.push(StepScores { step: input.step, uncertainty: (s / l as f64) as f32, prediction_error: errors[i] });
        }
    }
    Ok(out)
}

/// Scores every step of a recorded episode, in order, through [`ScoreState::push`].
pub fn score_episode(model: &WorldModel, episode: &dyn EpisodeSource) -> Result<Vec<StepScores>, ModelError> {
    model.config().check_data(&episode.shape())?;
    let mut st = ScoreState::new();
    (0..episode.steps())
        .map(|t| {
            st.push(
                model,
                StepInput {
                    episode_id: "offline",
                    step: t as u64,
                    latents: episode.latents(t),
                    state: episode.state(t),
                    action: episode.action(t),
                },
            )
        })
        .collect()
}
