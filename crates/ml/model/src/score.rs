//! The world model's non-conformity scores, one value per step, from one model or an
//! ensemble ([`Ensemble`]; one model is an ensemble of one). For the step after `t` the members
//! predict `N(mu_k, sigma_k^2)` per latent element; their equal mixture is the predictive
//! distribution.
//!
//! - **WM uncertainty** (the paper's) at step `t`: the mean over every element `[V, C, h, w]` of
//!   the predictive standard deviation `sqrt(mean_k sigma_k^2 + var_k mu_k)` for step `t+1`, from
//!   the window ending at `t` (which includes the action taken at `t`). With one member: the
//!   mean predicted sigma.
//! - **WM prediction error** (the paper's) at step `t`: the latent MSE between the mixture mean
//!   `mean_k mu_k` predicted for step `t` (at `t-1`) and the latents observed at `t`.
//! - **WM disagreement** (ensembles only): the mean over elements of `std_k mu_k`, the epistemic
//!   part alone.
//! - **WM surprise**: the negative log-likelihood of the latents observed at `t` under the
//!   mixture predicted at `t-1`, `-ln((1/K) sum_k N(z; mu_k, sigma_k^2))`, averaged over elements:
//!   the two paper scores read together.
//! - **WM feature distance**, **WM sigma deviation** and **WM uncertainty, phase-normalised**:
//!   from the model's nominal statistics, when it has them ([`crate::nominal`]).
//!
//! Scores that need a previous prediction are `None` at an episode's first step; the ensemble
//! ones are `None` for a single model, the nominal ones without statistics.
//!
//! Episode start: before `H` steps exist, the window is padded by repeating the episode's
//! first step (the same padding the model is trained with), so every step has a score.
//!
//! [`ScoreState`] is one robot's stream; [`score_batch`] scores many robots at once (in forward
//! passes of at most [`FORWARD_ROWS`], every member in the same pass);
//! [`ScoreState::push`] and [`score_episode`] are [`score_batch`] with one robot, so offline
//! and online scores come from the same code.

use std::collections::VecDeque;

use candle_core::Tensor;

use crate::data::EpisodeSource;
use crate::ensemble::Ensemble;
use crate::error::ModelError;
use crate::fastmath;

/// The score names, in the order of [`StepScores::values`]: the wire contract's order of the
/// scorer's messages, so that the two cannot drift apart.
pub const SCORE_NAMES: [&str; 7] = wmwatch_proto::latent::SCORE_ORDER;

/// Names of the step's measurements ([`StepScores::measurements`]): not non-conformity scores
/// but what the detector rules condition on. `agent_motion`: the root-mean-square change of the
/// (standardised) proprioceptive state since the previous step; `latent_motion`: the mean square
/// change of the (standardised) latents since the previous step.
pub const MEASUREMENT_NAMES: [&str; 2] = ["agent_motion", "latent_motion"];

/// `0.5 ln(2 pi)`.
const HALF_LN_TAU: f64 = 0.918_938_533_204_672_8;

/// One step's scores.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StepScores {
    /// The step.
    pub step: u64,
    /// WM uncertainty: mean predictive standard deviation for the next step's latents.
    pub uncertainty: f32,
    /// WM prediction error: latent MSE of this step's prediction (made at the previous step);
    /// `None` at the first step of an episode or after a gap.
    pub prediction_error: Option<f32>,
    /// WM disagreement: mean over elements of the members' standard deviation of mu for the next
    /// step (`None` for a single model).
    pub disagreement: Option<f32>,
    /// WM surprise: mean negative log-likelihood of this step's latents under the previous
    /// step's predictive mixture (`None` where the prediction error is).
    pub surprise: Option<f32>,
    /// WM feature distance: squared Mahalanobis distance of the last hidden features over d,
    /// averaged over members (`None` without nominal statistics).
    pub feature_distance: Option<f32>,
    /// WM sigma deviation: mean standardised deviation of the predictive log-std from its
    /// nominal value per element (`None` without nominal statistics).
    pub sigma_deviation: Option<f32>,
    /// WM uncertainty, phase-normalised: standardised against the nominal WM uncertainty at this
    /// episode step (`None` without a step profile in the nominal statistics).
    pub uncertainty_phase: Option<f32>,
    /// How much the robot moved since the previous step: the root-mean-square change of its
    /// standardised state (`None` where the prediction error is).
    pub agent_motion: Option<f32>,
    /// How much the scene changed since the previous step: the mean square change of the
    /// standardised latents (`None` where the prediction error is).
    pub latent_motion: Option<f32>,
}

