//! logpZO (Xu et al., RSS 2025, "Can we detect failures without failure data?", FAIL-Detect's
//! `UQ_baselines/logpZO`): flow matching on nominal observation embeddings, scored by one Euler
//! step from `t = 0`.
//!
//! The embedding `O` of a step is its latents `[V, C, h, w]` average-pooled over
//! [`LogpzoConfig::pool`] x `pool` spatial cells (`[V, C, h/pool, w/pool]`, flattened, a partial
//! cell at an edge averaging what it covers; 4 by
//! default, so the 32x16x16 latents of the shipped MobileNetV2 encoder give 512 values, the size of
//! FAIL-Detect's per-camera ResNet feature), followed by its proprioceptive state `[P]` when
//! [`LogpzoConfig::include_state`] is set (the default, as FAIL-Detect's observation embedding
//! holds the robot's low-dimensional state), each element standardised by its mean and standard
//! deviation over the training steps (floored at 1e-3).
//!
//! Training: `x0 = O`, `x1 ~ N(0, I)`, `t ~ U(0, 1)`, `x_t = x0 + t (x1 - x0)`; the velocity net
//! `v(x_t, t)` regresses `x1 - x0` (MSE). Score: `||O + v(O, 0)||^2`, the squared norm of the
//! noise one Euler step maps `O` to: on nominal embeddings the net has learnt `v(O, 0) = -O`
//! (the noise is independent of `O`), elsewhere it has not, and the score grows.
//!
//! The velocity net here is a small MLP, `[O, t] -> H -> SiLU -> ... -> H -> SiLU -> D`
//! ([`LogpzoConfig::hidden`], [`LogpzoConfig::hidden_layers`]); its parameter count is on the card.
//! FAIL-Detect's is a 1-D conditional UNet, far larger. Weights are initialised from
//! [`wmwatch_rng::SplitMix64`] (uniform `+-1/sqrt(fan_in)`, PyTorch's `Linear` default), one
//! stream per tensor, and every draw of training comes from it too, so a seed gives the same
//! model on the CPU. AdamW is candle-nn's.

use std::collections::BTreeMap;
use std::path::Path;
use std::time::Instant;

use candle_core::{D, Device, Tensor, Var};
use candle_nn::{AdamW, Optimizer, ParamsAdamW};
use serde::{Deserialize, Serialize};
use wmwatch_model::{EpisodeSource, TrainData};
use wmwatch_rng::SplitMix64;

use crate::card::{
    BaselineCard, CARD_FORMAT_VERSION, CardConfig, EpochLoss, InputShape, WEIGHTS_FILE, input_shape, steps_in,
};
use crate::error::{DirError, ScoreError, TrainError};
use crate::method::Method;
use crate::nonconformity::{NonConformity, StepInput, Stored};
use crate::weights::{self, Arrays, Values};

/// logpZO's settings.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct LogpzoConfig {
    /// Append the state vector to the latents in the embedding.
    pub include_state: bool,
    /// Spatial average pooling of the latents: `pool x pool` cells become one (1: none); at most
    /// the latent height and width.
    pub pool: usize,
    /// Width of the velocity net's hidden layers.
    pub hidden: usize,
    /// Hidden layers (at least 1).
    pub hidden_layers: usize,
    /// Epochs (the weights of the one with the lowest validation loss are kept).
    pub epochs: u32,
    /// Training steps per epoch; 0: every training step once.
    pub samples_per_epoch: usize,
    /// Batch size.
    pub batch_size: usize,
    /// AdamW learning rate.
    pub lr: f64,
    /// AdamW decoupled weight decay.
    pub weight_decay: f64,
    /// Seed of the initialisation and of every training draw.
    pub seed: u64,
}

impl Default for LogpzoConfig {
    fn default() -> Self {
        Self {
            include_state: true,
            pool: 4,
            hidden: 512,
            hidden_layers: 2,
            epochs: 20,
            samples_per_epoch: 0,
            batch_size: 256,
            lr: 1e-3,
            weight_decay: 0.0,
            seed: 0,
        }
    }
}

