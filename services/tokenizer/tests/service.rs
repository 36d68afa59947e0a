//! The tokenizer service between a live ingest and a latent subscriber: every frame's latents
//! equal an independent encoding of that very frame, state and action pass through, a
//! malformed frame is dropped with its reason while the other robots go on, and an encoder of
//! the wrong shape is refused at start.

#![allow(clippy::unwrap_used)] // a test: a failed unwrap is a failed test

use std::collections::HashMap;
use std::time::Duration;

use wmwatch_encoder::{Encoder, EncoderOptions};
use wmwatch_ingest::sim::SimSourceConfig;
use wmwatch_ingest::{IngestConfig, Pacing, SourceSpec, StreamConfig};
use wmwatch_proto::shm::{FrameHeader, FrameShape};
use wmwatch_proto::{FleetId, RobotId};
use wmwatch_runtime::metrics::{new_registry, render, sample};
use wmwatch_runtime::{Shutdown, zenoh_session};
use wmwatch_shm::frames::{FramePublisher, FrameSubscriber, ShmConfig};
use wmwatch_shm::latents::LatentSubscriber;
use wmwatch_test_support::free_port;
use wmwatch_tokenizer::TokenizerConfig;

fn fleet(tag: &str) -> FleetId {
    FleetId::new(format!("tk{}-{tag}-{}", std::process::id(), wmwatch_runtime::monotonic_ns() % 1_000_000)).unwrap()
}

/// Shared-memory limits whose queues hold a whole test run (15 frames per robot, 45 latents):
/// a tokenizer or a watcher descheduled for a while on a loaded machine cannot lose a sample
/// to overflow, so the test can ask for every frame. Every process here asks for the same.
fn roomy_shm() -> ShmConfig {
    ShmConfig { subscriber_buffer: 32, fan_in_buffer: 64, ..ShmConfig::default() }
}

fn tokenizer_config(fleet: &FleetId, port: u16) -> TokenizerConfig {
    let mut c = TokenizerConfig { max_wait_ms: 2.0, shm: roomy_shm(), ..TokenizerConfig::default() };
    c.service.fleet = fleet.clone();
    c.service.metrics_listen = None;
    c.service.zenoh = zenoh_session::loopback(None, &[port]);
    c.encoder.threads = 1;
    c
}

