//! Plots as PNG for reports and model cards: line charts (loss curves, score traces), bar
//! charts with error bars (accuracy per method), overlaid histograms (scores per fault mode),
//! with threshold and event lines. Drawn with plotters' bitmap backend into memory, text in
//! DejaVu Sans embedded in the binary (see [`font`]), so no font file or system font is read
//! and every label character renders; the same input always gives the same bytes.

mod bitmap;
mod canvas;
pub mod font;
pub mod sheet;

use plotters::prelude::*;
use plotters::style::text_anchor::{HPos, Pos, VPos};

use canvas::{INK, render, rgb};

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
            .chain(hmarks.iter().map(|m| m.at))
            .filter(|y| usable(*y)),
    )
    .unwrap_or((0.0, 1.0));
    let ys = if axes.log_y {
        ys
    } else {
        (ys.0.min(0.0).max(ys.0 - 0.05 * (ys.1 - ys.0)), ys.1 + 0.05 * (ys.1 - ys.0).abs())
    };
    let legend: Vec<(String, Rgb)> = series.iter().map(|s| (s.name.clone(), s.color)).collect();
    render(axes, xs, ys, &legend, |root, chart| {
        for s in series {
            let style = rgb(s.color).stroke_width(2);
            // Runs of usable points; a non-finite value (or <= 0 on a log axis) breaks the line.
            let runs = s.points.split(|&(x, y)| !(x.is_finite() && usable(y)));
            for run in runs.filter(|r| !r.is_empty()) {
                if let [p] = run {
                    chart.draw_series(std::iter::once(Circle::new(*p, 3, rgb(s.color).filled())))?;
                } else {
                    chart.draw_series(LineSeries::new(run.iter().copied(), style))?;
                }
            }
        }
        for m in hmarks {
            canvas::hmarker(root, chart, m)?;
        }
        for (i, m) in vmarks.iter().enumerate() {
            canvas::vmarker(root, chart, m, i)?;
        }
        Ok(())
    })
}

/// Grouped bars with error bars; `legend` names the bars of each group in order.
pub fn bar_chart(axes: &Axes, groups: &[BarGroup], legend: &[(String, Rgb)], y_range: Option<(f64, f64)>) -> Vec<u8> {
    let n = groups.len().max(1) as f64;
    let ys = y_range.unwrap_or_else(|| {
        let hi = groups.iter().flat_map(|g| g.bars.iter().map(|b| b.value + b.err)).fold(0.0f64, f64::max);
        (0.0, hi * 1.1)
    });
    let base = if axes.log_y { ys.0 } else { ys.0.max(0.0) };
    render(&Axes { x_ticks: false, ..axes.clone() }, (0.0, n), ys, legend, |root, chart| {
        // Group labels fit their slot: one line at 14 px if it fits, else two lines (split at a
        // space) at the largest size from 14 down to 9 px at which both fit.
        let (x_at_0, _) = chart.backend_coord(&(0.0, chart.y_range().start));
        let (x_at_1, _) = chart.backend_coord(&(1.0, chart.y_range().start));
        let slot = (x_at_1 - x_at_0) as f32 * 0.95;
        for (i, g) in groups.iter().enumerate() {
            // Each group fills the middle 80% of its unit slot.
            let bw = 0.8 / g.bars.len().max(1) as f64;
            let x0 = i as f64 + 0.1;
            for (j, b) in g.bars.iter().enumerate() {
                let x = x0 + bw * j as f64;
                let (left, right) = (x + 0.01, x + bw - 0.01);
                chart.draw_series(std::iter::once(Rectangle::new(
                    [(left, base), (right, b.value)],
                    rgb(b.color).filled(),
                )))?;
                if b.err > 0.0 {
                    let style = rgb(INK).filled().stroke_width(2);
                    let cx = x + bw / 2.0;
                    chart.draw_series(std::iter::once(ErrorBar::new_vertical(
                        cx,
                        b.value - b.err,
                        b.value,
                        b.value + b.err,
                        style,
                        10,
                    )))?;
                }
            }
            let (x, y) = chart.backend_coord(&(i as f64 + 0.5, chart.y_range().start));
            let (px, lines) = fit_label(&g.label, slot, |text, px| font::advance(font::face(false), px, text));
            let style = canvas::text_style(px, INK).pos(Pos::new(HPos::Center, VPos::Top));
            for (k, line) in lines.iter().enumerate() {
                root.draw(&Text::new(line.as_str(), (x, y + 8 + k as i32 * (px as i32 + 2)), style.clone()))?;
            }
        }
        Ok(())
    })
}

