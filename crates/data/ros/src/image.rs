//! Camera images to wmwatch frames: RGB, 8 bits per channel, HWC, at one target size.
//!
//! `sensor_msgs/msg/Image` in `rgb8`, `bgr8`, `rgba8`, `bgra8`, `mono8` (also `8UC1`) is
//! converted to RGB honouring `step` (row padding); `sensor_msgs/msg/CompressedImage` holding a
//! JPEG or PNG is decoded. The result is then resized to the target size by **area
//! averaging**: each output pixel is the mean of the input area it covers, partly covered input
//! pixels weighted by the covered fraction, rounded half up (OpenCV's `INTER_AREA` rule for
//! shrinking, which is what cameras into a 64–128 px world model need; enlarging with it
//! blends only at pixel borders). Same size in and out copies the pixels unchanged.

use std::fmt;
use std::str::FromStr;

use crate::msg::{CompressedImage, Image};

/// A target image size, written `WxH` (e.g. `64x64`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub struct ImageSize {
    /// Width in pixels.
    pub width: u32,
    /// Height in pixels.
    pub height: u32,
}

impl ImageSize {
    /// Bytes of an RGB8 image of this size.
    pub fn rgb_len(self) -> usize {
        self.width as usize * self.height as usize * 3
    }
}

impl fmt::Display for ImageSize {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{}x{}", self.width, self.height)
    }
}

impl FromStr for ImageSize {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        let bad = || format!("image size {s:?}: expected WxH with 1..=2048 pixels each, e.g. 64x64");
        let (w, h) = s.split_once(['x', 'X']).ok_or_else(bad)?;
        let w: u32 = w.trim().parse().map_err(|_| bad())?;
        let h: u32 = h.trim().parse().map_err(|_| bad())?;
        if !(1..=2048).contains(&w) || !(1..=2048).contains(&h) {
            return Err(bad());
        }
        Ok(Self { width: w, height: h })
    }
}

/// Why an image could not be converted.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[non_exhaustive]
pub enum ImageError {
    /// `sensor_msgs/msg/Image` with an encoding wmwatch does not convert.
    #[error("unknown image encoding {encoding:?} (wmwatch reads rgb8, bgr8, rgba8, bgra8, mono8, 8UC1)")]
    UnknownEncoding {
        /// The encoding field.
        encoding: String,
    },
    /// A compressed image whose format is neither JPEG nor PNG.
    #[error("unknown compressed image format {format:?} (wmwatch reads jpeg and png)")]
    UnknownFormat {
        /// The format field.
        format: String,
    },
    /// Width, height, step and data length do not agree.
    #[error(
        "{width}x{height} {encoding} with step {step} needs {} data bytes (step >= {}), found {data_len}",
        *step as usize * *height as usize, *width as usize * bpp
    )]
    Geometry {
        /// Width.
        width: u32,
        /// Height.
        height: u32,
        /// Encoding.
        encoding: String,
        /// Bytes per pixel of the encoding.
        bpp: usize,
        /// Row bytes.
        step: u32,
        /// Data bytes present.
        data_len: usize,
    },
    /// A zero-sized or over-large image.
    #[error("image of {width}x{height} pixels (each side must be 1..=16384)")]
    Size {
        /// Width.
        width: u32,
        /// Height.
        height: u32,
    },
    /// The JPEG or PNG data did not decode.
    #[error("{format} data did not decode: {reason}")]
    Decode {
        /// `jpeg` or `png`.
        format: &'static str,
        /// The decoder's message.
        reason: String,
    },
}

/// Largest side accepted from a message (a bound against absurd allocations).
const MAX_INPUT_SIDE: u32 = 16384;

/// An RGB8 HWC image.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Rgb {
    /// Width.
    pub width: u32,
    /// Height.
    pub height: u32,
    /// `width × height × 3` bytes.
    pub data: Vec<u8>,
}

/// Channel order and count of a raw encoding: (bytes per pixel, index of R, G, B).
fn layout(encoding: &str) -> Option<(usize, [usize; 3])> {
    Some(match encoding {
        "rgb8" => (3, [0, 1, 2]),
        "bgr8" => (3, [2, 1, 0]),
        "rgba8" => (4, [0, 1, 2]),
        "bgra8" => (4, [2, 1, 0]),
        "mono8" | "8UC1" => (1, [0, 0, 0]),
        _ => return None,
    })
}

