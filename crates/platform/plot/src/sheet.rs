//! Contact sheets: a grid of labelled tiles (one step of a recording each, its camera views side
//! by side or in a small grid), any of them outlined, above line-chart panels that share one
//! x axis (a score trace), drawn into one PNG for a person without a recording viewer. Views are
//! scaled to fit the tile box: shrunk by averaging the source pixels each output pixel covers,
//! enlarged only by whole factors (each source pixel a square), so that small frames stay sharp.

use std::ops::Range;

use plotters::prelude::*;
use plotters::style::text_anchor::{HPos, Pos, VPos};

use crate::bitmap::Bitmap;
use crate::canvas::{self, Drawn, INK, Root, YAxis, rgb, text_style};
use crate::{Marker, Rgb, Series, bounds, encode_png, fit_label, font};

/// Space around the sheet, px.
const MARGIN: u32 = 12;
/// Space between tiles, px (the outline is drawn inside it).
const GAP: u32 = 14;
/// Space between the views of one tile, px.
const VIEW_GAP: u32 = 2;
/// The outline: this many px wide, starting this far outside the tile's image.
const OUTLINE_W: u32 = 3;
const OUTLINE_OFF: u32 = 2;
/// Top of a tile's label below its image, px: clear of the outline.
const LABEL_TOP: u32 = OUTLINE_OFF + OUTLINE_W + 3;
/// Title lines: the first bold at this size, the others regular at [`SUBTITLE_PX`].
const TITLE_PX: u32 = 18;
const SUBTITLE_PX: u32 = 14;
/// Width of the legend right of each panel, px.
const LEGEND_W: u32 = 210;
/// The narrowest sheet, so that the panels have room for their axes and legend.
const MIN_WIDTH: u32 = 900;
const TICK_PX: u32 = 12;

/// One camera view: RGB8 pixels, `width` x `height`.
#[derive(Debug, Clone, Copy)]
pub struct View<'a> {
    /// Width, px.
    pub width: u32,
    /// Height, px.
    pub height: u32,
    /// Pixels, row by row, 3 bytes each.
    pub rgb: &'a [u8],
}

/// One tile of the grid: the views of one step, a label under them, an optional outline.
#[derive(Debug, Clone)]
pub struct Tile<'a> {
    /// The views, laid out side by side (two) or in a near-square grid (more).
    pub views: Vec<View<'a>>,
    /// Text under the tile (split over two lines when it does not fit on one).
    pub label: String,
    /// Colour of a frame drawn around the tile's image, if any.
    pub outline: Option<Rgb>,
}

/// A line chart under the grid; all panels of a sheet share the x range.
#[derive(Debug, Clone)]
pub struct Panel {
    /// Title above the panel.
    pub title: String,
    /// Label of the y axis.
    pub y_label: String,
    /// Solid lines.
    pub series: Vec<Series>,
    /// Dashed lines (thresholds).
    pub dashed: Vec<Series>,
    /// Solid vertical lines (events), labelled at the top.
    pub events: Vec<Marker>,
    /// Height, px.
    pub height: u32,
}

/// A contact sheet: title lines, a grid of tiles, panels.
#[derive(Debug, Clone)]
pub struct Sheet<'a> {
    /// Title lines: the first in bold, the others smaller.
    pub title: Vec<String>,
    /// The tiles, in reading order.
    pub tiles: Vec<Tile<'a>>,
    /// The box each tile's views are scaled into, px.
    pub tile_box: (u32, u32),
    /// The widest the grid may be, px; it wraps into rows of equal length below that.
    pub max_width: u32,
    /// Label of the panels' shared x axis.
    pub x_label: String,
    /// The panels, top to bottom.
    pub panels: Vec<Panel>,
}

/// Where everything goes, px.
#[derive(Debug, Clone, PartialEq)]
struct Layout {
    width: u32,
    height: u32,
    /// Top of the grid.
    grid_top: u32,
    /// A cell: the tile's image box, then its label.
    cell: (u32, u32),
    image_h: u32,
    columns: u32,
    /// Top-left corner and size of each view, per tile.
    views: Vec<Vec<(u32, u32, u32, u32)>>,
    /// Top of each panel.
    panel_tops: Vec<u32>,
}