/// A label's font size and lines for a slot `width` px wide, `advance(text, px)` being the drawn
/// width: one line at 14 px if it fits; else the best split into two lines at a space, at the
/// largest size from 14 down to 9 px at which both lines fit (9 px if none does).
fn fit_label(label: &str, width: f32, advance: impl Fn(&str, f32) -> f32) -> (u32, Vec<String>) {
    if advance(label, 14.0) <= width {
        return (14, vec![label.to_string()]);
    }
    // The split whose longer line is the shortest.
    let split = label.match_indices(' ').map(|(i, _)| (&label[..i], &label[i + 1..])).min_by(|a, b| {
        let w = |(l, r): &(&str, &str)| advance(l, 14.0).max(advance(r, 14.0));
        w(a).total_cmp(&w(b))
    });
    let lines: Vec<String> = match split {
        Some((l, r)) => vec![l.to_string(), r.to_string()],
        None => vec![label.to_string()],
    };
    let px = (9..=14).rev().find(|&px| lines.iter().all(|l| advance(l, px as f32) <= width)).unwrap_or(9);
    (px, lines)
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
    let legend: Vec<(String, Rgb)> = groups.iter().map(|g| (g.0.clone(), g.1)).collect();
    render(axes, (lo, hi), (0.0, top.max(1e-9)), &legend, |root, chart| {
        for ((_, color, _), c) in groups.iter().zip(&counts) {
            // A step outline over the bins with a light fill under it.
            let mut steps = Vec::with_capacity(2 * bins);
            for (i, v) in c.iter().enumerate() {
                steps.push((lo + width * i as f64, *v));
                steps.push((lo + width * (i + 1) as f64, *v));
            }
            let fill = rgb(*color).mix(0.2);
            chart.draw_series(AreaSeries::new(steps, 0.0, fill).border_style(rgb(*color).stroke_width(2)))?;
        }
        for (i, m) in vmarks.iter().enumerate() {
            canvas::vmarker(root, chart, m, i)?;
        }
        Ok(())
    })
}

#[cfg(test)]
mod tests {
    #[test]
    fn group_labels_fit_their_slot_on_one_or_two_lines() {
        // A fake font: every character 7 px wide at 14 px, in proportion at other sizes.
        let adv = |t: &str, px: f32| t.chars().count() as f32 * px / 2.0;
        assert_eq!(super::fit_label("random", 60.0, adv), (14, vec!["random".to_string()]));
        // 20 characters (140 px) in 80 px: two lines, split where the longer one is shortest.
        let (px, lines) = super::fit_label("wm uncertainty phase", 80.0, adv);
        assert_eq!(lines, ["wm uncertainty", "phase"]);
        assert!(adv(&lines[0], px as f32) <= 80.0 && px < 14, "{px}");
        assert_eq!(px, 11);
        // Nothing fits: the smallest size, still split.
        assert_eq!(super::fit_label("a bbbbbbbbbbbbbbbbbbbbbbbb", 20.0, adv).0, 9);
    }

    use super::*;

    fn decode(png_bytes: &[u8]) -> (u32, u32, Vec<u8>) {
        let mut r = png::Decoder::new(std::io::Cursor::new(png_bytes)).read_info().unwrap();
        let mut buf = vec![0; r.output_buffer_size().unwrap()];
        let info = r.next_frame(&mut buf).unwrap();
        assert_eq!(info.color_type, png::ColorType::Rgb);
        (info.width, info.height, buf)
    }

    fn has(px: &[u8], c: Rgb) -> bool {
        px.chunks(3).any(|p| p == c)
    }

    fn loss() -> Vec<Series> {
        vec![Series {
            name: "train".into(),
            color: PALETTE[1],
            points: (0..10).map(|i| (i as f64, 1.0 / (1.0 + i as f64))).collect(),
        }]
    }

    #[test]
    fn tick_labels_are_short() {
        let cases = [
            (0.0, "0"),
            (0.6000000000000001, "0.6"),
            (0.0125, "0.0125"),
            (2.5, "2.5"),
            (250.0, "250"),
            (12345.0, "12345"),
            (-0.5, "-0.5"),
            (1e-4, "1e-4"),
            (2.5e5, "2.5e5"),
        ];
        for (v, want) in cases {
            assert_eq!(canvas::fmt_tick(v), want, "{v}");
        }
    }

