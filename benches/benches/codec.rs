//! Zenoh message codec throughput for frame payloads, and for the latents a tokenizer sends a
//! central scorer (`LatentSample`, the shipped encoder's one 32x16x16 view), each against a plain
//! `memcpy` of the same bytes measured in the same run (the floor any encoder of the payload pays).
//!
//! ```text
//! cargo bench -p wmwatch-benches --bench codec
//! ```

#![allow(clippy::unwrap_used)] // a measurement program: a failed unwrap stops a run nobody serves

use criterion::measurement::WallTime;
use criterion::{BenchmarkGroup, BenchmarkId, Criterion, Throughput, criterion_group, criterion_main};
use serde::Serialize;
use serde::de::DeserializeOwned;
use wmwatch_proto::latent::LatentShape;
use wmwatch_proto::messages::{Frame, LatentSample, WireMessage};
use wmwatch_proto::shm::FrameShape;
use wmwatch_proto::{decode, encode};

fn frame(shape: FrameShape) -> Frame {
    Frame {
        robot: "bench".parse().unwrap(),
        episode: "ep".parse().unwrap(),
        sequence: 1,
        step: 1,
        capture_time_ns: 1,
        shape,
        images: vec![7; shape.images_len()],
        state: vec![0.5; shape.state_dim as usize],
        action: vec![0.5; shape.action_dim as usize],
    }
}

fn latent_sample(shape: LatentShape) -> LatentSample {
    LatentSample {
        robot: "bench".parse().unwrap(),
        episode: "ep".parse().unwrap(),
        sequence: 1,
        step: 1,
        capture_time_ns: 1,
        encoder_hash: 7,
        flags: 0,
        shape,
        latents: (0..shape.latents_len()).map(|i| (i % 97) as f32 * 0.01 - 0.3).collect(),
        state: vec![0.5; shape.state_dim as usize],
        action: vec![0.5; shape.action_dim as usize],
    }
}

/// The memcpy of a message's payload (`payload`), its encoding and its decoding, as `name`.
fn cases<M, P>(g: &mut BenchmarkGroup<'_, WallTime>, name: &str, msg: &M, payload: impl Fn(&M) -> P)
where
    M: WireMessage + Serialize + DeserializeOwned,
{
    let bytes = encode(msg).unwrap();
    g.throughput(Throughput::Bytes(bytes.len() as u64));
    g.bench_function(BenchmarkId::new("memcpy_baseline", name), |b| b.iter(|| payload(msg)));
    g.bench_function(BenchmarkId::new("encode", name), |b| b.iter(|| encode(msg).unwrap()));
    g.bench_function(BenchmarkId::new("decode", name), |b| b.iter(|| decode::<M>(&bytes).unwrap()));
}

fn codec(c: &mut Criterion) {
    let mut g = c.benchmark_group("frame_codec");
    g.sample_size(20);
    for (name, shape) in [
        ("100KB", FrameShape { views: 2, height: 128, width: 128, state_dim: 2, action_dim: 2 }),
        ("2.8MB", FrameShape { views: 1, height: 720, width: 1280, state_dim: 52, action_dim: 41 }),
        ("22MB", FrameShape::WR1),
    ] {
        cases(&mut g, name, &frame(shape), |f| f.images.clone());
    }
    g.finish();
    let mut g = c.benchmark_group("latent_codec");
    for (name, shape) in [
        // The shipped encoder (MobileNetV2 trunk, one 128 px view): 32 KiB.
        ("32KB", LatentShape { views: 1, channels: 32, height: 16, width: 16, state_dim: 2, action_dim: 2 }),
        // Two 256 px views of a 16-channel encoder: 128 KiB.
        ("128KB", LatentShape { views: 2, channels: 16, height: 32, width: 32, state_dim: 2, action_dim: 2 }),
    ] {
        cases(&mut g, name, &latent_sample(shape), |s| s.latents.clone());
    }
    g.finish();
}

criterion_group!(benches, codec);
criterion_main!(benches);
