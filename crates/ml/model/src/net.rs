//! The world model's network for K members at once: every weight carries a leading member
//! dimension, so K independently trained members run as one batched matmul per layer. A single
//! model is K = 1 (and trains as such); an ensemble stacks its members' weights.
//!
//! Layout. Each view's `[C, h, w]` latent map is cut into `p x p` patches; patch `(i, j)` of view
//! `v` is token `v (h/p)(w/p) + i (w/p) + j`, and its `C p p` features are ordered
//! `(c, di, dj)`. A step is `N = V (h/p)(w/p)` tokens; the model sees `H N` tokens, step-major.
//! Every token of step `i` gets `Linear(patch) + Linear([state_i, action_i]) + pos_space[n] +
//! pos_time[i]`. Attention is causal in time: a token of step `i` sees every token of steps
//! `<= i`. With `step_local_blocks` (`L`) above 0 the first `L` blocks are step-local instead: a
//! token sees only its own step's `N` tokens, and `pos_time[i]` is added after them, so those
//! blocks run once per step, inside [`Net::embed_steps`], and a window's cached step
//! embeddings already hold their output. The last block computes queries for the last step's
//! tokens only (the heads read nothing else, so this equals the full computation at a fraction
//! of the cost). Heads on the last step's tokens give `mu` and `log_sigma = lo + (hi - lo)
//! (tanh(raw) + 1) / 2` per latent element, and the mean-pooled last-step tokens (the model's
//! last hidden features) give the next state.
//!
//! Training uses only ops with a backward pass (`softmax` rather than `softmax_last_dim`, a
//! LayerNorm written from `mean`/`sqr`, `silu`); a network whose weights are fixed (loaded for
//! scoring) runs SiLU and the attention softmax as the fused ops of [`crate::fused`], which have
//! none. Every `Linear` runs on `[K, rows, in]`.

use candle_core::{D, Device, Tensor};

use crate::config::{ParamSpec, WorldModelConfig};
use crate::error::ModelError;
use crate::fused;

/// LayerNorm epsilon.
const NORM_EPS: f64 = 1e-5;

#[derive(Debug, Clone)]
struct Linear {
    /// `[K, out, in]`, as stored.
    w: Tensor,
    /// `[K, 1, out]`.
    b: Tensor,
    /// `w` transposed into a contiguous `[K, in, out]`, for weights that do not change (not a
    /// training variable): gemm then reads it in place instead of repacking `w` at every call,
    /// which for the few rows of a scoring step costs about as much as the product (see the
    /// README's world-model bench).
    wt: Option<Tensor>,
}

impl Linear {
    /// From each member's `[out, in]` weight and `[out]` bias.
    fn stack(w: &[Tensor], b: &[Tensor], fixed: bool) -> candle_core::Result<Self> {
        let w = stack(w)?;
        let b = stack(b)?.unsqueeze(1)?;
        let wt = if fixed { Some(w.transpose(1, 2)?.contiguous()?) } else { None };
        Ok(Self { w, b, wt })
    }

    /// Rows `[from, from + len)` of the output only (a slice of the layer).
    fn rows(&self, from: usize, len: usize) -> candle_core::Result<Self> {
        Ok(Self {
            w: self.w.narrow(1, from, len)?,
            b: self.b.narrow(2, from, len)?,
            wt: self.wt.as_ref().map(|wt| wt.narrow(2, from, len)).transpose()?,
        })
    }

    /// `x [K, rows, in] -> [K, rows, out]`.
    fn forward(&self, x: &Tensor) -> candle_core::Result<Tensor> {
        match &self.wt {
            Some(wt) => x.matmul(wt)?.broadcast_add(&self.b),
            None => x.matmul(&self.w.transpose(1, 2)?)?.broadcast_add(&self.b),
        }
    }
}

#[derive(Debug, Clone)]
struct Norm {
    /// `[K, 1, d]`.
    w: Tensor,
    /// `[K, 1, d]`.
    b: Tensor,
}

impl Norm {
    fn stack(w: &[Tensor], b: &[Tensor]) -> candle_core::Result<Self> {
        Ok(Self { w: stack(w)?.unsqueeze(1)?, b: stack(b)?.unsqueeze(1)? })
    }

