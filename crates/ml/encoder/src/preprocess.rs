//! Pre-processing: 8-bit RGB camera views to the encoder's float input, written in place.
//!
//! A view is `u8` RGB, interleaved (`HWC`), of any size. The encoder wants planar (`CHW`)
//! `f32` in [-1, 1] at its fixed input size. [`write_rgb8`] writes straight into the input
//! tensor's buffer:
//! - same size as the input: a direct convert, `v / 127.5 - 1`;
//! - otherwise **centre crop, then area resampling**. When the aspect ratios differ, the
//!   largest centred window of the source with the input's aspect ratio is kept (the window's
//!   edges may fall inside a pixel: partial pixels are weighted by their covered fraction), so
//!   nothing is stretched. The window is then resampled by exact area averaging: each output
//!   pixel is the mean of the source over its footprint, every source pixel weighted by the
//!   area it shares with that footprint. For downscaling (the usual case: 1280x720 cameras to
//!   128x128) this is an anti-aliased box filter; for upscaling it is a nearest-neighbour
//!   copy with a linear blend where a footprint straddles two source pixels.
//!
//! The filter is separable: a vertical pass over the window's rows (contiguous, vectorised)
//! into a small scratch buffer, then a horizontal pass into the planes. [`Resampler`] keeps the
//! per-axis weights and the scratch buffer, so a stream of same-sized frames allocates nothing.

/// `v / 127.5 - 1` for every 8-bit value: 0 maps to -1, 255 to 1.
fn unit_range_lut() -> &'static [f32; 256] {
    static LUT: std::sync::OnceLock<[f32; 256]> = std::sync::OnceLock::new();
    LUT.get_or_init(|| std::array::from_fn(|v| v as f32 / 127.5 - 1.0))
}

/// The contributions of source pixels to one output pixel along one axis.
#[derive(Debug, Clone, PartialEq)]
struct Taps {
    /// First source index.
    first: usize,
    /// Weight of `first`, `first + 1`, ...; they sum to 1.
    weights: Vec<f32>,
}

/// Area weights of `dst` output pixels covering the window `[start, start + len)` of a source
/// axis (`start` and `len` may be fractional).
fn area_taps(start: f64, len: f64, dst: usize) -> Vec<Taps> {
    let step = len / dst as f64;
    (0..dst)
        .map(|i| {
            let lo = start + i as f64 * step;
            let hi = lo + step;
            let first = lo.floor() as usize;
            let last = (hi.ceil() as usize).max(first + 1);
            let weights = (first..last)
                .map(|j| {
                    let overlap = (hi.min(j as f64 + 1.0) - lo.max(j as f64)).max(0.0);
                    (overlap / step) as f32
                })
                .collect();
            Taps { first, weights }
        })
        .collect()
}

/// The centred crop window `(start, len)` of each axis: the largest window of the source with
/// the destination's aspect ratio.
fn crop_window(src_h: usize, src_w: usize, dst_h: usize, dst_w: usize) -> ((f64, f64), (f64, f64)) {
    let (sh, sw, dh, dw) = (src_h as f64, src_w as f64, dst_h as f64, dst_w as f64);
    if src_w * dst_h > dst_w * src_h {
        // Source is wider: keep the full height, crop the sides.
        let len = sh * dw / dh;
        ((0.0, sh), ((sw - len) / 2.0, len))
    } else {
        let len = sw * dh / dw;
        (((sh - len) / 2.0, len), (0.0, sw))
    }
}

/// One axis's taps, flattened: output `i` reads source `first[i] .. first[i] + width` with
/// weights `weights[i * width ..][..width]` (zero-padded to the common width, so the inner loops
/// have one trip count).
#[derive(Debug, Clone, Default, PartialEq)]
struct AxisTaps {
    first: Vec<usize>,
    width: usize,
    weights: Vec<f32>,
}

