//! How far a faulty episode's scene departs from its fault-free twin after the first evidence:
//! the largest displacement of the agent or a corner of the T, in pixels, per step after it.
//!
//!     cargo run --release -p wmwatch-sim --example departure -- MODE ONSET SEEDS [SIZE]

#![allow(clippy::unwrap_used, clippy::expect_used)]

use wmwatch_sim::{Episode, FaultSpec, Shown, SimConfig, first_evidence, t_corners};

fn main() {
    let a: Vec<String> = std::env::args().collect();
    let mode = a[1].parse().unwrap();
    let onset: u32 = a[2].parse().unwrap();
    let seeds: u64 = a[3].parse().unwrap();
    let size: u32 = a.get(4).map_or(128, |s| s.parse().unwrap());
    let lags = [0usize, 2, 5, 10, 15, 20, 30, 50];
    let mut at: Vec<Vec<f32>> = vec![Vec::new(); lags.len()];
    let mut none = 0;
    for seed in 0..seeds {
        let cfg = SimConfig {
            seed: 1_000_000 + seed,
            image_size: size,
            fault: Some(FaultSpec::new(mode, onset)),
            ..SimConfig::default()
        };
        let Some(ev) = first_evidence(&cfg).unwrap() else {
            none += 1;
            continue;
        };
        let (mut f, mut t) =
            (Episode::new(cfg.clone()).unwrap(), Episode::new(SimConfig { fault: None, ..cfg.clone() }).unwrap());
        let mut buf = vec![0; f.frame_len()];
        let mut dep = Vec::new();
        for _ in 0..cfg.steps {
            f.step(&mut buf);
            t.step(&mut buf);
            let (Shown::Scene(a), Shown::Scene(b)) = (f.shown(), t.shown()) else {
                dep.push(f32::INFINITY);
                continue;
            };
            let d = |u: [f32; 2], v: [f32; 2]| ((u[0] - v[0]).powi(2) + (u[1] - v[1]).powi(2)).sqrt();
            let m = t_corners(a.t_pose)
                .iter()
                .zip(t_corners(b.t_pose))
                .map(|(u, v)| d(*u, v))
                .fold(d(a.agent, b.agent), f32::max);
            dep.push(m * size as f32 / 512.0);
        }
        for (i, &l) in lags.iter().enumerate() {
            if let Some(&v) = dep.get(ev as usize + l) {
                at[i].push(v);
            }
        }
    }
    println!("{mode} from step {onset}, {seeds} seeds at {size} px: {none} without evidence");
    for (i, &l) in lags.iter().enumerate() {
        let mut v = at[i].clone();
        v.sort_by(f32::total_cmp);
        let q = |p: f64| v[((p * v.len() as f64) as usize).min(v.len() - 1)];
        println!("  evidence + {l:>2} steps: departure median {:.1} px, p10 {:.1}, p90 {:.1}", q(0.5), q(0.1), q(0.9));
    }
}