    #[test]
    fn log_ticks_fit_the_range_and_the_count() {
        assert_eq!(canvas::log_ticks(0.12, 2.1, 7), vec![0.2, 0.5, 1.0, 2.0]);
        assert_eq!(canvas::log_ticks(1.0, 10.0, 12), vec![1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 7.0, 8.0, 9.0, 10.0]);
        assert_eq!(canvas::log_ticks(1e-3, 1e3, 7), vec![1e-3, 1e-2, 0.1, 1.0, 10.0, 100.0, 1e3]);
        assert_eq!(canvas::log_ticks(1e-6, 1e6, 5), vec![1e-6, 1e-3, 1.0, 1e3, 1e6]);
    }

    #[test]
    fn charts_draw_their_colours_and_are_deterministic() {
        let axes = Axes::new("loss", "epoch", "loss");
        let best = [Marker { at: 3.0, label: "best".into(), color: PALETTE[3] }];
        let a = line_chart(&axes, &loss(), &best, &[]);
        assert_eq!(a, line_chart(&axes, &loss(), &best, &[]));
        let (w, h, px) = decode(&a);
        assert_eq!((w, h), (900, 520));
        assert!(has(&px, PALETTE[1]) && has(&px, PALETTE[3]));
        let bars = bar_chart(
            &axes,
            &[BarGroup {
                label: "wm".into(),
                bars: vec![Bar { label: "n".into(), value: 0.9, err: 0.05, color: PALETTE[0] }],
            }],
            &[("nominal".into(), PALETTE[0])],
            Some((0.0, 1.0)),
        );
        let (_, _, px) = decode(&bars);
        assert!(has(&px, PALETTE[0]) && has(&px, canvas::INK));
        let hist = histograms(&axes, &[("a".into(), PALETTE[2], vec![1.0, 2.0, 2.5, 3.0])], 10, &[]);
        assert!(has(&decode(&hist).2, PALETTE[2]));
    }

    #[test]
    fn every_chart_is_a_png_of_the_asked_size() {
        let axes = Axes { width: 640, height: 360, ..Axes::new("σ per step (μ ± 1σ)", "step", "α [%]") };
        let marks = [Marker { at: 0.5, label: "threshold".into(), color: [200, 0, 0] }];
        let group = BarGroup {
            label: "wm pred-error".into(),
            bars: vec![Bar { label: String::new(), value: 0.7, err: 0.1, color: PALETTE[0] }],
        };
        let charts = [
            line_chart(&axes, &loss(), &marks, &marks),
            line_chart(&Axes { log_y: true, ..axes.clone() }, &loss(), &[], &marks),
            bar_chart(&axes, &[group.clone(), group], &[("nominal".into(), PALETTE[0])], None),
            histograms(&axes, &[("nominal".into(), PALETTE[0], vec![0.1, 0.2, 0.2, 0.9])], 20, &marks),
            // Degenerate inputs still draw: no data, one point, a constant series.
            line_chart(&axes, &[], &[], &[]),
            line_chart(&axes, &[Series { name: "one".into(), color: PALETTE[2], points: vec![(1.0, 1.0)] }], &[], &[]),
            histograms(&axes, &[("flat".into(), PALETTE[0], vec![1.0; 5])], 10, &[]),
        ];
        for (i, png) in charts.iter().enumerate() {
            assert_eq!(&png[..8], b"\x89PNG\r\n\x1a\n", "chart {i}");
            let (w, h, px) = decode(png);
            assert_eq!((w, h, px.len()), (640, 360, 640 * 360 * 3), "chart {i}");
        }
        // The lone point shows as a dot in its colour.
        assert!(has(&decode(&charts[5]).2, PALETTE[2]));
    }

    #[test]
    fn labels_in_lower_case_greek_and_punctuation_reach_the_image() {
        // Charts that differ only in one character of the title differ in the title's band,
        // and the band has ink: the plotters text path draws those characters.
        let title_band = |title: &str| {
            let (w, _, px) = decode(&line_chart(&Axes::new(title, "x", "y"), &loss(), &[], &[]));
            px[..(w as usize * 3 * 36)].to_vec()
        };
        let mut seen: Vec<(char, Vec<u8>)> = vec![];
        for c in "aqσμα±()[]:;,.%_-/+=<>".chars() {
            let band = title_band(&format!("loss {c}"));
            assert!(band.chunks(3).any(|p| p[0] < 128), "{c:?}: no ink in the title band");
            if let Some((other, _)) = seen.iter().find(|(_, b)| *b == band) {
                panic!("titles with {c:?} and {other:?} render the same");
            }
            seen.push((c, band));
        }
    }
}