/// Views per row of a tile of `n` views: two side by side, more in a near-square grid.
fn view_columns(n: usize) -> u32 {
    (1..=n as u32).find(|c| c * c >= n as u32).unwrap_or(1)
}

/// Size of a `w` x `h` view fitted into `bw` x `bh`: shrunk to fit, or enlarged by the largest
/// whole factor that fits.
fn fitted(w: u32, h: u32, bw: u32, bh: u32) -> (u32, u32) {
    if w == 0 || h == 0 {
        return (0, 0);
    }
    let fit = (f64::from(bw) / f64::from(w)).min(f64::from(bh) / f64::from(h));
    let s = if fit >= 1.0 { fit.floor() } else { fit };
    (((f64::from(w) * s).round() as u32).max(1), ((f64::from(h) * s).round() as u32).max(1))
}

fn label_lines(label: &str, width: u32) -> (u32, Vec<String>) {
    fit_label(label, width as f32, |text, px| font::advance(font::face(false), px, text))
}

fn layout(sheet: &Sheet<'_>) -> Layout {
    let (bw, bh) = sheet.tile_box;
    // Each tile's views in a sub-grid, each view fitted into its share of the box.
    let mut sizes: Vec<Vec<(u32, u32, u32, u32)>> = Vec::new();
    let (mut cell_w, mut image_h) = (1u32, 1u32);
    for t in &sheet.tiles {
        let n = t.views.len().max(1);
        let vc = view_columns(n);
        let vr = (n as u32).div_ceil(vc);
        let share_w = bw.saturating_sub(VIEW_GAP * (vc - 1)) / vc;
        let share_h = bh.saturating_sub(VIEW_GAP * (vr - 1)) / vr;
        let fits: Vec<(u32, u32)> = t.views.iter().map(|v| fitted(v.width, v.height, share_w, share_h)).collect();
        let (vw, vh) = fits.iter().fold((0, 0), |(a, b), &(w, h)| (a.max(w), b.max(h)));
        let mut placed = Vec::new();
        for (i, &(w, h)) in fits.iter().enumerate() {
            let (c, r) = (i as u32 % vc, i as u32 / vc);
            placed.push((c * (vw + VIEW_GAP), r * (vh + VIEW_GAP), w, h));
        }
        let used_c = vc.min(n as u32);
        cell_w = cell_w.max(used_c * vw + (used_c - 1) * VIEW_GAP);
        image_h = image_h.max(vr * vh + (vr - 1) * VIEW_GAP);
        sizes.push(placed);
    }
    let label_h =
        sheet.tiles.iter().map(|t| label_lines(&t.label, cell_w + GAP - 2)).map(|(px, l)| l.len() as u32 * (px + 2));
    let label_h = label_h.max().unwrap_or(0) + LABEL_TOP + 2;
    let n = sheet.tiles.len() as u32;
    let room = sheet.max_width.saturating_sub(2 * MARGIN) + GAP;
    let fit = (room / (cell_w + GAP)).max(1);
    let rows = n.div_ceil(fit).max(1);
    let columns = n.div_ceil(rows).max(1);
    let grid_w = columns * cell_w + (columns - 1) * GAP;
    let width = (grid_w + 2 * MARGIN).max(MIN_WIDTH);
    let title_h = sheet.title.iter().enumerate().map(|(i, _)| if i == 0 { TITLE_PX } else { SUBTITLE_PX } + 6);
    let grid_top = MARGIN + title_h.sum::<u32>() + GAP;
    let cell = (cell_w, image_h + label_h);
    let mut views = Vec::new();
    for (i, placed) in sizes.into_iter().enumerate() {
        let (c, r) = (i as u32 % columns, i as u32 / columns);
        let (x0, y0) = (MARGIN + c * (cell.0 + GAP), grid_top + r * (cell.1 + GAP));
        views.push(placed.into_iter().map(|(x, y, w, h)| (x0 + x, y0 + y, w, h)).collect());
    }
    let mut y = if n == 0 { grid_top } else { grid_top + rows * (cell.1 + GAP) };
    let mut panel_tops = Vec::new();
    for p in &sheet.panels {
        panel_tops.push(y);
        y += p.height;
    }
    Layout { width, height: y + MARGIN, grid_top, cell, image_h, columns, views, panel_tops }
}

