//! The scoring engine: the world model's forward pass for weights that do not change, written
//! as one gemm call per layer and member and plain loops for the rest, on buffers a thread
//! keeps from one call to the next. It computes what [`crate::net::Net`] computes on the CPU
//! (the step embeddings and the heads that scoring reads: `mu`, the sigma logits and the last
//! hidden features), without candle's per-op dispatch, broadcast copies and allocations, which
//! were more than half of a scoring step (the README's world-model bench). Training never uses
//! it: it has no backward pass.
//!
//! Each member runs on its own weights, one after the other, so a member's weights stay in
//! cache while every window of the pass goes through them. Each `Linear` is `y = b + x W^T`
//! with `W^T` stored `[in, out]` and the bias written into `y` first (gemm accumulates into it).
//! LayerNorm, SiLU and attention are loops over contiguous rows, compiled for AVX-512, or AVX2 and
//! FMA, where the CPU has them ([`crate::fastmath::simd`]).
//!
//! Work: [`step_flops`] counts the floating-point operations of one robot-step (every
//! member's embedding of the new step and its forward pass over the window) from the layer
//! shapes, so a bench can print the rate it achieved.

use std::cell::RefCell;

use candle_core::Tensor;

use crate::bf16::PackedBf16;
use crate::config::{ParamSpec, WorldModelConfig};
use crate::error::ModelError;
use crate::fastmath::{self, lanes};
use crate::net::Attention;

/// LayerNorm epsilon (as [`crate::net`]'s).
const NORM_EPS: f32 = 1e-5;

/// A layer's weights as the engine reads them.
#[derive(Debug, Clone)]
struct Lin {
    /// `W^T`, `[in, out]` row-major.
    wt: Vec<f32>,
    /// `[out]`.
    b: Vec<f32>,
    inp: usize,
    out: usize,
    /// The weights in bf16 for [`crate::bf16`]'s products, when the engine runs in bf16 and the
    /// shape suits it.
    bf16: Option<PackedBf16>,
}

#[derive(Debug, Clone)]
struct Norm {
    w: Vec<f32>,
    b: Vec<f32>,
}

#[derive(Debug, Clone)]
struct Block {
    norm1: Norm,
    /// `[d, 3d]`: the query, key and value projections side by side (columns `[0, d)`,
    /// `[d, 2d)`, `[2d, 3d)`; head `h` is columns `h dh .. (h + 1) dh` of each).
    qkv: Lin,
    out: Lin,
    norm2: Norm,
    fc1: Lin,
    fc2: Lin,
}

/// One member's weights.
#[derive(Debug, Clone)]
struct Member {
    patch: Lin,
    state_action: Lin,
    /// `[N, d]`.
    pos_space: Vec<f32>,
    /// `[H, d]`.
    pos_time: Vec<f32>,
    blocks: Vec<Block>,
    head_norm: Norm,
    mu1: Lin,
    mu2: Lin,
    sigma1: Lin,
    sigma2: Lin,
    /// The randomized prior's two layers.
    prior: Option<(Lin, Lin)>,
}

/// The fixed-weight forward pass of K members of one config.
#[derive(Debug, Clone)]
pub(crate) struct Engine {
    members: Vec<Member>,
    hist: usize,
    /// Tokens per step N.
    n: usize,
    /// Features per token `C p p`.
    f: usize,
    d: usize,
    heads: usize,
    sa_dim: usize,
    residual: bool,
    /// Step-local blocks ([`WorldModelConfig::step_local_blocks`]): run in [`Self::embed`].
    local: usize,
}

/// Floating-point operations of one robot-step of `members` members of config `c`: the new
/// step's embedding and the forward pass over its window up to the heads scoring reads (two per
/// multiply-add, attention counted over every key, masked or not; the elementwise work not
/// counted), from the layer shapes.
pub(crate) fn step_flops(c: &WorldModelConfig, members: usize) -> u64 {
    let (n, d, f) = (c.tokens_per_step(), c.d_model, c.token_features());
    let (t, hidden, sa) = (c.history * n, c.mlp_ratio * d, c.state_dim + c.action_dim);
    let mut macs = n * f * d + sa * d;
    for i in 0..c.blocks {
        // Queries tq (keys t): a step-local block's run once, on the new step (N of N); the last
        // block's on the last step (N of T); the others' on the window (T of T).
        let (tq, t) = if i < c.step_local_blocks {
            (n, n)
        } else if i + 1 == c.blocks {
            (n, t)
        } else {
            (t, t)
        };
        // q for tq rows, k and v for t; logits and their product with v; out; the MLP.
        macs += tq * d * d + 2 * t * d * d + 2 * tq * t * d + tq * d * d + 2 * tq * d * hidden;
    }
    // mu and sigma heads (d -> d -> f), the prior (f -> hidden -> f).
    macs += 2 * (n * d * d + n * d * f);
    if c.prior_scale != 0.0 {
        macs += 2 * n * f * c.prior_hidden;
    }
    2 * macs as u64 * members as u64
}

