//! World model benches: one scoring step for one robot and one batched scoring step for 64 robots
//! (robots/s), for the paper's single model (16x16x16 latents, H = 4, ~0.55 M parameters) and for
//! the 5-member detector (`default_detector`: `models/pusht-wm`'s form, 5 smaller members on the
//! pretrained encoder's 32x16x16 latents, one stacked pass), both in the same run, with two cheaper
//! forms beside it: its members with a step-local first block (`default_detector_step_local`,
//! `step_local_blocks` 1, whose output the step's cached embedding keeps, so a scoring step runs
//! only the last block; the form of the shipped default `models/pusht-wm-fast`, here with synthetic
//! weights) and three of its five members; and one training step at batch 64, horizon 1
//! (samples/s).
//!
//! Threads: candle's CPU matmul (gemm, on rayon) reads `RAYON_NUM_THREADS` at every call, and
//! its elementwise ops on 64 Ki elements or more run on a spinning thread pool sized once, at
//! its first use, from `CANDLE_NUM_THREADS` or else `RAYON_NUM_THREADS` (default: the CPUs this
//! process may run on). So one process runs with one thread count: 1, as the scorer process
//! runs (`wmwatch_scorer::prepare_scoring_process`), unless `RAYON_NUM_THREADS` is set;
//! `RAYON_NUM_THREADS=2 cargo bench ...` gives the two-thread figures.
//!
//! ```text
//! cargo bench -p wmwatch-model --bench world_model
//! ```

#![allow(clippy::unwrap_used)] // a measurement program: a failed unwrap stops a run nobody serves

use criterion::{BenchmarkId, Criterion, Throughput, criterion_group, criterion_main};
use wmwatch_latents::EncoderIdentity;
use wmwatch_model::synthetic::blob_episode;
use wmwatch_model::{
    Curriculum, DataShape, Device, Ensemble, EpisodeSource, NominalStats, ScoreState, StepInput, TrainConfig,
    TrainData, Trainer, WorldModel, WorldModelConfig, score_batch,
};

/// Members of the default detector.
const ENSEMBLE: usize = 5;

/// One member of the default detector (`wmwatch train`'s defaults on the pretrained encoder).
fn default_detector() -> WorldModelConfig {
    WorldModelConfig { channels: 32, d_model: 64, prior_scale: 1.0, ..WorldModelConfig::default() }
}

/// The default detector as the scorer runs it: 5 members with nominal statistics (feature
/// distance, sigma deviation and the phase-normalised uncertainty's step profile), here fitted
/// on synthetic episodes.
fn default_detector_ensemble(member: &WorldModelConfig) -> Ensemble {
    ensemble_of(member, ENSEMBLE)
}

/// [`default_detector_ensemble`] with `members` members.
fn ensemble_of(member: &WorldModelConfig, members: usize) -> Ensemble {
    let ensemble =
        Ensemble::new((0..members).map(|s| WorldModel::new(member.clone(), s as u64, &Device::Cpu).unwrap()).collect())
            .unwrap();
    let eps = episodes(member, 4, 20);
    let mut stats = NominalStats::fit(&ensemble, &eps, 64, 64, &mut |_, _| {}).unwrap();
    stats.step_profile = wmwatch_model::nominal_fit::fit_step_profile(&ensemble, &eps).unwrap();
    ensemble.with_nominal(stats).unwrap()
}

