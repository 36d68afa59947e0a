//! The one seeded generator of wmwatch: SplitMix64 (Steele, Lea, Flood 2014), with the draws
//! the simulator, the world model, conformal calibration and data-set splits make from it.
//!
//! Hand-rolled, with no dependencies, so that a seed means the same numbers on every platform
//! and in every version: simulated episodes, a trained model's initial weights and epoch
//! order, jackknife folds and manifest splits are all pinned by tests to what a seed gives.
//! Changing any method here changes those numbers.

/// SplitMix64: a 64-bit state advanced by a Weyl sequence and mixed; the seed is the state.
#[derive(Debug, Clone)]
pub struct SplitMix64 {
    state: u64,
}

impl SplitMix64 {
    /// A generator whose state is `seed` (the reference implementation's seeding).
    pub const fn new(seed: u64) -> Self {
        Self { state: seed }
    }

    /// Next 64 random bits.
    pub fn next_u64(&mut self) -> u64 {
        self.state = self.state.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.state;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }

    /// Uniform in `[0, 1)`: the top 53 bits of [`next_u64`](Self::next_u64) times 2^-53.
    pub fn next_f64(&mut self) -> f64 {
        (self.next_u64() >> 11) as f64 / (1u64 << 53) as f64
    }

    /// Uniform in `[lo, hi)`: `lo + (hi - lo) * next_f64()`.
    pub fn range(&mut self, lo: f64, hi: f64) -> f64 {
        lo + (hi - lo) * self.next_f64()
    }

    /// A standard normal draw: Box-Muller from two uniforms, the cosine one of the pair.
    pub fn normal(&mut self) -> f64 {
        let u1 = 1.0 - self.next_f64(); // (0, 1]: ln stays finite
        let u2 = self.next_f64();
        (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()
    }

    /// An integer in `0..n` (`n > 0`) by scaling one [`next_f64`](Self::next_f64) draw (what the
    /// world model's epoch order uses; [`shuffle`](Self::shuffle) draws by remainder instead).
    pub fn below(&mut self, n: usize) -> usize {
        (self.next_f64() * n as f64) as usize % n
    }

    /// Fisher-Yates shuffle, from the end, swapping `v[i]` with `v[next_u64() % (i + 1)]`.
    pub fn shuffle<T>(&mut self, v: &mut [T]) {
        for i in (1..v.len()).rev() {
            let j = (self.next_u64() % (i as u64 + 1)) as usize;
            v.swap(i, j);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    // Expected values computed outside Rust: Python integers, masked to 64 bits, and
    // `(x >> 11) / 2**53` for the floats.

    #[test]
    fn first_outputs_match_the_reference_sequence() {
        // Seed 0: the reference implementation's (S. Vigna, splitmix64.c) first outputs.
        let mut g = SplitMix64::new(0);
        assert_eq!(g.next_u64(), 0xE220_A839_7B1D_CDAF);
        assert_eq!(g.next_u64(), 0x6E78_9E6A_A1B9_65F4);
        assert_eq!(g.next_u64(), 0x06C4_5D18_8009_454F);
        let mut g = SplitMix64::new(42);
        assert_eq!(g.next_u64(), 0xBDD7_3226_2FEB_6E95);
        assert_eq!(g.next_u64(), 0x28EF_E333_B266_F103);
        assert_eq!(g.next_u64(), 0x4752_6757_130F_9F52);
    }

    #[test]
    fn floats_match_values_computed_by_hand() {
        let mut g = SplitMix64::new(42);
        assert_eq!(g.next_f64(), 0.7415648787718233);
        assert_eq!(g.next_f64(), 0.1599103928769201);
        assert_eq!(g.range(10.0, 14.0), 10.0 + 4.0 * 0.27860113025513866);
        // Box-Muller of the first two uniforms of seed 42 (Python: math.log, math.cos).
        let z = SplitMix64::new(42).normal();
        assert!((z - 0.8822489062222688).abs() < 1e-15, "{z}");
    }

    #[test]
    fn dividing_by_2_pow_53_equals_multiplying_by_its_inverse() {
        // The simulator's copy converted with `* (1.0 / 2^53)`, the others with `/ 2^53`: both
        // scale an integer below 2^53 by a power of two, exactly, so one method serves all.
        let mut g = SplitMix64::new(7);
        for _ in 0..100_000 {
            let bits = g.next_u64() >> 11;
            let divided = bits as f64 / (1u64 << 53) as f64;
            assert_eq!(divided.to_bits(), (bits as f64 * (1.0 / (1u64 << 53) as f64)).to_bits());
        }
    }

    #[test]
    fn shuffles_match_values_computed_by_hand() {
        let mut v: Vec<usize> = (0..6).collect();
        SplitMix64::new(42).shuffle(&mut v);
        assert_eq!(v, [4, 3, 0, 2, 5, 1]);
        // The world model's order: the same loop with `below`.
        let mut v: Vec<usize> = (0..6).collect();
        let mut g = SplitMix64::new(42);
        for i in (1..v.len()).rev() {
            v.swap(i, g.below(i + 1));
        }
        assert_eq!(v, [2, 5, 3, 1, 0, 4]);
    }

    #[test]
    fn normal_has_unit_variance() {
        let mut g = SplitMix64::new(7);
        let n = 20_000;
        let (mut s, mut s2) = (0.0, 0.0);
        for _ in 0..n {
            let x = g.normal();
            s += x;
            s2 += x * x;
        }
        let mean = s / n as f64;
        let var = s2 / n as f64 - mean * mean;
        assert!(mean.abs() < 0.03 && (var - 1.0).abs() < 0.05, "{mean} {var}");
    }
}