impl StepScores {
    /// The values in [`SCORE_NAMES`] order.
    pub fn values(&self) -> [Option<f64>; SCORE_NAMES.len()] {
        [
            Some(f64::from(self.uncertainty)),
            self.prediction_error.map(f64::from),
            self.disagreement.map(f64::from),
            self.surprise.map(f64::from),
            self.feature_distance.map(f64::from),
            self.sigma_deviation.map(f64::from),
            self.uncertainty_phase.map(f64::from),
        ]
    }

    /// The measurements in [`MEASUREMENT_NAMES`] order.
    pub fn measurements(&self) -> [Option<f64>; MEASUREMENT_NAMES.len()] {
        [self.agent_motion.map(f64::from), self.latent_motion.map(f64::from)]
    }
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

/// What a step's tokens give against the previous step: the errors of its prediction and the
/// motion since it (`(agent, latent)`).
#[derive(Debug, Clone, Copy)]
struct StepErrors {
    prediction_error: Option<f32>,
    surprise: Option<f32>,
    motion: Option<(f32, f32)>,
}

/// What the members predicted for the next step, token layout.
#[derive(Debug, Clone)]
struct Predicted {
    /// `mean_k mu_k`, `[L]`.
    mean: Vec<f32>,
    /// `mu_k`, `[K, L]`.
    mu: Vec<f32>,
    /// `log sigma_k`, `[K, L]`.
    log_sigma: Vec<f32>,
    /// `1 / sigma_k`, `[K, L]`.
    inv_sigma: Vec<f32>,
}

/// One robot's scoring stream: the history window and the last prediction.
#[derive(Debug, Clone, Default)]
pub struct ScoreState {
    episode: Option<String>,
    last_step: Option<u64>,
    /// Up to H steps, oldest first, as every member's step embeddings `[K, N, d]`
    /// ([`Ensemble::embed_steps`]): each step is embedded once, not once for each of the H
    /// windows it is in.
    window: VecDeque<Vec<f32>>,
    /// The prediction for the next step.
    predicted: Option<Predicted>,
    /// The buffers of the prediction before, once read, for the next one.
    spare: Option<Predicted>,
    /// The last step's standardised tokens and state, for the step's motion measurements.
    last_tokens: Vec<f32>,
    last_state: Vec<f32>,
    /// Per-token diagnostics of the last step, when asked for ([`ScoreState::with_token_scores`]).
    tokens: Option<TokenScores>,
    token_features: usize,
}

/// Per token of one step's latents: its prediction error (MSE over the token's elements) and
/// surprise (mean NLL over them) against the previous step's prediction.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct TokenScores {
    /// Prediction error per token.
    pub error: Vec<f32>,
    /// Surprise per token.
    pub surprise: Vec<f32>,
    /// Per token, the mean square of the sum of the last 5 steps' signed residuals
    /// (observed minus predicted), and of the last 10.
    pub drift5: Vec<f32>,
    /// As `drift5`, over 10 steps.
    pub drift10: Vec<f32>,
    residuals: std::collections::VecDeque<Vec<f32>>,
}

impl ScoreState {
    /// An empty stream.
    pub fn new() -> Self {
        Self::default()
    }

    /// A stream that also keeps per-token scores of each step (diagnostics; costs a pass over
    /// the elements), for tokens of `token_features` elements.
    pub fn with_token_scores(token_features: usize) -> Self {
        Self { token_features, ..Self::default() }
    }