impl LogpzoConfig {
    fn validate(&self, input: &InputShape) -> Result<(), TrainError> {
        let bad = |field, why: String| Err(TrainError::Config { method: "logpzo", field, why });
        let [_, _, h, w] = input.latent;
        if self.pool == 0 || self.pool > h || self.pool > w {
            return bad("pool", format!("is {}, must be positive and at most the latent {h}x{w}", self.pool));
        }
        if self.hidden == 0 || self.hidden_layers == 0 {
            return bad("hidden and hidden_layers", "must be positive".into());
        }
        if self.epochs == 0 || self.batch_size == 0 {
            return bad("epochs and batch_size", "must be positive".into());
        }
        if !(self.lr.is_finite() && self.lr > 0.0) {
            return bad("lr", format!("is {}, must be positive", self.lr));
        }
        if !(self.weight_decay.is_finite() && self.weight_decay >= 0.0) {
            return bad("weight_decay", format!("is {}, must be at least 0", self.weight_decay));
        }
        Ok(())
    }

    /// Embedding length `D` for an input shape: `V C ceil(h/pool) ceil(w/pool)`, plus `P` with
    /// the state.
    pub fn embedding_len(&self, input: &InputShape) -> usize {
        let [v, c, h, w] = input.latent;
        let p = self.pool.max(1);
        v * c * h.div_ceil(p) * w.div_ceil(p) + if self.include_state { input.state_dim } else { 0 }
    }

    /// `(in, out)` of each linear layer for embedding length `d`: `d + 1 -> H ... -> d`.
    fn layer_sizes(&self, d: usize) -> Vec<(usize, usize)> {
        let mut sizes = vec![(d + 1, self.hidden)];
        sizes.extend((1..self.hidden_layers).map(|_| (self.hidden, self.hidden)));
        sizes.push((self.hidden, d));
        sizes
    }

    /// Trainable parameters of the velocity net for embedding length `d`.
    pub fn param_count(&self, d: usize) -> usize {
        self.layer_sizes(d).iter().map(|(i, o)| i * o + o).sum()
    }
}

/// A stream seed from a seed and a label (the world model's scheme: one stream per tensor).
fn stream_seed(seed: u64, label: &str) -> u64 {
    seed ^ wmwatch_latents::fnv1a(label.as_bytes())
}

/// The velocity net: linear layers `(weight [out, in], bias [out])`.
#[derive(Debug)]
struct VelocityNet {
    layers: Vec<(Var, Var)>,
}

impl VelocityNet {
    fn new(config: &LogpzoConfig, d: usize, device: &Device) -> candle_core::Result<Self> {
        let layers = config
            .layer_sizes(d)
            .into_iter()
            .enumerate()
            .map(|(i, (fan_in, out))| {
                let bound = 1.0 / (fan_in as f64).sqrt();
                let draw = |label: String, n: usize| -> Vec<f32> {
                    let mut rng = SplitMix64::new(stream_seed(config.seed, &label));
                    (0..n).map(|_| rng.range(-bound, bound) as f32).collect()
                };
                let w = Var::from_vec(draw(format!("net.{i}.weight"), out * fan_in), (out, fan_in), device)?;
                let b = Var::from_vec(draw(format!("net.{i}.bias"), out), out, device)?;
                Ok((w, b))
            })
            .collect::<candle_core::Result<_>>()?;
        Ok(Self { layers })
    }

    fn vars(&self) -> Vec<Var> {
        self.layers.iter().flat_map(|(w, b)| [w.clone(), b.clone()]).collect()
    }

    /// `v(x, t)` for `x [B, D]`, `t [B, 1]`.
    fn forward(&self, x: &Tensor, t: &Tensor) -> candle_core::Result<Tensor> {
        let mut h = Tensor::cat(&[x, t], D::Minus1)?;
        let last = self.layers.len() - 1;
        for (i, (w, b)) in self.layers.iter().enumerate() {
            h = h.matmul(&w.as_tensor().t()?)?.broadcast_add(b.as_tensor())?;
            if i < last {
                h = h.silu()?;
            }
        }
        Ok(h)
    }

