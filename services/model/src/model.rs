//! The probabilistic world model: a transformer over H steps of latent-map tokens, fused with
//! state and action, predicting a Gaussian over the next latent map and the next state.
//!
//! Layout. Each view's `[C, h, w]` latent map is cut into `p x p` patches; patch `(i, j)` of view
//! `v` is token `v (h/p)(w/p) + i (w/p) + j`, and its `C p p` features are ordered
//! `(c, di, dj)`. A step is `N = V (h/p)(w/p)` tokens; the model sees `H N` tokens, step-major.
//! Every token of step `i` gets `Linear(patch) + Linear([state_i, action_i]) + pos_space[n] +
//! pos_time[i]`. Attention is causal in time: a token of step `i` sees every token of steps
//! `<= i`. The last block computes queries for the last step's tokens only (the heads read
//! nothing else, so this equals the full computation at a fraction of the cost). Heads on the
//! last step's tokens give `mu` and `log_sigma = lo + (hi - lo) (tanh(raw) + 1) / 2` per latent
//! element, and the mean-pooled last-step tokens give the next state.
//!
//! Only ops with a backward pass are used (`softmax` rather than `softmax_last_dim`, a
//! LayerNorm written from `mean`/`sqr`, `silu`), and every `Linear` runs on 2-D input.

use candle_core::{D, Device, Tensor};

use crate::config::{ParamSpec, WorldModelConfig};
use crate::error::ModelError;
use crate::params;

/// LayerNorm epsilon.
const NORM_EPS: f64 = 1e-5;

#[derive(Debug, Clone)]
struct Linear {
    /// `[out, in]`, as stored.
    w: Tensor,
    b: Tensor,
    /// `w` transposed into a contiguous `[in, out]`, for weights that do not change (not a
    /// training variable): gemm then reads it in place instead of repacking `w` at every call,
    /// which for the few rows of a scoring step costs about as much as the product (see the
    /// README's world-model bench).
    wt: Option<Tensor>,
}

impl Linear {
    fn new(w: Tensor, b: Tensor) -> candle_core::Result<Self> {
        let wt = if w.is_variable() { None } else { Some(w.t()?.contiguous()?) };
        Ok(Self { w, b, wt })
    }

    /// Rows `[from, from + len)` of the output only (a slice of the layer).
    fn rows(&self, from: usize, len: usize) -> candle_core::Result<Self> {
        Ok(Self {
            w: self.w.narrow(0, from, len)?,
            b: self.b.narrow(0, from, len)?,
            wt: self.wt.as_ref().map(|wt| wt.narrow(1, from, len)).transpose()?,
        })
    }

    /// `x [rows, in] -> [rows, out]`.
    fn forward(&self, x: &Tensor) -> candle_core::Result<Tensor> {
        match &self.wt {
            Some(wt) => x.matmul(wt)?.broadcast_add(&self.b),
            None => x.matmul(&self.w.t()?)?.broadcast_add(&self.b),
        }
    }
}

#[derive(Debug, Clone)]
struct Norm {
    w: Tensor,
    b: Tensor,
}

impl Norm {
    /// LayerNorm over the last dim of `x [rows, d]`, built from ops that all have a backward.
    fn forward(&self, x: &Tensor) -> candle_core::Result<Tensor> {
        let mean = x.mean_keepdim(D::Minus1)?;
        let xc = x.broadcast_sub(&mean)?;
        let var = xc.sqr()?.mean_keepdim(D::Minus1)?;
        xc.broadcast_div(&(var + NORM_EPS)?.sqrt()?)?.broadcast_mul(&self.w)?.broadcast_add(&self.b)
    }
}

#[derive(Debug, Clone)]
struct Block {
    norm1: Norm,
    qkv: Linear,
    out: Linear,
    norm2: Norm,
    fc1: Linear,
    fc2: Linear,
}