/// Per-thread working memory, grown to the largest pass seen and reused.
#[derive(Debug, Default)]
struct Scratch {
    x: Vec<f32>,
    h: Vec<f32>,
    qkv: Vec<f32>,
    q: Vec<f32>,
    att: Vec<f32>,
    mlp: Vec<f32>,
    kt: Vec<f32>,
    last: Vec<f32>,
    logits: Vec<f32>,
}

thread_local! {
    static SCRATCH: RefCell<Scratch> = RefCell::new(Scratch::default());
    /// A bf16 product's input, rounded ([`crate::bf16`]).
    static BF16_INPUT: RefCell<Vec<u32>> = const { RefCell::new(Vec::new()) };
}

/// `buf` with at least `len` elements, its first `len` returned.
fn sized(buf: &mut Vec<f32>, len: usize) -> &mut [f32] {
    if buf.len() < len {
        buf.resize(len, 0.0);
    }
    &mut buf[..len]
}

impl Engine {
    /// The engine of the members whose weights are `members[k]`, each in
    /// [`WorldModelConfig::param_specs`] order (already checked against the specs).
    pub(crate) fn new(c: &WorldModelConfig, specs: &[ParamSpec], members: &[&[Tensor]]) -> Result<Self, ModelError> {
        let members = members
            .iter()
            .map(|tensors| {
                let get = |name: &str| -> Result<Vec<f32>, ModelError> {
                    let i = specs.iter().position(|s| s.name == name).expect("a name from param_specs");
                    Ok(tensors[i].flatten_all()?.to_vec1::<f32>()?)
                };
                let lin = |name: &str| -> Result<Lin, ModelError> {
                    let i = specs.iter().position(|s| s.name == format!("{name}.weight")).expect("a param_specs name");
                    let (out, inp) = (specs[i].shape[0], specs[i].shape[1]);
                    let w = get(&format!("{name}.weight"))?;
                    let mut wt = vec![0.0f32; inp * out];
                    for o in 0..out {
                        for j in 0..inp {
                            wt[j * out + o] = w[o * inp + j];
                        }
                    }
                    Ok(Lin { wt, b: get(&format!("{name}.bias"))?, inp, out, bf16: None })
                };
                let norm = |name: &str| -> Result<Norm, ModelError> {
                    Ok(Norm { w: get(&format!("{name}.weight"))?, b: get(&format!("{name}.bias"))? })
                };
                Ok(Member {
                    patch: lin("embed.patch")?,
                    state_action: lin("embed.state_action")?,
                    pos_space: get("embed.pos_space")?,
                    pos_time: get("embed.pos_time")?,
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
                        .collect::<Result<Vec<_>, ModelError>>()?,
                    head_norm: norm("head.norm")?,
                    mu1: lin("head.mu.fc1")?,
                    mu2: lin("head.mu.fc2")?,
                    sigma1: lin("head.sigma.fc1")?,
                    sigma2: lin("head.sigma.fc2")?,
                    // The prior's output scale folded into its second layer.
                    prior: if c.prior_scale != 0.0 {
                        let mut p2 = lin("prior.fc2")?;
                        for v in p2.wt.iter_mut().chain(p2.b.iter_mut()) {
                            *v *= c.prior_scale;
                        }
                        Some((lin("prior.fc1")?, p2))
                    } else {
                        None
                    },
                })
            })
            .collect::<Result<Vec<_>, ModelError>>()?;
        Ok(Self {
            members,
            hist: c.history,
            n: c.tokens_per_step(),
            f: c.token_features(),
            d: c.d_model,
            heads: c.heads,
            sa_dim: c.state_dim + c.action_dim,
            residual: c.residual,
            local: c.step_local_blocks,
        })
    }

    /// Members K.
    pub(crate) fn members(&self) -> usize {
        self.members.len()
    }

    /// This engine with every layer whose shape suits [`crate::bf16`] (inputs a multiple of
    /// 32, outputs of 16) multiplying in bf16 (`on`), or all in f32 again. The caller checks
    /// [`crate::bf16::available`].
    pub(crate) fn with_bf16(mut self, on: bool) -> Self {
        let pack = |l: &mut Lin| l.bf16 = if on { PackedBf16::new(&l.wt, l.inp, l.out) } else { None };
        for m in &mut self.members {
            pack(&mut m.patch);
            pack(&mut m.state_action);
            for b in &mut m.blocks {
                for l in [&mut b.qkv, &mut b.out, &mut b.fc1, &mut b.fc2] {
                    pack(l);
                }
            }
            for l in [&mut m.mu1, &mut m.mu2, &mut m.sigma1, &mut m.sigma2] {
                pack(l);
            }
            if let Some((p1, p2)) = &mut m.prior {
                pack(p1);
                pack(p2);
            }
        }
        self
    }

    /// Whether any layer multiplies in bf16 ([`Self::with_bf16`]).
    pub(crate) fn uses_bf16(&self) -> bool {
        self.members.iter().any(|m| m.patch.bf16.is_some() || m.mu2.bf16.is_some())
    }