/// One core's single-precision peak, measured: independent chains of fused multiply-adds at the
/// widest vectors the CPU has (16 lanes with AVX-512, 8 with AVX2 and FMA) for about a tenth of a
/// second, at whatever clock the core runs now. Measured rather than computed from
/// `/proc/cpuinfo`'s clock, because whether a core issues two full-width 512-bit FMAs a cycle
/// (or splits each in two 256-bit halves) is not in cpuinfo: on this project's machine it
/// measured 216-234 GFLOP/s with AVX-512 (a C loop of the same shape: 82 at AVX2's 8 lanes).
/// Returns the figure and the width's name; `None` without FMA.
fn one_core_peak_gflops() -> Option<(f64, &'static str)> {
    #[cfg(target_arch = "x86_64")]
    {
        use std::arch::x86_64::*;
        const CHAINS: usize = 12;
        const ROUNDS: u64 = 50_000_000;
        #[target_feature(enable = "avx512f")]
        fn fma512() -> f32 {
            let (b, c) = (_mm512_set1_ps(0.999), _mm512_set1_ps(1e-4));
            let mut a = [_mm512_set1_ps(0.5); CHAINS];
            for _ in 0..ROUNDS {
                for x in &mut a {
                    *x = _mm512_fmadd_ps(*x, b, c);
                }
            }
            a.iter().map(|&x| _mm512_reduce_add_ps(x)).sum()
        }
        #[target_feature(enable = "avx2,fma")]
        fn fma256() -> f32 {
            let (b, c) = (_mm256_set1_ps(0.999), _mm256_set1_ps(1e-4));
            let mut a = [_mm256_set1_ps(0.5); CHAINS];
            for _ in 0..ROUNDS {
                for x in &mut a {
                    *x = _mm256_fmadd_ps(*x, b, c);
                }
            }
            let mut out = [0.0f32; 8];
            // SAFETY: out holds 8 floats.
            unsafe {
                _mm256_storeu_ps(out.as_mut_ptr(), a.iter().fold(_mm256_setzero_ps(), |s, &x| _mm256_add_ps(s, x)))
            };
            out.iter().sum()
        }
        let (lanes, name, run): (f64, &'static str, fn() -> f32) = if std::is_x86_feature_detected!("avx512f") {
            // SAFETY: the CPU has AVX-512F.
            (16.0, "AVX-512", || unsafe { fma512() })
        } else if std::is_x86_feature_detected!("avx2") && std::is_x86_feature_detected!("fma") {
            // SAFETY: the CPU has AVX2 and FMA.
            (8.0, "AVX2/FMA", || unsafe { fma256() })
        } else {
            return None;
        };
        let mut best = 0.0f64;
        for _ in 0..3 {
            let start = std::time::Instant::now();
            std::hint::black_box(run());
            let flops = 2.0 * lanes * CHAINS as f64 * ROUNDS as f64;
            best = best.max(flops / start.elapsed().as_secs_f64() / 1e9);
        }
        Some((best, name))
    }
    #[cfg(not(target_arch = "x86_64"))]
    None
}

/// The thread count of this run: `RAYON_NUM_THREADS`, set to 1 if unset (see the module docs).
fn threads() -> usize {
    match std::env::var("RAYON_NUM_THREADS").ok().and_then(|v| v.parse::<usize>().ok()).filter(|&n| n > 0) {
        Some(n) => n,
        None => {
            // SAFETY: called before the benches start any thread (candle's pools included).
            unsafe { std::env::set_var("RAYON_NUM_THREADS", "1") };
            1
        }
    }
}

fn episodes(cfg: &WorldModelConfig, n: u64, steps: usize) -> Vec<Box<dyn EpisodeSource>> {
    let shape = DataShape::of_config(cfg);
    (0..n).map(|s| Box::new(blob_episode(shape, steps, s)) as Box<dyn EpisodeSource>).collect()
}

fn input<'a>(id: &'a str, e: &'a dyn EpisodeSource, t: usize) -> StepInput<'a> {
    StepInput { episode_id: id, step: t as u64, latents: e.latents(t), state: e.state(t), action: e.action(t) }
}