#[derive(Debug, Clone)]
struct Net {
    patch: Linear,
    state_action: Linear,
    pos_space: Tensor,
    pos_time: Tensor,
    blocks: Vec<Block>,
    head_norm: Norm,
    mu1: Linear,
    mu2: Linear,
    sigma1: Linear,
    sigma2: Linear,
    state1: Linear,
    state2: Linear,
}

/// What the model predicts for the step after its window, for a batch of B windows.
#[derive(Debug, Clone)]
pub struct Prediction {
    /// Mean of the next latent map, token layout `[B, N, C p p]`.
    pub mu: Tensor,
    /// Bounded log standard deviation, `[B, N, C p p]`.
    pub log_sigma: Tensor,
    /// Standard deviation `exp(log_sigma)`, `[B, N, C p p]`.
    pub sigma: Tensor,
    /// Next proprioceptive state, `[B, P]`, standardised (see [`WorldModel::state_into`]).
    pub state: Tensor,
}

/// The world model: configuration, weights and the fixed tensors derived from the config.
#[derive(Debug, Clone)]
pub struct WorldModel {
    config: WorldModelConfig,
    device: Device,
    specs: Vec<ParamSpec>,
    tensors: Vec<Tensor>,
    net: Net,
    /// For token-layout position k, the index in the `[V, C, h, w]` map.
    patch_index: Vec<u32>,
    /// For token-layout position k, the (mean, 1 / std) that standardise it (empty: none).
    standardise: Vec<(f32, f32)>,
    /// For each of the P + A state-then-action elements, the (mean, 1 / std) that standardise it
    /// (empty: none).
    standardise_state_action: Vec<(f32, f32)>,
    /// `[T, T]`: 0 where the key's step is at most the query's, -inf elsewhere.
    mask: Tensor,
}

impl WorldModel {
    /// A freshly initialised model; the same seed gives the same weights.
    pub fn new(config: WorldModelConfig, seed: u64, device: &Device) -> Result<Self, ModelError> {
        config.validate()?;
        let specs = config.param_specs();
        let tensors = specs
            .iter()
            .map(|s| Tensor::from_vec(params::init_values(s, seed), s.shape.clone(), device))
            .collect::<candle_core::Result<Vec<_>>>()?;
        Self::from_tensors(config, tensors, device)
    }