/// Copies `v` scaled to `w` x `h` into `buf` (`stride` px per row) at (x0, y0): each output
/// pixel the mean of the source pixels it covers (at least the one under it).
fn blit_scaled(buf: &mut [u8], stride: u32, v: &View<'_>, (x0, y0, w, h): (u32, u32, u32, u32)) {
    let (sw, sh) = (v.width as usize, v.height as usize);
    if sw == 0 || sh == 0 || v.rgb.len() < sw * sh * 3 {
        return;
    }
    let span = |d: usize, n: usize, s: usize| {
        let a = d * s / n;
        (a, ((d + 1) * s / n).max(a + 1).min(s))
    };
    for dy in 0..h as usize {
        let (ya, yb) = span(dy, h as usize, sh);
        for dx in 0..w as usize {
            let (xa, xb) = span(dx, w as usize, sw);
            let mut sum = [0u32; 3];
            for y in ya..yb {
                for x in xa..xb {
                    for (s, &c) in sum.iter_mut().zip(&v.rgb[(y * sw + x) * 3..(y * sw + x) * 3 + 3]) {
                        *s += u32::from(c);
                    }
                }
            }
            let count = ((yb - ya) * (xb - xa)) as u32;
            let at = ((y0 as usize + dy) * stride as usize + x0 as usize + dx) * 3;
            for (d, s) in buf[at..at + 3].iter_mut().zip(sum) {
                *d = ((s + count / 2) / count) as u8;
            }
        }
    }
}

/// Fills the rectangle [x0, x1) x [y0, y1) of `buf` with `c`, clipped to the image.
fn fill(buf: &mut [u8], (width, height): (u32, u32), (x0, y0, x1, y1): (i64, i64, i64, i64), c: Rgb) {
    for y in y0.max(0)..y1.min(i64::from(height)) {
        for x in x0.max(0)..x1.min(i64::from(width)) {
            let at = (y as usize * width as usize + x as usize) * 3;
            buf[at..at + 3].copy_from_slice(&c);
        }
    }
}

/// Draws `sheet` and returns it as PNG. The same sheet always gives the same bytes.
pub fn contact_sheet(sheet: &Sheet<'_>) -> Vec<u8> {
    let l = layout(sheet);
    let size = (l.width, l.height);
    let mut buf = vec![255u8; l.width as usize * l.height as usize * 3];
    for (tile, placed) in sheet.tiles.iter().zip(&l.views) {
        for (v, &at) in tile.views.iter().zip(placed) {
            blit_scaled(&mut buf, l.width, v, at);
        }
        if let (Some(c), Some(first)) = (tile.outline, placed.first()) {
            let (x0, y0) = (i64::from(first.0), i64::from(first.1));
            let (x1, y1) = (x0 + i64::from(l.cell.0), y0 + i64::from(l.image_h));
            let (near, far) = (i64::from(OUTLINE_OFF), i64::from(OUTLINE_OFF + OUTLINE_W));
            fill(&mut buf, size, (x0 - far, y0 - far, x1 + far, y0 - near), c);
            fill(&mut buf, size, (x0 - far, y1 + near, x1 + far, y1 + far), c);
            fill(&mut buf, size, (x0 - far, y0 - far, x0 - near, y1 + far), c);
            fill(&mut buf, size, (x1 + near, y0 - far, x1 + far, y1 + far), c);
        }
    }
    draw_text_and_panels(&mut buf, sheet, &l).expect("drawing into an in-memory buffer does not fail");
    encode_png(l.width, l.height, &buf)
}

