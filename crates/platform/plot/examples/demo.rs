//! Draws one of each chart, and a sample of `font::draw_text`, into the folder given (default /tmp): `cargo run -p wmwatch-plot --example demo -- DIR`.

#![allow(clippy::unwrap_used)] // an example: a failed unwrap stops a run nobody serves
use wmwatch_plot::*;

fn main() {
    let dir = std::path::PathBuf::from(std::env::args().nth(1).unwrap_or_else(|| "/tmp".into()));
    let axes = Axes::new("loss per epoch", "epoch", "loss");
    let train = Series {
        name: "train".into(),
        color: PALETTE[0],
        points: (0..40).map(|i| (i as f64, 2.0 * (-0.1 * i as f64).exp() + 0.1)).collect(),
    };
    let val = Series {
        name: "val".into(),
        color: PALETTE[1],
        points: (0..40).map(|i| (i as f64, 2.1 * (-0.09 * i as f64).exp() + 0.15)).collect(),
    };
    std::fs::write(
        dir.join("demo-line.png"),
        line_chart(
            &Axes { log_y: true, ..axes },
            &[train, val],
            &[Marker { at: 31.0, label: "best".into(), color: PALETTE[3] }],
            &[],
        ),
    )
    .unwrap();
    let groups: Vec<BarGroup> = ["wm uncertainty", "wm pred error", "random"]
        .iter()
        .enumerate()
        .map(|(i, m)| BarGroup {
            label: m.to_string(),
            bars: (0..3)
                .map(|j| Bar {
                    label: String::new(),
                    value: 0.9 - 0.2 * i as f64 - 0.05 * j as f64,
                    err: 0.05,
                    color: PALETTE[j],
                })
                .collect(),
        })
        .collect();
    let legend = vec![("nominal".into(), PALETTE[0]), ("failure".into(), PALETTE[1]), ("weighted".into(), PALETTE[2])];
    std::fs::write(
        dir.join("demo-bars.png"),
        bar_chart(&Axes::new("accuracy", "method", "accuracy"), &groups, &legend, Some((0.0, 1.0))),
    )
    .unwrap();
    let h = histograms(
        &Axes::new(
            "friction-zero: trajectory statistic (max, α = 0.05)",
            "max of the filtered score",
            "fraction of episodes",
        ),
        &[
            ("nominal".into(), PALETTE[0], (0..200).map(|i| (i % 37) as f64 / 37.0).collect()),
            ("friction-zero".into(), PALETTE[3], (0..200).map(|i| 0.6 + (i % 23) as f64 / 30.0).collect()),
        ],
        30,
        &[Marker { at: 0.9, label: "threshold".into(), color: [200, 0, 0] }],
    );
    std::fs::write(dir.join("demo-hist.png"), h).unwrap();
    let trace = Series {
        name: "μ ± σ [nats]".into(),
        color: PALETTE[0],
        points: (0..300)
            .map(|t| (t as f64, 0.2 + 0.1 * (t as f64 / 9.0).sin() + if t > 180 { 0.6 } else { 0.0 }))
            .collect(),
    };
    let marks = [
        Marker { at: 150.0, label: "friction-zero onset".into(), color: PALETTE[4] },
        Marker { at: 183.0, label: "alarm".into(), color: [200, 0, 0] },
    ];
    let threshold = [Marker { at: 0.55, label: "threshold".into(), color: [200, 0, 0] }];
    let axes = Axes::new("episode 7 (friction-zero); lower case, digits: 0-9 <>=+/_%", "step", "uncertainty (σ²)");
    std::fs::write(dir.join("demo-trace.png"), line_chart(&axes, &[trace], &marks, &threshold)).unwrap();
    // font::draw_text as the contact sheet uses it: capitals 7*scale px tall, top at y.
    let lines = ["camera-blackout step 120", "abcdefghijklmnopqrstuvwxyz 0123456789", "()[]:;,.%±_-/+=<> α σ μ"];
    let (w, h) = (760usize, 200usize);
    let mut rgb = vec![255u8; w * h * 3];
    let mut y = 8;
    for scale in [1, 2, 3] {
        for line in lines.iter().take(if scale == 3 { 1 } else { 3 }) {
            font::draw_text(&mut rgb, w, 8, y, line, scale, [0, 0, 0]);
            y += 10 * scale;
        }
    }
    std::fs::write(dir.join("demo-text.png"), encode_png(w as u32, h as u32, &rgb)).unwrap();
}