    /// A model on given weights, one per [`WorldModelConfig::param_specs`] entry in that order
    /// (they may be the tensors of `candle_core::Var`s, for training).
    pub fn from_tensors(config: WorldModelConfig, tensors: Vec<Tensor>, device: &Device) -> Result<Self, ModelError> {
        config.validate()?;
        let specs = config.param_specs();
        if tensors.len() != specs.len() {
            return Err(ModelError::ShapeMismatch {
                what: "number of weight tensors".into(),
                expected: vec![specs.len()],
                found: vec![tensors.len()],
            });
        }
        for (s, t) in specs.iter().zip(&tensors) {
            if t.dims() != s.shape.as_slice() {
                return Err(ModelError::ShapeMismatch {
                    what: format!("tensor {}", s.name),
                    expected: s.shape.clone(),
                    found: t.dims().to_vec(),
                });
            }
        }
        let get = |name: &str| {
            let i = specs.iter().position(|s| s.name == name).expect("a name from param_specs");
            tensors[i].clone()
        };
        let lin = |name: &str| Linear::new(get(&format!("{name}.weight")), get(&format!("{name}.bias")));
        let norm = |name: &str| Norm { w: get(&format!("{name}.weight")), b: get(&format!("{name}.bias")) };
        let net = Net {
            patch: lin("embed.patch")?,
            state_action: lin("embed.state_action")?,
            pos_space: get("embed.pos_space"),
            pos_time: get("embed.pos_time"),
            blocks: (0..config.blocks)
                .map(|b| {
                    Ok(Block {
                        norm1: norm(&format!("blocks.{b}.norm1")),
                        qkv: lin(&format!("blocks.{b}.attn.qkv"))?,
                        out: lin(&format!("blocks.{b}.attn.out"))?,
                        norm2: norm(&format!("blocks.{b}.norm2")),
                        fc1: lin(&format!("blocks.{b}.mlp.fc1"))?,
                        fc2: lin(&format!("blocks.{b}.mlp.fc2"))?,
                    })
                })
                .collect::<candle_core::Result<Vec<_>>>()?,
            head_norm: norm("head.norm"),
            mu1: lin("head.mu.fc1")?,
            mu2: lin("head.mu.fc2")?,
            sigma1: lin("head.sigma.fc1")?,
            sigma2: lin("head.sigma.fc2")?,
            state1: lin("head.state.fc1")?,
            state2: lin("head.state.fc2")?,
        };
        let n = config.tokens_per_step();
        let t = config.tokens();
        let mask: Vec<f32> =
            (0..t * t).map(|k| if (k % t) / n <= (k / t) / n { 0.0 } else { f32::NEG_INFINITY }).collect();
        let mask = Tensor::from_vec(mask, (t, t), device)?;
        let patch_index = patch_index(&config);
        let plane = config.latent_height * config.latent_width;
        let standardise = if config.latent_mean.is_empty() {
            Vec::new()
        } else {
            patch_index
                .iter()
                .map(|&i| {
                    let c = i as usize / plane;
                    (config.latent_mean[c], 1.0 / config.latent_std[c])
                })
                .collect()
        };
        let pairs = |mean: &[f32], std: &[f32], n: usize| -> Vec<(f32, f32)> {
            if mean.is_empty() {
                vec![(0.0, 1.0); n]
            } else {
                mean.iter().zip(std).map(|(&m, &s)| (m, 1.0 / s)).collect()
            }
        };
        let standardise_state_action = if config.state_mean.is_empty() && config.action_mean.is_empty() {
            Vec::new()
        } else {
            let mut v = pairs(&config.state_mean, &config.state_std, config.state_dim);
            v.extend(pairs(&config.action_mean, &config.action_std, config.action_dim));
            v
        };
        Ok(Self {
            config,
            device: device.clone(),
            specs,
            tensors,
            net,
            patch_index,
            standardise,
            standardise_state_action,
            mask,
        })
    }

    /// The configuration.
    pub fn config(&self) -> &WorldModelConfig {
        &self.config
    }

    /// The device the weights live on.
    pub fn device(&self) -> &Device {
        &self.device
    }

    /// The parameter list, in the order of [`Self::tensors`].
    pub fn specs(&self) -> &[ParamSpec] {
        &self.specs
    }

    /// The weights, in the order of [`Self::specs`].
    pub fn tensors(&self) -> &[Tensor] {
        &self.tensors
    }

    /// A copy of the weights as they are now, cut from any autograd graph (for evaluation and
    /// scoring; later training steps do not change it).
    pub fn detached(&self) -> Result<Self, ModelError> {
        let tensors = self.tensors.iter().map(|t| t.detach().copy()).collect::<candle_core::Result<Vec<_>>>()?;
        Self::from_tensors(self.config.clone(), tensors, &self.device)
    }

    /// Copies one step's `[V, C, h, w]` latent map into token layout `[N, C p p]`, appending to `out`.
    pub fn patchify_into(&self, map: &[f32], out: &mut Vec<f32>) {
        if self.standardise.is_empty() {
            out.extend(self.patch_index.iter().map(|&i| map[i as usize]));
        } else {
            out.extend(self.patch_index.iter().zip(&self.standardise).map(|(&i, &(m, k))| (map[i as usize] - m) * k));
        }
    }

    /// Appends one step's state then action `[P + A]`, standardised, in the form
    /// [`Self::forward`] takes.
    pub fn state_action_into(&self, state: &[f32], action: &[f32], out: &mut Vec<f32>) {
        self.state_into(state, out);
        self.action_into(action, out);
    }

    /// Appends a state `[P]`, standardised: the units of [`Prediction::state`].
    pub fn state_into(&self, state: &[f32], out: &mut Vec<f32>) {
        if self.standardise_state_action.is_empty() {
            out.extend_from_slice(state);
        } else {
            out.extend(state.iter().zip(&self.standardise_state_action).map(|(&x, &(m, k))| (x - m) * k));
        }
    }

