//! Images stored in the parquet table (`dtype: image`): PNG bytes decoded to RGB8, and a
//! bilinear resize to the import's frame size.

/// Why an image cell could not be decoded.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum ImageError {
    /// Not a PNG (LeRobot embeds PNG; other formats are not read).
    #[error("not a PNG image (first bytes {magic:02x?}); only PNG is read")]
    NotPng {
        /// The first bytes.
        magic: Vec<u8>,
    },
    /// The PNG is corrupt.
    #[error("PNG: {0}")]
    Png(#[from] png::DecodingError),
}

const PNG_MAGIC: [u8; 8] = [0x89, b'P', b'N', b'G', b'\r', b'\n', 0x1a, b'\n'];

/// Decodes PNG bytes (any colour type and depth: expanded, 16-bit stripped, alpha dropped,
/// grey repeated) into `width x height` RGB8, resized bilinearly when the PNG is another size.
pub fn decode_png_rgb(bytes: &[u8], width: u32, height: u32) -> Result<Vec<u8>, ImageError> {
    if !bytes.starts_with(&PNG_MAGIC) {
        return Err(ImageError::NotPng { magic: bytes.iter().take(8).copied().collect() });
    }
    let mut decoder = png::Decoder::new(std::io::Cursor::new(bytes));
    decoder.set_transformations(png::Transformations::EXPAND | png::Transformations::STRIP_16);
    let mut reader = decoder.read_info()?;
    let mut buf = vec![0; reader.output_buffer_size().unwrap_or(0)];
    let out = reader.next_frame(&mut buf)?;
    buf.truncate(out.buffer_size());
    let (w, h) = (out.width, out.height);
    let rgb: Vec<u8> = match out.color_type {
        png::ColorType::Rgb => buf,
        png::ColorType::Rgba => buf.chunks_exact(4).flat_map(|p| [p[0], p[1], p[2]]).collect(),
        png::ColorType::Grayscale => buf.iter().flat_map(|&g| [g, g, g]).collect(),
        png::ColorType::GrayscaleAlpha => buf.chunks_exact(2).flat_map(|p| [p[0], p[0], p[0]]).collect(),
        // EXPAND turns palettes into RGB(A); kept for completeness.
        png::ColorType::Indexed => buf.iter().flat_map(|&g| [g, g, g]).collect(),
    };
    Ok(if (w, h) == (width, height) { rgb } else { resize_rgb(&rgb, w, h, width, height) })
}

/// Bilinear resize of RGB8 `src` (`sw x sh`) to `dw x dh`, sampling at pixel centres (the
/// convention of OpenCV's `INTER_LINEAR` and GStreamer's `videoscale` bilinear method).
pub fn resize_rgb(src: &[u8], sw: u32, sh: u32, dw: u32, dh: u32) -> Vec<u8> {
    let (sw, sh, dw, dh) = (sw as usize, sh as usize, dw as usize, dh as usize);
    let mut out = vec![0u8; dw * dh * 3];
    if sw == 0 || sh == 0 {
        return out;
    }
    // Source coordinate and weight of each destination column and row.
    let axis = |d: usize, s: usize| -> Vec<(usize, usize, f32)> {
        (0..d)
            .map(|i| {
                let x = ((i as f32 + 0.5) * s as f32 / d as f32 - 0.5).clamp(0.0, (s - 1) as f32);
                let x0 = x.floor() as usize;
                (x0, (x0 + 1).min(s - 1), x - x0 as f32)
            })
            .collect()
    };
    let (xs, ys) = (axis(dw, sw), axis(dh, sh));
    for (y, &(y0, y1, fy)) in ys.iter().enumerate() {
        for (x, &(x0, x1, fx)) in xs.iter().enumerate() {
            for c in 0..3 {
                let p = |yy: usize, xx: usize| f32::from(src[(yy * sw + xx) * 3 + c]);
                let top = p(y0, x0) * (1.0 - fx) + p(y0, x1) * fx;
                let bottom = p(y1, x0) * (1.0 - fx) + p(y1, x1) * fx;
                out[(y * dw + x) * 3 + c] = (top * (1.0 - fy) + bottom * fy).round() as u8;
            }
        }
    }
    out
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)] // a test: a failed unwrap is a failed test
    use super::*;

    fn png(w: u32, h: u32, color: png::ColorType, data: &[u8]) -> Vec<u8> {
        let mut out = Vec::new();
        let mut enc = png::Encoder::new(&mut out, w, h);
        enc.set_color(color);
        enc.set_depth(png::BitDepth::Eight);
        let mut wr = enc.write_header().unwrap();
        wr.write_image_data(data).unwrap();
        wr.finish().unwrap();
        out
    }

    #[test]
    fn rgba_and_grey_become_rgb() {
        let rgba = png(2, 1, png::ColorType::Rgba, &[1, 2, 3, 255, 4, 5, 6, 0]);
        assert_eq!(decode_png_rgb(&rgba, 2, 1).unwrap(), vec![1, 2, 3, 4, 5, 6]);
        let grey = png(1, 1, png::ColorType::Grayscale, &[9]);
        assert_eq!(decode_png_rgb(&grey, 1, 1).unwrap(), vec![9, 9, 9]);
        assert!(matches!(decode_png_rgb(b"\xff\xd8\xff\xe0jpeg", 1, 1), Err(ImageError::NotPng { .. })));
    }

    #[test]
    fn resize_matches_hand_computed_values() {
        // A 2x1 image (0 and 100 in red) upscaled to 4x1: centres at source x = -0.25 (clamped
        // to 0), 0.25, 0.75, 1.25 (clamped to 1) -> 0, 25, 75, 100.
        let src = [0, 0, 0, 100, 0, 0];
        let out = resize_rgb(&src, 2, 1, 4, 1);
        assert_eq!(out.chunks(3).map(|p| p[0]).collect::<Vec<_>>(), vec![0, 25, 75, 100]);
        // Halving a 4x2 block of one colour keeps the colour.
        let flat = [7u8, 8, 9].repeat(8);
        assert_eq!(resize_rgb(&flat, 4, 2, 2, 1), vec![7, 8, 9, 7, 8, 9]);
    }
}
