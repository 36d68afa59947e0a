//! Text for generated images (contact sheets, plots) in DejaVu Sans, whose bytes the `dejavu`
//! crate embeds, so no font file or system font is read at run time. Every character the font
//! has renders: lower and upper case, digits, punctuation, Greek (α, σ, μ), `±`.
//!
//! [`draw_text`] stamps text straight into a caller's RGB buffer; the charts' plotters backend
//! lays out and rasterises its text with the same functions. Sizes keep the contract of the
//! 5x7 bitmap font this replaces: at `scale` s, capitals are about 7·s pixels tall, with their
//! top at the given y.

use std::sync::OnceLock;

use ab_glyph::{Font, FontRef, PxScale, ScaleFont, point};

/// Line height (ascent + descent) in pixels per unit of `scale`; 11 gives capitals of ~6.9 px.
const PX_PER_SCALE: f32 = 11.0;

/// DejaVu Sans, regular or bold.
pub(crate) fn face(bold: bool) -> &'static FontRef<'static> {
    static REGULAR: OnceLock<FontRef<'static>> = OnceLock::new();
    static BOLD: OnceLock<FontRef<'static>> = OnceLock::new();
    let (cell, bytes) = if bold { (&BOLD, dejavu::sans::bold()) } else { (&REGULAR, dejavu::sans::regular()) };
    cell.get_or_init(|| FontRef::try_from_slice(bytes).expect("the dejavu crate's DejaVu Sans parses"))
}

/// Width in pixels of `text` in `face` with a line height of `px` (advances and kerning).
pub(crate) fn advance(face: &FontRef<'static>, px: f32, text: &str) -> f32 {
    let font = face.as_scaled(PxScale::from(px));
    let mut width = 0.0f32;
    let mut prev = None;
    for c in text.chars() {
        let id = font.glyph_id(c);
        if let Some(p) = prev {
            width += font.kern(p, id);
        }
        width += font.h_advance(id);
        prev = Some(id);
    }
    width
}

/// Ascent (above the baseline) of a line of height `px`, in pixels.
pub(crate) fn ascent(face: &FontRef<'static>, px: f32) -> f32 {
    face.as_scaled(PxScale::from(px)).ascent()
}

/// Rasterises `text` in `face` at line height `px` with the caret starting at (x, baseline),
/// calling `put(x, y, coverage)` for each pixel a glyph touches (coverage in (0, 1]).
pub(crate) fn raster(
    face: &FontRef<'static>,
    px: f32,
    (x, baseline): (f32, f32),
    text: &str,
    mut put: impl FnMut(i32, i32, f32),
) {
    let font = face.as_scaled(PxScale::from(px));
    let mut caret = x;
    let mut prev = None;
    for c in text.chars() {
        let id = font.glyph_id(c);
        if let Some(p) = prev {
            caret += font.kern(p, id);
        }
        prev = Some(id);
        let glyph = id.with_scale_and_position(font.scale(), point(caret, baseline));
        caret += font.h_advance(id);
        let Some(outline) = font.outline_glyph(glyph) else { continue };
        let bounds = outline.px_bounds();
        let (x0, y0) = (bounds.min.x as i32, bounds.min.y as i32);
        outline.draw(|gx, gy, coverage| {
            if coverage > 0.0 {
                put(x0 + gx as i32, y0 + gy as i32, coverage.min(1.0));
            }
        });
    }
}

fn px_of(scale: usize) -> f32 {
    PX_PER_SCALE * scale.max(1) as f32
}

/// Width in pixels of `text` at `scale` (advances and kerning, rounded up).
pub fn text_width(text: &str, scale: usize) -> usize {
    advance(face(false), px_of(scale), text).ceil().max(0.0) as usize
}

/// Draws `text` into an RGB image (`width` pixels per row) with the top of its capitals at
/// (x, y), anti-aliased over what is there, clipping at the image's edges.
pub fn draw_text(rgb: &mut [u8], width: usize, x: usize, y: usize, text: &str, scale: usize, color: [u8; 3]) {
    draw_text_px(rgb, 3, width, x, y, text, scale, &color);
}