    /// Appends an action `[A]`, standardised (as fed with rolled-out steps).
    pub fn action_into(&self, action: &[f32], out: &mut Vec<f32>) {
        if self.standardise_state_action.is_empty() {
            out.extend_from_slice(action);
        } else {
            let k = &self.standardise_state_action[self.config.state_dim..];
            out.extend(action.iter().zip(k).map(|(&x, &(m, k))| (x - m) * k));
        }
    }

    /// Token layout `[N, C p p]` back to a `[V, C, h, w]` map.
    pub fn unpatchify(&self, tokens: &[f32]) -> Vec<f32> {
        let mut map = vec![0.0; tokens.len()];
        for (&i, &v) in self.patch_index.iter().zip(tokens) {
            map[i as usize] = v;
        }
        map
    }

    /// Token layout `[B, N, C p p]` to maps `[B, V, C, h, w]`, on the device (for a pixel decoder).
    pub fn tokens_to_maps(&self, tokens: &Tensor) -> candle_core::Result<Tensor> {
        let c = &self.config;
        let (p, hp, wp) = (c.patch, c.latent_height / c.patch, c.latent_width / c.patch);
        let b = tokens.dim(0)?;
        tokens.reshape(vec![b, c.views, hp, wp, c.channels, p, p])?.permute(vec![0, 1, 4, 2, 5, 3, 6])?.reshape((
            b,
            c.views,
            c.channels,
            c.latent_height,
            c.latent_width,
        ))
    }

    /// Predicts the step after a batch of windows.
    ///
    /// `tokens`: `[B, H, N, C p p]` latents in token layout (see [`Self::patchify_into`]);
    /// `state_action`: `[B, H, P + A]`, each step's state followed by its action (the action
    /// taken at that step, which leads to the predicted one), standardised (see
    /// [`Self::state_action_into`]).
    pub fn forward(&self, tokens: &Tensor, state_action: &Tensor) -> Result<Prediction, ModelError> {
        let c = &self.config;
        let (hist, n, f, d) = (c.history, c.tokens_per_step(), c.token_features(), c.d_model);
        let sa_dim = c.state_dim + c.action_dim;
        let b = tokens.dim(0)?;
        check_shapes(&[
            ("window tokens [B, H, N, C p p]", tokens, vec![b, hist, n, f]),
            ("window state-action [B, H, P + A]", state_action, vec![b, hist, sa_dim]),
        ])?;
        let embedded = self
            .embed_steps(&tokens.reshape((b * hist, n, f))?, &state_action.reshape((b * hist, sa_dim))?)?
            .reshape((b, hist, n, d))?;
        let last_tokens = tokens.narrow(1, hist - 1, 1)?.squeeze(1)?;
        let last_state_action = state_action.narrow(1, hist - 1, 1)?.squeeze(1)?;
        self.forward_embedded(&embedded, &last_tokens, &last_state_action)
    }

    /// The part of the input that depends on one step alone, `Linear(patch) +
    /// Linear([state, action])` for each token: `tokens [R, N, C p p]` and `state_action
    /// [R, P + A]` of R steps give `[R, N, d]`. A stream computes it once a step and keeps it for
    /// the H windows the step is in (see [`crate::score`]).
    pub fn embed_steps(&self, tokens: &Tensor, state_action: &Tensor) -> Result<Tensor, ModelError> {
        let c = &self.config;
        let (n, f, d) = (c.tokens_per_step(), c.token_features(), c.d_model);
        let sa_dim = c.state_dim + c.action_dim;
        let r = tokens.dim(0)?;
        check_shapes(&[
            ("step tokens [R, N, C p p]", tokens, vec![r, n, f]),
            ("step state-action [R, P + A]", state_action, vec![r, sa_dim]),
        ])?;
        let net = &self.net;
        let x = net.patch.forward(&tokens.reshape((r * n, f))?)?.reshape((r, n, d))?;
        let sa = net.state_action.forward(state_action)?.reshape((r, 1, d))?;
        Ok(x.broadcast_add(&sa)?)
    }

