//! Push-T simulator speed: one episode step (expert, physics at 100 Hz for 1/fps s, render)
//! at 128 px, against the same step rendering a 16 px frame (the baseline: nearly all physics
//! and expert), on one core. Real-time factor at 10 fps = 0.1 s / time per step.

#![allow(clippy::unwrap_used)] // a measurement program: a failed unwrap stops a run nobody serves

use criterion::{BenchmarkId, Criterion, criterion_group, criterion_main};
use wmwatch_sim::{Episode, SimConfig};

fn sim(c: &mut Criterion) {
    let mut g = c.benchmark_group("sim_step");
    g.sample_size(30);
    for size in [16u32, 96, 128] {
        g.bench_with_input(BenchmarkId::new("step_and_render", size), &size, |b, &size| {
            // Steps of long episodes, restarted when done: the cost over a whole episode's mix
            // of pushing, travelling and holding.
            let cfg = SimConfig { seed: 1, image_size: size, steps: u32::MAX, ..SimConfig::default() };
            let mut ep = Episode::new(cfg.clone()).unwrap();
            let mut frame = vec![0u8; ep.frame_len()];
            let mut n = 0u32;
            b.iter(|| {
                if n == 300 {
                    ep = Episode::new(cfg.clone()).unwrap();
                    n = 0;
                }
                n += 1;
                ep.step(&mut frame)
            });
        });
    }
    g.finish();
}

criterion_group!(benches, sim);
criterion_main!(benches);
