//! Training data: episodes (from the latent cache or in memory), the windows sampled from them,
//! and batches assembled into the model's token layout.
//!
//! A window ending at step `t` holds steps `t-H+1 ..= t`; steps before the episode's first are
//! the first step repeated, exactly as [`crate::ScoreState`] pads at an episode's start, so the
//! model is trained on the inputs it is scored on. Its targets are steps `t+1 ..= t+k` for the
//! horizon `k`. Every `t` in `0 ..= S-1-k` of every episode is a window.

use candle_core::{Device, Tensor};
use wmwatch_latents::{CacheError, EncoderIdentity, EpisodeLatents, LatentCache};

use crate::config::WorldModelConfig;
use crate::error::ModelError;
use crate::model::WorldModel;

/// The shapes of an episode's data.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct DataShape {
    /// Views V.
    pub views: usize,
    /// Latent `[C, h, w]` of one view.
    pub latent: [usize; 3],
    /// State dimension P.
    pub state_dim: usize,
    /// Action dimension A.
    pub action_dim: usize,
}

impl DataShape {
    /// The shape a model config expects.
    pub fn of_config(c: &WorldModelConfig) -> Self {
        Self {
            views: c.views,
            latent: [c.channels, c.latent_height, c.latent_width],
            state_dim: c.state_dim,
            action_dim: c.action_dim,
        }
    }

    /// Floats of one step's latents.
    pub fn latent_len(&self) -> usize {
        self.views * self.latent.iter().product::<usize>()
    }
}

impl WorldModelConfig {
    /// Refuses data of another shape than this config's ([`ModelError::ShapeMismatch`]).
    pub fn check_data(&self, found: &DataShape) -> Result<(), ModelError> {
        let want = DataShape::of_config(self);
        let checks: [(&str, Vec<usize>, Vec<usize>); 4] = [
            ("views", vec![want.views], vec![found.views]),
            ("latent [C, h, w]", want.latent.to_vec(), found.latent.to_vec()),
            ("state_dim", vec![want.state_dim], vec![found.state_dim]),
            ("action_dim", vec![want.action_dim], vec![found.action_dim]),
        ];
        for (what, expected, found) in checks {
            if expected != found {
                return Err(ModelError::ShapeMismatch { what: what.into(), expected, found });
            }
        }
        Ok(())
    }
}

/// One episode's steps as the world model reads them.
pub trait EpisodeSource: std::fmt::Debug {
    /// Its shapes.
    fn shape(&self) -> DataShape;
    /// Steps S.
    fn steps(&self) -> usize;
    /// Step `t`'s latents, `[V, C, h, w]` flattened.
    fn latents(&self, t: usize) -> &[f32];
    /// Step `t`'s proprioceptive state `[P]`.
    fn state(&self, t: usize) -> &[f32];
    /// The action taken at step `t` `[A]` (it leads to step `t+1`).
    fn action(&self, t: usize) -> &[f32];
}

impl EpisodeSource for EpisodeLatents {
    fn shape(&self) -> DataShape {
        let h = self.header();
        let [c, lh, lw] = h.encoder.latent;
        DataShape {
            views: h.views as usize,
            latent: [c as usize, lh as usize, lw as usize],
            state_dim: h.state_dim as usize,
            action_dim: h.action_dim as usize,
        }
    }
    fn steps(&self) -> usize {
        EpisodeLatents::steps(self)
    }
    fn latents(&self, t: usize) -> &[f32] {
        EpisodeLatents::latents(self, t)
    }
    fn state(&self, t: usize) -> &[f32] {
        EpisodeLatents::state(self, t)
    }
    fn action(&self, t: usize) -> &[f32] {
        EpisodeLatents::action(self, t)
    }
}

/// An episode held in memory (tests, synthetic data, or data from elsewhere).
#[derive(Debug, Clone, PartialEq)]
pub struct MemoryEpisode {
    shape: DataShape,
    latents: Vec<f32>,
    states: Vec<f32>,
    actions: Vec<f32>,
}