fn draw_text_and_panels(buf: &mut [u8], sheet: &Sheet<'_>, l: &Layout) -> Drawn {
    let root = Bitmap(BitMapBackend::with_buffer(buf, (l.width, l.height))).into_drawing_area();
    let mut y = MARGIN as i32;
    for (i, line) in sheet.title.iter().enumerate() {
        let style = if i == 0 {
            ("sans-serif", TITLE_PX).into_font().style(FontStyle::Bold).color(&rgb(INK))
        } else {
            text_style(SUBTITLE_PX, INK)
        };
        root.draw(&Text::new(line.as_str(), (MARGIN as i32, y), style))?;
        y += if i == 0 { TITLE_PX } else { SUBTITLE_PX } as i32 + 6;
    }
    for (i, tile) in sheet.tiles.iter().enumerate() {
        let (c, r) = (i as u32 % l.columns, i as u32 / l.columns);
        let x = MARGIN + c * (l.cell.0 + GAP) + l.cell.0 / 2;
        let top = l.grid_top + r * (l.cell.1 + GAP) + l.image_h + LABEL_TOP;
        let (px, lines) = label_lines(&tile.label, l.cell.0 + GAP - 2);
        let style = text_style(px, INK).pos(Pos::new(HPos::Center, VPos::Top));
        for (k, line) in lines.iter().enumerate() {
            root.draw(&Text::new(line.as_str(), (x as i32, (top + k as u32 * (px + 2)) as i32), style.clone()))?;
        }
    }
    // One x range for every panel, so that their times line up.
    let points =
        |p: &Panel| p.series.iter().chain(&p.dashed).flat_map(|s| s.points.clone()).collect::<Vec<(f64, f64)>>();
    let xs = bounds(
        sheet
            .panels
            .iter()
            .flat_map(|p| points(p).into_iter().map(|q| q.0).chain(p.events.iter().map(|m| m.at)).collect::<Vec<_>>()),
    )
    .unwrap_or((0.0, 1.0));
    for (p, &top) in sheet.panels.iter().zip(&l.panel_tops) {
        let area = root.clone().shrink((MARGIN, top), (l.width - 2 * MARGIN, p.height));
        let ys = bounds(points(p).into_iter().map(|q| q.1)).unwrap_or((0.0, 1.0));
        draw_panel(&root, &area, p, &sheet.x_label, xs, ys)?;
    }
    root.present()?;
    Ok(())
}

fn padded((a, b): (f64, f64), by: f64) -> (f64, f64) {
    if (b - a).abs() < 1e-12 { (a - 0.5, b + 0.5) } else { (a - by * (b - a), b + by * (b - a)) }
}

