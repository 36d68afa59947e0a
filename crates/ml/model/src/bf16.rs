//! The scoring engine's matrix products in bfloat16, on CPUs with AVX512-BF16: a layer's
//! weights rounded to bf16 once (when the engine is built) and packed for `vdpbf16ps`, the
//! rows of each input rounded to bf16 as the product starts, and every product accumulated in
//! f32. One `vdpbf16ps` does 32 multiply-adds where an f32 FMA does 16, and the weights are half
//! the bytes; the price is the inputs' and weights' precision, 8 bits of mantissa instead of 24
//! (a relative error of up to 2^-9 on each factor). A choice, not the default: the README's
//! world-model bench measures what it gains and `wmwatch eval` what it does to detection.
//!
//! Packing: `W^T [inp, out]` in blocks of 16 output columns; inside a block, for each pair of
//! input rows `(2p, 2p + 1)`, the 16 columns' two weights side by side (32 bf16, one 512-bit
//! register): the layout in which `vdpbf16ps` multiplies lane `j`'s pair by the input's pair
//! `(x[2p], x[2p + 1])` broadcast to every lane.

/// Whether this CPU runs [`PackedBf16::gemm`].
pub(crate) fn available() -> bool {
    #[cfg(target_arch = "x86_64")]
    {
        std::arch::is_x86_feature_detected!("avx512f") && std::arch::is_x86_feature_detected!("avx512bf16")
    }
    #[cfg(not(target_arch = "x86_64"))]
    {
        false
    }
}

/// `x` rounded to the nearest bf16 (ties to even), as `vcvtne2ps2bf16` rounds a finite value.
pub(crate) fn to_bf16(x: f32) -> u16 {
    let b = x.to_bits();
    ((b + 0x7fff + ((b >> 16) & 1)) >> 16) as u16
}

/// Columns per block (one 512-bit register of f32 accumulators).
const BLOCK: usize = 16;
/// Input elements converted per step (two registers of f32 into one of bf16).
const CONVERT: usize = 32;

/// A layer's `W^T [inp, out]` in bf16, packed as the module docs say.
#[derive(Debug, Clone)]
pub(crate) struct PackedBf16 {
    data: Vec<u16>,
    /// Input pairs `inp / 2`.
    pairs: usize,
    inp: usize,
    out: usize,
}

impl PackedBf16 {
    /// The packing of `wt [inp, out]`, if the shape suits the kernel: `inp` a multiple of 32
    /// and `out` of 16 (every large layer of the shipped models; the others stay in f32).
    pub(crate) fn new(wt: &[f32], inp: usize, out: usize) -> Option<Self> {
        if inp == 0 || !inp.is_multiple_of(CONVERT) || !out.is_multiple_of(BLOCK) || wt.len() != inp * out {
            return None;
        }
        let pairs = inp / 2;
        let mut data = vec![0u16; inp * out];
        for block in 0..out / BLOCK {
            for p in 0..pairs {
                for j in 0..BLOCK {
                    for h in 0..2 {
                        data[((block * pairs + p) * BLOCK + j) * 2 + h] =
                            to_bf16(wt[(2 * p + h) * out + block * BLOCK + j]);
                    }
                }
            }
        }
        Some(Self { data, pairs, inp, out })
    }

    /// Whether [`Self::gemm`] takes columns `[from, from + cols)`.
    pub(crate) fn covers(&self, from: usize, cols: usize) -> bool {
        from.is_multiple_of(BLOCK) && cols.is_multiple_of(BLOCK) && from + cols <= self.out
    }

