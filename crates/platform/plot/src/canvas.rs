//! The plotters side of the charts: a white RGB buffer with a title, axes, ticks, grid and a
//! legend panel on the right, a y axis that is linear or logarithmic at run time, and marker
//! lines with their labels. The chart functions in the crate root draw their data into it.

use std::ops::Range;

use plotters::coord::Shift;
use plotters::coord::combinators::{IntoLogRange, LogCoord};
use plotters::coord::ranged1d::{KeyPointHint, NoDefaultFormatting, Ranged, ValueFormatter};
use plotters::coord::types::RangedCoordf64;
use plotters::prelude::*;
use plotters::style::text_anchor::{HPos, Pos, VPos};

use crate::bitmap::Bitmap;
use crate::{Axes, Marker, Rgb, encode_png};

/// Width of the legend panel right of the plot, px.
const LEGEND_W: u32 = 190;
/// Top of the first legend entry, px (level with the top of the plot area).
const LEGEND_TOP: i32 = 44;
pub(crate) const INK: Rgb = [40, 40, 40];
const GRID: Rgb = [215, 215, 215];
const TITLE_PX: u32 = 20;
const LABEL_PX: u32 = 15;
const TICK_PX: u32 = 13;

/// The font family plotters is asked for; [`Bitmap`] draws every family in DejaVu Sans.
const FAMILY: &str = "sans-serif";

/// The smallest value a logarithmic axis maps; anything below is drawn at it.
const LOG_FLOOR: f64 = 1e-12;

pub(crate) type Backend<'b> = Bitmap<'b>;
pub(crate) type Root<'b> = DrawingArea<Backend<'b>, Shift>;
pub(crate) type Chart<'a, 'b> = ChartContext<'a, Backend<'b>, Cartesian2d<RangedCoordf64, YAxis>>;
pub(crate) type Drawn = Result<(), DrawingAreaErrorKind<<Backend<'static> as DrawingBackend>::ErrorType>>;

pub(crate) fn rgb(c: Rgb) -> RGBColor {
    RGBColor(c[0], c[1], c[2])
}

pub(crate) fn text_style(px: u32, color: Rgb) -> TextStyle<'static> {
    (FAMILY, px).into_font().color(&rgb(color))
}

/// A y axis that is linear or logarithmic, chosen at run time (plotters types them apart).
pub(crate) enum YAxis {
    Linear(RangedCoordf64),
    Log(LogCoord<f64>),
}

impl YAxis {
    fn new((lo, hi): (f64, f64), log: bool) -> Self {
        if log {
            Self::Log((lo.max(LOG_FLOOR)..hi.max(LOG_FLOOR)).log_scale().into())
        } else {
            Self::Linear((lo..hi).into())
        }
    }
}

impl Ranged for YAxis {
    type FormatOption = NoDefaultFormatting;
    type ValueType = f64;

    fn map(&self, value: &f64, limit: (i32, i32)) -> i32 {
        match self {
            Self::Linear(c) => c.map(value, limit),
            Self::Log(c) => c.map(&value.max(LOG_FLOOR), limit),
        }
    }

    fn key_points<Hint: KeyPointHint>(&self, hint: Hint) -> Vec<f64> {
        match self {
            Self::Linear(c) => c.key_points(hint),
            Self::Log(c) => {
                let Range { start, end } = c.range();
                log_ticks(start, end, hint.max_num_points())
            }
        }
    }

    fn range(&self) -> Range<f64> {
        match self {
            Self::Linear(c) => c.range(),
            Self::Log(c) => c.range(),
        }
    }
}

/// Ticks on a logarithmic axis over [lo, hi]: the densest of 1..9, 1-2-5, 1-3 or 1 per decade
/// that gives at most `max` of them, else every n-th decade. (plotters' own gives only powers
/// of ten on a short range.)
pub(crate) fn log_ticks(lo: f64, hi: f64, max: usize) -> Vec<f64> {
    let (lo, hi) = (lo.min(hi), lo.max(hi));
    let (k0, k1) = (lo.log10().floor() as i32, hi.log10().ceil() as i32);
    let in_range = |v: &f64| *v >= lo * (1.0 - 1e-9) && *v <= hi * (1.0 + 1e-9);
    let per_decade: [&[f64]; 4] =
        [&[1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 7.0, 8.0, 9.0], &[1.0, 2.0, 5.0], &[1.0, 3.0], &[1.0]];
    for mults in per_decade {
        let t: Vec<f64> =
            (k0..=k1).flat_map(|k| mults.iter().map(move |m| m * 10f64.powi(k))).filter(in_range).collect();
        if t.len() <= max.max(1) {
            return t;
        }
    }
    let every = ((k1 - k0 + 1) as usize).div_ceil(max.max(1));
    (k0..=k1).step_by(every.max(1)).map(|k| 10f64.powi(k)).filter(in_range).collect()
}

impl ValueFormatter<f64> for YAxis {
    fn format(value: &f64) -> String {
        fmt_tick(*value)
    }
}

/// A tick label: at most four significant digits, no trailing zeros, exponent form outside
/// [1e-3, 1e5).
pub(crate) fn fmt_tick(v: f64) -> String {
    fn trim(s: &str) -> &str {
        if s.contains('.') { s.trim_end_matches('0').trim_end_matches('.') } else { s }
    }
    let a = v.abs();
    if a == 0.0 || !v.is_finite() {
        return if a == 0.0 { "0".into() } else { format!("{v}") };
    }
    if !(1e-3..1e5).contains(&a) {
        let s = format!("{v:.2e}");
        let (mantissa, exp) = s.split_once('e').expect("{:e} has an exponent");
        return format!("{}e{exp}", trim(mantissa));
    }
    let decimals = (3 - a.log10().floor() as i32).max(0) as usize;
    let s = format!("{v:.decimals$}");
    let t = trim(&s);
    if t == "-0" { "0".into() } else { t.into() }
}