    /// Predicts the step after a batch of windows given as step embeddings: `embedded [B, H, N,
    /// d]` from [`Self::embed_steps`], and each window's last step as tokens `[B, N, C p p]` and
    /// state-action `[B, P + A]` (the residual heads add to them). [`Self::forward`] is
    /// [`Self::embed_steps`] then this.
    pub fn forward_embedded(
        &self,
        embedded: &Tensor,
        last_tokens: &Tensor,
        last_state_action: &Tensor,
    ) -> Result<Prediction, ModelError> {
        let c = &self.config;
        let (hist, n, f, d) = (c.history, c.tokens_per_step(), c.token_features(), c.d_model);
        let sa_dim = c.state_dim + c.action_dim;
        let b = embedded.dim(0)?;
        check_shapes(&[
            ("window embeddings [B, H, N, d]", embedded, vec![b, hist, n, d]),
            ("last step tokens [B, N, C p p]", last_tokens, vec![b, n, f]),
            ("last step state-action [B, P + A]", last_state_action, vec![b, sa_dim]),
        ])?;
        let net = &self.net;
        let mut x = embedded
            .broadcast_add(&net.pos_space.reshape((1, 1, n, d))?)?
            .broadcast_add(&net.pos_time.reshape((1, hist, 1, d))?)?
            .reshape((b, hist * n, d))?;
        let last = net.blocks.len() - 1;
        for (i, blk) in net.blocks.iter().enumerate() {
            x = self.block(blk, &x, i == last)?;
        }
        // x: [B, N, d], the last step's tokens.
        let y = net.head_norm.forward(&x.reshape((b * n, d))?)?;
        let delta = net.mu2.forward(&net.mu1.forward(&y)?.silu()?)?.reshape((b, n, f))?;
        let mu = if c.residual { (last_tokens + delta)? } else { delta };
        let raw = net.sigma2.forward(&net.sigma1.forward(&y)?.silu()?)?.reshape((b, n, f))?;
        let (lo, hi) = (c.log_sigma_min as f64, c.log_sigma_max as f64);
        let log_sigma = raw.tanh()?.affine((hi - lo) / 2.0, (hi + lo) / 2.0)?;
        let sigma = log_sigma.exp()?;
        let pooled = y.reshape((b, n, d))?.mean(1)?;
        let ds = net.state2.forward(&net.state1.forward(&pooled)?.silu()?)?;
        let state = if c.residual { (last_state_action.narrow(1, 0, c.state_dim)? + ds)? } else { ds };
        Ok(Prediction { mu, log_sigma, sigma, state })
    }

    /// One pre-norm transformer block over `x [B, T, d]`. With `last_only`, queries (and the
    /// output) are the last step's `N` tokens only: `[B, N, d]`.
    fn block(&self, blk: &Block, x: &Tensor, last_only: bool) -> candle_core::Result<Tensor> {
        let c = &self.config;
        let (b, t, d) = x.dims3()?;
        let (nh, dh, n) = (c.heads, d / c.heads, c.tokens_per_step());
        let h = blk.norm1.forward(&x.reshape((b * t, d))?)?;
        let split = |y: Tensor, rows: usize, parts: usize| {
            y.reshape((b, rows, parts, nh, dh))?.permute((2, 0, 3, 1, 4))?.contiguous()
        };
        let (q, kv, tq) = if last_only {
            let hq = h.reshape((b, t, d))?.narrow(1, t - n, n)?.contiguous()?.reshape((b * n, d))?;
            let (wq, wkv) = (blk.qkv.rows(0, d)?, blk.qkv.rows(d, 2 * d)?);
            (split(wq.forward(&hq)?, n, 1)?.squeeze(0)?, split(wkv.forward(&h)?, t, 2)?, n)
        } else {
            let qkv = split(blk.qkv.forward(&h)?, t, 3)?;
            (qkv.get(0)?, qkv.narrow(0, 1, 2)?, t)
        };
        let (k, v) = (kv.get(0)?, kv.get(1)?);
        // q, k, v: [B, heads, T(q), dh].
        let mut att = (q.matmul(&k.t()?)? * (1.0 / (dh as f64).sqrt()))?;
        if !last_only {
            att = att.broadcast_add(&self.mask)?;
        }
        let att = candle_nn::ops::softmax(&att, D::Minus1)?;
        let y = att.matmul(&v)?.transpose(1, 2)?.contiguous()?.reshape((b * tq, d))?;
        let y = blk.out.forward(&y)?.reshape((b, tq, d))?;
        let x = if last_only { x.narrow(1, t - n, n)? } else { x.clone() };
        let x = (x + y)?;
        let h = blk.norm2.forward(&x.reshape((b * tq, d))?)?;
        let h = blk.fc2.forward(&blk.fc1.forward(&h)?.silu()?)?;
        x + h.reshape((b, tq, d))?
    }
}

