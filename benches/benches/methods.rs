//! The paper's runtime figure: the time to compute one non-conformity score value per step, for
//! every method of Table I, on one core, in one run, each as a ratio to the world model's
//! (measured in the same run).
//!
//! Every method has its default size (`wmwatch baseline train` without `--set`, and the shipped
//! detector `models/pusht-wm` for the world model, whose scores all come from one forward pass);
//! the baselines are fitted briefly on simulator data of the shipped encoder's shape (32x16x16
//! latents, 128 px frames, state 2), since a step's cost depends on the sizes, not on the fitted
//! values. Each method scores the steps of the same 300-step stream through its streaming
//! state, as the scorer does; the figure is the median over rounds of the mean per step.
//!
//! `cargo bench -p wmwatch-benches --bench methods` prints the table and writes it, with a bar
//! chart, to `target/bench-methods/{runtime.md,runtime.png}`.

#![allow(clippy::unwrap_used)] // a measurement program: a failed unwrap stops a run nobody serves

use std::path::PathBuf;
use std::time::Instant;

use wmwatch_baselines::{AeConfig, Baseline, FrameData, FrameSet, Method, MethodConfig, NonConformity, StepInput};
use wmwatch_latents::EncoderIdentity;
use wmwatch_model::{DataShape, EpisodeSource, MemoryEpisode, TrainData};
use wmwatch_plot::{Axes, Bar, BarGroup, PALETTE, bar_chart};
use wmwatch_rng::SplitMix64;
use wmwatch_sim::{Episode, SimConfig};

const STEPS: usize = 300;
const ROUNDS: usize = 7;

/// One simulated episode: frames, states, actions, and random latents of the encoder's shape.
struct Stream {
    frames: Vec<Vec<Vec<u8>>>,
    episode: MemoryEpisode,
}

fn stream(seed: u64) -> Stream {
    let cfg = SimConfig { seed, image_size: 128, steps: STEPS as u32, ..SimConfig::default() };
    let mut ep = Episode::new(cfg).unwrap();
    let mut frame = vec![0u8; ep.frame_len()];
    let (mut frames, mut states, mut actions) = (Vec::new(), Vec::new(), Vec::new());
    for _ in 0..STEPS {
        let r = ep.step(&mut frame);
        frames.push(vec![frame.clone()]);
        states.extend_from_slice(&r.state);
        actions.extend_from_slice(&r.action);
    }
    let mut rng = SplitMix64::new(seed);
    let latents: Vec<f32> = (0..STEPS * 8192).map(|_| rng.normal() as f32).collect();
    let shape = DataShape { views: 1, latent: [32, 16, 16], state_dim: 2, action_dim: 2 };
    Stream { frames, episode: MemoryEpisode::new(shape, latents, states, actions).unwrap() }
}

fn encoder() -> EncoderIdentity {
    EncoderIdentity { name: "bench".into(), hash: "00".into(), input: [128, 128], latent: [32, 16, 16] }
}

/// Median over rounds of the mean seconds per step of `step` over the stream.
fn time(mut round: impl FnMut() -> usize) -> f64 {
    round(); // warm-up
    let mut means: Vec<f64> = (0..ROUNDS)
        .map(|_| {
            let start = Instant::now();
            let n = round();
            start.elapsed().as_secs_f64() / n as f64
        })
        .collect();
    means.sort_by(f64::total_cmp);
    means[ROUNDS / 2]
}