    /// The last step's per-token scores (none at an episode's first step, or when not asked for).
    pub fn token_scores(&self) -> Option<&TokenScores> {
        self.tokens.as_ref()
    }

    /// Forgets the window (the next push starts as at an episode's start).
    pub fn reset(&mut self) {
        *self = Self { token_features: self.token_features, ..Self::default() };
    }

    /// The latents predicted (the mixture mean) for the step after the last one pushed, `[V, C, h, w]`.
    pub fn predicted_latents(&self, model: &Ensemble) -> Option<Vec<f32>> {
        self.predicted.as_ref().map(|p| model.layout().unpatchify(&p.mean))
    }

    /// The latents predicted (the mixture mean) for the step after the last one pushed, in the
    /// encoder's units `[V, C, h, w]`: what an observed step would carry, so that the
    /// prediction can be pushed back as the next step (an open-loop rollout).
    pub fn predicted_encoder_latents(&self, model: &Ensemble) -> Option<Vec<f32>> {
        self.predicted.as_ref().map(|p| model.layout().latents_of_tokens(&p.mean))
    }

    /// Per token of the last prediction: the mean over its elements of the mixture's standard
    /// deviation and of the members' disagreement (`std_k mu_k`), for diagnostics.
    pub fn last_token_spread(&self, model: &Ensemble) -> Option<(Vec<f32>, Vec<f32>)> {
        let p = self.predicted.as_ref()?;
        let l = p.mean.len();
        let k = p.mu.len() / l;
        let f = model.config().token_features();
        let (mut mix, mut spread) = (vec![0.0f32; l / f], vec![0.0f32; l / f]);
        for e in 0..l {
            let mean = p.mean[e];
            let var_mu = (0..k).map(|m| (p.mu[m * l + e] - mean).powi(2)).sum::<f32>() / k as f32;
            let ale = (0..k).map(|m| p.inv_sigma[m * l + e].powi(-2)).sum::<f32>() / k as f32;
            mix[e / f] += (ale + var_mu).sqrt() / f as f32;
            spread[e / f] += var_mu.sqrt() / f as f32;
        }
        Some((mix, spread))
    }

    /// Scores one step of this robot (one forward pass with batch 1).
    pub fn push(&mut self, model: &Ensemble, input: StepInput<'_>) -> Result<StepScores, ModelError> {
        Ok(score_batch(model, &mut [self], &[input])?[0])
    }

    /// Takes in a step's tokens and standardised state; restarts the window if the step does
    /// not follow the last one, and returns the prediction error and surprise against the last
    /// prediction and the motion since the last step, if any.
    fn begin_step(&mut self, input: &StepInput<'_>, tokens: &[f32], state: &[f32]) -> StepErrors {
        let (prediction_error, surprise) = self.errors(input, tokens);
        let follows = prediction_error.is_some() && self.last_tokens.len() == tokens.len();
        let motion = follows.then(|| motion_measurements(tokens, &self.last_tokens, state, &self.last_state));
        self.last_tokens.clear();
        self.last_tokens.extend_from_slice(tokens);
        self.last_state.clear();
        self.last_state.extend_from_slice(state);
        StepErrors { prediction_error, surprise, motion }
    }