    /// LayerNorm over the last dim of `x [K, rows, d]`, built from ops that all have a backward.
    fn forward(&self, x: &Tensor) -> candle_core::Result<Tensor> {
        let mean = x.mean_keepdim(D::Minus1)?;
        let xc = x.broadcast_sub(&mean)?;
        let var = xc.sqr()?.mean_keepdim(D::Minus1)?;
        xc.broadcast_div(&(var + NORM_EPS)?.sqrt()?)?.broadcast_mul(&self.w)?.broadcast_add(&self.b)
    }
}

/// The members' tensors stacked on a new leading dimension (one member: a view, no copy).
fn stack(ts: &[Tensor]) -> candle_core::Result<Tensor> {
    match ts {
        [one] => one.unsqueeze(0),
        _ => Tensor::stack(ts, 0),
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

/// What the K members predict for the step after each of B windows.
#[derive(Debug, Clone)]
pub struct MemberPredictions {
    /// Mean of the next latent map, token layout `[K, B, N, C p p]`.
    pub mu: Tensor,
    /// Bounded log standard deviation, `[K, B, N, C p p]`.
    pub log_sigma: Tensor,
    /// Standard deviation `exp(log_sigma)`, `[K, B, N, C p p]`.
    pub sigma: Tensor,
    /// Next proprioceptive state, `[K, B, P]`, standardised.
    pub state: Tensor,
    /// The last hidden features: the normalised last-step tokens, mean-pooled, `[K, B, d]`
    /// (what the state head reads; the feature-density score models them).
    pub features: Tensor,
}

/// The heads' outputs before the sigma bound ([`Net::heads`]).
#[derive(Debug, Clone)]
pub(crate) struct Heads {
    /// As [`MemberPredictions::mu`].
    pub mu: Tensor,
    /// The sigma head's logits `raw`, `[K, B, N, C p p]`.
    pub sigma_logits: Tensor,
    /// As [`MemberPredictions::state`].
    pub state: Tensor,
    /// As [`MemberPredictions::features`].
    pub features: Tensor,
}

/// The network of K members of one config.
#[derive(Debug, Clone)]
pub(crate) struct Net {
    config: WorldModelConfig,
    members: usize,
    patch: Linear,
    state_action: Linear,
    /// `[K, N, d]`.
    pos_space: Tensor,
    /// `[K, H, d]`.
    pos_time: Tensor,
    blocks: Vec<Block>,
    head_norm: Norm,
    mu1: Linear,
    mu2: Linear,
    sigma1: Linear,
    sigma2: Linear,
    state1: Linear,
    state2: Linear,
    /// The randomized prior (fc1, fc2, scale), if the config has one.
    prior: Option<(Linear, Linear, f64)>,
    /// `[T, T]`: 0 where the key's step is at most the query's, -inf elsewhere.
    mask: Tensor,
    /// With fixed weights (no training variables): the fused scoring ops of [`crate::fused`]
    /// for SiLU and the attention softmax of the blocks across time (`[T, T]`, masked), of the
    /// last block (`[N, T]`, unmasked) and of the step-local blocks (`[N, N]`, unmasked).
    fused: Option<(fused::Softmax, fused::Softmax, fused::Softmax)>,
    /// The sigma head reads its input through a stop-gradient (the "faithful" split of
    /// [`crate::VarianceLoss::Faithful`]); no effect on values.
    sigma_stop_gradient: bool,
}

impl Net {
    /// The network of the members whose weights are `members[k]`, each in
    /// [`WorldModelConfig::param_specs`] order (already checked against the specs).
    pub(crate) fn new(
        config: &WorldModelConfig,
        specs: &[ParamSpec],
        members: &[&[Tensor]],
        device: &Device,
    ) -> Result<Self, ModelError> {
        let k = members.len();
        if k == 0 {
            return Err(ModelError::ShapeMismatch {
                what: "ensemble members".into(),
                expected: vec![1],
                found: vec![0],
            });
        }
        let fixed = members.iter().all(|m| m.iter().all(|t| !t.is_variable()));
        let get = |name: &str| -> Vec<Tensor> {
            let i = specs.iter().position(|s| s.name == name).expect("a name from param_specs");
            members.iter().map(|m| m[i].clone()).collect()
        };
        let lin = |name: &str| Linear::stack(&get(&format!("{name}.weight")), &get(&format!("{name}.bias")), fixed);
        let norm = |name: &str| Norm::stack(&get(&format!("{name}.weight")), &get(&format!("{name}.bias")));
        let c = config;
        let n = c.tokens_per_step();
        let t = c.tokens();
        let mask: Vec<f32> =
            (0..t * t).map(|q| if (q % t) / n <= (q / t) / n { 0.0 } else { f32::NEG_INFINITY }).collect();
        Ok(Self {
            config: c.clone(),
            members: k,
            patch: lin("embed.patch")?,
            state_action: lin("embed.state_action")?,
            pos_space: stack(&get("embed.pos_space"))?,
            pos_time: stack(&get("embed.pos_time"))?,
            blocks: (0..c.blocks)
                .map(|b| {
                    Ok(Block {
                        norm1: norm(&format!("blocks.{b}.norm1"))?,
                        qkv: lin(&format!("blocks.{b}.attn.qkv"))?,
                        out: lin(&format!("blocks.{b}.attn.out"))?,
                        norm2: norm(&format!("blocks.{b}.norm2"))?,
                        fc1: lin(&format!("blocks.{b}.mlp.fc1"))?,
                        fc2: lin(&format!("blocks.{b}.mlp.fc2"))?,
                    })
                })
                .collect::<candle_core::Result<Vec<_>>>()?,
            head_norm: norm("head.norm")?,
            mu1: lin("head.mu.fc1")?,
            mu2: lin("head.mu.fc2")?,
            sigma1: lin("head.sigma.fc1")?,
            sigma2: lin("head.sigma.fc2")?,
            state1: lin("head.state.fc1")?,
            state2: lin("head.state.fc2")?,
            prior: if c.prior_scale != 0.0 {
                Some((lin("prior.fc1")?, lin("prior.fc2")?, f64::from(c.prior_scale)))
            } else {
                None
            },
            fused: fixed.then(|| {
                let scale = 1.0 / ((c.d_model / c.heads) as f32).sqrt();
                (
                    fused::Softmax::new(scale, t, t, Some(&mask)),
                    fused::Softmax::new(scale, n, t, None),
                    fused::Softmax::new(scale, n, n, None),
                )
            }),
            mask: Tensor::from_vec(mask, (t, t), device)?,
            sigma_stop_gradient: false,
        })
    }

    /// Members K.
    pub(crate) fn members(&self) -> usize {
        self.members
    }

    /// Routes the sigma head's input through a stop-gradient (or not).
    pub(crate) fn set_sigma_stop_gradient(&mut self, on: bool) {
        self.sigma_stop_gradient = on;
    }

    /// The part of the input that depends on one step alone, `Linear(patch) + Linear([state,
    /// action])` for each token and member (and, with step-local blocks, `+ pos_space` through
    /// those blocks): `tokens [R, N, C p p]` and `state_action [R, P + A]` of R steps (the same
    /// for every member) give `[K, R, N, d]`.
    pub(crate) fn embed_steps(&self, tokens: &Tensor, state_action: &Tensor) -> Result<Tensor, ModelError> {
        let c = &self.config;
        let (n, f, d, k) = (c.tokens_per_step(), c.token_features(), c.d_model, self.members);
        let sa_dim = c.state_dim + c.action_dim;
        let r = tokens.dim(0)?;
        check_shapes(&[
            ("step tokens [R, N, C p p]", tokens, vec![r, n, f]),
            ("step state-action [R, P + A]", state_action, vec![r, sa_dim]),
        ])?;
        // A broadcast input: gemm reads the same rows for every member, nothing is copied.
        let x = self.patch.forward(&tokens.reshape((1, r * n, f))?.broadcast_as((k, r * n, f))?)?;
        let sa = self.state_action.forward(&state_action.unsqueeze(0)?.broadcast_as((k, r, sa_dim))?)?;
        let mut x = x.reshape((k, r, n, d))?.broadcast_add(&sa.reshape((k, r, 1, d))?)?;
        if c.step_local_blocks > 0 {
            x = x.broadcast_add(&self.pos_space.reshape((k, 1, n, d))?)?;
            for blk in &self.blocks[..c.step_local_blocks] {
                x = self.block(blk, &x, Attention::StepLocal)?;
            }
        }
        Ok(x)
    }

    /// Predicts the step after B windows given as step embeddings `embedded [K, B, H, N, d]`
    /// ([`Self::embed_steps`]), and each window's last step as tokens `[B, N, C p p]` and
    /// state-action `[B, P + A]` (the residual heads add to them; the same for every member).
    pub(crate) fn forward_embedded(
        &self,
        embedded: &Tensor,
        last_tokens: &Tensor,
        last_state_action: &Tensor,
    ) -> Result<MemberPredictions, ModelError> {
        let h = self.heads(embedded, last_tokens, last_state_action)?;
        let (lo, hi) = self.log_sigma_range();
        let log_sigma = h.sigma_logits.tanh()?.affine((hi - lo) / 2.0, (hi + lo) / 2.0)?;
        let sigma = log_sigma.exp()?;
        Ok(MemberPredictions { mu: h.mu, log_sigma, sigma, state: h.state, features: h.features })
    }

    /// The log-sigma bounds `(lo, hi)`: `log_sigma = lo + (hi - lo) (tanh(raw) + 1) / 2`.
    pub(crate) fn log_sigma_range(&self) -> (f64, f64) {
        (f64::from(self.config.log_sigma_min), f64::from(self.config.log_sigma_max))
    }

    /// [`Self::forward_embedded`] up to the sigma head's logits (before the bound), for scoring,
    /// which bounds them in its own pass over the elements ([`crate::score`]).
    pub(crate) fn heads(
        &self,
        embedded: &Tensor,
        last_tokens: &Tensor,
        last_state_action: &Tensor,
    ) -> Result<Heads, ModelError> {
        let c = &self.config;
        let (hist, n, f, d, k) = (c.history, c.tokens_per_step(), c.token_features(), c.d_model, self.members);
        let sa_dim = c.state_dim + c.action_dim;
        let b = embedded.dim(1)?;
        check_shapes(&[
            ("window embeddings [K, B, H, N, d]", embedded, vec![k, b, hist, n, d]),
            ("last step tokens [B, N, C p p]", last_tokens, vec![b, n, f]),
            ("last step state-action [B, P + A]", last_state_action, vec![b, sa_dim]),
        ])?;
        // pos_space is in the embeddings already after step-local blocks.
        let mut x = if c.step_local_blocks == 0 {
            embedded.broadcast_add(&self.pos_space.reshape((k, 1, 1, n, d))?)?
        } else {
            embedded.clone()
        };
        x = x.broadcast_add(&self.pos_time.reshape((k, 1, hist, 1, d))?)?.reshape((k, b, hist * n, d))?;
        let last = self.blocks.len() - 1;
        for (i, blk) in self.blocks.iter().enumerate().skip(c.step_local_blocks) {
            x = self.block(blk, &x, if i == last { Attention::LastStep } else { Attention::Causal })?;
        }
        // x: [K, B, N, d], the last step's tokens.
        let y = self.head_norm.forward(&x.reshape((k, b * n, d))?)?;
        let delta = self.mu2.forward(&self.silu(&self.mu1.forward(&y)?)?)?.reshape((k, b, n, f))?;
        let mut mu = if c.residual { delta.broadcast_add(&last_tokens.unsqueeze(0)?)? } else { delta };
        if let Some((fc1, fc2, scale)) = &self.prior {
            let x = last_tokens.reshape((1, b * n, f))?.broadcast_as((k, b * n, f))?;
            let p = fc2.forward(&fc1.forward(&x)?.relu()?)?.reshape((k, b, n, f))?;
            mu = (mu + p.affine(*scale, 0.0)?)?;
        }
        let y_sigma = if self.sigma_stop_gradient { y.detach() } else { y.clone() };
        let sigma_logits = self.sigma2.forward(&self.silu(&self.sigma1.forward(&y_sigma)?)?)?.reshape((k, b, n, f))?;
        let features = y.reshape((k, b, n, d))?.mean(2)?;
        let ds = self.state2.forward(&self.silu(&self.state1.forward(&features)?)?)?;
        let state = if c.residual {
            ds.broadcast_add(&last_state_action.narrow(1, 0, c.state_dim)?.unsqueeze(0)?)?
        } else {
            ds
        };
        Ok(Heads { mu, sigma_logits, state, features })
    }

    /// SiLU: fused with fixed weights, candle's op (which has a backward pass) in training.
    fn silu(&self, x: &Tensor) -> candle_core::Result<Tensor> {
        if self.fused.is_some() { fused::silu(x) } else { x.silu() }
    }

    /// One pre-norm transformer block over `x [K, B, T, d]`. With [`Attention::LastStep`],
    /// queries (and the output) are the last step's `N` tokens only: `[K, B, N, d]`; with
    /// [`Attention::StepLocal`], `x` is `[K, R, N, d]`, R steps each on its own.
    fn block(&self, blk: &Block, x: &Tensor, attention: Attention) -> candle_core::Result<Tensor> {
        let last_only = attention == Attention::LastStep;
        let c = &self.config;
        let (k, b, t, d) = x.dims4()?;
        let (nh, dh, n) = (c.heads, d / c.heads, c.tokens_per_step());
        let h = blk.norm1.forward(&x.reshape((k, b * t, d))?)?;
        // [K, B rows, parts d] -> [parts, K B, heads, rows, dh].
        let split = |y: Tensor, rows: usize, parts: usize| {
            y.reshape((k * b, rows, parts, nh, dh))?.permute((2, 0, 3, 1, 4))?.contiguous()
        };
        let (q, kv, tq) = if last_only {
            let hq = h.reshape((k, b, t, d))?.narrow(2, t - n, n)?.contiguous()?.reshape((k, b * n, d))?;
            let (wq, wkv) = (blk.qkv.rows(0, d)?, blk.qkv.rows(d, 2 * d)?);
            (split(wq.forward(&hq)?, n, 1)?.squeeze(0)?, split(wkv.forward(&h)?, t, 2)?, n)
        } else {
            let qkv = split(blk.qkv.forward(&h)?, t, 3)?;
            (qkv.get(0)?, qkv.narrow(0, 1, 2)?, t)
        };
        let (kk, v) = (kv.get(0)?, kv.get(1)?);
        // q, k, v: [K B, heads, T(q), dh].
        let logits = q.matmul(&kk.t()?)?;
        let att = match &self.fused {
            Some((all, last, local)) => logits.apply_op1_no_bwd(match attention {
                Attention::Causal => all,
                Attention::LastStep => last,
                Attention::StepLocal => local,
            })?,
            None => {
                let mut att = (logits * (1.0 / (dh as f64).sqrt()))?;
                if attention == Attention::Causal {
                    att = att.broadcast_add(&self.mask)?;
                }
                candle_nn::ops::softmax(&att, D::Minus1)?
            }
        };
        let y = att.matmul(&v)?.transpose(1, 2)?.contiguous()?.reshape((k, b * tq, d))?;
        let y = blk.out.forward(&y)?.reshape((k, b, tq, d))?;
        let x = if last_only { x.narrow(2, t - n, n)? } else { x.clone() };
        let x = (x + y)?;
        let h = blk.norm2.forward(&x.reshape((k, b * tq, d))?)?;
        let h = blk.fc2.forward(&self.silu(&blk.fc1.forward(&h)?)?)?;
        x + h.reshape((k, b, tq, d))?
    }
}

/// What a block's tokens attend to (the network's and the scoring engine's blocks alike).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum Attention {
    /// Every token of the window, each to the steps up to its own.
    Causal,
    /// Only the last step's tokens are queries, over the whole window (the last block).
    LastStep,
    /// Each step's tokens among themselves (a step-local block).
    StepLocal,
}

/// Checks a window of inputs against the configuration (`tokens [B, H, N, C p p]`,
/// `state_action [B, H, P + A]`) and returns B.
pub(crate) fn check_window(c: &WorldModelConfig, tokens: &Tensor, state_action: &Tensor) -> Result<usize, ModelError> {
    let b = tokens.dim(0)?;
    check_shapes(&[
        ("window tokens [B, H, N, C p p]", tokens, vec![b, c.history, c.tokens_per_step(), c.token_features()]),
        ("window state-action [B, H, P + A]", state_action, vec![b, c.history, c.state_dim + c.action_dim]),
    ])?;
    Ok(b)
}

/// Checks each `(what, tensor, expected dims)`; the first mismatch is the error, naming `what`.
pub(crate) fn check_shapes(checks: &[(&str, &Tensor, Vec<usize>)]) -> Result<(), ModelError> {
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

#[cfg(test)]
pub(crate) mod tests {
    use super::*;
    use crate::WorldModel;

    /// The tiny configuration the crate's unit tests share.
    pub(crate) fn tiny() -> WorldModelConfig {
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

    fn net_of(models: &[&WorldModel]) -> Net {
        let c = models[0].config();
        let ts: Vec<&[Tensor]> = models.iter().map(|m| m.tensors()).collect();
        Net::new(c, models[0].specs(), &ts, &Device::Cpu).unwrap()
    }

    fn max_diff(a: &Tensor, b: &Tensor) -> f32 {
        (a - b).unwrap().abs().unwrap().max_all().unwrap().to_scalar::<f32>().unwrap()
    }

    #[test]
    fn last_block_pruning_equals_the_full_block() {
        // The pruned last block must give what a full block gives on the last step's tokens.
        let c = tiny();
        let (a, b) = (
            WorldModel::new(c.clone(), 3, &Device::Cpu).unwrap(),
            WorldModel::new(c.clone(), 9, &Device::Cpu).unwrap(),
        );
        let net = net_of(&[&a, &b]);
        let (t, d, n) = (c.tokens(), c.d_model, c.tokens_per_step());
        let vals: Vec<f32> = (0..2 * 2 * t * d).map(|i| ((i * 37 % 101) as f32 / 50.0) - 1.0).collect();
        let x = Tensor::from_vec(vals, (2, 2, t, d), &Device::Cpu).unwrap();
        let blk = &net.blocks[0];
        let full = net.block(blk, &x, Attention::Causal).unwrap().narrow(2, t - n, n).unwrap();
        let pruned = net.block(blk, &x, Attention::LastStep).unwrap();
        let diff = max_diff(&full, &pruned);
        assert!(diff < 1e-5, "{diff}");
    }

    #[test]
    fn attention_is_causal_in_time() {
        // Changing the last step's input must not change what step 0's tokens see; checked on
        // the first (full) block's output for step 0.
        let c = tiny();
        let m = WorldModel::new(c.clone(), 4, &Device::Cpu).unwrap();
        let net = net_of(&[&m]);
        let (t, d, n) = (c.tokens(), c.d_model, c.tokens_per_step());
        let a: Vec<f32> = (0..t * d).map(|i| (i % 7) as f32 / 7.0).collect();
        let mut bvals = a.clone();
        for v in &mut bvals[(t - n) * d..] {
            *v += 1.0;
        }
        let run = |v: Vec<f32>| {
            let x = Tensor::from_vec(v, (1, 1, t, d), &Device::Cpu).unwrap();
            net.block(&net.blocks[0], &x, Attention::Causal).unwrap().narrow(2, 0, n).unwrap().flatten_all().unwrap()
        };
        assert_eq!(max_diff(&run(a), &run(bvals)), 0.0);
    }

    #[test]
    fn stacked_members_equal_each_member_alone() {
        // One batched pass of three members gives, member by member, what each member's own
        // network gives: the stacking mixes nothing across members.
        let c = tiny();
        let ms: Vec<WorldModel> = (0..3).map(|s| WorldModel::new(c.clone(), 20 + s, &Device::Cpu).unwrap()).collect();
        let all = net_of(&ms.iter().collect::<Vec<_>>());
        let (h, n, f, sa) = (c.history, c.tokens_per_step(), c.token_features(), c.state_dim + c.action_dim);
        let b = 2;
        let tok: Vec<f32> = (0..b * h * n * f).map(|i| ((i * 13 % 29) as f32 / 14.0) - 1.0).collect();
        let sav: Vec<f32> = (0..b * h * sa).map(|i| ((i * 7 % 11) as f32 / 5.0) - 1.0).collect();
        let tokens = Tensor::from_vec(tok, (b * h, n, f), &Device::Cpu).unwrap();
        let state_action = Tensor::from_vec(sav, (b * h, sa), &Device::Cpu).unwrap();
        let last_t = tokens.reshape((b, h, n, f)).unwrap().narrow(1, h - 1, 1).unwrap().squeeze(1).unwrap();
        let last_sa = state_action.reshape((b, h, sa)).unwrap().narrow(1, h - 1, 1).unwrap().squeeze(1).unwrap();
        let run = |net: &Net| {
            let e = net.embed_steps(&tokens, &state_action).unwrap();
            let e = e.reshape((net.members(), b, h, n, c.d_model)).unwrap();
            net.forward_embedded(&e, &last_t, &last_sa).unwrap()
        };
        let joint = run(&all);
        for (i, m) in ms.iter().enumerate() {
            let one = run(&net_of(&[m]));
            for (what, x, y) in [
                ("mu", &joint.mu, &one.mu),
                ("sigma", &joint.sigma, &one.sigma),
                ("state", &joint.state, &one.state),
                ("features", &joint.features, &one.features),
            ] {
                let diff = max_diff(&x.get(i).unwrap(), &y.get(0).unwrap());
                assert!(diff < 1e-5, "member {i} {what}: {diff}");
            }
        }
        // And the members differ from each other (different weights).
        assert!(max_diff(&joint.mu.get(0).unwrap(), &joint.mu.get(1).unwrap()) > 1e-4);
    }
}
