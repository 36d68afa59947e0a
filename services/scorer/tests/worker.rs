//! The scorer on the real shared-memory path, with the shipped default model: a model trained
//! on another encoder is refused at start; latents of another encoder or shape are dropped and
//! counted while the rest are scored; a batch waits for `max_batch` robots, and a lone robot's
//! step waits `max_wait` and no less.

#![allow(clippy::unwrap_used)] // a test: a failed unwrap is a failed test

use std::path::PathBuf;
use std::sync::Mutex;
use std::time::{Duration, Instant};

use wmwatch_encoder_config::EncoderConfig;
use wmwatch_proto::FleetId;
use wmwatch_proto::latent::{LATENT_LAYOUT_VERSION, LatentHeader, LatentShape};
use wmwatch_proto::messages::ScoreSample;
use wmwatch_proto::shm::ShmId;
use wmwatch_runtime::Shutdown;
use wmwatch_runtime::metrics::{new_registry, render, sample};
use wmwatch_scorer::{ScorerConfig, ScorerMetrics, ScorerReport, load, run_worker};
use wmwatch_shm::latents::LatentPublisher;

fn shipped() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../models/pusht-wm")
}

fn config(tag: &str, max_batch: usize, max_wait_ms: f64) -> ScorerConfig {
    let mut c = ScorerConfig { model: shipped(), max_batch, max_wait_ms, ..ScorerConfig::default() };
    c.service.fleet =
        FleetId::new(format!("sc{}-{tag}-{}", std::process::id(), wmwatch_runtime::monotonic_ns() % 1_000_000))
            .unwrap();
    c
}

/// The shipped model's latent shape: one view of 32x16x16, state 2, action 2.
const SHAPE: LatentShape = LatentShape { views: 1, channels: 32, height: 16, width: 16, state_dim: 2, action_dim: 2 };

/// Publishes one step of `robot`; returns the subscribers it reached.
fn publish(p: &mut LatentPublisher, robot: &str, step: u64, encoder_hash: u64, shape: LatentShape) -> usize {
    let header = LatentHeader {
        sequence: step,
        step,
        capture_time_ns: wmwatch_runtime::unix_time_ns(),
        encoder_hash,
        layout_version: LATENT_LAYOUT_VERSION,
        views: shape.views,
        channels: shape.channels,
        height: shape.height,
        width: shape.width,
        state_dim: shape.state_dim,
        action_dim: shape.action_dim,
        robot: ShmId::new(robot),
        episode: ShmId::new(&format!("{robot}-ep0")),
        ..LatentHeader::default()
    };
    let sent = p
        .publish_with::<()>(shape.payload_len(), |out, h| {
            for (i, d) in out.iter_mut().enumerate() {
                d.write((i % 7) as f32 * 0.1);
            }
            *h = header;
            Ok(true)
        })
        .unwrap()
        .expect("sent");
    sent.subscribers
}

/// Runs the worker of `cfg` on a thread while `drive` publishes; stops it once `done` holds
/// for the emitted samples (or after 60 s, so that a broken worker fails the test instead of
/// hanging it).
fn with_worker(
    cfg: &ScorerConfig,
    drive: impl FnOnce(&mut LatentPublisher, u64),
    done: impl Fn(&[(Instant, ScoreSample)]) -> bool,
) -> (ScorerReport, Vec<(Instant, ScoreSample)>, String) {
    let (model, encoder_hash, model_hash) = load(cfg).unwrap();
    let registry = new_registry();
    let metrics = ScorerMetrics::register(&mut registry.lock().unwrap());
    let shutdown = Shutdown::new();
    let emitted = Mutex::new(Vec::new());
    let report = std::thread::scope(|s| {
        let worker = s.spawn(|| {
            run_worker(cfg, &model, &[], encoder_hash, model_hash, &metrics, &shutdown, None, |x| {
                emitted.lock().unwrap().push((Instant::now(), x));
            })
        });
        let mut p =
            LatentPublisher::create(&cfg.service.fleet, "test-tokenizer", SHAPE.payload_len(), &cfg.shm).unwrap();
        drive(&mut p, encoder_hash.expect("the shipped model records its encoder"));
        let deadline = Instant::now() + Duration::from_secs(60);
        while !done(&emitted.lock().unwrap()) && Instant::now() < deadline {
            std::thread::sleep(Duration::from_millis(5));
        }
        shutdown.trigger();
        worker.join().unwrap().unwrap()
    });
    (report, emitted.into_inner().unwrap(), render(&registry))
}

