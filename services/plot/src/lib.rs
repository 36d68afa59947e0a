//! Plots as PNG for reports and model cards: line charts (loss curves, score traces), bar
//! charts with error bars (accuracy per method), overlaid histograms (scores per fault mode),
//! with threshold and event lines. Drawn with tiny-skia and a built-in 5x7 bitmap font, so
//! nothing depends on font files; the same input always gives the same bytes.

pub mod font;

use tiny_skia::{Color, FillRule, Paint, PathBuilder, Pixmap, Rect, Stroke, Transform};

/// An RGB colour.
pub type Rgb = [u8; 3];

/// A categorical palette (colour-blind friendly, Okabe-Ito order).
pub const PALETTE: [Rgb; 8] = [
    [0, 114, 178],
    [230, 159, 0],
    [0, 158, 115],
    [213, 94, 0],
    [204, 121, 167],
    [86, 180, 233],
    [240, 228, 66],
    [0, 0, 0],
];

/// One line of a line chart.
#[derive(Debug, Clone)]
pub struct Series {
    /// Legend text.
    pub name: String,
    /// Colour.
    pub color: Rgb,
    /// Points (x, y); non-finite values break the line.
    pub points: Vec<(f64, f64)>,
}

/// A vertical or horizontal marker line.
#[derive(Debug, Clone)]
pub struct Marker {
    /// Position on its axis.
    pub at: f64,
    /// Label drawn beside it.
    pub label: String,
    /// Colour.
    pub color: Rgb,
}

/// A bar with an optional error bar (± err).
#[derive(Debug, Clone)]
pub struct Bar {
    /// Category label.
    pub label: String,
    /// Height.
    pub value: f64,
    /// Half-length of the error bar (0 for none).
    pub err: f64,
    /// Colour.
    pub color: Rgb,
}

/// A group of bars sharing one category label (e.g. nominal / failure / weighted per method).
#[derive(Debug, Clone)]
pub struct BarGroup {
    /// Category label.
    pub label: String,
    /// The bars, one per series.
    pub bars: Vec<Bar>,
}

/// Axis ranges and labels.
#[derive(Debug, Clone)]
pub struct Axes {
    /// Title above the plot.
    pub title: String,
    /// Label of the x axis.
    pub x_label: String,
    /// Label of the y axis.
    pub y_label: String,
    /// Image width, px.
    pub width: u32,
    /// Image height, px.
    pub height: u32,
    /// Logarithmic y axis (values <= 0 are dropped).
    pub log_y: bool,
    /// Numbered ticks on the x axis (bar charts turn them off).
    pub x_ticks: bool,
}

impl Axes {
    /// Default size 900 x 520.
    pub fn new(title: &str, x_label: &str, y_label: &str) -> Self {
        Self {
            title: title.into(),
            x_label: x_label.into(),
            y_label: y_label.into(),
            width: 900,
            height: 520,
            log_y: false,
            x_ticks: true,
        }
    }
}

const LEFT: f32 = 90.0;
const RIGHT: f32 = 190.0;
const TOP: f32 = 44.0;
const BOTTOM: f32 = 60.0;
const INK: Rgb = [40, 40, 40];
const GRID: Rgb = [225, 225, 225];

struct Frame {
    pix: Pixmap,
    x0: f64,
    x1: f64,
    y0: f64,
    y1: f64,
    log_y: bool,
}

fn paint(c: Rgb) -> Paint<'static> {
    let mut p = Paint::default();
    p.set_color(Color::from_rgba8(c[0], c[1], c[2], 255));
    p.anti_alias = true;
    p
}

/// "Nice" tick positions covering [lo, hi].
fn ticks(lo: f64, hi: f64, target: usize) -> Vec<f64> {
    let span = (hi - lo).abs().max(1e-12);
    let raw = span / target as f64;
    let mag = 10f64.powf(raw.log10().floor());
    let step = [1.0, 2.0, 2.5, 5.0, 10.0].iter().map(|m| m * mag).find(|s| *s >= raw).unwrap_or(10.0 * mag);
    let mut t = (lo / step).ceil() * step;
    let mut out = vec![];
    while t <= hi + step * 1e-9 {
        out.push(if t.abs() < step * 1e-9 { 0.0 } else { t });
        t += step;
    }
    out
}

