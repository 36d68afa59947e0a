//! The simulator's generators: the workspace's SplitMix64 (`wmwatch_rng`), one stream per use.

pub(crate) use wmwatch_rng::SplitMix64;

/// A generator for `seed`; distinct `stream`s give unrelated sequences for the same seed.
pub(crate) fn stream(seed: u64, stream: u64) -> SplitMix64 {
    let mut g = SplitMix64::new(seed ^ stream.wrapping_mul(0xD6E8_FEB8_6659_FD93));
    // Decorrelate nearby seeds before the first draw.
    g.next_u64();
    g
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_stream_starts_from_the_mixed_seed_after_one_draw() {
        // Computed outside Rust (Python, 64-bit masked): state 7 ^ (1 * 0xD6E8FEB86659FD93), one
        // output skipped.
        let mut g = stream(7, 1);
        assert_eq!(g.next_u64(), 0x7A4D_891F_86F5_8CEB);
        assert_eq!(g.next_u64(), 0xE570_68E9_0E0C_3405);
    }
}