/// Publishes `robot`'s first step until the worker's subscriber has it, once (the worker opens
/// its subscriber on its own thread, and samples sent before that reach nobody).
fn publish_until_received(p: &mut LatentPublisher, robot: &str, encoder_hash: u64, shape: LatentShape) {
    let deadline = Instant::now() + Duration::from_secs(60);
    while publish(p, robot, 0, encoder_hash, shape) == 0 {
        assert!(Instant::now() < deadline, "the worker never subscribed");
        std::thread::sleep(Duration::from_millis(5));
    }
}

#[test]
fn a_model_trained_on_another_encoder_is_refused_at_start() {
    let cfg = |encoder: &str| ScorerConfig {
        encoder: Some(EncoderConfig { model: encoder.into(), ..EncoderConfig::default() }),
        ..config("enc", 8, 5.0)
    };
    let err = format!("{:#}", load(&cfg("bundled")).unwrap_err());
    assert!(err.contains("retrain or change encoder") && err.contains("mobilenet"), "{err}");
    let (model, encoder_hash, _) = load(&cfg("mobilenet")).unwrap();
    assert_eq!(model.members(), 5);
    assert!(encoder_hash.is_some());
}

#[test]
fn latents_of_another_encoder_or_shape_are_dropped_and_counted_and_a_batch_waits_for_max_batch() {
    // max_wait of 10 s: a batch forms only once 3 robots wait (well before that).
    let cfg = config("drop", 3, 10_000.0);
    let (report, emitted, metrics) = with_worker(
        &cfg,
        |p, encoder| {
            // Another encoder's hash first, until one reaches the worker.
            publish_until_received(p, "other-encoder", encoder ^ 1, SHAPE);
            assert_eq!(publish(p, "other-shape", 0, encoder, LatentShape { channels: 16, ..SHAPE }), 1);
            for robot in ["a", "b", "c"] {
                assert_eq!(publish(p, robot, 0, encoder, SHAPE), 1);
            }
        },
        |e| e.len() >= 3,
    );
    assert_eq!(report.dropped, 2, "{report:?}");
    assert_eq!(report.scored, 3, "{report:?}");
    assert_eq!(report.batches, 1, "the three robots in one batch: {report:?}");
    assert_eq!(
        sample(&metrics, r#"wmwatch_scorer_latents_dropped_total{robot="other-encoder",reason="encoder_mismatch"}"#),
        Some(1.0)
    );
    assert_eq!(
        sample(&metrics, r#"wmwatch_scorer_latents_dropped_total{robot="other-shape",reason="shape_mismatch"}"#),
        Some(1.0)
    );
    let mut robots: Vec<String> = emitted.iter().map(|(_, s)| s.robot.to_string()).collect();
    robots.sort();
    assert_eq!(robots, ["a", "b", "c"]);
    // Every score the shipped model provides but the prediction error and surprise, which need
    // a previous step.
    let names: Vec<&str> = emitted[0].1.scores.iter().map(|s| s.name.as_str()).collect();
    assert_eq!(
        names,
        ["wm_uncertainty", "wm_disagreement", "wm_feature_distance", "wm_sigma_deviation", "wm_uncertainty_phase"]
    );
    assert!(emitted.iter().all(|(_, s)| s.members == 5 && s.step == 0));
}

#[test]
fn a_lone_robot_waits_max_wait_for_company() {
    let cfg = config("wait", 64, 300.0);
    let mut sent_at = None;
    let (report, emitted, _) = with_worker(
        &cfg,
        |p, encoder| {
            publish_until_received(p, "alone", encoder, SHAPE);
            sent_at = Some(Instant::now());
        },
        |e| !e.is_empty(),
    );
    assert_eq!((report.scored, report.batches, report.dropped), (1, 1, 0), "{report:?}");
    // Scored no sooner than max_wait after it arrived (it arrived before `sent_at`).
    let waited = emitted[0].0.duration_since(sent_at.unwrap());
    assert!(waited >= Duration::from_millis(250), "scored {waited:?} after it was sent, max_wait is 300 ms");
}
