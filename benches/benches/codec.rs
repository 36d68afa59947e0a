//! Zenoh message codec throughput for frame payloads, against a plain `memcpy` of the same
//! bytes measured in the same run (the floor any encoder of a byte payload pays).

#![allow(clippy::unwrap_used)] // a measurement program: a failed unwrap stops a run nobody serves

use criterion::{BenchmarkId, Criterion, Throughput, criterion_group, criterion_main};
use wmwatch_proto::messages::Frame;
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

fn codec(c: &mut Criterion) {
    let mut g = c.benchmark_group("frame_codec");
    g.sample_size(20);
    for (name, shape) in [
        ("100KB", FrameShape { views: 2, height: 128, width: 128, state_dim: 2, action_dim: 2 }),
        ("2.8MB", FrameShape { views: 1, height: 720, width: 1280, state_dim: 52, action_dim: 41 }),
        ("22MB", FrameShape::WR1),
    ] {
        let f = frame(shape);
        let bytes = encode(&f).unwrap();
        g.throughput(Throughput::Bytes(bytes.len() as u64));
        g.bench_with_input(BenchmarkId::new("memcpy_baseline", name), &f, |b, f| b.iter(|| f.images.clone()));
        g.bench_with_input(BenchmarkId::new("encode", name), &f, |b, f| b.iter(|| encode(f).unwrap()));
        g.bench_with_input(BenchmarkId::new("decode", name), &bytes, |b, bytes| {
            b.iter(|| decode::<Frame>(bytes).unwrap())
        });
    }
    g.finish();
}

criterion_group!(benches, codec);
criterion_main!(benches);
