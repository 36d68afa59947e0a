//! plotters' bitmap backend with its text drawn by [`crate::font`]: plotters lays out the chart
//! and asks the backend for text sizes and text, and this backend answers in DejaVu Sans with
//! the glyphs' own side bearings and kerning (plotters' ab_glyph path drops the bearings, which
//! spaces letters unevenly). Everything else goes to [`BitMapBackend`] unchanged.

use plotters::prelude::BitMapBackend;
use plotters_backend::text_anchor::{HPos, VPos};
use plotters_backend::{
    BackendColor, BackendCoord, BackendStyle, BackendTextStyle, DrawingBackend, DrawingErrorKind, FontStyle,
};

use crate::font;

/// A [`BitMapBackend`] (RGB, in memory) whose text is DejaVu Sans.
pub(crate) struct Bitmap<'b>(pub(crate) BitMapBackend<'b>);

type Failed<'b> = DrawingErrorKind<<BitMapBackend<'b> as DrawingBackend>::ErrorType>;

fn face_and_px<S: BackendTextStyle>(style: &S) -> (&'static ab_glyph::FontRef<'static>, f32) {
    (font::face(matches!(style.style(), FontStyle::Bold)), style.size() as f32)
}

impl<'b> DrawingBackend for Bitmap<'b> {
    type ErrorType = <BitMapBackend<'b> as DrawingBackend>::ErrorType;

    fn get_size(&self) -> (u32, u32) {
        self.0.get_size()
    }

