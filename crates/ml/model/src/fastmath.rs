//! `exp` and `ln` for the scoring loops, written so that the compiler vectorises a loop over it (the C
//! library's `expf` is a call per element, most of a scoring step's elementwise time at the
//! default detector's 5 x 8192 elements).
//!
//! Cody-Waite range reduction `x = n ln 2 + r`, `|r| <= ln 2 / 2`, and the degree-6 Taylor
//! polynomial of `exp(r)` (truncation error `r^7 / 7! < 1.2e-7` relative), scaled by `2^n`
//! through the exponent bits. Inputs are clamped to `[-87, 88]`, so the result is never
//! subnormal nor infinite: below `e^-87` it returns about `1.6e-38`, above `e^88` about `1.7e38`.
//!
//! `ln`: `x = 2^e m` with `m` in `[sqrt(1/2), sqrt(2))` from the float's bits, and
//! `ln m = 2 atanh(s)`, `s = (m - 1) / (m + 1)`, `|s| < 0.172`, by its odd series to `s^11`
//! (truncation `2 s^13 / 13 < 2e-11`): a few ulps of the C library's `logf` for positive normal
//! `x`. It is NaN for `x <= 0` and NaN, and wrong for subnormal and infinite `x` (the scores
//! never take it of those).

/// `1 / ln 2`.
const LOG2E: f32 = std::f32::consts::LOG2_E;
/// `ln 2` split in a part exact in f32 and the rest.
const LN2_HI: f32 = 0.693_145_75;
const LN2_LO: f32 = 1.428_606_8e-6;
/// `1.5 * 2^23`: adding it rounds a float of magnitude below 2^22 to an integer.
const ROUND: f32 = 12_582_912.0;

/// `e^x` to within 2e-7 relative for `x` in `[-87, 88]` (see the module docs).
#[inline(always)]
pub fn exp(x: f32) -> f32 {
    let x = x.clamp(-87.0, 88.0);
    let t = x * LOG2E + ROUND;
    // The low mantissa bits of t hold n (two's complement against ROUND's bits).
    let n = (t.to_bits() as i32).wrapping_sub(ROUND.to_bits() as i32);
    let nf = t - ROUND;
    let r = (x - nf * LN2_HI) - nf * LN2_LO;
    let p = 1.0 + r * (1.0 + r * (0.5 + r * (1.0 / 6.0 + r * (1.0 / 24.0 + r * (1.0 / 120.0 + r * (1.0 / 720.0))))));
    p * f32::from_bits(((n + 127) as u32) << 23)
}

/// `ln x` to a few ulps for positive normal `x` (see the module docs); NaN for `x <= 0` or NaN.
#[inline(always)]
pub fn ln(x: f32) -> f32 {
    let bits = x.to_bits() as i32;
    // The exponent with m in [sqrt(1/2), sqrt(2)): shift the mantissa range by sqrt(1/2)'s bits.
    let offset = bits.wrapping_sub(0x3f35_04f3);
    let e = offset >> 23;
    let m = f32::from_bits(bits.wrapping_sub(e << 23) as u32);
    let s = (m - 1.0) / (m + 1.0);
    let s2 = s * s;
    let series = 1.0 + s2 * (1.0 / 3.0 + s2 * (1.0 / 5.0 + s2 * (1.0 / 7.0 + s2 * (1.0 / 9.0 + s2 * (1.0 / 11.0)))));
    let y = e as f32 * std::f32::consts::LN_2 + 2.0 * s * series;
    if x > 0.0 { y } else { f32::NAN }
}

/// Sum of `f(a[i], b[i])` in f64, in 8 interleaved lanes (so that it vectorises; the order of
/// additions differs from a plain loop's).
#[inline(always)]
pub(crate) fn sum2(a: &[f32], b: &[f32], f: impl Fn(f32, f32) -> f64) -> f64 {
    assert_eq!(a.len(), b.len(), "sum2: lengths");
    let mut acc = [0.0f64; 8];
    for (a, b) in a.chunks_exact(8).zip(b.chunks_exact(8)) {
        for i in 0..8 {
            acc[i] += f(a[i], b[i]);
        }
    }
    let rest = a.len() / 8 * 8;
    acc.iter().sum::<f64>() + a[rest..].iter().zip(&b[rest..]).map(|(&a, &b)| f(a, b)).sum::<f64>()
}

/// Sum of `f(a[i])` in f64, in 8 interleaved lanes ([`sum2`] of one slice).
#[inline(always)]
pub(crate) fn sum(a: &[f32], f: impl Fn(f32) -> f64) -> f64 {
    sum2(a, a, |x, _| f(x))
}