fn scoring(c: &mut Criterion) {
    // As the scorer process runs (`wmwatch_scorer::prepare_scoring_process`).
    let threads = threads();
    assert!(wmwatch_model::retain_freed_memory(), "mallopt refused");
    let paper = WorldModelConfig::default();
    let member = default_detector();
    println!("paper world model: {} parameters {:?}", paper.param_count(), paper.param_breakdown());
    println!(
        "default detector: {ENSEMBLE} members of {} parameters ({} of them fixed) {:?}",
        member.param_count(),
        member.fixed_param_count(),
        member.param_breakdown()
    );
    // Each model through the scoring engine (the default) and through candle's ops, the code
    // before the engine, in the same run.
    let paper_model = Ensemble::single(WorldModel::new(paper.clone(), 0, &Device::Cpu).unwrap()).unwrap();
    let detector = default_detector_ensemble(&member);
    let step_local = WorldModelConfig { step_local_blocks: 1, ..member.clone() };
    let mut cases = vec![
        ("paper", paper_model.clone(), &paper),
        ("paper_candle", paper_model.with_engine(false).unwrap(), &paper),
        ("default_detector", detector.clone(), &member),
        ("default_detector_candle", detector.with_engine(false).unwrap(), &member),
        ("default_detector_step_local", default_detector_ensemble(&step_local), &step_local),
        ("default_detector_3_members", ensemble_of(&member, 3), &member),
    ];
    // pusht-wm-fast's form with the engine's products in bf16, where the CPU has AVX512-BF16.
    match default_detector_ensemble(&step_local).with_bf16(true) {
        Ok(bf16) => cases.push(("default_detector_step_local_bf16", bf16, &step_local)),
        Err(e) => println!("no bf16 case: {e}"),
    }
    let peak = one_core_peak_gflops();
    // WM_BENCH_RATES=0 skips these (for a profile of criterion's cases alone).
    let rates = std::env::var("WM_BENCH_RATES").map_or(true, |v| v != "0");
    // WM_BENCH_CASE=name times that case's rate alone (for a profile of it).
    let only = std::env::var("WM_BENCH_CASE").ok();
    for (name, model, cfg) in cases.iter().filter(|(name, ..)| rates && only.as_deref().is_none_or(|o| o == *name)) {
        let flops = model.step_flops() as f64;
        let eps = episodes(cfg, 64, 2);
        let ids: Vec<String> = (0..64).map(|i| format!("robot{i}")).collect();
        let mut states: Vec<ScoreState> = (0..64).map(|_| ScoreState::new()).collect();
        // A second of batches of 64 after two of warm-up, timed here (criterion's figures below).
        let mut per_robot = f64::INFINITY;
        for round in 0..3 {
            let (start, mut steps) = (std::time::Instant::now(), 0u64);
            while start.elapsed().as_secs_f64() < 1.0 {
                let inputs: Vec<StepInput<'_>> = (0..64)
                    .map(|r| StepInput { step: steps, ..input(&ids[r], eps[r].as_ref(), (steps % 2) as usize) })
                    .collect();
                let mut refs: Vec<&mut ScoreState> = states.iter_mut().collect();
                score_batch(model, &mut refs, &inputs).unwrap();
                steps += 1;
            }
            if round > 0 {
                per_robot = per_robot.min(start.elapsed().as_secs_f64() / (steps * 64) as f64);
            }
        }
        let gflops = flops / per_robot / 1e9;
        println!(
            "{name}: {:.1} MFLOP a robot-step; batch 64: {:.3} ms a robot-step, {gflops:.1} GFLOP/s{}",
            flops / 1e6,
            per_robot * 1e3,
            peak.map(|(p, width)| format!(
                " ({:.0} % of one core's {width} peak, {p:.0} GFLOP/s measured)",
                100.0 * gflops / p
            ))
            .unwrap_or_default()
        );
    }
    let ids: Vec<String> = (0..64).map(|i| format!("robot{i}")).collect();
    let mut g = c.benchmark_group("score");
    for (name, model, cfg) in &cases {
        let eps = episodes(cfg, 64, 2);
        // One robot: a steady stream, alternating two steps so the window stays full.
        let mut st = ScoreState::new();
        let mut t = 0u64;
        g.throughput(Throughput::Elements(1));
        g.bench_function(BenchmarkId::new(format!("one_robot_{name}"), format!("{threads}_threads")), |b| {
            b.iter(|| {
                let i = StepInput { step: t, ..input("robot0", eps[0].as_ref(), (t % 2) as usize) };
                t += 1;
                st.push(model, i).unwrap()
            })
        });
        // 64 robots in one score_batch call (forward passes of FORWARD_ROWS).
        let mut states: Vec<ScoreState> = (0..64).map(|_| ScoreState::new()).collect();
        let mut t = 0u64;
        g.throughput(Throughput::Elements(64));
        g.bench_function(BenchmarkId::new(format!("batch_64_robots_{name}"), format!("{threads}_threads")), |b| {
            b.iter(|| {
                let inputs: Vec<StepInput<'_>> = (0..64)
                    .map(|r| StepInput { step: t, ..input(&ids[r], eps[r].as_ref(), (t % 2) as usize) })
                    .collect();
                t += 1;
                let mut refs: Vec<&mut ScoreState> = states.iter_mut().collect();
                score_batch(model, &mut refs, &inputs).unwrap()
            })
        });
    }
    g.finish();
}

fn training(c: &mut Criterion) {
    let model = WorldModelConfig::default();
    let data = TrainData {
        train: episodes(&model, 4, 40),
        val: episodes(&model, 1, 3),
        dataset: "bench".into(),
        encoder: EncoderIdentity { name: "bench".into(), hash: "0".into(), input: [128, 128], latent: [16, 16, 16] },
    };
    let mut g = c.benchmark_group("train");
    g.sample_size(10);
    g.throughput(Throughput::Elements(64));
    let threads = threads();
    // An "epoch" of one batch of 64 windows at horizon 1, validated on one window (about
    // 1% of the time): one forward, backward and AdamW step.
    let cfg = TrainConfig {
        model: model.clone(),
        batch_size: 64,
        samples_per_epoch: Some(64),
        val_samples: Some(1),
        max_epochs: u32::MAX,
        curriculum: Curriculum { double_every: u32::MAX, ..Default::default() },
        ..Default::default()
    };
    let mut trainer = Trainer::new(cfg, &data, &Device::Cpu).unwrap();
    g.bench_function(BenchmarkId::new("step_batch_64_horizon_1", format!("{threads}_threads")), |b| {
        b.iter(|| trainer.run_epoch(&mut |_| {}).unwrap())
    });
    g.finish();
}

criterion_group!(benches, scoring, training);
criterion_main!(benches);