/// Draws a chart into a fresh white `axes.width` x `axes.height` image and returns it as PNG:
/// title, axes, grid and ticks over `xs` x `ys`, then `body`'s data, then the legend panel.
pub(crate) fn render(
    axes: &Axes,
    xs: (f64, f64),
    ys: (f64, f64),
    legend: &[(String, Rgb)],
    body: impl FnOnce(&Root<'_>, &mut Chart<'_, '_>) -> Drawn,
) -> Vec<u8> {
    let (w, h) = (axes.width, axes.height);
    let mut buf = vec![255u8; w as usize * h as usize * 3];
    draw(&mut buf, axes, xs, ys, legend, body).expect("drawing into an in-memory buffer does not fail");
    encode_png(w, h, &buf)
}

fn draw(
    buf: &mut [u8],
    axes: &Axes,
    xs: (f64, f64),
    ys: (f64, f64),
    legend: &[(String, Rgb)],
    body: impl FnOnce(&Root<'_>, &mut Chart<'_, '_>) -> Drawn,
) -> Drawn {
    let root = Bitmap(BitMapBackend::with_buffer(buf, (axes.width, axes.height))).into_drawing_area();
    let (plot, side) = root.split_horizontally(axes.width.saturating_sub(LEGEND_W.min(axes.width / 3)));
    let pad = |(a, b): (f64, f64)| if (b - a).abs() < 1e-12 { (a - 0.5, b + 0.5) } else { (a, b) };
    let (x0, x1) = pad(xs);
    let (y0, y1) = if axes.log_y {
        let (a, b) = (ys.0.max(LOG_FLOOR), ys.1.max(LOG_FLOOR));
        if b / a < 1.0 + 1e-9 { (a / 2.0, b * 2.0) } else { (a, b) }
    } else {
        pad(ys)
    };
    let title = (FAMILY, TITLE_PX).into_font().style(FontStyle::Bold).color(&rgb(INK));
    let mut chart = ChartBuilder::on(&plot)
        .caption(&axes.title, title)
        .margin(12)
        .x_label_area_size(if axes.x_ticks { 44 } else { 52 })
        .y_label_area_size(72)
        .build_cartesian_2d(x0..x1, YAxis::new((y0, y1), axes.log_y))?;
    let fmt_x = |v: &f64| fmt_tick(*v);
    let mut mesh = chart.configure_mesh();
    mesh.x_desc(axes.x_label.as_str())
        .y_desc(axes.y_label.as_str())
        .label_style(text_style(TICK_PX, INK))
        .axis_desc_style(text_style(LABEL_PX, INK))
        .bold_line_style(rgb(GRID))
        .light_line_style(TRANSPARENT)
        .axis_style(rgb(INK).stroke_width(1))
        .x_label_formatter(&fmt_x)
        .x_labels(9)
        .y_labels(7);
    if !axes.x_ticks {
        mesh.disable_x_mesh().x_labels(0);
    }
    mesh.draw()?;
    body(&root, &mut chart)?;
    draw_legend(&side, legend)?;
    root.present()?;
    Ok(())
}

fn draw_legend(side: &Root<'_>, entries: &[(String, Rgb)]) -> Drawn {
    for (i, (name, color)) in entries.iter().enumerate() {
        let y = LEGEND_TOP + 20 * i as i32;
        side.draw(&Rectangle::new([(12, y + 2), (26, y + 12)], rgb(*color).filled()))?;
        side.draw(&Text::new(name.as_str(), (32, y), text_style(TICK_PX + 1, INK)))?;
    }
    Ok(())
}

/// A dashed vertical line at `m.at` over the plot's height, its label at the top right of it,
/// one line lower for each `nth` marker so that labels of close markers do not overlap.
pub(crate) fn vmarker(root: &Root<'_>, chart: &mut Chart<'_, '_>, m: &Marker, nth: usize) -> Drawn {
    let Range { start: lo, end: hi } = chart.y_range();
    let style = rgb(m.color).stroke_width(2);
    chart.draw_series(DashedLineSeries::new([(m.at, lo), (m.at, hi)], 6, 4, style))?;
    let (x, y) = chart.backend_coord(&(m.at, hi));
    let y = y + 3 + (TICK_PX as i32 + 3) * nth as i32;
    root.draw(&Text::new(m.label.as_str(), (x + 4, y), text_style(TICK_PX, m.color)))
}

/// A dashed horizontal line at `m.at` over the plot's width, its label right of the plot.
pub(crate) fn hmarker(root: &Root<'_>, chart: &mut Chart<'_, '_>, m: &Marker) -> Drawn {
    let Range { start: lo, end: hi } = chart.x_range();
    let style = rgb(m.color).stroke_width(2);
    chart.draw_series(DashedLineSeries::new([(lo, m.at), (hi, m.at)], 6, 4, style))?;
    let (x, y) = chart.backend_coord(&(hi, m.at));
    let anchored = text_style(TICK_PX, m.color).pos(Pos::new(HPos::Left, VPos::Center));
    root.draw(&Text::new(m.label.as_str(), (x + 4, y), anchored))
}