fn main() {
    // One core, as the scorer (`wmwatch_scorer::prepare_scoring_process`), whose two settings
    // these are.
    // SAFETY: first thing in main, while the process has one thread.
    unsafe { std::env::set_var("RAYON_NUM_THREADS", "1") };
    // The scoring process's allocator setting too: freed activations are kept, not page-faulted
    // in afresh at every step.
    wmwatch_model::retain_freed_memory();
    let root = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("..");
    let probe = stream(7);
    let train: Vec<Stream> = (1..=3).map(stream).collect();

    let mut rows: Vec<(String, usize, f64)> = Vec::new();

    // The world model: every score of the shipped detector from one streaming step.
    let (model, cards) = wmwatch_model::Ensemble::load(&root.join("models/pusht-wm")).unwrap();
    let wm_params: usize = cards.iter().map(|c| c.param_count).sum();
    let e = &probe.episode;
    let input = |t: usize| wmwatch_model::StepInput {
        episode_id: "bench",
        step: t as u64,
        latents: e.latents(t),
        state: e.state(t),
        action: e.action(t),
    };
    let wm = time(|| {
        let mut state = wmwatch_model::ScoreState::new();
        for t in 0..e.steps() {
            std::hint::black_box(wmwatch_model::score_batch(&model, &mut [&mut state], &[input(t)]).unwrap());
        }
        e.steps()
    });
    rows.push(("world model (every wm score)".into(), wm_params, wm));

    // What issue 22 added per robot-step: the scorer's motion measurements (inside the world
    // model's row above, timed alone here: the change of the standardised state and of the
    // latent since the last step) and the alerter's deployment detector step over the scores.
    let latent = e.latents(0).len();
    let (a, b) = (vec![0.25_f32; latent], vec![0.5_f32; latent]);
    let (sa, sb) = ([0.1_f32, 0.2], [0.3_f32, 0.1]);
    let measure = time(|| {
        for _ in 0..e.steps() {
            std::hint::black_box(wmwatch_model::score::motion_measurements(
                std::hint::black_box(&a),
                &b,
                std::hint::black_box(&sa),
                &sb,
            ));
        }
        e.steps()
    });
    rows.push(("+ motion measurements (scorer)".into(), 0, measure));
    let shipped =
        wmwatch_conformal::thresholds::ThresholdsFile::load(&root.join("models/pusht-wm/thresholds.json")).unwrap();
    let detector = &shipped.detectors[0];
    let mut state = wmwatch_model::ScoreState::new();
    let scored: Vec<wmwatch_model::StepScores> = (0..e.steps())
        .map(|t| wmwatch_model::score_batch(&model, &mut [&mut state], &[input(t)]).unwrap()[0])
        .collect();
    let names: Vec<&str> =
        wmwatch_model::SCORE_NAMES.iter().chain(&wmwatch_model::MEASUREMENT_NAMES).copied().collect();
    let series: Vec<Vec<Option<f64>>> =
        scored.iter().map(|s| s.values().into_iter().chain(s.measurements()).collect()).collect();
    let detect = time(|| {
        let mut st = wmwatch_conformal::detector::DetectorState::new();
        for row in &series {
            let get = |n: &str| names.iter().position(|&m| m == n).and_then(|i| row[i]);
            std::hint::black_box(st.push(detector, &get));
        }
        series.len()
    });
    rows.push(("+ deployment detector step (alerter)".into(), 0, detect));

    let data = TrainData {
        train: train.iter().map(|s| Box::new(s.episode.clone()) as Box<dyn EpisodeSource>).collect(),
        val: vec![Box::new(probe.episode.clone())],
        dataset: "bench".into(),
        encoder: encoder(),
    };
    let frame_set = |streams: &[&Stream]| {
        let mut set = FrameSet::new([1, 128, 128], AeConfig::default().size);
        for s in streams {
            for f in &s.frames {
                set.push(f).unwrap();
            }
        }
        set
    };
    let frames = FrameData {
        train: frame_set(&train.iter().collect::<Vec<_>>()),
        val: frame_set(&[&probe]),
        dataset: "bench".into(),
        encoder: encoder(),
        state_dim: 2,
        latent: [1, 32, 16, 16],
    };
    for method in Method::ALL {
        // The default sizes, fitted briefly.
        let config = match MethodConfig::default_for(method) {
            MethodConfig::Logpzo(c) => {
                MethodConfig::Logpzo(wmwatch_baselines::LogpzoConfig { epochs: 1, samples_per_epoch: 256, ..c })
            }
            MethodConfig::AeRecon(c) => {
                MethodConfig::AeRecon(AeConfig { epochs: 1, samples_per_epoch: 64, val_samples: 64, ..c })
            }
            MethodConfig::AeZsim(c) => {
                MethodConfig::AeZsim(AeConfig { epochs: 1, samples_per_epoch: 64, val_samples: 64, ..c })
            }
            other => other,
        };
        let b = if method.needs_frames() {
            Baseline::train_on_frames(&config, &frames, &mut |_| {}).unwrap()
        } else {
            Baseline::train(&config, &data, &mut |_| {}).unwrap()
        };
        let secs = time(|| {
            let mut state = b.new_state();
            for t in 0..e.steps() {
                let input = StepInput { latents: e.latents(t), state: e.state(t), images: &probe.frames[t] };
                std::hint::black_box(b.step(&mut state, &input).unwrap());
            }
            e.steps()
        });
        rows.push((method.score_name().to_string(), b.card().param_count, secs));
    }

    let mut md = String::from(
        "| method | trainable parameters | µs per score step | scores per second | time / world model's |\n|---|---:|---:|---:|---:|\n",
    );
    for (name, params, secs) in &rows {
        md.push_str(&format!("| {name} | {params} | {:.1} | {:.0} | {:.3} |\n", secs * 1e6, 1.0 / secs, secs / wm));
    }
    print!("{md}");
    let groups: Vec<BarGroup> = rows
        .iter()
        .enumerate()
        .map(|(i, (name, _, secs))| BarGroup {
            label: name.replace('_', " "),
            bars: vec![Bar {
                label: String::new(),
                value: secs * 1e3,
                err: 0.0,
                color: PALETTE[if i == 0 { 2 } else { 0 }],
            }],
        })
        .collect();
    let out = root.join("target/bench-methods");
    std::fs::create_dir_all(&out).unwrap();
    std::fs::write(out.join("runtime.md"), &md).unwrap();
    let axes = Axes::new("time to one score value per step, one core", "method", "milliseconds per step");
    std::fs::write(out.join("runtime.png"), bar_chart(&axes, &groups, &[], None)).unwrap();
    println!("-> {}", out.display());
}