/// Runs `f` compiled for AVX-512 where the CPU has it (16 lanes), else for AVX2 and FMA where
/// it has those (8 lanes and fused multiply-adds for the loops inlined into it), else as it is:
/// the build targets baseline x86-64.
#[inline(always)]
pub fn simd<R>(f: impl FnOnce() -> R) -> R {
    #[cfg(target_arch = "x86_64")]
    {
        #[target_feature(enable = "avx512f,avx512vl,avx2,fma")]
        fn with_avx512<R>(f: impl FnOnce() -> R) -> R {
            f()
        }
        #[target_feature(enable = "avx2,fma")]
        fn with_avx2<R>(f: impl FnOnce() -> R) -> R {
            f()
        }
        if std::is_x86_feature_detected!("avx512f") && std::is_x86_feature_detected!("avx512vl") {
            // SAFETY: the CPU has the features.
            return unsafe { with_avx512(f) };
        }
        if std::is_x86_feature_detected!("avx2") && std::is_x86_feature_detected!("fma") {
            // SAFETY: the CPU has both features.
            return unsafe { with_avx2(f) };
        }
    }
    f()
}

/// The reduction of `xs` by `f` from `init` in 8 interleaved lanes, so that it vectorises (for
/// a sum, the order of additions differs from a plain loop's).
#[inline(always)]
pub(crate) fn lanes(xs: &[f32], init: f32, f: impl Fn(f32, f32) -> f32) -> f32 {
    let mut acc = [init; 8];
    let chunks = xs.chunks_exact(8);
    let rest = chunks.remainder();
    for c in chunks {
        for i in 0..8 {
            acc[i] = f(acc[i], c[i]);
        }
    }
    let mut out = acc.into_iter().fold(init, &f);
    for &v in rest {
        out = f(out, v);
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn exp_matches_the_c_library() {
        let mut worst = 0.0f64;
        let mut x = -87.0f32;
        while x <= 88.0 {
            let want = f64::from(x).exp();
            let rel = ((f64::from(exp(x)) - want) / want).abs();
            worst = worst.max(rel);
            x += 0.000_731;
        }
        assert!(worst < 3e-7, "worst relative error {worst}");
        assert_eq!(exp(0.0), 1.0);
        assert!((exp(1.0) - std::f32::consts::E).abs() < 1e-6);
        // Clamped, never 0, subnormal or infinite.
        for x in [-1e30f32, -200.0, 100.0, 1e30] {
            let y = exp(x);
            assert!(y.is_normal(), "{x} -> {y}");
        }
        assert!(exp(f32::NEG_INFINITY).is_normal() && exp(f32::INFINITY).is_normal());
    }

    #[test]
    fn ln_matches_the_c_library() {
        let mut worst = 0.0f64;
        let mut x = f32::MIN_POSITIVE;
        while x < 1e38 {
            let want = f64::from(x).ln();
            let got = f64::from(ln(x));
            // Relative where ln x is away from 0, absolute near x = 1.
            worst = worst.max((got - want).abs() / want.abs().max(1.0));
            x *= 1.000_173;
        }
        assert!(worst < 3e-7, "worst error {worst}");
        assert_eq!(ln(1.0), 0.0);
        assert!((ln(std::f32::consts::E) - 1.0).abs() < 2e-7);
        for x in [0.0f32, -1.0, f32::NAN, f32::NEG_INFINITY] {
            assert!(ln(x).is_nan(), "ln({x})");
        }
        // Vectorised, the same values.
        let xs: Vec<f32> = (1..2000).map(|i| i as f32 * 0.37).collect();
        let fast: Vec<f32> = simd(|| xs.iter().map(|&x| ln(x)).collect());
        for (&x, &y) in xs.iter().zip(&fast) {
            assert!((y - ln(x)).abs() <= 2.0 * f32::EPSILON * ln(x).abs().max(1.0), "{x}");
        }
    }

    #[test]
    fn sum2_is_the_sum() {
        let a: Vec<f32> = (0..1003).map(|i| i as f32 * 0.5).collect();
        let b: Vec<f32> = (0..1003).map(|i| 1.0 - i as f32).collect();
        let want: f64 = a.iter().zip(&b).map(|(&x, &y)| f64::from(x) * f64::from(y)).sum();
        let got = sum2(&a, &b, |x, y| f64::from(x) * f64::from(y));
        assert!((got - want).abs() < 1e-9 * want.abs(), "{got} vs {want}");
    }

    #[test]
    fn simd_gives_the_same_values() {
        let xs: Vec<f32> = (0..1000).map(|i| (i as f32 - 500.0) * 0.173).collect();
        let plain: Vec<f32> = xs.iter().map(|&x| exp(x)).collect();
        let fast: Vec<f32> = simd(|| xs.iter().map(|&x| exp(x)).collect());
        for (a, b) in plain.iter().zip(&fast) {
            // FMA contraction may change the last bit.
            assert!(((a - b) / a).abs() < 3e-7, "{a} vs {b}");
        }
    }
}