/// `sensor_msgs/msg/Image` to RGB at its own size.
pub fn raw_to_rgb(img: &Image) -> Result<Rgb, ImageError> {
    let (bpp, idx) =
        layout(&img.encoding).ok_or_else(|| ImageError::UnknownEncoding { encoding: img.encoding.clone() })?;
    check_size(img.width, img.height)?;
    let (w, h, step) = (img.width as usize, img.height as usize, img.step as usize);
    if step < w * bpp || img.data.len() != step * h {
        return Err(ImageError::Geometry {
            width: img.width,
            height: img.height,
            encoding: img.encoding.clone(),
            bpp,
            step: img.step,
            data_len: img.data.len(),
        });
    }
    let mut data = Vec::with_capacity(w * h * 3);
    for row in img.data.chunks_exact(step) {
        for px in row[..w * bpp].chunks_exact(bpp) {
            data.extend([px[idx[0]], px[idx[1]], px[idx[2]]]);
        }
    }
    Ok(Rgb { width: img.width, height: img.height, data })
}

fn check_size(width: u32, height: u32) -> Result<(), ImageError> {
    if width == 0 || height == 0 || width > MAX_INPUT_SIDE || height > MAX_INPUT_SIDE {
        return Err(ImageError::Size { width, height });
    }
    Ok(())
}

/// Which codec a `CompressedImage` holds: from its `format` field (`jpeg`, `png`, or
/// image_transport's `"bgr8; jpeg compressed bgr8"`), else from the data's magic bytes when
/// the field is empty.
fn codec(msg: &CompressedImage) -> Result<&'static str, ImageError> {
    let f = msg.format.to_ascii_lowercase();
    if f.contains("jpeg") || f.contains("jpg") {
        Ok("jpeg")
    } else if f.contains("png") {
        Ok("png")
    } else if f.trim().is_empty() && msg.data.starts_with(&[0xff, 0xd8]) {
        Ok("jpeg")
    } else if f.trim().is_empty() && msg.data.starts_with(b"\x89PNG") {
        Ok("png")
    } else {
        Err(ImageError::UnknownFormat { format: msg.format.clone() })
    }
}

/// `sensor_msgs/msg/CompressedImage` (JPEG or PNG) to RGB at its own size.
pub fn compressed_to_rgb(msg: &CompressedImage) -> Result<Rgb, ImageError> {
    match codec(msg)? {
        "jpeg" => decode_jpeg(&msg.data),
        _ => decode_png(&msg.data),
    }
}

fn decode_jpeg(data: &[u8]) -> Result<Rgb, ImageError> {
    let err = |reason: String| ImageError::Decode { format: "jpeg", reason };
    let mut dec = jpeg_decoder::Decoder::new(data);
    dec.read_info().map_err(|e| err(e.to_string()))?;
    let info = dec.info().ok_or_else(|| err("no image header".into()))?;
    check_size(u32::from(info.width), u32::from(info.height))?;
    let px = dec.decode().map_err(|e| err(e.to_string()))?;
    let (w, h) = (u32::from(info.width), u32::from(info.height));
    let data = match info.pixel_format {
        jpeg_decoder::PixelFormat::RGB24 => px,
        jpeg_decoder::PixelFormat::L8 => px.iter().flat_map(|&g| [g, g, g]).collect(),
        // Big-endian 16-bit grey: keep the high byte.
        jpeg_decoder::PixelFormat::L16 => px.chunks_exact(2).flat_map(|g| [g[0], g[0], g[0]]).collect(),
        // Adobe CMYK JPEGs store inverted values; jpeg-decoder hands them back as stored.
        jpeg_decoder::PixelFormat::CMYK32 => px
            .chunks_exact(4)
            .flat_map(|p| {
                let k = u16::from(p[3]);
                [p[0], p[1], p[2]].map(|c| ((u16::from(c) * k + 127) / 255) as u8)
            })
            .collect(),
    };
    if data.len() != w as usize * h as usize * 3 {
        return Err(err(format!("decoded {} bytes for {w}x{h}", data.len())));
    }
    Ok(Rgb { width: w, height: h, data })
}

