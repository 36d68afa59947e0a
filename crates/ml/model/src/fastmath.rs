//! `exp` for the scoring loops, written so that the compiler vectorises a loop over it (the C
//! library's `expf` is a call per element, most of a scoring step's elementwise time at the
//! default detector's 5 x 8192 elements).
//!
//! Cody-Waite range reduction `x = n ln 2 + r`, `|r| <= ln 2 / 2`, and the degree-6 Taylor
//! polynomial of `exp(r)` (truncation error `r^7 / 7! < 1.2e-7` relative), scaled by `2^n`
//! through the exponent bits. Inputs are clamped to `[-87, 88]`, so the result is never
//! subnormal nor infinite: below `e^-87` it returns about `1.6e-38`, above `e^88` about `1.7e38`.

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