fn draw_panel(root: &Root<'_>, area: &Root<'_>, p: &Panel, x_label: &str, xs: (f64, f64), ys: (f64, f64)) -> Drawn {
    let (w, _) = area.dim_in_pixel();
    let (plot, side) = area.split_horizontally(w.saturating_sub(LEGEND_W));
    let ((x0, x1), (y0, y1)) = (padded(xs, 0.01), padded(ys, 0.06));
    let title = ("sans-serif", SUBTITLE_PX + 1).into_font().style(FontStyle::Bold).color(&rgb(INK));
    let mut chart = ChartBuilder::on(&plot)
        .caption(&p.title, title)
        .margin(6)
        .x_label_area_size(38)
        .y_label_area_size(64)
        .build_cartesian_2d(x0..x1, YAxis::Linear((y0..y1).into()))?;
    let fmt_x = |v: &f64| canvas::fmt_tick(*v);
    chart
        .configure_mesh()
        .x_desc(x_label)
        .y_desc(p.y_label.as_str())
        .label_style(text_style(TICK_PX, INK))
        .axis_desc_style(text_style(TICK_PX + 1, INK))
        .bold_line_style(rgb([215, 215, 215]))
        .light_line_style(TRANSPARENT)
        .axis_style(rgb(INK).stroke_width(1))
        .x_label_formatter(&fmt_x)
        .x_labels(11)
        .y_labels(5)
        .draw()?;
    let runs = |s: &Series| -> Vec<Vec<(f64, f64)>> {
        s.points
            .split(|q| !(q.0.is_finite() && q.1.is_finite()))
            .filter(|r| !r.is_empty())
            .map(<[(f64, f64)]>::to_vec)
            .collect()
    };
    for s in &p.dashed {
        for run in runs(s) {
            chart.draw_series(DashedLineSeries::new(run, 7, 5, rgb(s.color).stroke_width(2)))?;
        }
    }
    for s in &p.series {
        for run in runs(s) {
            if let [q] = run[..] {
                chart.draw_series(std::iter::once(Circle::new(q, 3, rgb(s.color).filled())))?;
            } else {
                chart.draw_series(LineSeries::new(run, rgb(s.color).stroke_width(2)))?;
            }
        }
    }
    let Range { start: lo, end: hi } = chart.y_range();
    for (i, m) in p.events.iter().enumerate() {
        chart.draw_series(LineSeries::new([(m.at, lo), (m.at, hi)], rgb(m.color).stroke_width(2)))?;
        let (x, y) = chart.backend_coord(&(m.at, hi));
        let y = y + 3 + (TICK_PX as i32 + 3) * i as i32;
        root.draw(&Text::new(m.label.as_str(), (x + 4, y), text_style(TICK_PX, m.color)))?;
    }
    // The legend: a solid swatch per line, a dashed one per dashed line.
    let entries = p.series.iter().map(|s| (s, false)).chain(p.dashed.iter().map(|s| (s, true)));
    for (i, (s, dashed)) in entries.enumerate() {
        let y = 30 + 18 * i as i32;
        if dashed {
            for k in 0..3 {
                side.draw(&Rectangle::new([(10 + 7 * k, y + 6), (14 + 7 * k, y + 8)], rgb(s.color).filled()))?;
            }
        } else {
            side.draw(&Rectangle::new([(10, y + 5), (28, y + 9)], rgb(s.color).filled()))?;
        }
        side.draw(&Text::new(s.name.as_str(), (34, y), text_style(TICK_PX + 1, INK)))?;
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::PALETTE;

    const RED: Rgb = [220, 20, 20];

    fn decode(png_bytes: &[u8]) -> (u32, u32, Vec<u8>) {
        let mut r = png::Decoder::new(std::io::Cursor::new(png_bytes)).read_info().unwrap();
        let mut buf = vec![0; r.output_buffer_size().unwrap()];
        let info = r.next_frame(&mut buf).unwrap();
        assert_eq!(info.color_type, png::ColorType::Rgb);
        (info.width, info.height, buf)
    }

    /// Frame `i` of a view: a uniform grey level of its own, so a tile shows which it is.
    fn frames(n: usize, w: u32, h: u32) -> Vec<Vec<u8>> {
        (0..n).map(|i| vec![(40 + 20 * i) as u8; (w * h * 3) as usize]).collect()
    }

    fn sheet<'a>(images: &'a [Vec<u8>], alarm: usize, w: u32, h: u32) -> Sheet<'a> {
        let tiles = images
            .iter()
            .enumerate()
            .map(|(i, img)| Tile {
                // Two views of the step, as a clip of two cameras has.
                views: vec![View { width: w, height: h, rgb: img }, View { width: w, height: h, rgb: img }],
                label: format!("step {i}  {:+.1} s", i as f64 - alarm as f64),
                outline: (i == alarm).then_some(RED),
            })
            .collect();
        let trace = Series {
            name: "wm".into(),
            color: PALETTE[0],
            points: (0..20).map(|i| (i as f64 / 4.0 - 2.0, i as f64 * 0.1)).collect(),
        };
        let threshold = Series { name: "threshold".into(), color: PALETTE[0], points: vec![(-2.0, 1.2), (2.75, 1.2)] };
        Sheet {
            title: vec!["pusht-1 alarm 7".into(), "wm 1.3 against 1.2".into()],
            tiles,
            tile_box: (240, 180),
            max_width: 1600,
            x_label: "time from the alarm (s)".into(),
            panels: vec![Panel {
                title: "statistic".into(),
                y_label: "wm".into(),
                series: vec![trace],
                dashed: vec![threshold],
                events: vec![Marker { at: 0.0, label: "alarm".into(), color: RED }],
                height: 260,
            }],
        }
    }

    #[test]
    fn views_fit_their_box_shrunk_or_enlarged_by_whole_factors() {
        assert_eq!(fitted(128, 128, 119, 180), (119, 119));
        assert_eq!(fitted(4, 3, 119, 180), (116, 87)); // x29: 29 * 4 = 116 <= 119
        assert_eq!(fitted(1280, 720, 119, 180), (119, 67));
        assert_eq!(fitted(96, 96, 240, 180), (96, 96)); // 1.875: not enlarged
        assert_eq!((view_columns(1), view_columns(2), view_columns(3), view_columns(8)), (1, 2, 2, 3));
    }

    #[test]
    fn shrinking_averages_the_pixels_an_output_pixel_covers() {
        // 4x2 -> 2x1: each output pixel the mean of a 2x2 block.
        let src: Vec<u8> = [10u8, 20, 30, 40, 50, 60, 70, 80].iter().flat_map(|&v| [v, v, 0]).collect();
        let mut out = vec![0u8; 2 * 3];
        blit_scaled(&mut out, 2, &View { width: 4, height: 2, rgb: &src }, (0, 0, 2, 1));
        // (10 + 20 + 50 + 60) / 4 = 35, (30 + 40 + 70 + 80) / 4 = 55.
        assert_eq!(out, [35, 35, 0, 55, 55, 0]);
    }

    #[test]
    fn a_sheet_is_a_png_of_its_layout_with_the_outlined_tile_in_red() {
        let (w, h) = (4u32, 3u32);
        let images = frames(6, w, h);
        let s = sheet(&images, 3, w, h);
        let png = contact_sheet(&s);
        assert_eq!(png, contact_sheet(&s), "deterministic");
        let (pw, ph, px) = decode(&png);
        // By hand: two 4x3 views side by side in a 240x180 box get (240 - 2) / 2 = 119 px each,
        // enlarged x29 to 116x87: a cell 2 * 116 + 2 = 234 wide. Six cells of 234 + 14 fit in
        // 1600 - 24 + 14 px, so one row; 6 * 234 + 5 * 14 + 24 = 1498 px wide.
        assert_eq!(pw, 1498);
        let l = layout(&s);
        assert_eq!((l.width, l.height, l.columns, l.cell.0, l.image_h), (pw, ph, 6, 234, 87));
        let at = |x: u32, y: u32| {
            let i = ((y * pw + x) * 3) as usize;
            [px[i], px[i + 1], px[i + 2]]
        };
        for (t, views) in l.views.iter().enumerate() {
            let (x0, y0, vw, vh) = views[0];
            // The image is there: the tile's grey in the middle of each view.
            for &(x, y, _, _) in views {
                assert_eq!(at(x + vw / 2, y + vh / 2), [images[t][0]; 3], "tile {t}");
            }
            // The ring around the tile's image: red on all four sides for the alarm's tile only.
            let ring = [
                (x0 - 3, y0 + vh / 2),
                (x0 + l.cell.0 + 3, y0 + vh / 2),
                (x0 + vw / 2, y0 - 3),
                (x0 + vw / 2, y0 + l.image_h + 3),
            ];
            for (x, y) in ring {
                assert_eq!(at(x, y) == RED, t == 3, "tile {t} at {x},{y}: {:?}", at(x, y));
            }
        }
        // The panel's threshold and trace colour, under the grid.
        let below = &px[(l.panel_tops[0] * pw * 3) as usize..];
        assert!(below.chunks(3).any(|p| p == PALETTE[0]), "no trace drawn");
    }

    #[test]
    fn large_views_shrink_and_many_tiles_wrap_into_even_rows() {
        let (w, h) = (320u32, 180u32);
        let images = frames(12, w, h);
        let s = Sheet { tile_box: (200, 150), ..sheet(&images, 0, w, h) };
        let l = layout(&s);
        // 320x180 into (200 - 2) / 2 = 99 px: 99x56 (55.7 rounded), a cell 200 wide; 1600 px
        // hold 7 cells of 200 + 14, so 12 tiles make 2 rows of 6.
        assert_eq!((l.views[0][0].2, l.views[0][0].3, l.cell.0, l.columns), (99, 56, 200, 6));
        let (pw, ph, _) = decode(&contact_sheet(&s));
        assert_eq!((pw, ph), (l.width, l.height));
        assert_eq!(pw, 6 * 200 + 5 * 14 + 24);
    }
}