    /// Every member's step embeddings of `rows` steps: `tokens [R, N, f]`, `state_action
    /// [R, P + A]` into `out [K, R, N, d]` (through the step-local blocks, if any, with
    /// `pos_space` added before them).
    pub(crate) fn embed(&self, tokens: &[f32], state_action: &[f32], rows: usize, out: &mut [f32]) {
        let (n, d) = (self.n, self.d);
        let per = rows * n * d;
        assert_eq!(tokens.len(), rows * n * self.f, "engine: step tokens");
        assert_eq!(state_action.len(), rows * self.sa_dim, "engine: step state-action");
        assert_eq!(out.len(), self.members() * per, "engine: embedding output");
        SCRATCH.with(|s| {
            let s = &mut *s.borrow_mut();
            for (m, out) in self.members.iter().zip(out.chunks_exact_mut(per)) {
                let sa = sized(&mut s.h, rows * d);
                linear(&m.state_action, state_action, rows, sa);
                linear(&m.patch, tokens, rows * n, out);
                fastmath::simd(
                    #[inline(always)]
                    || {
                        for (r, out) in out.chunks_exact_mut(n * d).enumerate() {
                            let sa = &sa[r * d..(r + 1) * d];
                            for (at, tok) in out.chunks_exact_mut(d).enumerate() {
                                let ps = &m.pos_space[at * d..(at + 1) * d];
                                for ((o, &v), &p) in tok.iter_mut().zip(sa).zip(ps) {
                                    *o += v + if self.local > 0 { p } else { 0.0 };
                                }
                            }
                        }
                    },
                );
                if self.local > 0 {
                    // Each step a window of its own N tokens.
                    sized(&mut s.x, per).copy_from_slice(out);
                    for blk in &m.blocks[..self.local] {
                        self.block(blk, s, rows, n, Attention::StepLocal);
                    }
                    out.copy_from_slice(&s.x[..per]);
                }
            }
        });
    }

    /// The heads scoring reads for `rows` windows: `steps`, the windows' step embeddings in
    /// order (`R H` of them, window by window, each every member's `[K, N, d]`, as
    /// [`Self::embed`] gives them), and each window's last step's tokens `last_tokens [R, N, f]`
    /// give `mu` and the sigma logits `[K, R, N, f]` and the last hidden features `[K, R, d]`.
    pub(crate) fn heads(
        &self,
        steps: &[&[f32]],
        last_tokens: &[f32],
        rows: usize,
        mu: &mut [f32],
        sigma_logits: &mut [f32],
        features: &mut [f32],
    ) {
        let (hist, n, f, d) = (self.hist, self.n, self.f, self.d);
        let t = hist * n;
        let k = self.members();
        assert_eq!(steps.len(), rows * hist, "engine: window steps");
        assert!(steps.iter().all(|e| e.len() == k * n * d), "engine: step embeddings");
        assert_eq!(last_tokens.len(), rows * n * f, "engine: last tokens");
        assert_eq!(mu.len(), k * rows * n * f, "engine: mu output");
        assert_eq!(sigma_logits.len(), k * rows * n * f, "engine: sigma output");
        assert_eq!(features.len(), k * rows * d, "engine: features output");
        SCRATCH.with(|s| {
            let s = &mut *s.borrow_mut();
            for (m, member) in self.members.iter().enumerate() {
                let nd = n * d;
                let x = sized(&mut s.x, rows * t * d);
                // x = embedding + pos_space[token] + pos_time[step].
                for (x, step) in x.chunks_exact_mut(nd).zip(steps) {
                    x.copy_from_slice(&step[m * nd..(m + 1) * nd]);
                }
                fastmath::simd(
                    #[inline(always)]
                    || {
                        for win in x.chunks_exact_mut(t * d) {
                            for (i, tok) in win.chunks_exact_mut(d).enumerate() {
                                let (step, at) = (i / n, i % n);
                                // pos_space is in the embedding already after step-local blocks.
                                let ps = &member.pos_space[at * d..(at + 1) * d];
                                let pt = &member.pos_time[step * d..(step + 1) * d];
                                for ((o, &a), &b) in tok.iter_mut().zip(ps).zip(pt) {
                                    *o = *o + if self.local == 0 { a } else { 0.0 } + b;
                                }
                            }
                        }
                    },
                );
                let last = member.blocks.len() - 1;
                for (i, blk) in member.blocks.iter().enumerate().skip(self.local) {
                    let attention = if i == last { Attention::LastStep } else { Attention::Causal };
                    self.block(blk, s, rows, t, attention);
                }
                // s.last: [R N, d], the last step's tokens after the last block.
                let y = sized(&mut s.h, rows * n * d);
                layer_norm(&member.head_norm, &s.last[..rows * n * d], y);
                // mu = last tokens (residual) + mu2(silu(mu1(y))) + scale prior(last tokens),
                // the biases written first and both products accumulated onto them (the prior's
                // second layer holds its scale, see `Engine::new`).
                let mu = &mut mu[m * rows * n * f..(m + 1) * rows * n * f];
                let prior_bias = member.prior.as_ref().map(|(_, p2)| &p2.b[..]);
                fastmath::simd(
                    #[inline(always)]
                    || {
                        for (row, tok) in mu.chunks_exact_mut(f).zip(last_tokens.chunks_exact(f)) {
                            row.copy_from_slice(&member.mu2.b);
                            if self.residual {
                                for (o, &v) in row.iter_mut().zip(tok) {
                                    *o += v;
                                }
                            }
                            if let Some(b) = prior_bias {
                                for (o, &v) in row.iter_mut().zip(b) {
                                    *o += v;
                                }
                            }
                        }
                    },
                );
                let hid = sized(&mut s.mlp, rows * n * member.mu1.out);
                linear(&member.mu1, y, rows * n, hid);
                silu(hid);
                accumulate(&member.mu2, hid, rows * n, mu);
                if let Some((p1, p2)) = &member.prior {
                    let ph = sized(&mut s.q, rows * n * p1.out);
                    linear(p1, last_tokens, rows * n, ph);
                    for v in ph.iter_mut() {
                        *v = v.max(0.0);
                    }
                    accumulate(p2, ph, rows * n, mu);
                }
                let hid = sized(&mut s.mlp, rows * n * member.sigma1.out);
                linear(&member.sigma1, y, rows * n, hid);
                silu(hid);
                linear(&member.sigma2, hid, rows * n, &mut sigma_logits[m * rows * n * f..(m + 1) * rows * n * f]);
                // The mean over the last step's N normalised tokens.
                for (r, out) in features[m * rows * d..(m + 1) * rows * d].chunks_exact_mut(d).enumerate() {
                    out.fill(0.0);
                    for tok in y[r * n * d..(r + 1) * n * d].chunks_exact(d) {
                        for (o, &v) in out.iter_mut().zip(tok) {
                            *o += v;
                        }
                    }
                    for o in out.iter_mut() {
                        *o /= n as f32;
                    }
                }
            }
        });
    }