/// Checks each `(what, tensor, expected dims)`; the first mismatch is the error, naming `what`.
fn check_shapes(checks: &[(&str, &Tensor, Vec<usize>)]) -> Result<(), ModelError> {
    for (what, t, want) in checks {
        if t.dims() != want.as_slice() {
            return Err(ModelError::ShapeMismatch {
                what: (*what).into(),
                expected: want.clone(),
                found: t.dims().to_vec(),
            });
        }
    }
    Ok(())
}

/// For each token-layout position, its index in the `[V, C, h, w]` map.
fn patch_index(c: &WorldModelConfig) -> Vec<u32> {
    let (p, h, w) = (c.patch, c.latent_height, c.latent_width);
    let mut idx = Vec::with_capacity(c.latent_len());
    for v in 0..c.views {
        for i in 0..h / p {
            for j in 0..w / p {
                for ch in 0..c.channels {
                    for di in 0..p {
                        for dj in 0..p {
                            idx.push((((v * c.channels + ch) * h + i * p + di) * w + j * p + dj) as u32);
                        }
                    }
                }
            }
        }
    }
    idx
}

#[cfg(test)]
mod tests {
    use super::*;

    fn tiny() -> WorldModelConfig {
        WorldModelConfig {
            views: 2,
            channels: 2,
            latent_height: 4,
            latent_width: 6,
            state_dim: 3,
            action_dim: 2,
            history: 3,
            patch: 2,
            d_model: 16,
            heads: 2,
            blocks: 2,
            mlp_ratio: 2,
            ..Default::default()
        }
    }

    #[test]
    fn state_and_action_are_standardised_by_the_training_statistics() {
        let raw = WorldModel::new(tiny(), 0, &Device::Cpu).unwrap();
        let mut out = Vec::new();
        raw.state_action_into(&[200.0, 400.0, 1.0], &[3.0, -3.0], &mut out);
        assert_eq!(out, vec![200.0, 400.0, 1.0, 3.0, -3.0], "no statistics: unchanged");
        let c = WorldModelConfig {
            state_mean: vec![100.0, 300.0, 0.0],
            state_std: vec![50.0, 25.0, 2.0],
            action_mean: vec![1.0, -1.0],
            action_std: vec![2.0, 4.0],
            ..tiny()
        };
        let m = WorldModel::new(c, 0, &Device::Cpu).unwrap();
        out.clear();
        m.state_action_into(&[200.0, 400.0, 1.0], &[3.0, -3.0], &mut out);
        assert_eq!(out, vec![2.0, 4.0, 0.5, 1.0, -0.5]);
        out.clear();
        m.state_into(&[150.0, 275.0, -2.0], &mut out);
        m.action_into(&[-1.0, 7.0], &mut out);
        assert_eq!(out, vec![1.0, -1.0, -1.0, -1.0, 2.0]);
    }

