//! Fused elementwise ops for scoring with fixed weights: SiLU and the attention softmax (with
//! its scale and block-causal mask), each one pass over the elements with
//! [`crate::fastmath::exp`], where candle's composed ops take five passes and a library call per
//! element. They have no backward pass, so only a network whose weights are not training
//! variables uses them ([`crate::net`]); training keeps candle's ops, whose gradients the tests
//! check.

use candle_core::{CpuStorage, CustomOp1, Layout, Shape, Tensor};

use crate::fastmath::{self, lanes};

/// The f32 elements of a contiguous input, or an error naming the op.
fn contiguous_f32<'a>(op: &str, storage: &'a CpuStorage, layout: &Layout) -> candle_core::Result<&'a [f32]> {
    let CpuStorage::F32(data) = storage else {
        return Err(candle_core::Error::Msg(format!("{op}: f32 input expected")));
    };
    let Some((start, end)) = layout.contiguous_offsets() else {
        return Err(candle_core::Error::Msg(format!("{op}: contiguous input expected")));
    };
    Ok(&data[start..end])
}

/// `x / (1 + e^-x)`.
struct Silu;

impl CustomOp1 for Silu {
    fn name(&self) -> &'static str {
        "fused-silu"
    }

    fn cpu_fwd(&self, storage: &CpuStorage, layout: &Layout) -> candle_core::Result<(CpuStorage, Shape)> {
        let x = contiguous_f32(self.name(), storage, layout)?;
        let mut y = vec![0.0f32; x.len()];
        fastmath::simd(
            #[inline(always)]
            || {
                for (o, &v) in y.iter_mut().zip(x) {
                    *o = v / (1.0 + fastmath::exp(-v));
                }
            },
        );
        Ok((CpuStorage::F32(y), layout.shape().clone()))
    }
}

/// SiLU of `x` (made contiguous if it is not).
pub(crate) fn silu(x: &Tensor) -> candle_core::Result<Tensor> {
    x.contiguous()?.apply_op1_no_bwd(&Silu)
}

/// Softmax over the last dimension of `scale * x + mask`, `x` `[.., Tq, Tk]`; `mask`, if any,
/// is `[Tq, Tk]` with 0 (kept) or -inf (masked) and applies to every leading index.
#[derive(Debug, Clone)]
pub(crate) struct Softmax {
    scale: f32,
    /// `(additive mask, keep)` per `[Tq, Tk]` entry: keep is 1 where the mask is 0, else 0.
    mask: Option<(Vec<f32>, Vec<f32>)>,
    tq: usize,
    tk: usize,
}

impl Softmax {
    /// The op for attention logits of `tq` queries on `tk` keys, with an additive mask of
    /// `tq * tk` entries (0 or -inf) or none.
    pub(crate) fn new(scale: f32, tq: usize, tk: usize, mask: Option<&[f32]>) -> Self {
        let mask = mask.map(|m| (m.to_vec(), m.iter().map(|&v| if v == 0.0 { 1.0 } else { 0.0 }).collect()));
        Self { scale, mask, tq, tk }
    }

    /// The softmax of every row of `x` into `y`.
    #[inline(always)]
    fn rows(&self, x: &[f32], y: &mut [f32]) {
        let (tq, tk) = (self.tq, self.tk);
        let mut row = vec![0.0f32; tk];
        for (i, (xs, ys)) in x.chunks_exact(tk).zip(y.chunks_exact_mut(tk)).enumerate() {
            let q = i % tq;
            match &self.mask {
                Some((add, _)) => {
                    for ((r, &v), &a) in row.iter_mut().zip(xs).zip(&add[q * tk..(q + 1) * tk]) {
                        *r = v * self.scale + a;
                    }
                }
                None => {
                    for (r, &v) in row.iter_mut().zip(xs) {
                        *r = v * self.scale;
                    }
                }
            }
            let top = lanes(&row, f32::NEG_INFINITY, |a, b| if b > a { b } else { a });
            match &self.mask {
                Some((_, keep)) => {
                    for ((o, &r), &k) in ys.iter_mut().zip(&row).zip(&keep[q * tk..(q + 1) * tk]) {
                        *o = fastmath::exp(r - top) * k;
                    }
                }
                None => {
                    for (o, &r) in ys.iter_mut().zip(&row) {
                        *o = fastmath::exp(r - top);
                    }
                }
            }
            let inv = 1.0 / lanes(ys, 0.0, |a, b| a + b);
            for o in ys.iter_mut() {
                *o *= inv;
            }
        }
    }
}