fn decode_png(data: &[u8]) -> Result<Rgb, ImageError> {
    let err = |reason: String| ImageError::Decode { format: "png", reason };
    let mut dec = png::Decoder::new(std::io::Cursor::new(data));
    dec.set_transformations(png::Transformations::EXPAND | png::Transformations::STRIP_16);
    let mut reader = dec.read_info().map_err(|e| err(e.to_string()))?;
    let (w, h) = (reader.info().width, reader.info().height);
    check_size(w, h)?;
    let mut buf = vec![0; reader.output_buffer_size().ok_or_else(|| err("image too large".into()))?];
    let frame = reader.next_frame(&mut buf).map_err(|e| err(e.to_string()))?;
    let buf = &buf[..frame.buffer_size()];
    let data: Vec<u8> = match frame.color_type {
        png::ColorType::Rgb => buf.to_vec(),
        png::ColorType::Rgba => buf.chunks_exact(4).flat_map(|p| [p[0], p[1], p[2]]).collect(),
        png::ColorType::Grayscale => buf.iter().flat_map(|&g| [g, g, g]).collect(),
        png::ColorType::GrayscaleAlpha => buf.chunks_exact(2).flat_map(|p| [p[0], p[0], p[0]]).collect(),
        png::ColorType::Indexed => return Err(err("palette not expanded".into())),
    };
    if data.len() != w as usize * h as usize * 3 {
        return Err(err(format!("decoded {} bytes for {w}x{h}", data.len())));
    }
    Ok(Rgb { width: w, height: h, data })
}

/// Resizes RGB8 HWC to `to` by area averaging (see the module docs).
pub fn resize_area(img: &Rgb, to: ImageSize) -> Vec<u8> {
    if (img.width, img.height) == (to.width, to.height) {
        return img.data.clone();
    }
    let xs = weights(img.width as usize, to.width as usize);
    let ys = weights(img.height as usize, to.height as usize);
    let in_w = img.width as usize;
    // Rows first, into f32, then columns.
    let mut tmp = vec![0f32; in_w * to.height as usize * 3];
    for (oy, taps) in ys.iter().enumerate() {
        let out = &mut tmp[oy * in_w * 3..(oy + 1) * in_w * 3];
        for &(iy, wgt) in taps {
            let row = &img.data[iy * in_w * 3..(iy + 1) * in_w * 3];
            for (o, &v) in out.iter_mut().zip(row) {
                *o += wgt * f32::from(v);
            }
        }
    }
    let mut out = Vec::with_capacity(to.rgb_len());
    for oy in 0..to.height as usize {
        let row = &tmp[oy * in_w * 3..(oy + 1) * in_w * 3];
        for taps in &xs {
            let mut acc = [0f32; 3];
            for &(ix, wgt) in taps {
                for c in 0..3 {
                    acc[c] += wgt * row[ix * 3 + c];
                }
            }
            out.extend(acc.map(|v| (v + 0.5).floor().clamp(0.0, 255.0) as u8));
        }
    }
    out
}