    /// The prediction error and surprise of a step's tokens against the last prediction, if
    /// any; restarts the window if the step does not follow the last one.
    fn errors(&mut self, input: &StepInput<'_>, tokens: &[f32]) -> (Option<f32>, Option<f32>) {
        let follows = self.episode.as_deref() == Some(input.episode_id)
            && self.last_step.is_some_and(|s| s.checked_add(1) == Some(input.step));
        if !follows {
            self.reset();
            self.episode = Some(input.episode_id.to_string());
        }
        self.last_step = Some(input.step);
        match self.predicted.take() {
            Some(p) => {
                if self.token_features > 0 {
                    let f = self.token_features;
                    let (error, surprise) = tokens
                        .chunks(f)
                        .enumerate()
                        .map(|(i, z)| {
                            let at = |v: &[f32]| -> Vec<f32> {
                                v.chunks(tokens.len()).flat_map(|m| m[i * f..(i + 1) * f].to_vec()).collect()
                            };
                            let (mu, ls, inv) = (at(&p.mu), at(&p.log_sigma), at(&p.inv_sigma));
                            (mse(&p.mean[i * f..(i + 1) * f], z), surprise_of(&mu, &ls, &inv, z))
                        })
                        .unzip();
                    let mut residuals = self.tokens.take().map(|t| t.residuals).unwrap_or_default();
                    residuals.push_front(tokens.iter().zip(&p.mean).map(|(z, m)| z - m).collect());
                    residuals.truncate(10);
                    let drift = |k: usize| -> Vec<f32> {
                        let mut sum = vec![0.0f32; tokens.len()];
                        for r in residuals.iter().take(k) {
                            for (s, v) in sum.iter_mut().zip(r) {
                                *s += v;
                            }
                        }
                        sum.chunks(f).map(|c| c.iter().map(|v| v * v).sum::<f32>() / f as f32).collect()
                    };
                    let (drift5, drift10) = (drift(5), drift(10));
                    self.tokens = Some(TokenScores { error, surprise, drift5, drift10, residuals });
                }
                let errors = (Some(mse(&p.mean, tokens)), Some(surprise_of(&p.mu, &p.log_sigma, &p.inv_sigma, tokens)));
                self.spare = Some(p);
                errors
            }
            None => (None, None),
        }
    }

    /// Appends the step's embedding to the window; at an episode's start the window is padded
    /// with it (the first step repeated, as the model is trained).
    fn push_embedding(&mut self, embedding: Vec<f32>, hist: usize) {
        if self.window.is_empty() {
            for _ in 0..hist - 1 {
                self.window.push_back(embedding.clone());
            }
        }
        self.window.push_back(embedding);
        while self.window.len() > hist {
            self.window.pop_front();
        }
    }
}

/// A step's motion measurements from its standardised tokens and state and the last step's:
/// `(agent_motion, latent_motion)` (see [`MEASUREMENT_NAMES`]); the agent's motion is 0 without
/// a state.
pub fn motion_measurements(tokens: &[f32], last_tokens: &[f32], state: &[f32], last_state: &[f32]) -> (f32, f32) {
    let agent = if state.is_empty() {
        0.0
    } else {
        (state.iter().zip(last_state).map(|(a, b)| f64::from(a - b).powi(2)).sum::<f64>() / state.len() as f64).sqrt()
            as f32
    };
    (agent, mse(tokens, last_tokens))
}

/// Mean of `(a - b)^2`, summed in f64.
fn mse(a: &[f32], b: &[f32]) -> f32 {
    let sum = fastmath::simd(
        #[inline(always)]
        || fastmath::sum2(a, b, |m, z| f64::from(m - z).powi(2)),
    );
    (sum / b.len() as f64) as f32
}

/// Mean over elements of `-ln((1/K) sum_k N(z; mu_k, sigma_k^2))`, `mu` and `sigma` `[K, L]`.
pub fn surprise(mu: &[f32], sigma: &[f32], z: &[f32]) -> f32 {
    let log_sigma: Vec<f32> = sigma.iter().map(|s| s.ln()).collect();
    let inv_sigma: Vec<f32> = sigma.iter().map(|s| s.recip()).collect();
    surprise_of(mu, &log_sigma, &inv_sigma, z)
}

/// [`surprise`] from `log sigma_k` and `1 / sigma_k` (what a step keeps of its prediction):
/// per element one `exp` per member and one `ln`, in f32 ([`fastmath`]'s), summed in f64.
fn surprise_of(mu: &[f32], log_sigma: &[f32], inv_sigma: &[f32], z: &[f32]) -> f32 {
    fastmath::simd(
        #[inline(always)]
        || surprise_loops(mu, log_sigma, inv_sigma, z),
    )
}