impl CustomOp1 for Softmax {
    fn name(&self) -> &'static str {
        "fused-softmax"
    }

    fn cpu_fwd(&self, storage: &CpuStorage, layout: &Layout) -> candle_core::Result<(CpuStorage, Shape)> {
        let x = contiguous_f32(self.name(), storage, layout)?;
        let dims = layout.dims();
        let (tq, tk) = (self.tq, self.tk);
        if dims.len() < 2 || dims[dims.len() - 2] != tq || dims[dims.len() - 1] != tk {
            return Err(candle_core::Error::Msg(format!("fused-softmax: [.., {tq}, {tk}] expected, got {dims:?}")));
        }
        let mut y = vec![0.0f32; x.len()];
        fastmath::simd(
            #[inline(always)]
            || self.rows(x, &mut y),
        );
        Ok((CpuStorage::F32(y), layout.shape().clone()))
    }
}

#[cfg(test)]
mod tests {
    use candle_core::{D, Device, Tensor};

    use super::*;

    fn max_diff(a: &Tensor, b: &Tensor) -> f32 {
        (a - b).unwrap().abs().unwrap().flatten_all().unwrap().max(0).unwrap().to_scalar::<f32>().unwrap()
    }

    #[test]
    fn silu_matches_candle() {
        let x = Tensor::randn(0f32, 3.0, (3, 7, 33), &Device::Cpu).unwrap();
        assert!(max_diff(&silu(&x).unwrap(), &x.silu().unwrap()) < 1e-6);
        // By hand: silu(0) = 0, silu(2) = 2 / (1 + e^-2) = 1.761594.
        let v = silu(&Tensor::new(&[0f32, 2.0], &Device::Cpu).unwrap()).unwrap().to_vec1::<f32>().unwrap();
        assert_eq!(v[0], 0.0);
        assert!((v[1] - 1.761_594).abs() < 1e-6, "{v:?}");
    }

    #[test]
    fn softmax_matches_candle_with_scale_and_mask() {
        let (tq, tk) = (6, 6);
        let x = Tensor::randn(0f32, 4.0, (2, 3, tq, tk), &Device::Cpu).unwrap();
        // Block-causal over steps of 2 tokens, as the world model's mask.
        let mask: Vec<f32> =
            (0..tq * tk).map(|i| if (i % tk) / 2 <= (i / tk) / 2 { 0.0 } else { f32::NEG_INFINITY }).collect();
        let m = Tensor::from_vec(mask.clone(), (tq, tk), &Device::Cpu).unwrap();
        let want = candle_nn::ops::softmax(&(&x * 0.25).unwrap().broadcast_add(&m).unwrap(), D::Minus1).unwrap();
        let got = x.apply_op1_no_bwd(&Softmax::new(0.25, tq, tk, Some(&mask))).unwrap();
        assert!(max_diff(&got, &want) < 1e-6);
        // Masked entries are exactly 0, rows sum to 1.
        let g = got.flatten_all().unwrap().to_vec1::<f32>().unwrap();
        assert_eq!(g[2], 0.0);
        for row in g.chunks(tk) {
            assert!((row.iter().sum::<f32>() - 1.0).abs() < 1e-6);
        }
        let want = candle_nn::ops::softmax(&(&x * 0.5).unwrap(), D::Minus1).unwrap();
        let got = x.apply_op1_no_bwd(&Softmax::new(0.5, tq, tk, None)).unwrap();
        assert!(max_diff(&got, &want) < 1e-6);
        // A shape it was not made for is an error, not a wrong number.
        assert!(x.apply_op1_no_bwd(&Softmax::new(0.5, tq, tk + 1, None)).is_err());
    }
}