/// For each output index, the input indices it covers and their weights (summing to 1).
fn weights(n_in: usize, n_out: usize) -> Vec<Vec<(usize, f32)>> {
    let scale = n_in as f64 / n_out as f64;
    (0..n_out)
        .map(|o| {
            let (lo, hi) = (o as f64 * scale, (o + 1) as f64 * scale);
            let mut taps = Vec::new();
            let mut i = lo.floor() as usize;
            while (i as f64) < hi && i < n_in {
                let cover = (hi.min(i as f64 + 1.0) - lo.max(i as f64)).max(0.0);
                if cover > 1e-12 {
                    taps.push((i, (cover / scale) as f32));
                }
                i += 1;
            }
            taps
        })
        .collect()
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)] // tests fail loudly
    use super::*;

    fn image(encoding: &str, width: u32, height: u32, step: u32, data: Vec<u8>) -> Image {
        Image { encoding: encoding.into(), width, height, step, data, ..Default::default() }
    }

    #[test]
    fn raw_encodings_become_rgb_and_padding_is_skipped() {
        // 2x2 bgr8 with 2 bytes of padding per row (step 8).
        let bgr = image("bgr8", 2, 2, 8, vec![1, 2, 3, 4, 5, 6, 99, 99, 7, 8, 9, 10, 11, 12, 99, 99]);
        assert_eq!(raw_to_rgb(&bgr).unwrap().data, [3, 2, 1, 6, 5, 4, 9, 8, 7, 12, 11, 10]);
        let mono = image("mono8", 2, 1, 2, vec![10, 20]);
        assert_eq!(raw_to_rgb(&mono).unwrap().data, [10, 10, 10, 20, 20, 20]);
        let rgba = image("rgba8", 1, 1, 4, vec![1, 2, 3, 255]);
        assert_eq!(raw_to_rgb(&rgba).unwrap().data, [1, 2, 3]);
        let bgra = image("bgra8", 1, 1, 4, vec![1, 2, 3, 255]);
        assert_eq!(raw_to_rgb(&bgra).unwrap().data, [3, 2, 1]);
    }

    #[test]
    fn bad_images_say_why() {
        let e = raw_to_rgb(&image("yuv422", 2, 1, 4, vec![0; 4])).unwrap_err();
        assert_eq!(e, ImageError::UnknownEncoding { encoding: "yuv422".into() });
        assert!(e.to_string().contains("\"yuv422\""), "{e}");
        let e = raw_to_rgb(&image("rgb8", 2, 2, 5, vec![0; 10])).unwrap_err();
        assert!(matches!(e, ImageError::Geometry { .. }), "{e}");
        assert!(e.to_string().contains("step >= 6"), "{e}");
        let e = raw_to_rgb(&image("rgb8", 2, 2, 6, vec![0; 11])).unwrap_err();
        assert!(e.to_string().contains("needs 12 data bytes"), "{e}");
        assert!(matches!(raw_to_rgb(&image("rgb8", 0, 2, 0, vec![])), Err(ImageError::Size { .. })));
        let c = CompressedImage { format: "tiff".into(), data: vec![1, 2], ..Default::default() };
        assert!(matches!(compressed_to_rgb(&c), Err(ImageError::UnknownFormat { .. })));
        let c = CompressedImage { format: "jpeg".into(), data: vec![0xff, 0xd8, 0], ..Default::default() };
        assert!(matches!(compressed_to_rgb(&c), Err(ImageError::Decode { format: "jpeg", .. })));
    }

    #[test]
    fn area_resize_by_hand() {
        // 4x2 -> 2x1: each output pixel averages a 2x2 block.
        let mut data = Vec::new();
        for v in [0u8, 10, 20, 30, 40, 50, 60, 71] {
            data.extend([v, 255 - v, 1]);
        }
        let img = Rgb { width: 4, height: 2, data };
        let out = resize_area(&img, ImageSize { width: 2, height: 1 });
        // (0+10+40+50)/4 = 25; (20+30+60+71)/4 = 45.25 -> 45; G = 255 - R (230, 209.75 -> 210).
        assert_eq!(out, [25, 230, 1, 45, 210, 1]);
        // 3 -> 2 in x: output 0 covers input 0 fully and half of 1: (0 + 0.5*30)/1.5 = 10.
        let img = Rgb { width: 3, height: 1, data: vec![0, 0, 0, 30, 30, 30, 90, 90, 90] };
        let out = resize_area(&img, ImageSize { width: 2, height: 1 });
        assert_eq!(out, [10, 10, 10, 70, 70, 70]);
        // 1 -> 2 enlarges by copying.
        let img = Rgb { width: 1, height: 1, data: vec![7, 8, 9] };
        assert_eq!(resize_area(&img, ImageSize { width: 2, height: 2 }), [7, 8, 9].repeat(4));
    }

    #[test]
    fn png_decodes_through_the_crate() {
        let rgb: Vec<u8> = (0..2 * 3 * 3).map(|i| i as u8 * 10).collect();
        let mut png_bytes = Vec::new();
        {
            let mut enc = png::Encoder::new(&mut png_bytes, 3, 2);
            enc.set_color(png::ColorType::Rgb);
            let mut w = enc.write_header().unwrap();
            w.write_image_data(&rgb).unwrap();
        }
        let c = CompressedImage { format: "rgb8; png compressed rgb8".into(), data: png_bytes, ..Default::default() };
        let out = compressed_to_rgb(&c).unwrap();
        assert_eq!((out.width, out.height), (3, 2));
        assert_eq!(out.data, rgb);
    }

    #[test]
    fn sizes_parse() {
        assert_eq!("64x48".parse::<ImageSize>().unwrap(), ImageSize { width: 64, height: 48 });
        assert!("64".parse::<ImageSize>().is_err());
        assert!("0x4".parse::<ImageSize>().is_err());
    }
}
