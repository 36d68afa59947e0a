//! A 5x7 bitmap font for labels in generated images (contact sheets, plots), so that no
//! font file or font library is needed. Upper-case letters, digits and `- = . : % @ / ( )`.

/// Glyph rows, top to bottom, 5 bits each (bit 4 = leftmost pixel).
fn glyph(c: char) -> [u8; 7] {
    match c.to_ascii_uppercase() {
        'A' => [14, 17, 17, 31, 17, 17, 17],
        'B' => [30, 17, 17, 30, 17, 17, 30],
        'C' => [14, 17, 16, 16, 16, 17, 14],
        'D' => [30, 17, 17, 17, 17, 17, 30],
        'E' => [31, 16, 16, 30, 16, 16, 31],
        'F' => [31, 16, 16, 30, 16, 16, 16],
        'G' => [14, 17, 16, 23, 17, 17, 15],
        'H' => [17, 17, 17, 31, 17, 17, 17],
        'I' => [14, 4, 4, 4, 4, 4, 14],
        'J' => [7, 2, 2, 2, 2, 18, 12],
        'K' => [17, 18, 20, 24, 20, 18, 17],
        'L' => [16, 16, 16, 16, 16, 16, 31],
        'M' => [17, 27, 21, 21, 17, 17, 17],
        'N' => [17, 17, 25, 21, 19, 17, 17],
        'O' => [14, 17, 17, 17, 17, 17, 14],
        'P' => [30, 17, 17, 30, 16, 16, 16],
        'Q' => [14, 17, 17, 17, 21, 18, 13],
        'R' => [30, 17, 17, 30, 20, 18, 17],
        'S' => [15, 16, 16, 14, 1, 1, 30],
        'T' => [31, 4, 4, 4, 4, 4, 4],
        'U' => [17, 17, 17, 17, 17, 17, 14],
        'V' => [17, 17, 17, 17, 17, 10, 4],
        'W' => [17, 17, 17, 21, 21, 21, 10],
        'X' => [17, 17, 10, 4, 10, 17, 17],
        'Y' => [17, 17, 10, 4, 4, 4, 4],
        'Z' => [31, 1, 2, 4, 8, 16, 31],
        '0' => [14, 17, 19, 21, 25, 17, 14],
        '1' => [4, 12, 4, 4, 4, 4, 14],
        '2' => [14, 17, 1, 2, 4, 8, 31],
        '3' => [31, 2, 4, 2, 1, 17, 14],
        '4' => [2, 6, 10, 18, 31, 2, 2],
        '5' => [31, 16, 30, 1, 1, 17, 14],
        '6' => [6, 8, 16, 30, 17, 17, 14],
        '7' => [31, 1, 2, 4, 8, 8, 8],
        '8' => [14, 17, 17, 14, 17, 17, 14],
        '9' => [14, 17, 17, 15, 1, 2, 12],
        '-' => [0, 0, 0, 31, 0, 0, 0],
        '=' => [0, 0, 31, 0, 31, 0, 0],
        '.' => [0, 0, 0, 0, 0, 12, 12],
        ':' => [0, 12, 12, 0, 12, 12, 0],
        '%' => [24, 25, 2, 4, 8, 19, 3],
        '@' => [14, 17, 23, 21, 23, 16, 14],
        '/' => [0, 1, 2, 4, 8, 16, 0],
        '(' => [2, 4, 8, 8, 8, 4, 2],
        ')' => [8, 4, 2, 2, 2, 4, 8],
        '+' => [0, 4, 4, 31, 4, 4, 0],
        _ => [0; 7],
    }
}

/// Width in pixels of `text` at `scale` (6 columns per character, the last without its gap).
pub fn text_width(text: &str, scale: usize) -> usize {
    (text.chars().count() * 6).saturating_sub(1) * scale
}

/// Draws `text` into an RGB image (`width` pixels per row) with its top-left at (x, y),
/// clipping at the image's edges.
pub fn draw_text(rgb: &mut [u8], width: usize, x: usize, y: usize, text: &str, scale: usize, color: [u8; 3]) {
    draw_text_px(rgb, 3, width, x, y, text, scale, &color);
}

/// Like [`draw_text`] for images of `channels` bytes per pixel (3 = RGB, 4 = RGBA); `color`
/// has that many bytes.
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
    let height = img.len() / (width * channels);
    for (i, c) in text.chars().enumerate() {
        let rows = glyph(c);
        for (ry, bits) in rows.iter().enumerate() {
            for rx in 0..5 {
                if bits & (1 << (4 - rx)) == 0 {
                    continue;
                }
                for dy in 0..scale {
                    for dx in 0..scale {
                        let (px, py) = (x + (i * 6 + rx) * scale + dx, y + ry * scale + dy);
                        if px < width && py < height {
                            let at = (py * width + px) * channels;
                            img[at..at + channels].copy_from_slice(color);
                        }
                    }
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn draws_the_one_glyph_by_hand() {
        // "1" at scale 1: rows 4,12,4,4,4,4,14 -> the column x=2 is lit on every row.
        let (w, h) = (8, 8);
        let mut img = vec![0u8; w * h * 3];
        draw_text(&mut img, w, 0, 0, "1", 1, [255, 255, 255]);
        let lit = |x: usize, y: usize| img[(y * w + x) * 3] == 255;
        assert!((0..7).all(|y| lit(2, y)));
        assert!(lit(1, 1) && !lit(1, 0) && lit(1, 6) && lit(3, 6) && !lit(4, 3));
        assert_eq!(text_width("ab", 2), 22);
    }
}