    /// One pre-norm block over the residual stream `s.x [R T, d]` of R windows of `t` tokens
    /// (a step-local block: R steps, `t = N`). The last block computes queries for each
    /// window's last step only and leaves its output in `s.last [R N, d]`; other blocks update
    /// `s.x` in place.
    fn block(&self, blk: &Block, s: &mut Scratch, rows: usize, t: usize, attention: Attention) {
        let (n, d) = (self.n, self.d);
        let last_only = attention == Attention::LastStep;
        let (nh, dh) = (self.heads, d / self.heads);
        let tq = if last_only { n } else { t };
        let x = &s.x[..rows * t * d];
        let h = sized(&mut s.h, rows * t * d);
        layer_norm(&blk.norm1, x, h);
        // Keys of every token transposed, `kt [d, R T]` (a query's logits are then passes over
        // contiguous keys), values of every token `v [R T, d]`, and queries `q [R tq, d]` of
        // every token or of each window's last step only.
        let kt = sized(&mut s.kt, d * rows * t);
        linear_cols_t(&blk.qkv, d, d, h, rows * t, kt);
        let v = sized(&mut s.qkv, rows * t * d);
        linear_cols(&blk.qkv, 2 * d, d, h, rows * t, v, d, 0);
        let q = sized(&mut s.q, rows * tq * d);
        if last_only {
            let hq = sized(&mut s.last, rows * n * d);
            for r in 0..rows {
                hq[r * n * d..(r + 1) * n * d].copy_from_slice(&h[(r * t + t - n) * d..(r * t + t) * d]);
            }
            linear_cols(&blk.qkv, 0, d, hq, rows * n, q, d, 0);
        } else {
            linear_cols(&blk.qkv, 0, d, h, rows * t, q, d, 0);
        }
        let att = sized(&mut s.att, rows * tq * d);
        let p = sized(&mut s.logits, 4 * t);
        let scale = 1.0 / (dh as f32).sqrt();
        let (kt, v, q) = (&*kt, &*v, &*q);
        fastmath::simd(
            #[inline(always)]
            || {
                for r in 0..rows {
                    for hd in 0..nh {
                        // Head hd of window r: its keys are rows hd dh .. of kt from column
                        // r t; its values columns hd dh .. of v's rows r t ...
                        let kt = &kt[hd * dh * rows * t + r * t..];
                        let v = &v[r * t * d + hd * dh..];
                        for i in (0..tq).step_by(4) {
                            let queries = (tq - i).min(4);
                            // The keys query i sees: steps up to its own (all, for the last step
                            // and in a step-local block).
                            let mut keys = [0usize; 4];
                            for (qi, k) in keys.iter_mut().enumerate().take(queries) {
                                *k = if attention == Attention::Causal { ((i + qi) / n + 1) * n } else { t };
                            }
                            let at = (r * tq + i) * d + hd * dh;
                            let io = Attend4 {
                                q: &q[at..],
                                q_stride: d,
                                queries,
                                kt,
                                kt_stride: rows * t,
                                v,
                                v_stride: d,
                                keys,
                                scale,
                            };
                            let out = &mut att[at..];
                            match dh {
                                8 => io.run::<8>(p, t, out, d),
                                16 => io.run::<16>(p, t, out, d),
                                32 => io.run::<32>(p, t, out, d),
                                64 => io.run::<64>(p, t, out, d),
                                _ => io.run_any(dh, p, out, d),
                            }
                        }
                    }
                }
            },
        );
        // The residual stream of the queries' tokens, then + out(att), + mlp(norm2(.)).
        let res: &mut [f32] = if last_only {
            let last = sized(&mut s.last, rows * n * d);
            for r in 0..rows {
                last[r * n * d..(r + 1) * n * d].copy_from_slice(&s.x[(r * t + t - n) * d..(r * t + t) * d]);
            }
            last
        } else {
            &mut s.x[..rows * t * d]
        };
        let y = sized(&mut s.h, rows * tq * d);
        linear(&blk.out, att, rows * tq, y);
        add(res, y);
        layer_norm(&blk.norm2, res, y);
        let hid = sized(&mut s.mlp, rows * tq * blk.fc1.out);
        linear(&blk.fc1, y, rows * tq, hid);
        silu(hid);
        let y = sized(&mut s.h, rows * tq * d);
        linear(&blk.fc2, hid, rows * tq, y);
        add(res, y);
    }
}