impl MemoryEpisode {
    /// `S` steps of latents `[S, V, C, h, w]`, states `[S, P]` and actions `[S, A]`.
    pub fn new(shape: DataShape, latents: Vec<f32>, states: Vec<f32>, actions: Vec<f32>) -> Result<Self, ModelError> {
        let s = states.len() / shape.state_dim.max(1);
        for (what, expected, found) in [
            ("episode latents", s * shape.latent_len(), latents.len()),
            ("episode states", s * shape.state_dim, states.len()),
            ("episode actions", s * shape.action_dim, actions.len()),
        ] {
            if expected != found {
                return Err(ModelError::ShapeMismatch {
                    what: what.into(),
                    expected: vec![expected],
                    found: vec![found],
                });
            }
        }
        Ok(Self { shape, latents, states, actions })
    }

    /// Copies any episode into memory.
    pub fn copy_of(e: &dyn EpisodeSource) -> Self {
        let s = e.steps();
        Self {
            shape: e.shape(),
            latents: (0..s).flat_map(|t| e.latents(t).iter().copied()).collect(),
            states: (0..s).flat_map(|t| e.state(t).iter().copied()).collect(),
            actions: (0..s).flat_map(|t| e.action(t).iter().copied()).collect(),
        }
    }
}

impl EpisodeSource for MemoryEpisode {
    fn shape(&self) -> DataShape {
        self.shape
    }
    fn steps(&self) -> usize {
        self.states.len() / self.shape.state_dim.max(1)
    }
    fn latents(&self, t: usize) -> &[f32] {
        let l = self.shape.latent_len();
        &self.latents[t * l..(t + 1) * l]
    }
    fn state(&self, t: usize) -> &[f32] {
        let p = self.shape.state_dim;
        &self.states[t * p..(t + 1) * p]
    }
    fn action(&self, t: usize) -> &[f32] {
        let a = self.shape.action_dim;
        &self.actions[t * a..(t + 1) * a]
    }
}

/// The train and validation episodes, and what they are (recorded in the model card).
#[derive(Debug)]
pub struct TrainData {
    /// Training episodes (nominal only).
    pub train: Vec<Box<dyn EpisodeSource>>,
    /// Validation episodes (nominal only), for early stopping.
    pub val: Vec<Box<dyn EpisodeSource>>,
    /// The data set's identity, e.g. its folder and manifest hash.
    pub dataset: String,
    /// The encoder that produced the latents.
    pub encoder: EncoderIdentity,
}

impl TrainData {
    /// Maps the `train` and `val` episodes of a latent cache; the data set identity is the
    /// cache's data set folder and manifest hash, the encoder the cache's.
    pub fn from_cache(cache: &LatentCache, train: &[String], val: &[String]) -> Result<Self, CacheError> {
        let open = |ids: &[String]| -> Result<Vec<Box<dyn EpisodeSource>>, CacheError> {
            ids.iter().map(|id| Ok(Box::new(cache.episode(id)?) as Box<dyn EpisodeSource>)).collect()
        };
        Ok(Self {
            train: open(train)?,
            val: open(val)?,
            dataset: format!("{} (manifest {})", cache.index.dataset, cache.index.manifest_hash),
            encoder: cache.index.encoder.clone(),
        })
    }
}

/// A window: episode index and its last history step `t`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) struct Window {
    pub(crate) episode: usize,
    pub(crate) t: usize,
}

/// Every window of the episodes with a target horizon of `k` steps.
pub(crate) fn windows(episodes: &[Box<dyn EpisodeSource>], k: usize) -> Vec<Window> {
    let mut out = Vec::new();
    for (episode, e) in episodes.iter().enumerate() {
        let s = e.steps();
        if s > k {
            out.extend((0..s - k).map(|t| Window { episode, t }));
        }
    }
    out
}

/// A batch of windows and their targets as tensors.
#[derive(Debug)]
pub(crate) struct Batch {
    /// `[B, H, N, F]`.
    pub(crate) tokens: Tensor,
    /// `[B, H, P + A]`.
    pub(crate) state_action: Tensor,
    /// `[B, k, N, F]`: steps `t+1 ..= t+k`.
    pub(crate) target_tokens: Tensor,
    /// `[B, k, P]`.
    pub(crate) target_states: Tensor,
    /// `[B, k, A]`: the actions at steps `t+1 ..= t+k` (fed with the rolled-out steps).
    pub(crate) next_actions: Tensor,
}