fn fmt_tick(v: f64) -> String {
    let a = v.abs();
    if a == 0.0 {
        "0".into()
    } else if !(1e-3..1e5).contains(&a) {
        format!("{v:.0e}")
    } else if a >= 100.0 {
        format!("{v:.0}")
    } else if a >= 1.0 {
        format!("{v:.1}")
    } else {
        format!("{v:.3}")
    }
}

impl Frame {
    fn new(axes: &Axes, (x0, x1): (f64, f64), (y0, y1): (f64, f64)) -> Self {
        let mut pix = Pixmap::new(axes.width, axes.height).expect("non-zero size");
        pix.fill(Color::WHITE);
        let (y0, y1) = if axes.log_y { (y0.max(1e-12).log10(), y1.max(1e-12).log10()) } else { (y0, y1) };
        let pad = |a: f64, b: f64| if (b - a).abs() < 1e-12 { (a - 0.5, b + 0.5) } else { (a, b) };
        let (x0, x1) = pad(x0, x1);
        let (y0, y1) = pad(y0, y1);
        let mut f = Self { pix, x0, x1, y0, y1, log_y: axes.log_y };
        f.decorate(axes);
        f
    }

    fn w(&self) -> f32 {
        self.pix.width() as f32
    }

    fn h(&self) -> f32 {
        self.pix.height() as f32
    }

    fn px(&self, x: f64) -> f32 {
        LEFT + ((x - self.x0) / (self.x1 - self.x0)) as f32 * (self.w() - LEFT - RIGHT)
    }

    fn py(&self, y: f64) -> f32 {
        let y = if self.log_y { y.max(1e-12).log10() } else { y };
        self.h() - BOTTOM - ((y - self.y0) / (self.y1 - self.y0)) as f32 * (self.h() - TOP - BOTTOM)
    }

    fn line(&mut self, pts: &[(f32, f32)], color: Rgb, width: f32) {
        let mut pb = PathBuilder::new();
        for (i, (x, y)) in pts.iter().enumerate() {
            if i == 0 { pb.move_to(*x, *y) } else { pb.line_to(*x, *y) }
        }
        if let Some(path) = pb.finish() {
            let stroke = Stroke { width, ..Stroke::default() };
            self.pix.stroke_path(&path, &paint(color), &stroke, Transform::identity(), None);
        }
    }

    fn rect(&mut self, x: f32, y: f32, w: f32, h: f32, color: Rgb) {
        if let Some(r) = Rect::from_xywh(x, y, w.max(0.5), h.max(0.5)) {
            self.pix.fill_rect(r, &paint(color), Transform::identity(), None);
        }
    }

    fn text(&mut self, x: f32, y: f32, s: &str, scale: usize, color: Rgb) {
        let w = self.pix.width() as usize;
        let rgba = [color[0], color[1], color[2], 255];
        font::draw_text_px(self.pix.data_mut(), 4, w, x.max(0.0) as usize, y.max(0.0) as usize, s, scale, &rgba);
    }