    /// The flow-matching loss of a batch: `x0 [B, D]`, `x1 [B, D]`, `t [B]` on the host.
    fn loss(&self, x0: &[f32], x1: &[f32], t: &[f32], d: usize, device: &Device) -> candle_core::Result<Tensor> {
        let b = t.len();
        let mut xt = Vec::with_capacity(b * d);
        let mut target = Vec::with_capacity(b * d);
        for (i, &ti) in t.iter().enumerate() {
            for j in i * d..(i + 1) * d {
                xt.push(x0[j] + ti * (x1[j] - x0[j]));
                target.push(x1[j] - x0[j]);
            }
        }
        let xt = Tensor::from_vec(xt, (b, d), device)?;
        let target = Tensor::from_vec(target, (b, d), device)?;
        let t = Tensor::from_vec(t.to_vec(), (b, 1), device)?;
        (self.forward(&xt, &t)? - target)?.sqr()?.mean_all()
    }

    fn values(&self) -> candle_core::Result<Vec<Vec<f32>>> {
        self.vars().iter().map(|v| v.as_tensor().flatten_all()?.to_vec1::<f32>()).collect()
    }

    fn set_values(&self, values: &[Vec<f32>]) -> candle_core::Result<()> {
        for (v, x) in self.vars().iter().zip(values) {
            v.set(&Tensor::from_vec(x.clone(), v.shape(), v.device())?)?;
        }
        Ok(())
    }
}

/// Per-element standardisation of the embedding.
#[derive(Debug, Clone, PartialEq)]
struct Standardise {
    mean: Vec<f32>,
    std: Vec<f32>,
}

impl Standardise {
    fn fit(rows: &[f32], d: usize) -> Self {
        let n = (rows.len() / d).max(1) as f64;
        let mut sum = vec![0.0f64; d];
        let mut sq = vec![0.0f64; d];
        for row in rows.chunks_exact(d) {
            for (j, &v) in row.iter().enumerate() {
                sum[j] += f64::from(v);
                sq[j] += f64::from(v) * f64::from(v);
            }
        }
        let mean: Vec<f64> = sum.iter().map(|s| s / n).collect();
        let std = sq.iter().zip(&mean).map(|(q, m)| ((q / n - m * m).max(0.0).sqrt().max(1e-3)) as f32).collect();
        Self { mean: mean.into_iter().map(|m| m as f32).collect(), std }
    }

    fn apply(&self, x: &mut [f32]) {
        for (j, v) in x.iter_mut().enumerate() {
            let k = j % self.mean.len();
            *v = (*v - self.mean[k]) / self.std[k];
        }
    }
}

/// logpZO as a non-conformity score.
#[derive(Debug)]
pub struct Logpzo {
    config: LogpzoConfig,
    card: BaselineCard,
    net: VelocityNet,
    norm: Standardise,
    device: Device,
}

impl Logpzo {
    /// The embedding of one step, before standardisation.
    fn embed_into(&self, latents: &[f32], state: &[f32], out: &mut Vec<f32>) {
        embed_into(&self.config, &self.card.input, latents, state, out);
    }