/// Gathers windows into a batch for horizon `k`.
pub(crate) fn assemble(
    model: &WorldModel,
    episodes: &[Box<dyn EpisodeSource>],
    ws: &[Window],
    k: usize,
    device: &Device,
) -> candle_core::Result<Batch> {
    let c = model.config();
    let (hist, n, f, p, a) = (c.history, c.tokens_per_step(), c.token_features(), c.state_dim, c.action_dim);
    let b = ws.len();
    let mut tokens = Vec::with_capacity(b * hist * n * f);
    let mut sa = Vec::with_capacity(b * hist * (p + a));
    let mut tt = Vec::with_capacity(b * k * n * f);
    let mut ts = Vec::with_capacity(b * k * p);
    let mut na = Vec::with_capacity(b * k * a);
    for w in ws {
        let e = &episodes[w.episode];
        for i in 0..hist {
            let s = (w.t + i + 1).saturating_sub(hist);
            model.patchify_into(e.latents(s), &mut tokens);
            model.state_action_into(e.state(s), e.action(s), &mut sa);
        }
        for j in 1..=k {
            model.patchify_into(e.latents(w.t + j), &mut tt);
            model.state_into(e.state(w.t + j), &mut ts);
            model.action_into(e.action(w.t + j), &mut na);
        }
    }
    Ok(Batch {
        tokens: Tensor::from_vec(tokens, (b, hist, n, f), device)?,
        state_action: Tensor::from_vec(sa, (b, hist, p + a), device)?,
        target_tokens: Tensor::from_vec(tt, (b, k, n, f), device)?,
        target_states: Tensor::from_vec(ts, (b, k, p), device)?,
        next_actions: Tensor::from_vec(na, (b, k, a), device)?,
    })
}

/// Per channel (view-major) mean and standard deviation of the episodes' latents, over every
/// step and position; a standard deviation below 1e-3 is raised to 1e-3 (a constant channel).
pub fn latent_statistics(episodes: &[Box<dyn EpisodeSource>], channels: usize) -> (Vec<f32>, Vec<f32>) {
    let mut sum = vec![0.0f64; channels];
    let mut sq = vec![0.0f64; channels];
    let mut count = 0usize;
    for e in episodes {
        for t in 0..e.steps() {
            let map = e.latents(t);
            let plane = map.len() / channels;
            for (c, chunk) in map.chunks_exact(plane).enumerate() {
                for &v in chunk {
                    sum[c] += f64::from(v);
                    sq[c] += f64::from(v) * f64::from(v);
                }
            }
            count += plane;
        }
    }
    mean_std(&sum, &sq, count)
}

/// Per element mean and standard deviation of a per-step vector (the state or the action) over
/// every step of the episodes; a standard deviation below 1e-3 is raised to 1e-3.
pub fn vector_statistics(
    episodes: &[Box<dyn EpisodeSource>],
    get: impl Fn(&dyn EpisodeSource, usize) -> &[f32],
) -> (Vec<f32>, Vec<f32>) {
    let mut sum: Vec<f64> = Vec::new();
    let mut sq: Vec<f64> = Vec::new();
    let mut count = 0usize;
    for e in episodes {
        for t in 0..e.steps() {
            let v = get(e.as_ref(), t);
            if sum.is_empty() {
                (sum, sq) = (vec![0.0; v.len()], vec![0.0; v.len()]);
            }
            for ((s, q), &x) in sum.iter_mut().zip(&mut sq).zip(v) {
                *s += f64::from(x);
                *q += f64::from(x) * f64::from(x);
            }
            count += 1;
        }
    }
    mean_std(&sum, &sq, count)
}