    fn decorate(&mut self, axes: &Axes) {
        let (l, r, t, b) = (LEFT, self.w() - RIGHT, TOP, self.h() - BOTTOM);
        let title_w = font::text_width(&axes.title, 2) as f32;
        self.text((self.w() - title_w) / 2.0, 12.0, &axes.title, 2, INK);
        let (ylo, yhi) = (self.y0, self.y1);
        for v in ticks(ylo, yhi, 6) {
            let shown = if self.log_y { 10f64.powf(v) } else { v };
            let y = self.py(shown);
            self.line(&[(l, y), (r, y)], GRID, 1.0);
            let label = fmt_tick(shown);
            self.text(l - 8.0 - font::text_width(&label, 1) as f32, y - 3.0, &label, 1, INK);
        }
        for v in if axes.x_ticks { ticks(self.x0, self.x1, 8) } else { vec![] } {
            let x = self.px(v);
            self.line(&[(x, t), (x, b)], GRID, 1.0);
            let label = fmt_tick(v);
            self.text(x - font::text_width(&label, 1) as f32 / 2.0, b + 8.0, &label, 1, INK);
        }
        self.line(&[(l, t), (l, b), (r, b)], INK, 1.5);
        let xw = font::text_width(&axes.x_label, 1) as f32;
        self.text(l + (r - l - xw) / 2.0, self.h() - 24.0, &axes.x_label, 1, INK);
        self.text(8.0, t - 16.0, &axes.y_label, 1, INK);
    }

    fn legend(&mut self, entries: &[(String, Rgb)]) {
        let x = self.w() - RIGHT + 14.0;
        for (i, (name, color)) in entries.iter().enumerate() {
            let y = TOP + 6.0 + 16.0 * i as f32;
            self.rect(x, y, 10.0, 8.0, *color);
            self.text(x + 16.0, y, name, 1, INK);
        }
    }

    fn vmarker(&mut self, m: &Marker) {
        let x = self.px(m.at);
        let (t, b) = (TOP, self.h() - BOTTOM);
        let mut y = t;
        while y < b {
            self.line(&[(x, y), (x, (y + 6.0).min(b))], m.color, 2.0);
            y += 10.0;
        }
        self.text(x + 4.0, t + 2.0, &m.label, 1, m.color);
    }

    fn hmarker(&mut self, m: &Marker) {
        let y = self.py(m.at);
        let (l, r) = (LEFT, self.w() - RIGHT);
        let mut x = l;
        while x < r {
            self.line(&[(x, y), ((x + 6.0).min(r), y)], m.color, 2.0);
            x += 10.0;
        }
        self.text(r + 4.0, y - 3.0, &m.label, 1, m.color);
    }

    fn png(self) -> Vec<u8> {
        let (w, h) = (self.pix.width(), self.pix.height());
        // Opaque image: premultiplied RGBA equals RGBA; drop alpha.
        let rgb: Vec<u8> = self.pix.data().chunks_exact(4).flat_map(|p| [p[0], p[1], p[2]]).collect();
        encode_png(w, h, &rgb)
    }
}

/// Encodes RGB8 pixels as PNG.
pub fn encode_png(width: u32, height: u32, rgb: &[u8]) -> Vec<u8> {
    let mut out = Vec::new();
    let mut enc = png::Encoder::new(&mut out, width, height);
    enc.set_color(png::ColorType::Rgb);
    enc.set_depth(png::BitDepth::Eight);
    let mut w = enc.write_header().expect("writing to a Vec");
    w.write_image_data(rgb).expect("sizes match");
    w.finish().expect("writing to a Vec");
    out
}

fn bounds(values: impl Iterator<Item = f64>) -> Option<(f64, f64)> {
    values.filter(|v| v.is_finite()).fold(None, |acc, v| match acc {
        None => Some((v, v)),
        Some((a, b)) => Some((a.min(v), b.max(v))),
    })
}