impl AxisTaps {
    /// Flattens per-output taps over a source axis of `len` pixels, dropping taps that rounding
    /// pushed past the last pixel (their weight is ~0).
    fn new(taps: Vec<Taps>, len: usize) -> Self {
        let taps: Vec<Taps> = taps
            .into_iter()
            .map(|mut t| {
                t.first = t.first.min(len - 1);
                t.weights.truncate(len - t.first);
                t
            })
            .collect();
        let width = taps.iter().map(|t| t.weights.len()).max().unwrap_or(1);
        let mut first = Vec::with_capacity(taps.len());
        let mut weights = vec![0.0; taps.len() * width];
        for (i, t) in taps.iter().enumerate() {
            // Windows that would run off the end start earlier; their extra leading taps weigh 0.
            let start = t.first.min(len - width);
            let offset = i * width + t.first - start;
            weights[offset..offset + t.weights.len()].copy_from_slice(&t.weights);
            first.push(start);
        }
        Self { first, width, weights }
    }

    fn weights(&self, i: usize) -> &[f32] {
        &self.weights[i * self.width..(i + 1) * self.width]
    }
}

/// Resampling weights for one source size and the scratch buffer between the two passes.
#[derive(Debug, Clone, Default)]
pub struct Resampler {
    key: Option<(usize, usize, usize, usize)>,
    rows: AxisTaps,
    cols: AxisTaps,
    /// First and one-past-last source column any output column reads.
    col_range: (usize, usize),
    /// Vertically filtered rows of the needed columns, interleaved RGB:
    /// `[y][x - col_range.0][channel]`.
    scratch: Vec<f32>,
}

impl Resampler {
    /// An empty resampler; weights are computed on the first frame of each size.
    pub fn new() -> Self {
        Self::default()
    }

    fn prepare(&mut self, src_h: usize, src_w: usize, dst_h: usize, dst_w: usize) {
        let key = (src_h, src_w, dst_h, dst_w);
        if self.key == Some(key) {
            return;
        }
        let ((y0, h), (x0, w)) = crop_window(src_h, src_w, dst_h, dst_w);
        self.rows = AxisTaps::new(area_taps(y0, h, dst_h), src_h);
        self.cols = AxisTaps::new(area_taps(x0, w, dst_w), src_w);
        let first = self.cols.first.iter().copied().min().unwrap_or(0);
        let last = self.cols.first.iter().map(|f| f + self.cols.width).max().unwrap_or(0);
        self.col_range = (first, last);
        self.scratch.resize(dst_h * (last - first) * 3, 0.0);
        self.key = Some(key);
    }

    /// Resamples `src` (`src_h x src_w` RGB, HWC) into `dst` (3 planes of `dst_h x dst_w`),
    /// mapped to [-1, 1]. Lengths are the caller's to check.
    fn run(&mut self, src: &[u8], src_h: usize, src_w: usize, dst: &mut [f32], dst_h: usize, dst_w: usize) {
        self.prepare(src_h, src_w, dst_h, dst_w);
        let (col0, col1) = self.col_range;
        let span = (col1 - col0) * 3;
        // Vertical pass first, over whole (cropped) rows: contiguous multiply-adds that vectorise,
        // and it shrinks a camera frame to `dst_h` rows before the strided horizontal pass.
        for (y, acc) in self.scratch.chunks_exact_mut(span).enumerate() {
            acc.fill(0.0);
            for (k, &wt) in self.rows.weights(y).iter().enumerate() {
                if wt == 0.0 {
                    continue;
                }
                let start = ((self.rows.first[y] + k) * src_w + col0) * 3;
                for (a, &v) in acc.iter_mut().zip(&src[start..start + span]) {
                    *a += wt * f32::from(v);
                }
            }
        }
        // Horizontal pass, straight into the planes, mapped to [-1, 1].
        let plane = dst_h * dst_w;
        let (red, rest) = dst.split_at_mut(plane);
        let (green, blue) = rest.split_at_mut(plane);
        let width = self.cols.width;
        for (y, row) in self.scratch.chunks_exact(span).enumerate() {
            for x in 0..dst_w {
                let first = self.cols.first[x] - col0;
                let mut acc = [0.0f32; 3];
                for (p, &wt) in row[first * 3..(first + width) * 3].chunks_exact(3).zip(self.cols.weights(x)) {
                    acc[0] += wt * p[0];
                    acc[1] += wt * p[1];
                    acc[2] += wt * p[2];
                }
                let i = y * dst_w + x;
                red[i] = acc[0] / 127.5 - 1.0;
                green[i] = acc[1] / 127.5 - 1.0;
                blue[i] = acc[2] / 127.5 - 1.0;
            }
        }
    }
}

