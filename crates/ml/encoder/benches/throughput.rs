//! Encoder throughput on CPU: the bundled 128x128 encoder, the MobileNetV2 one and its int8 copy
//! at batch 1, 8 and 32, in frames/s (criterion also prints the time per run: divide by the
//! batch for ms a view), and pre-processing alone (a 1280x720 camera view, a 128x128 one) per
//! frame.
//!
//! The inputs are pre-processed once; the bench measures ONNX Runtime runs (plus the latent
//! copy), the same work `benches/ort_python.py` times in Python. Threads: `WMWATCH_BENCH_THREADS`
//! (default 2, this machine's core count). Run:
//!
//! ```sh
//! cargo bench -p wmwatch-encoder --bench throughput
//! ```
//! `cargo run --release -p wmwatch-encoder --example bench_compare` runs this workload and the
//! Python one side by side and prints the ratios.

#![allow(clippy::unwrap_used)] // a measurement program: a failed unwrap stops a run nobody serves

use criterion::{BenchmarkId, Criterion, Throughput, criterion_group, criterion_main};
use wmwatch_encoder::{Encoder, EncoderOptions, workspace_root};

fn threads() -> usize {
    std::env::var("WMWATCH_BENCH_THREADS").ok().and_then(|v| v.parse().ok()).unwrap_or(2)
}

fn throughput(c: &mut Criterion) {
    for (name, file) in [
        ("bundled_dct8_128_cpu", "models/bundled-dct8-128.onnx"),
        ("mobilenetv2_s8_128_cpu", "models/mobilenetv2-s8-128.onnx"),
        ("mobilenetv2_s8_128_int8_cpu", "models/mobilenetv2-s8-128-int8.onnx"),
    ] {
        encoder_runs(c, name, &workspace_root().join(file));
    }
}

fn encoder_runs(c: &mut Criterion, name: &str, model: &std::path::Path) {
    let mut group = c.benchmark_group(name);
    for batch in [1usize, 8, 32] {
        let options = EncoderOptions { threads: threads(), batch: Some(batch), ..EncoderOptions::default() };
        let mut encoder = Encoder::load(model, &options).expect("load the encoder (run scripts/setup)");
        let mut inputs = encoder.input_batch();
        for i in 0..batch {
            let frame: Vec<u8> = (0..128 * 128 * 3).map(|p| ((p * 7 + i * 13) % 251) as u8).collect();
            inputs.push_rgb8(&frame, 128, 128).unwrap();
        }
        let mut latents = encoder.latents();
        group.throughput(Throughput::Elements(batch as u64));
        group.bench_with_input(BenchmarkId::from_parameter(batch), &batch, |b, _| {
            b.iter(|| encoder.encode_batch(&mut inputs, &mut latents).unwrap());
        });
    }
    group.finish();
}

/// Pre-processing alone: one 1280x720 camera view (centre crop, area resampling) and one
/// 128x128 view (direct convert) into the input batch.
fn preprocess(c: &mut Criterion) {
    let mut group = c.benchmark_group("preprocess_to_128");
    for (h, w) in [(720usize, 1280usize), (128, 128)] {
        let frame: Vec<u8> = (0..h * w * 3).map(|p| (p % 251) as u8).collect();
        let mut inputs = wmwatch_encoder::InputBatch::new(1, 128, 128);
        group.throughput(Throughput::Elements(1));
        group.bench_with_input(BenchmarkId::from_parameter(format!("{w}x{h}")), &frame, |b, frame| {
            b.iter(|| {
                inputs.clear();
                inputs.push_rgb8(frame, h, w).unwrap();
            });
        });
    }
    group.finish();
}

criterion_group!(benches, throughput, preprocess);
criterion_main!(benches);