/// Attention of up to 4 queries of one head at once: query `qi`'s row at `q[qi q_stride ..]
/// [..dh]`; key `j`'s element `c` at `kt[c kt_stride + j]`; value `j` at `v[j v_stride ..]
/// [..dh]`; query `qi` sees the first `keys[qi]` keys (non-decreasing); its output goes to
/// `out[qi out_stride ..][..dh]`.
#[derive(Debug)]
struct Attend4<'a> {
    q: &'a [f32],
    q_stride: usize,
    queries: usize,
    kt: &'a [f32],
    kt_stride: usize,
    v: &'a [f32],
    v_stride: usize,
    keys: [usize; 4],
    scale: f32,
}

impl Attend4<'_> {
    /// `out = softmax(scale q K^T) V` for heads of `DH` elements, with `p` as room for the
    /// logits (at least `4 t` elements, rows of `t`). Four queries share each load of a key and
    /// of a value, and their accumulators are independent (so the loops are bound by
    /// multiply-add throughput, not latency).
    // Indexed loops over fixed-size arrays: the form that keeps the accumulators in registers.
    #[allow(clippy::needless_range_loop)]
    #[inline(always)]
    fn run<const DH: usize>(&self, p: &mut [f32], t: usize, out: &mut [f32], out_stride: usize) {
        let kmax = self.keys[self.queries - 1];
        let mut q = [[0.0f32; DH]; 4];
        for (qi, row) in q.iter_mut().enumerate().take(self.queries) {
            for (o, &v) in row.iter_mut().zip(&self.q[qi * self.q_stride..][..DH]) {
                *o = v * self.scale;
            }
        }
        // Logits of 16 keys for the 4 queries at a time: 8 accumulators of 8 lanes.
        let mut j = 0;
        while j + 16 <= kmax {
            let mut acc = [[0.0f32; 16]; 4];
            for c in 0..DH {
                let k: &[f32; 16] = self.kt[c * self.kt_stride + j..][..16].try_into().expect("16 keys");
                for qi in 0..4 {
                    let qc = q[qi][c];
                    for l in 0..16 {
                        acc[qi][l] = qc.mul_add(k[l], acc[qi][l]);
                    }
                }
            }
            for (qi, acc) in acc.iter().enumerate() {
                p[qi * t + j..qi * t + j + 16].copy_from_slice(acc);
            }
            j += 16;
        }
        for jj in j..kmax {
            for qi in 0..4 {
                p[qi * t + jj] = (0..DH).map(|c| q[qi][c] * self.kt[c * self.kt_stride + jj]).sum();
            }
        }
        // Each query's softmax over its own keys; the keys it does not see weigh 0.
        for qi in 0..self.queries {
            let row = &mut p[qi * t..qi * t + kmax];
            let (seen, unseen) = row.split_at_mut(self.keys[qi]);
            softmax_in_place(seen);
            unseen.fill(0.0);
        }
        for qi in self.queries..4 {
            p[qi * t..qi * t + kmax].fill(0.0);
        }
        // The weighted values: one load of value j for the 4 queries.
        let mut acc = [[0.0f32; DH]; 4];
        for jj in 0..kmax {
            let vj: &[f32; DH] = self.v[jj * self.v_stride..][..DH].try_into().expect("a value row");
            for qi in 0..4 {
                let pj = p[qi * t + jj];
                for c in 0..DH {
                    acc[qi][c] = pj.mul_add(vj[c], acc[qi][c]);
                }
            }
        }
        for (qi, acc) in acc.iter().enumerate().take(self.queries) {
            out[qi * out_stride..qi * out_stride + DH].copy_from_slice(acc);
        }
    }

    /// [`Self::run`] for any head size, one query at a time.
    fn run_any(&self, dh: usize, p: &mut [f32], out: &mut [f32], out_stride: usize) {
        for qi in 0..self.queries {
            let (keys, q) = (self.keys[qi], &self.q[qi * self.q_stride..][..dh]);
            let p = &mut p[..keys];
            for (j, l) in p.iter_mut().enumerate() {
                *l = (0..dh).map(|c| q[c] * self.scale * self.kt[c * self.kt_stride + j]).sum();
            }
            softmax_in_place(p);
            let out = &mut out[qi * out_stride..qi * out_stride + dh];
            out.fill(0.0);
            for (j, &pj) in p.iter().enumerate() {
                for (o, &v) in out.iter_mut().zip(&self.v[j * self.v_stride..][..dh]) {
                    *o += pj * v;
                }
            }
        }
    }
}