#[inline(always)]
fn surprise_loops(mu: &[f32], log_sigma: &[f32], inv_sigma: &[f32], z: &[f32]) -> f32 {
    let l = z.len();
    let k = mu.len() / l;
    // A block of elements at a time (so that the members' log-densities stay in the L1 cache
    // and nothing of the size of the prediction is allocated): per member and element the
    // log-density less 0.5 ln(2 pi), `[K, SURPRISE_BLOCK]` member-major, each pass over
    // contiguous elements.
    let mut logs = vec![0.0f32; k * SURPRISE_BLOCK];
    let mut top = [0.0f32; SURPRISE_BLOCK];
    let mut sum = [0.0f32; SURPRISE_BLOCK];
    let (mut top_sum, mut ln_sum) = (0.0f64, 0.0f64);
    for from in (0..l).step_by(SURPRISE_BLOCK) {
        let n = SURPRISE_BLOCK.min(l - from);
        let z = &z[from..from + n];
        for m in 0..k {
            let at = m * l + from..m * l + from + n;
            let (mu, ls, inv) = (&mu[at.clone()], &log_sigma[at.clone()], &inv_sigma[at]);
            let out = &mut logs[m * SURPRISE_BLOCK..m * SURPRISE_BLOCK + n];
            for e in 0..n {
                let r = (z[e] - mu[e]) * inv[e];
                out[e] = -ls[e] - 0.5 * r * r;
            }
        }
        let (top, sum) = (&mut top[..n], &mut sum[..n]);
        top.copy_from_slice(&logs[..n]);
        for m in 1..k {
            for (t, &v) in top.iter_mut().zip(&logs[m * SURPRISE_BLOCK..m * SURPRISE_BLOCK + n]) {
                *t = t.max(v);
            }
        }
        top_sum += fastmath::sum(top, f64::from);
        if k > 1 {
            sum.fill(0.0);
            for m in 0..k {
                for ((s, &v), &t) in sum.iter_mut().zip(&logs[m * SURPRISE_BLOCK..m * SURPRISE_BLOCK + n]).zip(&*top) {
                    *s += fastmath::exp(v - t);
                }
            }
            for s in sum.iter_mut() {
                *s = fastmath::ln(*s);
            }
            ln_sum += fastmath::sum(sum, f64::from);
        }
    }
    let mut total = -top_sum;
    if k > 1 {
        total -= ln_sum;
        total += l as f64 * (k as f64).ln();
    }
    (total / l as f64 + HALF_LN_TAU) as f32
}

/// Elements per block of [`surprise_loops`] (a multiple of the 8 lanes of [`fastmath::sum`]).
const SURPRISE_BLOCK: usize = 256;

