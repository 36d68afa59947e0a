//! The finiteness check every float payload passes on both sides of a transport.

/// The index of the first value of `values` that is NaN or infinite, if any.
///
/// The common case, every value finite, is answered by whole blocks without an early exit, a
/// form the compiler vectorises (a float-by-float search with an early exit does not, and cost
/// a latent sample of 8,192 floats about as much as decoding it; `cargo bench -p
/// wmwatch-benches --bench codec`). The index is looked for only when a block fails.
pub fn first_non_finite(values: &[f32]) -> Option<usize> {
    const BLOCK: usize = 256;
    values.chunks(BLOCK).enumerate().find_map(|(b, block)| {
        // A float is finite when its exponent bits are not all ones.
        let all = block.iter().fold(true, |ok, v| ok & (v.to_bits() & 0x7f80_0000 != 0x7f80_0000));
        if all { None } else { block.iter().position(|v| !v.is_finite()).map(|i| b * BLOCK + i) }
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn finds_the_first_non_finite_value_in_any_block() {
        let mut v: Vec<f32> = (0..1000).map(|i| i as f32 - 500.0).collect();
        v.extend([f32::MAX, f32::MIN, f32::MIN_POSITIVE, 1e-45, -0.0]);
        assert_eq!(first_non_finite(&v), None);
        assert_eq!(first_non_finite(&[]), None);
        for (at, bad) in
            [(0, f32::NAN), (255, f32::INFINITY), (256, f32::NEG_INFINITY), (1004, f32::NAN), (700, -f32::NAN)]
        {
            let mut w = v.clone();
            w[at] = bad;
            // A later bad value does not hide an earlier one.
            w[1004] = f32::INFINITY;
            assert_eq!(first_non_finite(&w), Some(at.min(1004)), "{bad} at {at}");
        }
    }
}