    /// Trains the velocity net on the nominal train steps; the validation steps pick the epoch.
    /// `progress` hears of each epoch.
    pub fn train(
        config: &LogpzoConfig,
        data: &TrainData,
        progress: &mut dyn FnMut(&EpochLoss),
    ) -> Result<Self, TrainError> {
        let start = Instant::now();
        let input = input_shape(data, "logpzo")?;
        config.validate(&input)?;
        let d = config.embedding_len(&input);
        let rows = |episodes: &[Box<dyn EpisodeSource>]| {
            let mut out = Vec::with_capacity(steps_in(episodes) * d);
            for e in episodes {
                for t in 0..e.steps() {
                    embed_into(config, &input, e.latents(t), e.state(t), &mut out);
                }
            }
            out
        };
        let mut train = rows(&data.train);
        let n = train.len() / d;
        if n < 2 {
            return Err(TrainError::NotEnoughData { method: "logpzo", needed: 2, found: n });
        }
        let norm = Standardise::fit(&train, d);
        norm.apply(&mut train);
        let mut val = rows(&data.val);
        norm.apply(&mut val);
        let device = Device::Cpu;
        let net = VelocityNet::new(config, d, &device)?;
        let mut opt = AdamW::new(
            net.vars(),
            ParamsAdamW { lr: config.lr, weight_decay: config.weight_decay, ..ParamsAdamW::default() },
        )?;

        // Fixed validation draws, so epochs compare (the training rows stand in without val).
        let (val_x0, val_n) = if val.is_empty() { (&train, n) } else { (&val, val.len() / d) };
        let mut rng = SplitMix64::new(stream_seed(config.seed, "val"));
        let val_x1: Vec<f32> = (0..val_n * d).map(|_| rng.normal() as f32).collect();
        let val_t: Vec<f32> = (0..val_n).map(|_| rng.next_f64() as f32).collect();
        let val_loss = |net: &VelocityNet| -> candle_core::Result<f64> {
            let mut sum = 0.0;
            for lo in (0..val_n).step_by(config.batch_size) {
                let hi = (lo + config.batch_size).min(val_n);
                let l = net.loss(&val_x0[lo * d..hi * d], &val_x1[lo * d..hi * d], &val_t[lo..hi], d, &device)?;
                sum += f64::from(l.to_scalar::<f32>()?) * (hi - lo) as f64;
            }
            Ok(sum / val_n as f64)
        };

        let per_epoch = if config.samples_per_epoch == 0 { n } else { config.samples_per_epoch };
        let mut epochs = Vec::new();
        let mut best: Option<(f64, u32, Vec<Vec<f32>>)> = None;
        let mut order: Vec<usize> = Vec::new();
        for epoch in 0..config.epochs {
            let epoch_start = Instant::now();
            let mut rng = SplitMix64::new(stream_seed(config.seed, &format!("epoch.{epoch}")));
            // Epoch order: shuffled passes over the training rows, as many as `per_epoch` needs.
            order.clear();
            while order.len() < per_epoch {
                let mut pass: Vec<usize> = (0..n).collect();
                rng.shuffle(&mut pass);
                order.extend(pass);
            }
            order.truncate(per_epoch);
            let (mut sum, mut count) = (0.0, 0usize);
            for batch in order.chunks(config.batch_size) {
                let mut x0 = Vec::with_capacity(batch.len() * d);
                for &i in batch {
                    x0.extend_from_slice(&train[i * d..(i + 1) * d]);
                }
                let x1: Vec<f32> = (0..batch.len() * d).map(|_| rng.normal() as f32).collect();
                let t: Vec<f32> = (0..batch.len()).map(|_| rng.next_f64() as f32).collect();
                let loss = net.loss(&x0, &x1, &t, d, &device)?;
                opt.backward_step(&loss)?;
                sum += f64::from(loss.to_scalar::<f32>()?) * batch.len() as f64;
                count += batch.len();
            }
            let val = val_loss(&net)?;
            let e = EpochLoss { epoch, train: sum / count as f64, val, seconds: epoch_start.elapsed().as_secs_f64() };
            progress(&e);
            epochs.push(e);
            if best.as_ref().is_none_or(|(b, _, _)| val < *b) {
                best = Some((val, epoch, net.values()?));
            }
        }
        let mut summary = BTreeMap::new();
        if let Some((loss, epoch, values)) = best {
            net.set_values(&values)?;
            summary.insert("best_val_loss".to_string(), loss);
            summary.insert("best_epoch".to_string(), f64::from(epoch));
        }
        let mut departures = vec![format!(
            "embedding: the latents average-pooled {p}x{p} ({d} values with the state), where FAIL-Detect \
             embeds each camera image with a ResNet",
            p = config.pool
        )];
        departures.push(format!(
            "velocity net: an MLP ({} hidden layers of {}, SiLU, t as one input feature) with {} parameters, \
             where FAIL-Detect uses a 1-D conditional UNet",
            config.hidden_layers,
            config.hidden,
            config.param_count(d)
        ));
        departures.push("embedding elements standardised by their training mean and standard deviation".into());
        if val.is_empty() {
            departures.push("no validation steps: the epoch was picked on training steps".into());
        }
        let card = BaselineCard {
            format_version: CARD_FORMAT_VERSION,
            config: CardConfig::new(Method::Logpzo, config),
            dataset: data.dataset.clone(),
            encoder: data.encoder.clone(),
            input,
            param_count: config.param_count(d),
            train_steps: n,
            val_steps: steps_in(&data.val),
            training_seconds: start.elapsed().as_secs_f64(),
            epochs,
            summary,
            departures,
        };
        Ok(Self { config: config.clone(), card, net, norm, device })
    }

    /// The settings.
    pub fn config(&self) -> &LogpzoConfig {
        &self.config
    }
}