/// Checks one input's sizes against the model.
fn check_input(model: &Ensemble, input: &StepInput<'_>) -> Result<(), ModelError> {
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
/// windows (every member in the same pass): `states[i]` takes `inputs[i]`. Returns the scores
/// in the same order. A row's result does not depend on the other rows.
pub fn score_batch(
    model: &Ensemble,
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
    let (hist, n, f, d, k) = (c.history, c.tokens_per_step(), c.token_features(), c.d_model, model.members());
    let sa_dim = c.state_dim + c.action_dim;
    let dev = model.device();
    let layout = model.layout();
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
            let (from, at) = (tokens.len(), sa.len());
            layout.patchify_into(input.latents, &mut tokens);
            layout.state_action_into(input.state, input.action, &mut sa);
            errors.push(st.begin_step(input, &tokens[from..], &sa[at..at + c.state_dim]));
        }
        let nd = n * d;
        let mut pass = PASS.with(|p| std::mem::take(&mut *p.borrow_mut()));
        match model.engine() {
            Some(engine) => {
                // [K, rows, N, d]: row r's embedding is member-major [K, N, d] in its window.
                let PassBuffers { embedded, mu, logits, features } = &mut pass;
                for (buf, len) in [
                    (&mut *embedded, k * rows * nd),
                    (mu, k * rows * l),
                    (logits, k * rows * l),
                    (features, k * rows * d),
                ] {
                    buf.resize(len, 0.0);
                }
                engine.embed(&tokens, &sa, rows, embedded);
                push_embeddings(states, embedded, k, nd, hist);
                let steps: Vec<&[f32]> = states.iter().flat_map(|st| st.window.iter().map(|e| &e[..])).collect();
                engine.heads(&steps, &tokens, rows, mu, logits, features);
            }
            None => {
                let tokens = Tensor::from_vec(tokens, (rows, n, f), dev)?;
                let sa = Tensor::from_vec(sa, (rows, sa_dim), dev)?;
                let embedded = model.embed_steps(&tokens, &sa)?.flatten_all()?.to_vec1::<f32>()?;
                push_embeddings(states, &embedded, k, nd, hist);
                let windows = Tensor::from_vec(stack_windows(states, k, nd, hist), (k, rows, hist, n, d), dev)?;
                let heads = model.heads(&windows, &tokens, &sa)?;
                pass.mu = heads.mu.flatten_all()?.to_vec1::<f32>()?;
                pass.logits = heads.sigma_logits.flatten_all()?.to_vec1::<f32>()?;
                if model.nominal().is_some() {
                    pass.features = heads.features.flatten_all()?.to_vec1::<f32>()?;
                }
            }
        }
        let PassBuffers { mu, logits, features, .. } = &pass;
        let features = model.nominal().map(|_| &features[..]);
        let bound = SigmaBound::new(model);
        for (r, (st, input)) in states.iter_mut().zip(inputs).enumerate() {
            let mut p = st.spare.take().unwrap_or_else(|| Predicted {
                mean: Vec::with_capacity(l),
                mu: Vec::with_capacity(k * l),
                log_sigma: Vec::with_capacity(k * l),
                inv_sigma: Vec::with_capacity(k * l),
            });
            p.mean.resize(l, 0.0);
            p.log_sigma.resize(k * l, 0.0);
            p.inv_sigma.resize(k * l, 0.0);
            p.mu.clear();
            for m in 0..k {
                let (at, to) = ((m * rows + r) * l, m * l);
                p.mu.extend_from_slice(&mu[at..at + l]);
                bound.apply(&logits[at..at + l], &mut p.log_sigma[to..to + l], &mut p.inv_sigma[to..to + l]);
            }
            let scores = step_scores(model, input.step, p, errors[r], features.map(|fv| (fv, rows, r)));
            st.predicted = Some(scores.1);
            out.push(scores.0);
        }
        PASS.with(|p| *p.borrow_mut() = pass);
    }
    Ok(out)
}

/// A forward pass's outputs, kept by each thread from one pass to the next (sized to the pass).
#[derive(Debug, Default)]
struct PassBuffers {
    /// `[K, rows, N, d]`.
    embedded: Vec<f32>,
    /// `[K, rows, N, f]`.
    mu: Vec<f32>,
    /// `[K, rows, N, f]`.
    logits: Vec<f32>,
    /// `[K, rows, d]`.
    features: Vec<f32>,
}

thread_local! {
    static PASS: std::cell::RefCell<PassBuffers> = std::cell::RefCell::new(PassBuffers::default());
}

/// Appends each row's step embedding (member-major `[K, N, d]`, taken out of `embedded
/// [K, rows, N, d]`) to its window.
fn push_embeddings(states: &mut [&mut ScoreState], embedded: &[f32], k: usize, nd: usize, hist: usize) {
    let rows = states.len();
    for (r, st) in states.iter_mut().enumerate() {
        // The oldest step's buffer, when the window is full, for the new one.
        let mut e = if st.window.len() >= hist { st.window.pop_front().unwrap_or_default() } else { Vec::new() };
        e.clear();
        for m in 0..k {
            e.extend_from_slice(&embedded[(m * rows + r) * nd..(m * rows + r + 1) * nd]);
        }
        st.push_embedding(e, hist);
    }
}