/// Mean and standard deviation from sums and sums of squares over `count` values each; a
/// standard deviation below 1e-3 is raised to 1e-3 (a constant element).
fn mean_std(sum: &[f64], sq: &[f64], count: usize) -> (Vec<f32>, Vec<f32>) {
    let n = count.max(1) as f64;
    let mean = sum.iter().map(|s| (s / n) as f32).collect();
    let std = sum.iter().zip(sq).map(|(s, q)| ((q / n - (s / n).powi(2)).max(0.0).sqrt().max(1e-3)) as f32).collect();
    (mean, std)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn windows_pad_with_the_first_step() {
        let c = WorldModelConfig {
            views: 1,
            channels: 1,
            latent_height: 2,
            latent_width: 2,
            state_dim: 1,
            action_dim: 1,
            history: 3,
            patch: 2,
            d_model: 8,
            heads: 2,
            blocks: 1,
            ..Default::default()
        };
        let m = WorldModel::new(c.clone(), 0, &Device::Cpu).unwrap();
        let shape = DataShape::of_config(&c);
        // 4 steps; latents all equal to the step number, state = 10 t, action = 100 t.
        let lat: Vec<f32> = (0..4).flat_map(|t| [t as f32; 4]).collect();
        let e = MemoryEpisode::new(shape, lat, vec![0.0, 10.0, 20.0, 30.0], vec![0.0, 100.0, 200.0, 300.0]).unwrap();
        let eps: Vec<Box<dyn EpisodeSource>> = vec![Box::new(e)];
        let ws = windows(&eps, 2);
        assert_eq!(ws, vec![Window { episode: 0, t: 0 }, Window { episode: 0, t: 1 }]);
        let b = assemble(&m, &eps, &ws[1..], 2, &Device::Cpu).unwrap();
        // Window ending at t = 1, H = 3: steps 0, 0, 1.
        let sa = b.state_action.flatten_all().unwrap().to_vec1::<f32>().unwrap();
        assert_eq!(sa, vec![0.0, 0.0, 0.0, 0.0, 10.0, 100.0]);
        let tok = b.tokens.flatten_all().unwrap().to_vec1::<f32>().unwrap();
        assert_eq!(tok, vec![0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0, 1.0, 1.0, 1.0]);
        assert_eq!(b.target_states.flatten_all().unwrap().to_vec1::<f32>().unwrap(), vec![20.0, 30.0]);
        assert_eq!(b.next_actions.flatten_all().unwrap().to_vec1::<f32>().unwrap(), vec![200.0, 300.0]);
        let wrong = DataShape { state_dim: 2, ..shape };
        assert!(matches!(
            c.check_data(&wrong),
            Err(ModelError::ShapeMismatch { ref what, ref expected, ref found })
                if what == "state_dim" && expected == &[1] && found == &[2]
        ));
    }

    #[test]
    fn latent_statistics_by_hand() {
        // One view, two channels of 2 positions, two steps: channel 0 holds 1, 3, 1, 3 (mean 2,
        // std 1); channel 1 is constant 5 (std floored at 1e-3).
        let shape = DataShape { views: 1, latent: [2, 1, 2], state_dim: 1, action_dim: 0 };
        let e =
            MemoryEpisode::new(shape, vec![1.0, 3.0, 5.0, 5.0, 1.0, 3.0, 5.0, 5.0], vec![0.0, 0.0], vec![]).unwrap();
        let (mean, std) = latent_statistics(&[Box::new(e) as Box<dyn EpisodeSource>], 2);
        assert_eq!(mean, vec![2.0, 5.0]);
        assert_eq!(std, vec![1.0, 1e-3]);
    }

    #[test]
    fn vector_statistics_by_hand() {
        // Two episodes; states (P = 2) 10, 0 | 30, 0 and 20, 0: mean (20, 0), std (sqrt(200/3), 1e-3).
        let shape = DataShape { views: 1, latent: [1, 1, 1], state_dim: 2, action_dim: 1 };
        let a = MemoryEpisode::new(shape, vec![0.0, 0.0], vec![10.0, 0.0, 30.0, 0.0], vec![1.0, 3.0]).unwrap();
        let b = MemoryEpisode::new(shape, vec![0.0], vec![20.0, 0.0], vec![2.0]).unwrap();
        let eps: Vec<Box<dyn EpisodeSource>> = vec![Box::new(a), Box::new(b)];
        let (mean, std) = vector_statistics(&eps, |e, t| e.state(t));
        assert_eq!(mean, vec![20.0, 0.0]);
        assert!((std[0] - (200.0f32 / 3.0).sqrt()).abs() < 1e-4 && std[1] == 1e-3, "{std:?}");
        let (mean, std) = vector_statistics(&eps, |e, t| e.action(t));
        assert_eq!(mean, vec![2.0]);
        assert!((std[0] - (2.0f32 / 3.0).sqrt()).abs() < 1e-5, "{std:?}");
    }
}