/// A line chart with optional vertical (`vmarks`) and horizontal (`hmarks`) marker lines.
pub fn line_chart(axes: &Axes, series: &[Series], vmarks: &[Marker], hmarks: &[Marker]) -> Vec<u8> {
    let usable = |y: f64| y.is_finite() && (!axes.log_y || y > 0.0);
    let xs = bounds(series.iter().flat_map(|s| s.points.iter().map(|p| p.0)).chain(vmarks.iter().map(|m| m.at)))
        .unwrap_or((0.0, 1.0));
    let ys = bounds(
        series
            .iter()
            .flat_map(|s| s.points.iter().map(|p| p.1))
            .filter(|y| usable(*y))
            .chain(hmarks.iter().map(|m| m.at)),
    )
    .unwrap_or((0.0, 1.0));
    let ys = if axes.log_y {
        ys
    } else {
        (ys.0.min(0.0).max(ys.0 - 0.05 * (ys.1 - ys.0)), ys.1 + 0.05 * (ys.1 - ys.0).abs())
    };
    let mut f = Frame::new(axes, xs, ys);
    for s in series {
        let mut run: Vec<(f32, f32)> = vec![];
        for &(x, y) in &s.points {
            if x.is_finite() && usable(y) {
                run.push((f.px(x), f.py(y)));
            } else if !run.is_empty() {
                f.line(&run, s.color, 2.0);
                run.clear();
            }
        }
        if run.len() == 1 {
            let (x, y) = run[0];
            f.rect(x - 2.0, y - 2.0, 4.0, 4.0, s.color);
        }
        f.line(&run, s.color, 2.0);
    }
    for m in hmarks {
        f.hmarker(m);
    }
    for m in vmarks {
        f.vmarker(m);
    }
    f.legend(&series.iter().map(|s| (s.name.clone(), s.color)).collect::<Vec<_>>());
    f.png()
}

/// Grouped bars with error bars; `legend` names the bars of each group in order.
pub fn bar_chart(axes: &Axes, groups: &[BarGroup], legend: &[(String, Rgb)], y_range: Option<(f64, f64)>) -> Vec<u8> {
    let n = groups.len().max(1) as f64;
    let ys = y_range.unwrap_or_else(|| {
        let hi = groups.iter().flat_map(|g| g.bars.iter().map(|b| b.value + b.err)).fold(0.0f64, f64::max);
        (0.0, hi * 1.1)
    });
    let mut f = Frame::new(&Axes { x_ticks: false, ..axes.clone() }, (0.0, n), ys);
    let slot = (f.px(1.0) - f.px(0.0)) * 0.8;
    for (i, g) in groups.iter().enumerate() {
        let k = g.bars.len().max(1) as f32;
        let bw = slot / k;
        let x0 = f.px(i as f64) + (f.px(1.0) - f.px(0.0)) * 0.1;
        for (j, b) in g.bars.iter().enumerate() {
            let x = x0 + bw * j as f32;
            let (ytop, ybase) = (f.py(b.value), f.py(ys.0.max(0.0)));
            f.rect(x + 1.0, ytop, bw - 2.0, ybase - ytop, b.color);
            if b.err > 0.0 {
                let cx = x + bw / 2.0;
                let (lo, hi) = (f.py(b.value - b.err), f.py(b.value + b.err));
                f.line(&[(cx, lo), (cx, hi)], INK, 1.5);
                f.line(&[(cx - 4.0, lo), (cx + 4.0, lo)], INK, 1.5);
                f.line(&[(cx - 4.0, hi), (cx + 4.0, hi)], INK, 1.5);
            }
        }
        let lw = font::text_width(&g.label, 1) as f32;
        let bottom = f.h() - BOTTOM;
        f.text(x0 + slot / 2.0 - lw / 2.0, bottom + 22.0, &g.label, 1, INK);
    }
    f.legend(legend);
    f.png()
}

