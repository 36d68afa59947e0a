//! The scorer keeps one streaming state per robot under the robot's `RobotKey`: robots whose
//! ids share a prefix, and one whose id has the longest length, are batched together and each
//! keeps its own history (its prediction error appears from its own second step on), and the
//! samples and metric labels name each robot in full.

#![allow(clippy::unwrap_used)] // a test: a failed unwrap is a failed test

use std::path::PathBuf;
use std::sync::Mutex;
use std::time::{Duration, Instant};

use wmwatch_proto::FleetId;
use wmwatch_proto::ids::MAX_ID_LEN;
use wmwatch_proto::latent::{LATENT_LAYOUT_VERSION, LatentHeader, LatentShape};
use wmwatch_proto::messages::ScoreSample;
use wmwatch_proto::shm::ShmId;
use wmwatch_runtime::Shutdown;
use wmwatch_runtime::metrics::{new_registry, render, sample};
use wmwatch_scorer::{ScorerConfig, ScorerMetrics, load, run_worker};
use wmwatch_shm::latents::LatentPublisher;

/// The shipped model's latent shape: one view of 32x16x16, state 2, action 2.
const SHAPE: LatentShape = LatentShape { views: 1, channels: 32, height: 16, width: 16, state_dim: 2, action_dim: 2 };

/// Publishes one step of `robot` (episode `e-<i>`); returns the subscribers it reached.
fn publish(p: &mut LatentPublisher, robot: &str, i: usize, step: u64, encoder_hash: u64) -> usize {
    let mut header = LatentHeader {
        sequence: step,
        step,
        capture_time_ns: wmwatch_runtime::unix_time_ns(),
        encoder_hash,
        layout_version: LATENT_LAYOUT_VERSION,
        robot: ShmId::new(robot),
        episode: ShmId::new(&format!("e-{i}")),
        ..LatentHeader::default()
    };
    header.set_shape(SHAPE);
    let sent = p
        .publish_with::<()>(SHAPE.payload_len(), |out, h| {
            for (k, d) in out.iter_mut().enumerate() {
                d.write(((k + step as usize + i) % 7) as f32 * 0.1);
            }
            *h = header;
            Ok(true)
        })
        .unwrap()
        .expect("sent");
    sent.subscribers
}

/// `cfg` with the shipped model and a fleet of its own (`tag` and this process).
fn shipped_config(tag: &str, mut cfg: ScorerConfig) -> ScorerConfig {
    cfg.model = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../models/pusht-wm");
    cfg.service.fleet =
        FleetId::new(format!("{tag}{}-{}", std::process::id(), wmwatch_runtime::monotonic_ns() % 1_000_000)).unwrap();
    cfg
}