/// Writes one RGB view into one frame of the input tensor: `dst` holds 3 planes of
/// `dst_h x dst_w` and receives `f32` in [-1, 1] (see the module docs for the resampling).
///
/// # Panics
/// If `src.len() != src_h * src_w * 3`, `dst.len() != 3 * dst_h * dst_w` or a size is zero;
/// [`InputBatch::push_rgb8`](crate::InputBatch::push_rgb8) checks these and returns errors.
pub fn write_rgb8(
    resampler: &mut Resampler,
    src: &[u8],
    src_h: usize,
    src_w: usize,
    dst: &mut [f32],
    dst_h: usize,
    dst_w: usize,
) {
    assert_eq!(src.len(), src_h * src_w * 3, "source is not {src_h}x{src_w} RGB");
    assert_eq!(dst.len(), 3 * dst_h * dst_w, "destination is not 3x{dst_h}x{dst_w}");
    assert!(src_h > 0 && src_w > 0 && dst_h > 0 && dst_w > 0, "empty image");
    if (src_h, src_w) == (dst_h, dst_w) {
        let lut = unit_range_lut();
        let plane = dst_h * dst_w;
        let (r, rest) = dst.split_at_mut(plane);
        let (g, b) = rest.split_at_mut(plane);
        for (i, p) in src.chunks_exact(3).enumerate() {
            r[i] = lut[usize::from(p[0])];
            g[i] = lut[usize::from(p[1])];
            b[i] = lut[usize::from(p[2])];
        }
    } else {
        resampler.run(src, src_h, src_w, dst, dst_h, dst_w);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Resamples a single-channel image (replicated to RGB) and returns the red plane as 8-bit
    /// scale values, so expected values can be written by hand in pixel units.
    fn resample_gray(src: &[u8], src_h: usize, src_w: usize, dst_h: usize, dst_w: usize) -> Vec<f32> {
        let rgb: Vec<u8> = src.iter().flat_map(|&v| [v, v, v]).collect();
        let mut dst = vec![f32::NAN; 3 * dst_h * dst_w];
        write_rgb8(&mut Resampler::new(), &rgb, src_h, src_w, &mut dst, dst_h, dst_w);
        let plane = dst_h * dst_w;
        assert_eq!(&dst[..plane], &dst[plane..2 * plane], "channels agree");
        dst[..plane].iter().map(|v| (v + 1.0) * 127.5).collect()
    }

    fn assert_close(found: &[f32], expected: &[f32]) {
        assert_eq!(found.len(), expected.len());
        for (i, (f, e)) in found.iter().zip(expected).enumerate() {
            assert!((f - e).abs() < 1e-3, "pixel {i}: found {f}, expected {e}");
        }
    }

    #[test]
    fn direct_convert_maps_0_to_minus_1_and_255_to_1_and_goes_planar() {
        // 1x2 image: pixel 0 = (0, 255, 51), pixel 1 = (255, 0, 204).
        let src = [0u8, 255, 51, 255, 0, 204];
        let mut dst = [0.0f32; 6];
        write_rgb8(&mut Resampler::new(), &src, 1, 2, &mut dst, 1, 2);
        // 51 / 127.5 - 1 = -0.6, 204 / 127.5 - 1 = 0.6.
        assert_eq!(dst, [-1.0, 1.0, 1.0, -1.0, -0.6, 0.6]);
    }

    #[test]
    fn integer_downscale_averages_blocks() {
        // 4x4 -> 2x2: each output is the mean of a 2x2 block.
        #[rustfmt::skip]
        let src = [
            0, 10, 100, 100,
            20, 30, 100, 200,
            5, 5, 0, 0,
            5, 5, 0, 255,
        ];
        let out = resample_gray(&src, 4, 4, 2, 2);
        assert_close(&out, &[15.0, 125.0, 5.0, 63.75]);
    }

    #[test]
    fn fractional_downscale_weights_partial_pixels() {
        // 2x3 -> 2x2 keeps the centred 2x2 window [0.5, 2.5) of each row (a fractional crop),
        // then copies: out0 = (0.5 * 30 + 0.5 * 60) = 45, out1 = (0.5 * 60 + 0.5 * 90) = 75.
        let out = resample_gray(&[30, 60, 90, 30, 60, 90], 2, 3, 2, 2);
        assert_close(&out, &[45.0, 75.0, 45.0, 75.0]);
        // 3x3 -> 2x2 is the same weights on both axes: top-left = (1, .5) x (1, .5) / 2.25.
        let src = [0, 90, 0, 90, 180, 90, 0, 90, 0];
        let out = resample_gray(&src, 3, 3, 2, 2);
        // (0 * 1 + 90 * .5 + 90 * .5 + 180 * .25) / 2.25 = 135 / 2.25 = 60.
        assert_close(&out, &[60.0, 60.0, 60.0, 60.0]);
    }

    #[test]
    fn wider_source_is_centre_cropped() {
        // 2x4 -> 2x2: the centred 2x2 window is columns 1 and 2, copied as they are.
        let src = [1, 2, 3, 4, 5, 6, 7, 8];
        let out = resample_gray(&src, 2, 4, 2, 2);
        assert_close(&out, &[2.0, 3.0, 6.0, 7.0]);
    }

    #[test]
    fn taller_source_is_centre_cropped_with_fractional_edges() {
        // 3x1 -> 1x1 keeps a 1x1 window centred at row 1.5 - 0.5 = [1, 2): row 1 alone.
        assert_close(&resample_gray(&[10, 20, 30], 3, 1, 1, 1), &[20.0]);
        // 4x2 -> 1x1: window rows [1, 3), columns [0, 2): mean of rows 1 and 2.
        let src = [0, 0, 10, 20, 30, 40, 255, 255];
        assert_close(&resample_gray(&src, 4, 2, 1, 1), &[25.0]);
        // 2x1 -> 1x2 (wider target): window height 0.5, rows [0.75, 1.25): half row 0, half row 1.
        assert_close(&resample_gray(&[40, 80], 2, 1, 1, 2), &[60.0, 60.0]);
    }

    #[test]
    fn upscale_copies_and_blends_at_straddles() {
        // 1x2 -> 1x3: footprints [0, 2/3), [2/3, 4/3), [4/3, 2).
        // Middle: (1/3 * 30 + 1/3 * 90) / (2/3) = 60.
        assert_close(&resample_gray(&[30, 90], 1, 2, 1, 3), &[30.0, 60.0, 90.0]);
    }

    #[test]
    fn taps_sum_to_one_for_camera_sizes() {
        for (src_h, src_w) in [(720, 1280), (480, 640), (100, 100), (7, 13), (1, 2)] {
            let mut r = Resampler::new();
            r.prepare(src_h, src_w, 128, 128);
            for (axis, len) in [(&r.rows, src_h), (&r.cols, src_w)] {
                for i in 0..128 {
                    let sum: f32 = axis.weights(i).iter().sum();
                    assert!((sum - 1.0).abs() < 1e-4, "{src_h}x{src_w}: output {i} sums to {sum}");
                    assert!(axis.first[i] + axis.width <= len, "{src_h}x{src_w}: output {i} overruns");
                }
            }
            assert!(r.col_range.1 <= src_w);
        }
    }

    #[test]
    fn flat_frames_stay_flat_at_any_size() {
        let src = vec![200u8; 720 * 1280 * 3];
        let mut dst = vec![0.0f32; 3 * 128 * 128];
        write_rgb8(&mut Resampler::new(), &src, 720, 1280, &mut dst, 128, 128);
        let expected = 200.0 / 127.5 - 1.0;
        assert!(dst.iter().all(|v| (v - expected).abs() < 1e-5));
    }
}
