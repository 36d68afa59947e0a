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