    fn ensure_prepared(&mut self) -> Result<(), Failed<'b>> {
        self.0.ensure_prepared()
    }

    fn present(&mut self) -> Result<(), Failed<'b>> {
        self.0.present()
    }

    fn draw_pixel(&mut self, point: BackendCoord, color: BackendColor) -> Result<(), Failed<'b>> {
        self.0.draw_pixel(point, color)
    }

    fn draw_line<S: BackendStyle>(
        &mut self,
        from: BackendCoord,
        to: BackendCoord,
        style: &S,
    ) -> Result<(), Failed<'b>> {
        self.0.draw_line(from, to, style)
    }

    fn draw_rect<S: BackendStyle>(
        &mut self,
        upper_left: BackendCoord,
        bottom_right: BackendCoord,
        style: &S,
        fill: bool,
    ) -> Result<(), Failed<'b>> {
        self.0.draw_rect(upper_left, bottom_right, style, fill)
    }

    fn draw_path<S: BackendStyle, I: IntoIterator<Item = BackendCoord>>(
        &mut self,
        path: I,
        style: &S,
    ) -> Result<(), Failed<'b>> {
        self.0.draw_path(path, style)
    }

    fn draw_circle<S: BackendStyle>(
        &mut self,
        center: BackendCoord,
        radius: u32,
        style: &S,
        fill: bool,
    ) -> Result<(), Failed<'b>> {
        self.0.draw_circle(center, radius, style, fill)
    }

    fn fill_polygon<S: BackendStyle, I: IntoIterator<Item = BackendCoord>>(
        &mut self,
        vert: I,
        style: &S,
    ) -> Result<(), Failed<'b>> {
        self.0.fill_polygon(vert, style)
    }

    fn blit_bitmap(&mut self, pos: BackendCoord, size: (u32, u32), src: &[u8]) -> Result<(), Failed<'b>> {
        self.0.blit_bitmap(pos, size, src)
    }

    /// The text's box is its advance wide and one line (ascent + descent, the style's size)
    /// tall; the anchor picks the point of that box at `pos`, and the transform turns the text
    /// about it.
    fn draw_text<S: BackendTextStyle>(&mut self, text: &str, style: &S, pos: BackendCoord) -> Result<(), Failed<'b>> {
        let color = style.color();
        if color.alpha == 0.0 {
            return Ok(());
        }
        let (face, px) = face_and_px(style);
        let width = font::advance(face, px, text);
        let dx = match style.anchor().h_pos {
            HPos::Left => 0.0,
            HPos::Center => -width / 2.0,
            HPos::Right => -width,
        };
        let dy = match style.anchor().v_pos {
            VPos::Top => 0.0,
            VPos::Center => -px / 2.0,
            VPos::Bottom => -px,
        };
        let turn = style.transform();
        let mut drawn = Ok(());
        font::raster(face, px, (dx, dy + font::ascent(face, px)), text, |x, y, coverage| {
            if drawn.is_ok() {
                let (x, y) = turn.transform(x, y);
                let ink = BackendColor { alpha: color.alpha * f64::from(coverage), rgb: color.rgb };
                drawn = self.0.draw_pixel((pos.0 + x, pos.1 + y), ink);
            }
        });
        drawn
    }

    fn estimate_text_size<S: BackendTextStyle>(&self, text: &str, style: &S) -> Result<(u32, u32), Failed<'b>> {
        let (face, px) = face_and_px(style);
        Ok((font::advance(face, px, text).ceil() as u32, px.ceil() as u32))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use plotters::prelude::*;
    use plotters::style::FontTransform;
    use plotters::style::text_anchor::Pos;

    const SIDE: usize = 200;

    /// Draws `text` at the middle of a white square, anchored at its centre, and returns the
    /// box (x0, y0, x1, y1) of the dark pixels.
    fn ink_box(text: &str, turn: FontTransform) -> (i32, i32, i32, i32) {
        let mut buf = vec![255u8; SIDE * SIDE * 3];
        {
            let root = Bitmap(BitMapBackend::with_buffer(&mut buf, (SIDE as u32, SIDE as u32))).into_drawing_area();
            let style = ("sans-serif", 20).into_font().transform(turn).color(&BLACK);
            let style = style.pos(Pos::new(HPos::Center, VPos::Center));
            let (w, h) = root.estimate_text_size(text, &style).unwrap();
            assert_eq!((w, h), (font::advance(font::face(false), 20.0, text).ceil() as u32, 20));
            root.draw(&Text::new(text, (100, 100), style)).unwrap();
            root.present().unwrap();
        }
        let dark: Vec<(i32, i32)> =
            (0..SIDE * SIDE).filter(|i| buf[i * 3] < 128).map(|i| ((i % SIDE) as i32, (i / SIDE) as i32)).collect();
        assert!(!dark.is_empty(), "{text:?} drew nothing");
        let xs = dark.iter().map(|p| p.0);
        let ys = dark.iter().map(|p| p.1);
        (xs.clone().min().unwrap(), ys.clone().min().unwrap(), xs.max().unwrap(), ys.max().unwrap())
    }

    #[test]
    fn text_sits_where_the_anchor_says_and_turns() {
        // Centred: the capitals' ink is centred across; the line box (20 px, the style's size)
        // is centred down, so the baseline is its top plus the ascent.
        let (x0, y0, x1, y1) = ink_box("HHHH", FontTransform::None);
        assert!(((x0 + x1) / 2 - 100).abs() <= 2, "ink {x0}..{x1} not centred on 100");
        let baseline = 90.0 + font::ascent(font::face(false), 20.0);
        assert!((f64::from(y1 + 1) - f64::from(baseline)).abs() <= 1.0, "baseline {y1} vs {baseline}");
        assert!(y0 >= 90 && y0 < y1 && x1 - x0 > y1 - y0, "capitals {x0},{y0}..{x1},{y1}");
        // Turned a quarter (an axis label): taller than wide, still centred at the anchor.
        let (x0, y0, x1, y1) = ink_box("HHHH", FontTransform::Rotate270);
        assert!(y1 - y0 > x1 - x0, "turned text {x0},{y0}..{x1},{y1} is not upright");
        assert!(((y0 + y1) / 2 - 100).abs() <= 2, "turned ink {y0}..{y1} not centred on 100");
    }
}