/// Softmax of `x` in place, its max and sum in 16 interleaved lanes. The max is a comparison,
/// not `f32::max`, whose NaN rule kept it from vectorising (a scalar chain of compares per
/// element in the disassembly; the bench did not measure a gain from the change); the logits
/// are finite.
#[inline(always)]
fn softmax_in_place(x: &mut [f32]) {
    let mut top = [f32::NEG_INFINITY; 16];
    let chunks = x.chunks_exact(16);
    let rest = chunks.remainder();
    for c in chunks {
        for i in 0..16 {
            top[i] = if c[i] > top[i] { c[i] } else { top[i] };
        }
    }
    let mut m = f32::NEG_INFINITY;
    for &v in top.iter().chain(rest) {
        m = if v > m { v } else { m };
    }
    let mut sum = [0.0f32; 16];
    let mut chunks = x.chunks_exact_mut(16);
    for c in &mut chunks {
        for i in 0..16 {
            c[i] = fastmath::exp(c[i] - m);
            sum[i] += c[i];
        }
    }
    let mut total = sum.iter().sum::<f32>();
    for v in chunks.into_remainder() {
        *v = fastmath::exp(*v - m);
        total += *v;
    }
    let inv = 1.0 / total;
    for v in x.iter_mut() {
        *v *= inv;
    }
}

/// `sum (x - mean)^2` in 8 interleaved lanes.
#[inline(always)]
fn square_deviations(xs: &[f32], mean: f32) -> f32 {
    let mut acc = [0.0f32; 8];
    let chunks = xs.chunks_exact(8);
    let rest = chunks.remainder();
    for c in chunks {
        for i in 0..8 {
            acc[i] += (c[i] - mean) * (c[i] - mean);
        }
    }
    acc.iter().sum::<f32>() + rest.iter().map(|v| (v - mean) * (v - mean)).sum::<f32>()
}

/// Columns `[from, from + cols)` of the layer for `rows` rows, transposed: `yt[c rows + i] =
/// b[from + c] + (x W^T)[i, from + c]`.
fn linear_cols_t(l: &Lin, from: usize, cols: usize, x: &[f32], rows: usize, yt: &mut [f32]) {
    assert!(from + cols <= l.out && yt.len() >= cols * rows && x.len() >= rows * l.inp, "engine: layer buffers");
    for (c, col) in yt.chunks_exact_mut(rows).take(cols).enumerate() {
        col.fill(l.b[from + c]);
    }
    if rows == 0 {
        return;
    }
    gemm_cols(l, from, cols, x, rows, yt, (1, rows), 0);
}

/// `y [rows, out] += x [rows, in] W^T` (no bias).
fn accumulate(l: &Lin, x: &[f32], rows: usize, y: &mut [f32]) {
    gemm_into(l, 0, l.out, x, rows, y, l.out, 0);
}

/// `y [rows, out] = b + x [rows, in] W^T`.
fn linear(l: &Lin, x: &[f32], rows: usize, y: &mut [f32]) {
    linear_cols(l, 0, l.out, x, rows, y, l.out, 0);
}

/// Columns `[from, from + cols)` of the layer: `y[r, at + c] = b[from + c] + (x W^T)[r, from + c]`
/// for `y` rows of `y_stride` elements.
#[allow(clippy::too_many_arguments)]
fn linear_cols(l: &Lin, from: usize, cols: usize, x: &[f32], rows: usize, y: &mut [f32], y_stride: usize, at: usize) {
    assert!(from + cols <= l.out && at + cols <= y_stride, "engine: layer columns");
    for row in y.chunks_exact_mut(y_stride).take(rows) {
        row[at..at + cols].copy_from_slice(&l.b[from..from + cols]);
    }
    gemm_into(l, from, cols, x, rows, y, y_stride, at);
}

/// `y[r, at + c] += (x W^T)[r, from + c]` for columns `c` in `[0, cols)`, `y` rows of
/// `y_stride` elements.
#[allow(clippy::too_many_arguments)]
fn gemm_into(l: &Lin, from: usize, cols: usize, x: &[f32], rows: usize, y: &mut [f32], y_stride: usize, at: usize) {
    assert!(at + cols <= y_stride, "engine: layer columns");
    gemm_cols(l, from, cols, x, rows, y, (y_stride, 1), at);
}