/// A frame as the watcher saw it: image, state, action, side.
type SeenFrame = (Vec<u8>, Vec<f32>, Vec<f32>, u32);

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn latents_equal_an_independent_encoding_of_each_frame() {
    let fleet = fleet("eq");
    let port = free_port();
    let _hub = zenoh_session::loopback(Some(port), &[]).open().await.unwrap();
    let registry = new_registry();
    let shutdown = Shutdown::new();
    let tokenizer =
        tokio::spawn(wmwatch_tokenizer::run(tokenizer_config(&fleet, port), registry.clone(), shutdown.clone()));

    // Watch frames and latents together, on one thread. Ready once the tokenizer is: a probe
    // robot's frame, published until its latents come back, shows that the tokenizer has
    // subscribed (the stream below has no history) and that its encoder runs.
    let f = fleet.clone();
    let (ready, tokenizer_ready) = std::sync::mpsc::channel::<()>();
    let watcher = std::thread::spawn(move || {
        let mut frames = FrameSubscriber::open(&f, &roomy_shm(), None).unwrap();
        let mut latents = LatentSubscriber::open(&f, &roomy_shm(), None).unwrap();
        let probe: RobotId = "probe".parse().unwrap();
        let shape = FrameShape { views: 1, height: 64, width: 64, state_dim: 2, action_dim: 2 };
        let mut p = FramePublisher::create(&f, &probe, shape, &roomy_shm()).unwrap();
        let deadline = std::time::Instant::now() + Duration::from_secs(60);
        'probe: for step in 0u64.. {
            assert!(std::time::Instant::now() < deadline, "the tokenizer never encoded a probe frame");
            p.publish_with::<()>(|w| {
                wmwatch_shm::frames::fill_uninit(w.view_mut(0), 9);
                w.write_vectors(&[0.0; 2], &[0.0; 2]);
                Ok(Some(wmwatch_shm::frames::FrameMeta { episode: "ep".parse().unwrap(), step, capture_time_ns: 0 }))
            })
            .unwrap();
            while frames.receive().unwrap().is_some() {}
            for _ in 0..50 {
                while let Some(r) = latents.receive().unwrap() {
                    if r.view().header().robot().unwrap() == probe {
                        break 'probe;
                    }
                }
                std::thread::sleep(Duration::from_millis(2));
            }
        }
        drop(p);
        ready.send(()).unwrap();
        let mut seen: HashMap<(String, u64), SeenFrame> = HashMap::new();
        let mut pairs = vec![];
        // Every frame of the three streams, with a generous deadline for a loaded machine.
        let deadline = std::time::Instant::now() + Duration::from_secs(120);
        while pairs.len() < 45 && std::time::Instant::now() < deadline {
            while let Some(r) = frames.receive().unwrap() {
                let v = r.view();
                let key = (v.header().robot().unwrap().to_string(), v.header().sequence);
                seen.insert(key, (v.image(0).to_vec(), v.state().collect(), v.action().collect(), v.shape().height));
            }
            while let Some(r) = latents.receive().unwrap() {
                let v = r.view();
                let key = (v.header().robot().unwrap().to_string(), v.header().sequence);
                if key.0 != "probe" {
                    pairs.push((key, v.latents().to_vec(), v.state().to_vec(), v.action().to_vec()));
                }
            }
            std::thread::sleep(Duration::from_millis(1));
        }
        (seen, pairs, frames.counts(), latents.counts())
    });
    tokenizer_ready.recv_timeout(Duration::from_secs(90)).unwrap();

    let mut ingest = IngestConfig {
        streams: (0..3)
            .map(|i| StreamConfig {
                robot: RobotId::new(format!("pusht-{i}")).unwrap(),
                source: SourceSpec::Sim(SimSourceConfig {
                    seed: i,
                    image_size: if i == 2 { 96 } else { 128 },
                    ..Default::default()
                }),
                fps: Some(20.0),
                pacing: Pacing::Realtime,
                max_frames: Some(15),
                episode_steps: 0,
                phase: 0.0,
            })
            .collect(),
        ..IngestConfig::default()
    };
    ingest.shm = roomy_shm();
    ingest.service.fleet = fleet.clone();
    ingest.service.metrics_listen = None;
    ingest.service.zenoh = zenoh_session::loopback(None, &[port]);
    let report =
        tokio::time::timeout(Duration::from_secs(60), wmwatch_ingest::run(ingest, new_registry(), Shutdown::new()))
            .await
            .unwrap()
            .unwrap();
    assert!(report.streams.iter().all(|s| s.published == 15));
    let (seen, pairs, frame_counts, latent_counts) = watcher.join().unwrap();
    // Nothing is lost on the way: every frame of every robot has its latents, once.
    let mut keys: Vec<_> = pairs.iter().map(|p| p.0.clone()).collect();
    keys.sort();
    let every: Vec<_> = (0..3).flat_map(|i| (0..15).map(move |q| (format!("pusht-{i}"), q))).collect();
    assert_eq!(keys, every, "latents of every frame; frames {frame_counts:?}, latents {latent_counts:?}");

    let mut encoder =
        Encoder::load(wmwatch_tokenizer::model_path(&Default::default()).unwrap(), &EncoderOptions::default()).unwrap();
    let mut checked = 0;
    for (key, lat, state, action) in &pairs {
        let Some((img, fstate, faction, size)) = seen.get(key) else { continue };
        let expected = encoder.encode(&[img], *size as usize, *size as usize).unwrap();
        let max_diff = lat.iter().zip(expected.frame(0)).map(|(a, b)| (a - b).abs()).fold(0.0f32, f32::max);
        assert!(max_diff < 1e-4, "{key:?}: latents differ by {max_diff}");
        assert_eq!((state, action), (fstate, faction), "{key:?}: state and action pass through");
        checked += 1;
    }
    assert_eq!(checked, 45, "every frame was seen by the watcher too: {frame_counts:?}");

    let text = render(&registry);
    assert_eq!(sample(&text, r#"wmwatch_tokenizer_frames_encoded_total{robot="pusht-2"}"#), Some(15.0), "{text}");
    assert!(text.contains(r#"wmwatch_tokenizer_stage_seconds_count{stage="encode"}"#), "{text}");
    shutdown.trigger();
    let r = tokio::time::timeout(Duration::from_secs(30), tokenizer).await.unwrap().unwrap().unwrap();
    assert_eq!(r.dropped, 0);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_malformed_frame_is_dropped_and_the_other_robots_are_served() {
    let fleet = fleet("bad");
    let registry = new_registry();
    let shutdown = Shutdown::new();
    let tokenizer =
        tokio::spawn(wmwatch_tokenizer::run(tokenizer_config(&fleet, free_port()), registry.clone(), shutdown.clone()));
    // Publish a good and a malformed frame every 20 ms until the tokenizer has served enough.
    let f = fleet.clone();
    let stop = Shutdown::new();
    let publishing = stop.clone();
    let publisher = std::thread::spawn(move || {
        let shape = FrameShape { views: 1, height: 64, width: 64, state_dim: 2, action_dim: 2 };
        let good: RobotId = "good".parse().unwrap();
        let bad: RobotId = "bad".parse().unwrap();
        let mut p_good = FramePublisher::create(&f, &good, shape, &roomy_shm()).unwrap();
        let mut p_bad = FramePublisher::create(&f, &bad, shape, &roomy_shm()).unwrap();
        let mut step = 0u64;
        while !publishing.is_triggered() {
            let mut h = FrameHeader::new(&bad, &"ep".parse().unwrap(), step, step, shape);
            h.width = 65; // declares more bytes than the slot holds
            p_bad.publish_raw_for_tests(h, &vec![0u8; shape.payload_len()]).unwrap();
            p_good
                .publish_with::<()>(|w| {
                    wmwatch_shm::frames::fill_uninit(w.view_mut(0), step as u8);
                    w.write_vectors(&[0.0, 1.0], &[2.0, 3.0]);
                    Ok(Some(wmwatch_shm::frames::FrameMeta {
                        episode: "ep".parse().unwrap(),
                        step,
                        capture_time_ns: 0,
                    }))
                })
                .unwrap();
            step += 1;
            std::thread::sleep(Duration::from_millis(20));
        }
    });
    let text = tokio::time::timeout(Duration::from_secs(30), async {
        loop {
            let text = render(&registry);
            let good = sample(&text, r#"wmwatch_tokenizer_frames_encoded_total{robot="good"}"#).unwrap_or(0.0);
            let bad = sample(&text, r#"wmwatch_tokenizer_in_frames_dropped_total{robot="bad",reason="size_mismatch"}"#)
                .unwrap_or(0.0);
            if good >= 10.0 && bad >= 10.0 {
                return text;
            }
            tokio::time::sleep(Duration::from_millis(20)).await;
        }
    })
    .await
    .unwrap();
    stop.trigger();
    publisher.join().unwrap();
    assert_eq!(sample(&text, r#"wmwatch_tokenizer_frames_encoded_total{robot="bad"}"#), None, "{text}");
    shutdown.trigger();
    tokio::time::timeout(Duration::from_secs(30), tokenizer).await.unwrap().unwrap().unwrap();
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn an_encoder_of_the_wrong_shape_is_refused_at_start() {
    let fleet = fleet("shape");
    let mut cfg = tokenizer_config(&fleet, free_port());
    cfg.encoder.model = wmwatch_encoder::workspace_root()
        .join("crates/ml/encoder/tests/fixtures/wrong-input-channels.onnx")
        .display()
        .to_string();
    let err = wmwatch_tokenizer::run(cfg, new_registry(), Shutdown::new()).await.unwrap_err();
    let text = format!("{err:#}");
    assert!(text.contains("wrong-input-channels.onnx") && text.contains("channel"), "{text}");
    let mut cfg = tokenizer_config(&fleet, free_port());
    cfg.encoder.model = "/nonexistent/model.onnx".into();
    assert!(
        wmwatch_tokenizer::run(cfg, new_registry(), Shutdown::new())
            .await
            .unwrap_err()
            .to_string()
            .contains("no such file")
    );
}

#[test]
fn the_shipped_encoders_are_named_in_a_config() {
    for (name, channels) in [("bundled", 16), ("mobilenet", 32)] {
        for size in [96, 128] {
            let mut cfg = TokenizerConfig::default();
            cfg.encoder.model = name.into();
            cfg.encoder.input_size = size;
            cfg.encoder.threads = 1;
            cfg.validate().unwrap_or_else(|e| panic!("{name} at {size}: {e:#}"));
            let encoder = wmwatch_tokenizer::load_encoder(&cfg.encoder, 4).unwrap();
            assert_eq!(encoder.latent_shape(), (channels, size as usize / 8, size as usize / 8), "{name} at {size}");
        }
    }
    let mut cfg = TokenizerConfig::default();
    cfg.encoder.model = "mobilenet".into();
    cfg.encoder.input_size = 64;
    let err = cfg.validate().unwrap_err().to_string();
    assert!(err.contains("encoder.input_size = 64") && err.contains("mobilenet"), "{err}");
}