/// Appends the embedding of one step to `out`: the latents pooled `config.pool` x `pool` per
/// view and channel, then the state if the config includes it.
fn embed_into(config: &LogpzoConfig, input: &InputShape, latents: &[f32], state: &[f32], out: &mut Vec<f32>) {
    let p = config.pool.max(1);
    if p == 1 {
        out.extend_from_slice(latents);
    } else {
        let [_, _, h, w] = input.latent;
        // Each `[h, w]` plane of one view and channel, in order; a cell at the edge of a plane
        // whose side `pool` does not divide averages the rows and columns it has.
        for plane in latents.chunks_exact(h * w) {
            for i in (0..h).step_by(p) {
                let rows = i..(i + p).min(h);
                for j in (0..w).step_by(p) {
                    let cols = j..(j + p).min(w);
                    let n = (rows.len() * cols.len()) as f32;
                    let sum: f32 = rows.clone().flat_map(|r| &plane[r * w + cols.start..r * w + cols.end]).sum();
                    out.push(sum / n);
                }
            }
        }
    }
    if config.include_state {
        out.extend_from_slice(state);
    }
}

impl Stored for Logpzo {
    const METHOD: Method = Method::Logpzo;

    type Config = LogpzoConfig;

    fn from_dir(config: LogpzoConfig, card: BaselineCard, dir: &Path) -> Result<Self, DirError> {
        let file = dir.join(WEIGHTS_FILE);
        let mut a = weights::read(&file)?;
        let d = config.embedding_len(&card.input);
        let device = Device::Cpu;
        let bad = |e: candle_core::Error| DirError::Weights { file: file.clone(), what: e.to_string() };
        let mut layers = Vec::new();
        for (i, (fan_in, out)) in config.layer_sizes(d).into_iter().enumerate() {
            let w = weights::take_f32(&mut a, &file, &format!("net.{i}.weight"), &[out, fan_in])?;
            let b = weights::take_f32(&mut a, &file, &format!("net.{i}.bias"), &[out])?;
            layers.push((
                Var::from_vec(w, (out, fan_in), &device).map_err(bad)?,
                Var::from_vec(b, out, &device).map_err(bad)?,
            ));
        }
        let norm = Standardise {
            mean: weights::take_f32(&mut a, &file, "norm.mean", &[d])?,
            std: weights::take_f32(&mut a, &file, "norm.std", &[d])?,
        };
        Ok(Self { config, card, net: VelocityNet { layers }, norm, device })
    }
}

impl NonConformity for Logpzo {
    type State = ();

    fn card(&self) -> &BaselineCard {
        &self.card
    }

    fn new_state(&self) {}

    fn step(&self, _: &mut (), input: &StepInput<'_>) -> Result<Option<f64>, ScoreError> {
        self.card.input.check(input.latents, input.state)?;
        let mut o = Vec::with_capacity(self.norm.mean.len());
        self.embed_into(input.latents, input.state, &mut o);
        self.norm.apply(&mut o);
        let d = o.len();
        let x = Tensor::from_slice(&o, (1, d), &self.device)?;
        let t = Tensor::zeros((1, 1), candle_core::DType::F32, &self.device)?;
        let v = self.net.forward(&x, &t)?.flatten_all()?.to_vec1::<f32>()?;
        Ok(Some(o.iter().zip(&v).map(|(&a, &b)| f64::from(a + b).powi(2)).sum()))
    }