/// The rows' windows of step embeddings, `[K, rows, H, N, d]`.
fn stack_windows(states: &[&mut ScoreState], k: usize, nd: usize, hist: usize) -> Vec<f32> {
    let mut windows: Vec<f32> = Vec::with_capacity(k * states.len() * hist * nd);
    for m in 0..k {
        for st in states {
            for step in &st.window {
                windows.extend_from_slice(&step[m * nd..(m + 1) * nd]);
            }
        }
    }
    windows
}

/// The sigma head's bound, `log_sigma = lo + (hi - lo) (tanh(raw) + 1) / 2`, written as
/// `lo + (hi - lo) / (1 + exp(-2 raw))` (the same function; one `exp`, cheaper than `tanh`).
#[derive(Debug, Clone, Copy)]
struct SigmaBound {
    lo: f32,
    span: f32,
}

impl SigmaBound {
    fn new(model: &Ensemble) -> Self {
        let c = model.config();
        Self { lo: c.log_sigma_min, span: c.log_sigma_max - c.log_sigma_min }
    }

    /// Writes the log-sigma of the sigma logits `logits` into `log_sigma` and `1 / sigma` into
    /// `inv_sigma` (all three of one length), in one pass.
    fn apply(self, logits: &[f32], log_sigma: &mut [f32], inv_sigma: &mut [f32]) {
        fastmath::simd(
            #[inline(always)]
            || {
                for ((&v, ls), inv) in logits.iter().zip(log_sigma.iter_mut()).zip(inv_sigma.iter_mut()) {
                    *ls = self.lo + self.span / (1.0 + fastmath::exp(-2.0 * v));
                    *inv = fastmath::exp(-*ls);
                }
            },
        )
    }
}

/// The scores of one row from its members' prediction (whose mixture mean it fills in), and
/// the prediction to keep for the next step.
fn step_scores(
    model: &Ensemble,
    step: u64,
    mut p: Predicted,
    errors: StepErrors,
    features: Option<(&[f32], usize, usize)>,
) -> (StepScores, Predicted) {
    let StepErrors { prediction_error, surprise, motion } = errors;
    let l = p.mean.len();
    let k = p.mu.len() / l;
    let kf = k as f64;
    let nominal = model.nominal();
    // Member by member over contiguous elements (so the loops vectorise): the mixture mean,
    // then the members' spread of mu and mean sigma^2.
    let kr = 1.0 / k as f32;
    let (mut spread, mut aleatoric) = (vec![0.0f32; l], vec![0.0f32; l]);
    fastmath::simd(
        #[inline(always)]
        || {
            p.mean.fill(0.0);
            for mu in p.mu.chunks_exact(l) {
                for (mean, &v) in p.mean.iter_mut().zip(mu) {
                    *mean += v * kr;
                }
            }
            for (mu, inv) in p.mu.chunks_exact(l).zip(p.inv_sigma.chunks_exact(l)) {
                for (((s, a), (&mu, &mean)), &inv) in
                    spread.iter_mut().zip(aleatoric.iter_mut()).zip(mu.iter().zip(&p.mean)).zip(inv)
                {
                    *s += (mu - mean).powi(2) * kr;
                    *a += kr / (inv * inv);
                }
            }
        },
    );
    // Per element the predictive std and the members' spread of mu, and the log-std where
    // the nominal statistics read it; summed in f64 lanes.
    let log_std = nominal.map(|_| {
        let mut v = vec![0.0f32; l];
        fastmath::simd(
            #[inline(always)]
            || {
                for ((o, &s), &a) in v.iter_mut().zip(&spread).zip(&aleatoric) {
                    *o = 0.5 * fastmath::ln(a + s);
                }
            },
        );
        v
    });
    let (std_sum, spread_sum) = fastmath::simd(
        #[inline(always)]
        || {
            (
                fastmath::sum2(&spread, &aleatoric, |s, a| f64::from((a + s).sqrt())),
                fastmath::sum(&spread, |s| f64::from(s.sqrt())),
            )
        },
    );
    let feature_distance = match (nominal, features) {
        (Some(stats), Some((fv, rows, r))) => {
            let d = model.config().d_model;
            let sum: f64 =
                (0..k).map(|m| stats.feature_distance(m, &fv[(m * rows + r) * d..(m * rows + r + 1) * d])).sum();
            Some((sum / kf) as f32)
        }
        _ => None,
    };
    let sigma_deviation = match (nominal, log_std) {
        (Some(stats), Some(v)) => Some(stats.sigma_deviation(&v) as f32),
        _ => None,
    };
    let uncertainty = (std_sum / l as f64) as f32;
    let uncertainty_phase =
        nominal.and_then(|n| n.step_profile.as_ref()).map(|p| p.normalise(step, f64::from(uncertainty)) as f32);
    let scores = StepScores {
        step,
        uncertainty,
        prediction_error,
        disagreement: (k > 1).then_some((spread_sum / l as f64) as f32),
        surprise,
        feature_distance,
        sigma_deviation,
        uncertainty_phase,
        agent_motion: motion.map(|m| m.0),
        latent_motion: motion.map(|m| m.1),
    };
    (scores, p)
}