#[test]
fn robots_whose_ids_share_a_prefix_keep_their_own_history() {
    let cfg = shipped_config(
        "scr",
        ScorerConfig {
            max_batch: 3,
            // A batch forms only once all three robots wait (long before this).
            max_wait_ms: 10_000.0,
            ..ScorerConfig::default()
        },
    );
    let longest = "r".repeat(MAX_ID_LEN - 1) + "9";
    let robots = ["r", "r1", longest.as_str()];
    let (model, encoder_hash, model_hash) = load(&cfg).unwrap();
    let encoder_hash = encoder_hash.expect("the shipped model records its encoder");
    let registry = new_registry();
    let metrics = ScorerMetrics::register(&mut registry.lock().unwrap());
    let shutdown = Shutdown::new();
    let emitted: Mutex<Vec<ScoreSample>> = Mutex::new(Vec::new());
    let report = std::thread::scope(|s| {
        let worker = s.spawn(|| {
            run_worker(&cfg, &model, &[], Some(encoder_hash), model_hash, &metrics, &shutdown, None, |x| {
                emitted.lock().unwrap().push(x);
            })
        });
        let mut p =
            LatentPublisher::create(&cfg.service.fleet, "test-tokenizer", SHAPE.payload_len(), &cfg.shm).unwrap();
        let deadline = Instant::now() + Duration::from_secs(60);
        // The first step until the worker's subscriber exists (earlier ones reach nobody).
        while publish(&mut p, robots[0], 0, 0, encoder_hash) == 0 {
            assert!(Instant::now() < deadline, "the worker never subscribed");
            std::thread::sleep(Duration::from_millis(5));
        }
        for step in 0..3u64 {
            for (i, robot) in robots.iter().enumerate() {
                if (step, i) != (0, 0) {
                    assert_eq!(publish(&mut p, robot, i, step, encoder_hash), 1);
                }
            }
            // The next step once this one is scored, so that each batch holds one step of each.
            while emitted.lock().unwrap().len() < 3 * (step as usize + 1) && Instant::now() < deadline {
                std::thread::sleep(Duration::from_millis(5));
            }
        }
        shutdown.trigger();
        worker.join().unwrap().unwrap()
    });
    assert_eq!((report.scored, report.batches, report.dropped), (9, 3, 0), "{report:?}");
    let emitted = emitted.into_inner().unwrap();
    for (i, robot) in robots.iter().enumerate() {
        let mine: Vec<&ScoreSample> = emitted.iter().filter(|s| s.robot.as_str() == *robot).collect();
        assert_eq!(mine.iter().map(|s| s.step).collect::<Vec<_>>(), [0, 1, 2], "{robot}");
        assert!(mine.iter().all(|s| s.episode.as_str() == format!("e-{i}")), "{robot}");
        // The prediction error needs the robot's own previous step: absent at 0, present after.
        let has_error: Vec<bool> = mine.iter().map(|s| s.get("wm_prediction_error").is_some()).collect();
        assert_eq!(has_error, [false, true, true], "{robot}");
    }
    let text = render(&registry);
    for robot in robots {
        let series = format!(r#"wmwatch_scorer_scores_published_total{{robot="{robot}"}}"#);
        assert_eq!(sample(&text, &series), Some(3.0), "{text}");
    }
}

#[test]
fn a_flood_of_robot_ids_grows_neither_the_robots_scored_nor_the_metric_series() {
    let cfg = shipped_config("scf", ScorerConfig { max_robots: 4, max_wait_ms: 1.0, ..ScorerConfig::default() });
    let (model, encoder_hash, model_hash) = load(&cfg).unwrap();
    let encoder_hash = encoder_hash.unwrap();
    let registry = new_registry();
    let metrics = ScorerMetrics::register(&mut registry.lock().unwrap());
    let shutdown = Shutdown::new();
    let emitted: Mutex<Vec<ScoreSample>> = Mutex::new(Vec::new());
    let flood = 40;
    let report = std::thread::scope(|s| {
        let worker = s.spawn(|| {
            run_worker(&cfg, &model, &[], Some(encoder_hash), model_hash, &metrics, &shutdown, None, |x| {
                emitted.lock().unwrap().push(x);
            })
        });
        let mut p =
            LatentPublisher::create(&cfg.service.fleet, "test-tokenizer", SHAPE.payload_len(), &cfg.shm).unwrap();
        let deadline = Instant::now() + Duration::from_secs(60);
        while publish(&mut p, "flood-0", 0, 0, encoder_hash) == 0 {
            assert!(Instant::now() < deadline, "the worker never subscribed");
            std::thread::sleep(Duration::from_millis(5));
        }
        // One step each of 40 robots, a few at a time (the subscriber's queue is bounded).
        for i in 1..flood {
            publish(&mut p, &format!("flood-{i}"), i, 0, encoder_hash);
            std::thread::sleep(Duration::from_millis(20));
        }
        let text = || render(&registry);
        while Instant::now() < deadline {
            let dropped =
                sample(&text(), r#"wmwatch_scorer_latents_dropped_total{robot="_overflow",reason="too_many_robots"}"#);
            if emitted.lock().unwrap().len() + dropped.unwrap_or(0.0) as usize >= flood {
                break;
            }
            std::thread::sleep(Duration::from_millis(10));
        }
        shutdown.trigger();
        worker.join().unwrap().unwrap()
    });
    let emitted = emitted.into_inner().unwrap();
    let robots: std::collections::BTreeSet<&str> = emitted.iter().map(|s| s.robot.as_str()).collect();
    assert_eq!(robots.len(), 4, "scored robots {robots:?}");
    assert_eq!((report.scored, report.dropped), (4, flood as u64 - 4), "{report:?}");
    let text = render(&registry);
    let overflow = r#"wmwatch_scorer_latents_dropped_total{robot="_overflow",reason="too_many_robots"}"#;
    assert_eq!(sample(&text, overflow), Some(flood as f64 - 4.0), "{text}");
    // The scorer's own series name 4 robots and the overflow, not 40 (the shared-memory
    // subscriber's `in_` series have their own bound, `wmwatch_shm::MAX_STREAMS`).
    let named: std::collections::BTreeSet<&str> = text
        .lines()
        .filter(|l| l.starts_with("wmwatch_scorer_") && !l.starts_with("wmwatch_scorer_in_"))
        .filter_map(|l| l.split("robot=\"").nth(1)?.split('"').next())
        .collect();
    assert_eq!(named.len(), 5, "{named:?}");
}