/// Like [`draw_text`] for images of `channels` bytes per pixel (3 = RGB, 4 = RGBA); `color`
/// has that many bytes (an alpha byte is blended like the others).
#[allow(clippy::too_many_arguments)]
pub fn draw_text_px(
    img: &mut [u8],
    channels: usize,
    width: usize,
    x: usize,
    y: usize,
    text: &str,
    scale: usize,
    color: &[u8],
) {
    if width == 0 || channels == 0 {
        return;
    }
    let height = img.len() / (width * channels);
    let (face, px) = (face(false), px_of(scale));
    // The baseline sits one capital height below y: measure it on 'H'.
    let font = face.as_scaled(PxScale::from(px));
    let cap = font.outline_glyph(font.scaled_glyph('H')).map(|g| -g.px_bounds().min.y).unwrap_or_else(|| font.ascent());
    raster(face, px, (x as f32, y as f32 + cap), text, |px, py, a| {
        if px < 0 || py < 0 || px as usize >= width || py as usize >= height {
            return;
        }
        let at = (py as usize * width + px as usize) * channels;
        for (dst, &src) in img[at..at + channels].iter_mut().zip(color) {
            *dst = (f32::from(*dst) * (1.0 - a) + f32::from(src) * a).round() as u8;
        }
    });
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The characters labels use: every one must draw something, and no two alike.
    const CHARSET: &str = "abcdefghijklmnopqrstuvwxyzABCDEFGHIJKLMNOPQRSTUVWXYZ0123456789()[]:;,.%±_-/+=<>ασμ";

    fn render(text: &str, scale: usize) -> (usize, Vec<u8>) {
        let (w, h) = (text_width(text, scale) + 4, 16 * scale);
        let mut img = vec![255u8; w * h * 3];
        draw_text(&mut img, w, 2, 2 * scale, text, scale, [0, 0, 0]);
        (w, img)
    }

    #[test]
    fn every_label_character_draws_and_no_two_alike() {
        let mut seen: Vec<(char, Vec<u8>)> = vec![];
        for c in CHARSET.chars() {
            let s = c.to_string();
            assert!(text_width(&s, 2) > 0, "{c:?} has no advance");
            let (_, img) = render(&s, 2);
            let ink = img.iter().filter(|v| **v < 128).count();
            assert!(ink > 0, "{c:?} drew no dark pixel");
            // Bitmaps of the same width-independent size, so that distinct glyphs compare.
            let mut fixed = vec![255u8; 40 * 32 * 3];
            draw_text(&mut fixed, 40, 4, 4, &s, 2, [0, 0, 0]);
            if let Some((other, _)) = seen.iter().find(|(_, b)| *b == fixed) {
                panic!("{c:?} and {other:?} draw the same bitmap");
            }
            seen.push((c, fixed));
        }
        // A character the font lacks still advances (the font's box), so layout stays sane.
        assert!(text_width("a\u{10FFFF}b", 2) > text_width("ab", 2));
    }

    #[test]
    fn capitals_are_seven_pixels_per_scale_with_their_top_at_y() {
        for scale in [1, 2, 3] {
            let (w, img) = render("H", scale);
            let rows: Vec<usize> =
                (0..img.len() / (w * 3)).filter(|y| (0..w).any(|x| img[(y * w + x) * 3] < 128)).collect();
            let (top, bottom) = (rows[0], *rows.last().unwrap());
            assert_eq!(top, 2 * scale, "top of H at scale {scale}");
            let tall = bottom + 1 - top;
            assert!((6 * scale..=8 * scale).contains(&tall), "H is {tall} px tall at scale {scale}");
        }
        // Lower case is narrower than upper case, and width grows with scale.
        assert!(text_width("abc", 2) < text_width("ABC", 2));
        assert!(text_width("abc", 1) * 2 <= text_width("abc", 2) + 2);
    }

    #[test]
    fn clips_at_the_edges_and_blends_over_the_background() {
        let (w, h) = (10, 10);
        let mut img = vec![200u8; w * h * 3];
        draw_text(&mut img, w, 6, 6, "Wide text past the edge", 2, [0, 0, 0]);
        assert!(img.iter().any(|v| *v < 100), "something drawn inside");
        // Four channels: the alpha byte is written like the colour bytes.
        let mut rgba = vec![0u8; 20 * 20 * 4];
        draw_text_px(&mut rgba, 4, 20, 2, 2, "I", 2, &[255, 0, 0, 255]);
        assert!(rgba.chunks(4).any(|p| p == [255, 0, 0, 255]));
        assert!(rgba.chunks(4).all(|p| p[1] == 0 && p[2] == 0 && p[0] == p[3]));
    }
}