/// Scores every step of a recorded episode, in order, through [`ScoreState::push`].
pub fn score_episode(model: &Ensemble, episode: &dyn EpisodeSource) -> Result<Vec<StepScores>, ModelError> {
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

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn surprise_by_hand() {
        // One member, one element: mu 0, sigma 2, z 1: 0.5 ln(2 pi) + ln 2 + 1/8.
        let s = surprise(&[0.0], &[2.0], &[1.0]);
        assert!((f64::from(s) - (HALF_LN_TAU + 2f64.ln() + 0.125)).abs() < 1e-6, "{s}");
        // Two members at mu -1 and 1, sigma 1, z 0: each density exp(-1/2)/sqrt(2 pi); their mean
        // is the same, so the NLL is 0.5 ln(2 pi) + 1/2.
        let s = surprise(&[-1.0, 1.0], &[1.0, 1.0], &[0.0]);
        assert!((f64::from(s) - (HALF_LN_TAU + 0.5)).abs() < 1e-6, "{s}");
        // Two members, z at the first's mean: -ln((N(0; 0, 1) + N(0; 4, 1)) / 2)
        // = -ln((0.398942 + 0.000134) / 2) = 1.611750; two elements averaged with one of 0.5 ln(2 pi).
        let s = surprise(&[0.0, 0.0, 4.0, 0.0], &[1.0; 4], &[0.0, 0.0]);
        let want = (1.611_750 + HALF_LN_TAU) / 2.0;
        assert!((f64::from(s) - want).abs() < 1e-5, "{s} vs {want}");
    }

    #[test]
    fn surprise_in_blocks_is_the_mixture_nll_of_every_element() {
        // 700 elements (two whole blocks and a part), five members and one: against the NLL
        // computed element by element in f64.
        let mut rng = wmwatch_rng::SplitMix64::new(11);
        let l = 700;
        for k in [5, 1] {
            let mu: Vec<f32> = (0..k * l).map(|_| rng.normal() as f32).collect();
            let sigma: Vec<f32> = (0..k * l).map(|_| rng.range(0.3, 3.0) as f32).collect();
            let z: Vec<f32> = (0..l).map(|_| 2.0 * rng.normal() as f32).collect();
            let want = (0..l)
                .map(|e| {
                    let density: f64 = (0..k)
                        .map(|m| {
                            let (mu, s) = (f64::from(mu[m * l + e]), f64::from(sigma[m * l + e]));
                            (-0.5 * ((f64::from(z[e]) - mu) / s).powi(2)).exp() / (s * std::f64::consts::TAU.sqrt())
                        })
                        .sum::<f64>()
                        / k as f64;
                    -density.ln()
                })
                .sum::<f64>()
                / l as f64;
            let got = f64::from(surprise(&mu, &sigma, &z));
            assert!((got - want).abs() < 1e-5 * want.abs().max(1.0), "{k} members: {got} vs {want}");
        }
    }
}