/// `dst[at + r rs + c cs] += (x W^T)[r, from + c]` for rows `r < rows` and columns `c < cols`,
/// `(rs, cs)` the destination's row and column strides: the one gemm call of the engine's layers.
#[allow(clippy::too_many_arguments)]
fn gemm_cols(
    l: &Lin,
    from: usize,
    cols: usize,
    x: &[f32],
    rows: usize,
    dst: &mut [f32],
    (rs, cs): (usize, usize),
    at: usize,
) {
    assert!(from + cols <= l.out && x.len() >= rows * l.inp, "engine: layer input");
    if rows == 0 || cols == 0 {
        return;
    }
    assert!(at + (rows - 1) * rs + (cols - 1) * cs < dst.len(), "engine: layer output");
    if let Some(packed) = l.bf16.as_ref().filter(|p| cs == 1 && p.covers(from, cols)) {
        BF16_INPUT.with(|xb| packed.gemm(from, cols, x, rows, dst, rs, at, &mut xb.borrow_mut()));
        return;
    }
    // SAFETY: every destination element `at + r rs + c cs` is inside `dst` (asserted above);
    // lhs is `rows x inp` row-major inside `x`; rhs is `inp` rows of `l.out` elements from
    // column `from`, `cols` wide, inside `l.wt` (`inp * out` elements). `dst` is borrowed
    // mutably and the others shared, so they do not overlap.
    unsafe {
        gemm::gemm(
            rows,
            cols,
            l.inp,
            dst.as_mut_ptr().add(at),
            cs as isize,
            rs as isize,
            true,
            x.as_ptr(),
            1,
            l.inp as isize,
            l.wt.as_ptr().add(from),
            1,
            l.out as isize,
            1.0f32,
            1.0f32,
            false,
            false,
            false,
            gemm::Parallelism::None,
        );
    }
}

/// LayerNorm of every row of `x` (rows of `norm.w.len()`) into `y`.
fn layer_norm(norm: &Norm, x: &[f32], y: &mut [f32]) {
    let d = norm.w.len();
    fastmath::simd(
        #[inline(always)]
        || {
            for (xs, ys) in x.chunks_exact(d).zip(y.chunks_exact_mut(d)) {
                let mean = lanes(xs, 0.0, |a, b| a + b) / d as f32;
                let var = square_deviations(xs, mean) / d as f32;
                let inv = 1.0 / (var + NORM_EPS).sqrt();
                for (((o, &v), &w), &b) in ys.iter_mut().zip(xs).zip(&norm.w).zip(&norm.b) {
                    *o = (v - mean) * inv * w + b;
                }
            }
        },
    );
}

/// SiLU in place, as [`crate::fused`]'s.
fn silu(x: &mut [f32]) {
    fastmath::simd(
        #[inline(always)]
        || {
            for v in x.iter_mut() {
                *v /= 1.0 + fastmath::exp(-*v);
            }
        },
    );
}

/// `a += b`, elementwise (`b` repeated if shorter, as a broadcast over rows).
fn add(a: &mut [f32], b: &[f32]) {
    fastmath::simd(
        #[inline(always)]
        || {
            for chunk in a.chunks_mut(b.len()) {
                for (o, &v) in chunk.iter_mut().zip(b) {
                    *o += v;
                }
            }
        },
    );
}

#[cfg(test)]
mod tests {
    use candle_core::Device;

    use super::*;
    use crate::WorldModel;
    use crate::net::Net;
    use crate::net::tests::tiny;

    #[test]
    fn softmax_in_place_is_the_softmax() {
        for len in [1, 7, 16, 21, 64, 100] {
            let x: Vec<f32> = (0..len).map(|i| ((i * 37 % 11) as f32 - 5.0) * 0.9).collect();
            let top = x.iter().copied().fold(f32::NEG_INFINITY, f32::max);
            let total: f64 = x.iter().map(|&v| f64::from(v - top).exp()).sum();
            let mut got = x.clone();
            softmax_in_place(&mut got);
            for (g, &v) in got.iter().zip(&x) {
                let want = (f64::from(v - top).exp() / total) as f32;
                assert!((g - want).abs() < 1e-6, "length {len}: {g} vs {want}");
            }
        }
    }

    fn max_diff(a: &[f32], b: &[f32]) -> f32 {
        assert_eq!(a.len(), b.len());
        a.iter().zip(b).map(|(x, y)| (x - y).abs()).fold(0.0, f32::max)
    }

    /// Inputs of `b` windows for a config: tokens `[B H, N, f]`, state-action `[B H, P + A]`.
    fn inputs(c: &WorldModelConfig, b: usize) -> (Vec<f32>, Vec<f32>) {
        let (h, n, f, sa) = (c.history, c.tokens_per_step(), c.token_features(), c.state_dim + c.action_dim);
        let tok = (0..b * h * n * f).map(|i| ((i * 13 % 29) as f32 / 14.0) - 1.0).collect();
        let sav = (0..b * h * sa).map(|i| ((i * 7 % 11) as f32 / 5.0) - 1.0).collect();
        (tok, sav)
    }

    #[test]
    fn the_engine_computes_what_the_network_computes() {
        // Three members with the randomized prior and residual heads, two windows: the step
        // embeddings, mu, the sigma logits and the features agree with candle's forward pass.
        let mut c = tiny();
        c.prior_scale = 0.7;
        c.prior_hidden = 8;
        engine_agrees_with_the_network(&c);
    }

    #[test]
    fn with_step_local_blocks_too() {
        // One step-local block before the last (its output inside the step embeddings), and
        // one before a causal block and the last.
        for (blocks, local) in [(2, 1), (3, 1)] {
            let mut c = tiny();
            c.prior_scale = 0.7;
            c.prior_hidden = 8;
            c.blocks = blocks;
            c.step_local_blocks = local;
            engine_agrees_with_the_network(&c);
        }
    }

