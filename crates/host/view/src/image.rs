//! Camera images for the view: one RGB view shrunk by an integer factor, each output pixel the
//! rounded mean of its factor x factor block (a trailing partial row or column of blocks is
//! left out).

/// A downscaled RGB8 image, rows packed (`step = 3 * width`).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Rgb8 {
    /// Width in pixels.
    pub width: u32,
    /// Height in pixels.
    pub height: u32,
    /// `height` rows of `width` RGB pixels.
    pub data: Vec<u8>,
}

/// `src` (`height` rows of `width` RGB pixels) shrunk by `factor` (at most the image's side:
/// an image smaller than the factor becomes one pixel in that direction).
pub fn downscale(src: &[u8], width: u32, height: u32, factor: u32) -> Rgb8 {
    let (w, h) = (width as usize, height as usize);
    debug_assert_eq!(src.len(), w * h * 3);
    let fx = (factor as usize).clamp(1, w.max(1));
    let fy = (factor as usize).clamp(1, h.max(1));
    if fx == 1 && fy == 1 {
        return Rgb8 { width, height, data: src.to_vec() };
    }
    let (ow, oh) = (w / fx, h / fy);
    let n = (fx * fy) as u32;
    let mut data = vec![0u8; ow * oh * 3];
    let mut sums = vec![0u32; ow * 3];
    for oy in 0..oh {
        sums.fill(0);
        for row in src[oy * fy * w * 3..(oy + 1) * fy * w * 3].chunks_exact(w * 3) {
            for (ox, block) in row[..ow * fx * 3].chunks_exact(fx * 3).enumerate() {
                for px in block.chunks_exact(3) {
                    sums[ox * 3] += px[0] as u32;
                    sums[ox * 3 + 1] += px[1] as u32;
                    sums[ox * 3 + 2] += px[2] as u32;
                }
            }
        }
        for (d, s) in data[oy * ow * 3..(oy + 1) * ow * 3].iter_mut().zip(&sums) {
            *d = ((s + n / 2) / n) as u8;
        }
    }
    Rgb8 { width: ow as u32, height: oh as u32, data }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn each_pixel_is_the_rounded_mean_of_its_block() {
        // 4x2 pixels, factor 2: two blocks. Block 0 (R) holds 10, 12, 14, 16: mean 13;
        // block 1 (R) 0, 1, 1, 1: mean 0.75, rounded 1. G = R + 100, B = 255 - R.
        let r = [[10, 12, 0, 1], [14, 16, 1, 1]];
        let src: Vec<u8> = r.iter().flatten().flat_map(|&v: &u8| [v, v + 100, 255 - v]).collect();
        let out = downscale(&src, 4, 2, 2);
        assert_eq!((out.width, out.height), (2, 1));
        assert_eq!(out.data, [13, 113, 242, 1, 101, 254]);
    }

    #[test]
    fn a_partial_block_is_left_out_and_factor_one_copies() {
        let src: Vec<u8> = (0..5 * 3 * 3).map(|i| i as u8).collect();
        assert_eq!(downscale(&src, 5, 3, 2).width, 2);
        assert_eq!(downscale(&src, 5, 3, 2).height, 1);
        assert_eq!(downscale(&src, 5, 3, 1).data, src);
        // A factor past the side: one pixel, the mean of everything.
        let one = downscale(&[0, 0, 0, 255, 255, 255], 2, 1, 8);
        assert_eq!((one.width, one.height, one.data), (1, 1, vec![128, 128, 128]));
    }
}