    fn save(&self, dir: &Path) -> Result<(), DirError> {
        self.card.save(dir)?;
        let file = dir.join(WEIGHTS_FILE);
        let bad = |e: candle_core::Error| DirError::Weights { file: file.clone(), what: e.to_string() };
        let mut a = Arrays::new();
        for (i, (w, b)) in self.net.layers.iter().enumerate() {
            for (name, v) in [("weight", w), ("bias", b)] {
                let values = v.as_tensor().flatten_all().and_then(|t| t.to_vec1::<f32>()).map_err(bad)?;
                a.insert(format!("net.{i}.{name}"), (v.dims().to_vec(), Values::F32(values)));
            }
        }
        let d = self.norm.mean.len();
        a.insert("norm.mean".into(), (vec![d], Values::F32(self.norm.mean.clone())));
        a.insert("norm.std".into(), (vec![d], Values::F32(self.norm.std.clone())));
        weights::write(&file, &a)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_variable_gets_a_gradient() {
        let config = LogpzoConfig { hidden: 8, hidden_layers: 2, ..LogpzoConfig::default() };
        let (d, b) = (3, 5);
        let net = VelocityNet::new(&config, d, &Device::Cpu).unwrap();
        assert_eq!(net.vars().iter().map(|v| v.elem_count()).sum::<usize>(), config.param_count(d));
        // (3 + 1) * 8 + 8, 8 * 8 + 8, 8 * 3 + 3.
        assert_eq!(config.param_count(d), 40 + 72 + 27);
        // The default net on the shipped MobileNetV2 encoder's Push-T embedding (README): its
        // 32x16x16 latents pooled 4x4 and the state, D = 512 + 2,
        // (D + 1) * 512 + 512 + 512 * 512 + 512 + 512 * D + D.
        let input = InputShape { latent_len: 8192, latent: [1, 32, 16, 16], state_dim: 2, image: None };
        assert_eq!(LogpzoConfig::default().embedding_len(&input), 514);
        assert_eq!(LogpzoConfig::default().param_count(514), 790_530);
        let mut rng = SplitMix64::new(1);
        let x0: Vec<f32> = (0..b * d).map(|_| rng.normal() as f32).collect();
        let x1: Vec<f32> = (0..b * d).map(|_| rng.normal() as f32).collect();
        let t: Vec<f32> = (0..b).map(|_| rng.next_f64() as f32).collect();
        let grads = net.loss(&x0, &x1, &t, d, &Device::Cpu).unwrap().backward().unwrap();
        for (i, v) in net.vars().iter().enumerate() {
            let g = grads.get(v).unwrap_or_else(|| panic!("variable {i} has no gradient"));
            let norm = g.sqr().unwrap().sum_all().unwrap().to_scalar::<f32>().unwrap();
            assert!(norm > 0.0, "variable {i} has a zero gradient");
        }
    }

    #[test]
    fn pooling_averages_each_cell_of_each_plane() {
        // Two views of one channel of 2x4 latents, pooled 2x2: two cells per plane.
        let input = InputShape { latent_len: 16, latent: [2, 1, 2, 4], state_dim: 1, image: None };
        let config = LogpzoConfig { pool: 2, ..LogpzoConfig::default() };
        let latents: Vec<f32> = (0..16).map(|v| v as f32).collect();
        let mut out = Vec::new();
        embed_into(&config, &input, &latents, &[9.0], &mut out);
        // Plane 0 rows [0 1 2 3] [4 5 6 7]: cells (0+1+4+5)/4, (2+3+6+7)/4; plane 1 the same + 8.
        assert_eq!(out, vec![2.5, 4.5, 10.5, 12.5, 9.0]);
        assert_eq!(config.embedding_len(&input), out.len());
        let three = LogpzoConfig { pool: 3, ..LogpzoConfig::default() };
        assert!(three.validate(&input).is_err(), "a pool larger than the 2x4 plane is refused");
        assert!(config.validate(&input).is_ok());
        // A 3x3 plane pooled 2x2: cells of 4, 2, 2 and 1 values.
        let input = InputShape { latent_len: 9, latent: [1, 1, 3, 3], state_dim: 1, image: None };
        let mut out = Vec::new();
        embed_into(
            &LogpzoConfig { include_state: false, ..config },
            &input,
            &[0., 1., 2., 3., 4., 5., 6., 7., 8.],
            &[0.0],
            &mut out,
        );
        assert_eq!(out, vec![2.0, 3.5, 6.5, 8.0]);
    }

    #[test]
    fn initialisation_is_seeded() {
        let config = LogpzoConfig { hidden: 4, hidden_layers: 1, ..LogpzoConfig::default() };
        let a = VelocityNet::new(&config, 2, &Device::Cpu).unwrap().values().unwrap();
        let b = VelocityNet::new(&config, 2, &Device::Cpu).unwrap().values().unwrap();
        let c = VelocityNet::new(&LogpzoConfig { seed: 1, ..config }, 2, &Device::Cpu).unwrap().values().unwrap();
        assert_eq!(a, b);
        assert_ne!(a, c);
        // Within PyTorch's bound 1/sqrt(fan_in): the first layer's fan-in is 2 + 1.
        assert!(a[0].iter().all(|v| v.abs() <= 1.0 / 3f32.sqrt()));
    }
}