    /// `dst[at + r rs + c] += (x W^T)[r, from + c]` for rows `r < rows` and columns `c < cols`
    /// (`x [rows, inp]` row-major; [`Self::covers`] the columns), with `xb` as room for the
    /// input in bf16.
    ///
    /// # Panics
    /// If the buffers are too small for the shapes, or the CPU lacks AVX512-BF16 ([`available`]).
    #[allow(clippy::too_many_arguments)]
    pub(crate) fn gemm(
        &self,
        from: usize,
        cols: usize,
        x: &[f32],
        rows: usize,
        dst: &mut [f32],
        rs: usize,
        at: usize,
        xb: &mut Vec<u32>,
    ) {
        assert!(self.covers(from, cols), "bf16: columns {from}..+{cols} of {}", self.out);
        assert!(x.len() >= rows * self.inp, "bf16: input");
        if rows == 0 || cols == 0 {
            return;
        }
        assert!(at + (rows - 1) * rs + cols <= dst.len(), "bf16: output");
        assert!(available(), "bf16: this CPU has no AVX512-BF16");
        if xb.len() < rows * self.pairs {
            xb.resize(rows * self.pairs, 0);
        }
        #[cfg(target_arch = "x86_64")]
        // SAFETY: the CPU has AVX512F and AVX512-BF16 (asserted above); every index the kernel
        // touches is inside the slices (the asserts above bound `x`, `dst` and `xb`, and the
        // packing holds `out / 16` blocks of `pairs` pairs).
        unsafe {
            kernel::convert(&x[..rows * self.inp], &mut xb[..rows * self.pairs]);
            kernel::product(self, from / BLOCK, cols / BLOCK, &xb[..rows * self.pairs], rows, dst, rs, at);
        }
    }
}

#[cfg(target_arch = "x86_64")]
mod kernel {
    use std::arch::x86_64::*;

    use super::{BLOCK, CONVERT, PackedBf16};

    /// `x` (whole rows of a multiple of 32 elements) to bf16 pairs, 32 at a time.
    #[target_feature(enable = "avx512f,avx512bf16")]
    pub(super) unsafe fn convert(x: &[f32], xb: &mut [u32]) {
        debug_assert_eq!(x.len(), 2 * xb.len());
        for (src, out) in x.chunks_exact(CONVERT).zip(xb.chunks_exact_mut(CONVERT / 2)) {
            // SAFETY: `src` holds 32 floats and `out` 16 u32 (the chunks' sizes).
            unsafe {
                let lo = _mm512_loadu_ps(src.as_ptr());
                let hi = _mm512_loadu_ps(src.as_ptr().add(BLOCK));
                // Elements 0..16 from the second operand, 16..32 from the first: x's order.
                let v = _mm512_cvtne2ps_pbh(hi, lo);
                _mm512_storeu_si512(out.as_mut_ptr().cast(), std::mem::transmute::<__m512bh, __m512i>(v));
            }
        }
    }

    /// The product of column blocks `[first, first + blocks)`, two blocks (32 columns) and up to
    /// 8 rows at a time.
    #[target_feature(enable = "avx512f,avx512bf16")]
    #[allow(clippy::too_many_arguments)]
    pub(super) unsafe fn product(
        w: &PackedBf16,
        first: usize,
        blocks: usize,
        xb: &[u32],
        rows: usize,
        dst: &mut [f32],
        rs: usize,
        at: usize,
    ) {
        let mut b = 0;
        while b < blocks {
            let two = blocks - b >= 2;
            let mut r = 0;
            while r < rows {
                let left = rows - r;
                // SAFETY: as `PackedBf16::gemm` says; rows `r .. r + MR` exist.
                unsafe {
                    match (left, two) {
                        (8.., true) => tile::<8, 2>(w, first + b, xb, r, dst, rs, at + b * BLOCK),
                        (8.., false) => tile::<8, 1>(w, first + b, xb, r, dst, rs, at + b * BLOCK),
                        (4.., true) => tile::<4, 2>(w, first + b, xb, r, dst, rs, at + b * BLOCK),
                        (4.., false) => tile::<4, 1>(w, first + b, xb, r, dst, rs, at + b * BLOCK),
                        (_, true) => tile::<1, 2>(w, first + b, xb, r, dst, rs, at + b * BLOCK),
                        (_, false) => tile::<1, 1>(w, first + b, xb, r, dst, rs, at + b * BLOCK),
                    }
                }
                r += match left {
                    8.. => 8,
                    4.. => 4,
                    _ => 1,
                };
            }
            b += if two { 2 } else { 1 };
        }
    }