    fn engine_agrees_with_the_network(c: &WorldModelConfig) {
        let c = c.clone();
        let ms: Vec<WorldModel> = (0..3).map(|s| WorldModel::new(c.clone(), 40 + s, &Device::Cpu).unwrap()).collect();
        let ts: Vec<&[Tensor]> = ms.iter().map(|m| m.tensors()).collect();
        let net = Net::new(&c, ms[0].specs(), &ts, &Device::Cpu).unwrap();
        let engine = Engine::new(&c, ms[0].specs(), &ts).unwrap();
        let (k, h, n, f, d, sa) =
            (3, c.history, c.tokens_per_step(), c.token_features(), c.d_model, c.state_dim + c.action_dim);
        let b = 2;
        let (tok, sav) = inputs(&c, b);
        // Embeddings of the B H steps.
        let tokens = Tensor::from_vec(tok.clone(), (b * h, n, f), &Device::Cpu).unwrap();
        let state_action = Tensor::from_vec(sav.clone(), (b * h, sa), &Device::Cpu).unwrap();
        let want = net.embed_steps(&tokens, &state_action).unwrap();
        let mut got = vec![0.0f32; k * b * h * n * d];
        engine.embed(&tok, &sav, b * h, &mut got);
        let want_v = want.flatten_all().unwrap().to_vec1::<f32>().unwrap();
        assert!(max_diff(&got, &want_v) < 1e-5, "embeddings {}", max_diff(&got, &want_v));
        // The heads on those windows.
        let windows = want.reshape((k, b, h, n, d)).unwrap();
        let last_t = tokens.reshape((b, h, n, f)).unwrap().narrow(1, h - 1, 1).unwrap().squeeze(1).unwrap();
        let last_sa = state_action.reshape((b, h, sa)).unwrap().narrow(1, h - 1, 1).unwrap().squeeze(1).unwrap();
        let heads = net.heads(&windows, &last_t, &last_sa).unwrap();
        let last_v = last_t.flatten_all().unwrap().to_vec1::<f32>().unwrap();
        let (mut mu, mut logits, mut feats) =
            (vec![0.0f32; k * b * n * f], vec![0.0f32; k * b * n * f], vec![0.0f32; k * b * d]);
        // Each step's [K, N, d] out of the embeddings' [K, B H, N, d].
        let nd = n * d;
        let steps: Vec<Vec<f32>> =
            (0..b * h).map(|i| (0..k).flat_map(|m| want_v[(m * b * h + i) * nd..][..nd].to_vec()).collect()).collect();
        let step_refs: Vec<&[f32]> = steps.iter().map(|v| &v[..]).collect();
        engine.heads(&step_refs, &last_v, b, &mut mu, &mut logits, &mut feats);
        for (what, got, want) in [
            ("mu", &mu, &heads.mu),
            ("sigma logits", &logits, &heads.sigma_logits),
            ("features", &feats, &heads.features),
        ] {
            let want = want.flatten_all().unwrap().to_vec1::<f32>().unwrap();
            let diff = max_diff(got, &want);
            assert!(diff < 1e-4, "{what}: {diff}");
        }
        // The outputs moved off their initial zeros (the check is not vacuous).
        assert!(mu.iter().any(|&v| v.abs() > 1e-3) && feats.iter().any(|&v| v.abs() > 1e-3));
        // Windows do not mix: a pass of one window gives the first window's outputs.
        let (mut mu1, mut lg1, mut ft1) = (vec![0.0f32; k * n * f], vec![0.0f32; k * n * f], vec![0.0f32; k * d]);
        engine.heads(&step_refs[..h], &last_v[..n * f], 1, &mut mu1, &mut lg1, &mut ft1);
        for m in 0..k {
            assert!(max_diff(&mu1[m * n * f..(m + 1) * n * f], &mu[m * b * n * f..][..n * f]) < 1e-5);
            assert!(max_diff(&ft1[m * d..(m + 1) * d], &feats[m * b * d..][..d]) < 1e-5);
        }
    }

    #[test]
    fn the_flop_count_follows_the_layer_shapes() {
        // By hand for the tiny config (N 12 tokens, T 36, d 16, hidden 32, f 8, P + A 5, one
        // member, no prior), in multiply-adds: embed 12*8*16 + 5*16 = 1616; block 0 (36
        // queries): q 36*16*16 + k, v 2*36*16*16 + logits and values 2*36*36*16 + out 36*16*16
        // + mlp 2*36*16*32 = 9216 + 18432 + 41472 + 9216 + 36864 = 115200; block 1 (12
        // queries): 3072 + 18432 + 13824 + 3072 + 12288 = 50688; heads 2*(12*16*16 + 12*16*8)
        // = 9216. Total 176720, two flops each; a second member doubles it.
        let c = tiny();
        assert_eq!(step_flops(&c, 1), 353_440);
        assert_eq!(step_flops(&c, 2), 2 * 353_440);
        // Block 0 step-local: the new step's 12 queries over its 12 keys, 3072 + 6144 + 4608 +
        // 3072 + 12288 = 29184 in place of 115200: 90704 multiply-adds.
        let local = WorldModelConfig { step_local_blocks: 1, ..tiny() };
        assert_eq!(step_flops(&local, 1), 181_408);
    }
}