    #[test]
    fn patch_layout_round_trips_and_matches_the_device_form() {
        let c = tiny();
        let m = WorldModel::new(c.clone(), 1, &Device::Cpu).unwrap();
        let map: Vec<f32> = (0..c.latent_len()).map(|i| i as f32).collect();
        let mut tok = Vec::new();
        m.patchify_into(&map, &mut tok);
        // Token 0 = view 0, patch (0, 0): channel 0 rows 0..2, cols 0..2 = 0, 1, 6, 7.
        assert_eq!(&tok[..4], &[0.0, 1.0, 6.0, 7.0]);
        assert_eq!(m.unpatchify(&tok), map);
        let t = Tensor::from_vec(tok, (1, c.tokens_per_step(), c.token_features()), &Device::Cpu).unwrap();
        let back = m.tokens_to_maps(&t).unwrap().flatten_all().unwrap().to_vec1::<f32>().unwrap();
        assert_eq!(back, map);
    }

    #[test]
    fn last_block_pruning_equals_the_full_block() {
        // The pruned last block must give what a full block gives on the last step's tokens.
        let c = tiny();
        let m = WorldModel::new(c.clone(), 3, &Device::Cpu).unwrap();
        let (t, d, n) = (c.tokens(), c.d_model, c.tokens_per_step());
        let vals: Vec<f32> = (0..2 * t * d).map(|i| ((i * 37 % 101) as f32 / 50.0) - 1.0).collect();
        let x = Tensor::from_vec(vals, (2, t, d), &Device::Cpu).unwrap();
        let blk = &m.net.blocks[0];
        let full = m.block(blk, &x, false).unwrap().narrow(1, t - n, n).unwrap();
        let pruned = m.block(blk, &x, true).unwrap();
        let diff = (full - pruned).unwrap().abs().unwrap().max_all().unwrap().to_scalar::<f32>().unwrap();
        assert!(diff < 1e-5, "{diff}");
    }

    #[test]
    fn attention_is_causal_in_time() {
        // Changing the last step's input must not change what step 0's tokens see; checked on
        // the first (full) block's output for step 0.
        let c = tiny();
        let m = WorldModel::new(c.clone(), 4, &Device::Cpu).unwrap();
        let (t, d, n) = (c.tokens(), c.d_model, c.tokens_per_step());
        let a: Vec<f32> = (0..t * d).map(|i| (i % 7) as f32 / 7.0).collect();
        let mut bvals = a.clone();
        for v in &mut bvals[(t - n) * d..] {
            *v += 1.0;
        }
        let run = |v: Vec<f32>| {
            let x = Tensor::from_vec(v, (1, t, d), &Device::Cpu).unwrap();
            m.block(&m.net.blocks[0], &x, false).unwrap().narrow(1, 0, n).unwrap().flatten_all().unwrap()
        };
        let diff = (run(a) - run(bvals)).unwrap().abs().unwrap().max_all().unwrap().to_scalar::<f32>().unwrap();
        assert_eq!(diff, 0.0);
    }

    #[test]
    fn forward_shapes_and_bounded_sigma() {
        let c = tiny();
        let m = WorldModel::new(c.clone(), 5, &Device::Cpu).unwrap();
        let (h, n, f) = (c.history, c.tokens_per_step(), c.token_features());
        let tokens = Tensor::ones((3, h, n, f), candle_core::DType::F32, &Device::Cpu).unwrap();
        let sa = Tensor::zeros((3, h, 5), candle_core::DType::F32, &Device::Cpu).unwrap();
        let p = m.forward(&tokens, &sa).unwrap();
        assert_eq!(p.mu.dims(), &[3, n, f]);
        assert_eq!(p.state.dims(), &[3, 3]);
        let s = p.sigma.flatten_all().unwrap().to_vec1::<f32>().unwrap();
        assert!(s.iter().all(|&s| s >= c.log_sigma_min.exp() && s <= c.log_sigma_max.exp()));
        let bad = Tensor::zeros((3, h, 4), candle_core::DType::F32, &Device::Cpu).unwrap();
        assert!(matches!(m.forward(&tokens, &bad), Err(ModelError::ShapeMismatch { .. })));
    }
}