    /// Rows `r0 .. r0 + MR` by column blocks `block .. block + NB` (of the packing), into
    /// `dst[at + r rs ..]`, the accumulators in registers.
    #[target_feature(enable = "avx512f,avx512bf16")]
    #[inline]
    #[allow(clippy::too_many_arguments)]
    unsafe fn tile<const MR: usize, const NB: usize>(
        w: &PackedBf16,
        block: usize,
        xb: &[u32],
        r0: usize,
        dst: &mut [f32],
        rs: usize,
        at: usize,
    ) {
        let pairs = w.pairs;
        // SAFETY: every pointer below is in bounds: rows r0 .. r0 + MR of `xb` (pairs each) and
        // of `dst` (at + r rs + NB 16 columns) exist, as `product`'s caller checked, and
        // block + NB <= out / 16.
        unsafe {
            let mut acc = [[_mm512_setzero_ps(); NB]; MR];
            for (r, acc) in acc.iter_mut().enumerate() {
                for (j, a) in acc.iter_mut().enumerate() {
                    *a = _mm512_loadu_ps(dst.as_ptr().add(at + (r0 + r) * rs + j * BLOCK));
                }
            }
            let wp = w.data.as_ptr();
            let xp = xb.as_ptr().add(r0 * pairs);
            for p in 0..pairs {
                let mut wv = [_mm512_setzero_si512(); NB];
                for (j, v) in wv.iter_mut().enumerate() {
                    *v = _mm512_loadu_si512(wp.add(((block + j) * pairs + p) * BLOCK * 2).cast());
                }
                for (r, acc) in acc.iter_mut().enumerate() {
                    let a: __m512bh = std::mem::transmute(_mm512_set1_epi32(*xp.add(r * pairs + p) as i32));
                    for (j, acc) in acc.iter_mut().enumerate() {
                        *acc = _mm512_dpbf16_ps(*acc, a, std::mem::transmute::<__m512i, __m512bh>(wv[j]));
                    }
                }
            }
            for (r, acc) in acc.iter().enumerate() {
                for (j, a) in acc.iter().enumerate() {
                    _mm512_storeu_ps(dst.as_mut_ptr().add(at + (r0 + r) * rs + j * BLOCK), *a);
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rounding_is_to_the_nearest_bf16_ties_to_even() {
        assert_eq!(to_bf16(1.0), 0x3f80);
        // 1 + 2^-8 is halfway between 1 and 1 + 2^-7: to even (1).
        assert_eq!(to_bf16(1.0 + 1.0 / 256.0), 0x3f80);
        // 1 + 3 2^-8 is halfway between 1 + 2^-7 and 1 + 2^-6: to even (1 + 2^-6).
        assert_eq!(to_bf16(1.0 + 3.0 / 256.0), 0x3f82);
        assert_eq!(to_bf16(-2.5), 0xc020);
    }

    #[test]
    fn the_product_is_the_f32_product_of_the_rounded_factors() {
        if !available() {
            eprintln!("skipped: this CPU has no AVX512-BF16");
            return;
        }
        let (inp, out) = (64, 96);
        let wt: Vec<f32> = (0..inp * out).map(|i| ((i * 7919 % 201) as f32 - 100.0) / 37.0).collect();
        let w = PackedBf16::new(&wt, inp, out).expect("a packable shape");
        let round = |v: f32| f32::from_bits(u32::from(to_bf16(v)) << 16);
        let mut xb = Vec::new();
        // Every tile shape: 13 rows (8 + 4 + 1), 3 column blocks (2 + 1) from column 16.
        for (rows, from, cols) in [(13, 16, 48), (1, 0, 96), (8, 32, 32)] {
            let x: Vec<f32> = (0..rows * inp).map(|i| ((i * 104_729 % 97) as f32 - 48.0) / 11.0).collect();
            let (rs, at) = (cols + 5, 3);
            let mut dst = vec![0.5f32; at + rows * rs];
            w.gemm(from, cols, &x, rows, &mut dst, rs, at, &mut xb);
            for r in 0..rows {
                for c in 0..cols {
                    let want: f64 = 0.5
                        + (0..inp)
                            .map(|k| f64::from(round(x[r * inp + k])) * f64::from(round(wt[k * out + from + c])))
                            .sum::<f64>();
                    let got = f64::from(dst[at + r * rs + c]);
                    assert!(
                        (got - want).abs() < 1e-4 * want.abs().max(1.0),
                        "rows {rows} row {r} col {c}: {got} vs {want}"
                    );
                }
            }
            // Outside the columns asked for, nothing written.
            assert!(dst[..at].iter().all(|&v| v == 0.5));
            assert!(dst[at + cols..at + rs].iter().all(|&v| v == 0.5));
        }
        assert!(PackedBf16::new(&wt[..48 * out], 48, out).is_none(), "48 inputs are not a multiple of 32");
        assert!(!w.covers(8, 16) && !w.covers(0, 24) && !w.covers(96, 16) && w.covers(80, 16));
    }
}