/// Overlaid histograms of several groups over shared bins, with vertical markers (thresholds).
pub fn histograms(axes: &Axes, groups: &[(String, Rgb, Vec<f64>)], bins: usize, vmarks: &[Marker]) -> Vec<u8> {
    let bins = bins.max(1);
    let (lo, hi) = bounds(groups.iter().flat_map(|g| g.2.iter().copied()).chain(vmarks.iter().map(|m| m.at)))
        .unwrap_or((0.0, 1.0));
    let width = ((hi - lo) / bins as f64).max(1e-12);
    let counts: Vec<Vec<f64>> = groups
        .iter()
        .map(|(_, _, vals)| {
            let mut c = vec![0.0; bins];
            let n = vals.iter().filter(|v| v.is_finite()).count().max(1) as f64;
            for v in vals.iter().filter(|v| v.is_finite()) {
                let i = (((v - lo) / width) as usize).min(bins - 1);
                c[i] += 1.0 / n;
            }
            c
        })
        .collect();
    let top = counts.iter().flatten().fold(0.0f64, |a, b| a.max(*b)) * 1.1;
    let mut f = Frame::new(axes, (lo, hi), (0.0, top.max(1e-9)));
    for ((_, color, _), c) in groups.iter().zip(&counts) {
        let mut pts = vec![(f.px(lo), f.py(0.0))];
        for (i, v) in c.iter().enumerate() {
            let (a, b) = (lo + width * i as f64, lo + width * (i + 1) as f64);
            pts.push((f.px(a), f.py(*v)));
            pts.push((f.px(b), f.py(*v)));
        }
        pts.push((f.px(hi), f.py(0.0)));
        // A light fill, then the outline.
        let mut pb = PathBuilder::new();
        for (i, (x, y)) in pts.iter().enumerate() {
            if i == 0 { pb.move_to(*x, *y) } else { pb.line_to(*x, *y) }
        }
        pb.close();
        if let Some(path) = pb.finish() {
            let mut p = Paint::default();
            p.set_color(Color::from_rgba8(color[0], color[1], color[2], 50));
            f.pix.fill_path(&path, &p, FillRule::Winding, Transform::identity(), None);
        }
        f.line(&pts, *color, 2.0);
    }
    for m in vmarks {
        f.vmarker(m);
    }
    f.legend(&groups.iter().map(|g| (g.0.clone(), g.1)).collect::<Vec<_>>());
    f.png()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn decode(png_bytes: &[u8]) -> (u32, u32, Vec<u8>) {
        let mut r = png::Decoder::new(std::io::Cursor::new(png_bytes)).read_info().unwrap();
        let mut buf = vec![0; r.output_buffer_size().unwrap()];
        let info = r.next_frame(&mut buf).unwrap();
        (info.width, info.height, buf)
    }

    #[test]
    fn ticks_are_nice() {
        assert_eq!(ticks(0.0, 1.0, 5), vec![0.0, 0.2, 0.4, 0.6000000000000001, 0.8, 1.0]);
        assert_eq!(ticks(0.0, 300.0, 6), vec![0.0, 50.0, 100.0, 150.0, 200.0, 250.0, 300.0]);
    }

    #[test]
    fn charts_draw_their_colours_and_are_deterministic() {
        let axes = Axes::new("loss", "epoch", "loss");
        let s = vec![Series {
            name: "train".into(),
            color: PALETTE[1],
            points: (0..10).map(|i| (i as f64, 1.0 / (1.0 + i as f64))).collect(),
        }];
        let a = line_chart(&axes, &s, &[Marker { at: 3.0, label: "best".into(), color: PALETTE[3] }], &[]);
        assert_eq!(a, line_chart(&axes, &s, &[Marker { at: 3.0, label: "best".into(), color: PALETTE[3] }], &[]));
        let (w, h, px) = decode(&a);
        assert_eq!((w, h), (900, 520));
        let has = |c: Rgb| px.chunks(3).any(|p| p == c);
        assert!(has(PALETTE[1]) && has(PALETTE[3]));
        let bars = bar_chart(
            &axes,
            &[BarGroup {
                label: "wm".into(),
                bars: vec![Bar { label: "n".into(), value: 0.9, err: 0.05, color: PALETTE[0] }],
            }],
            &[("nominal".into(), PALETTE[0])],
            Some((0.0, 1.0)),
        );
        assert!(decode(&bars).2.chunks(3).any(|p| p == PALETTE[0]));
        let hist = histograms(&axes, &[("a".into(), PALETTE[2], vec![1.0, 2.0, 2.5, 3.0])], 10, &[]);
        assert!(decode(&hist).2.chunks(3).any(|p| p == PALETTE[2]));
    }
}
