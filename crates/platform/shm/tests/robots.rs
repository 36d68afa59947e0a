//! Per-robot accounting on the shared-memory path: the subscriber keys each robot's stream by
//! its `RobotKey`, so robots whose ids share a prefix stay apart (their sequence numbers would
//! otherwise read as gaps and restarts), an id of the longest length comes out whole in the
//! counts and the metric labels, and a burst of malformed samples logs one line but counts
//! every sample.

#![allow(clippy::unwrap_used)] // a test: a failed unwrap is a failed test

use wmwatch_proto::shm::{FrameHeader, FrameShape};
use wmwatch_proto::{EpisodeId, FleetId, RobotId, ids::MAX_ID_LEN};
use wmwatch_shm::frames::{FrameMeta, FramePublisher, FrameSubscriber, ShmConfig, SubscriberMetrics};

const SHAPE: FrameShape = FrameShape { views: 1, height: 8, width: 8, state_dim: 1, action_dim: 1 };

fn unique_fleet(tag: &str) -> FleetId {
    FleetId::new(format!("t{}-{tag}-{}", std::process::id(), wmwatch_runtime::monotonic_ns() % 1_000_000)).unwrap()
}

fn send(publisher: &mut FramePublisher, episode: &EpisodeId, step: u64) {
    publisher
        .publish_with::<()>(|w| {
            wmwatch_shm::frames::fill_uninit(w.view_mut(0), step as u8);
            w.write_vectors(&[0.0], &[0.0]);
            Ok(Some(FrameMeta { episode: episode.clone(), step, capture_time_ns: 0 }))
        })
        .unwrap()
        .unwrap();
}

fn metrics_text(registry: &prometheus_client::registry::Registry) -> String {
    let mut text = String::new();
    prometheus_client::encoding::text::encode(&mut text, registry).unwrap();
    text
}

#[test]
fn robots_whose_ids_share_a_prefix_stay_apart_and_the_longest_id_comes_out_whole() {
    let fleet = unique_fleet("pfx");
    let cfg = ShmConfig { subscriber_buffer: 16, ..ShmConfig::default() };
    let mut registry = prometheus_client::registry::Registry::default();
    let metrics = SubscriberMetrics::register(&mut registry, "wmwatch_test", "frames");
    let mut sub = FrameSubscriber::open(&fleet, &cfg, Some(metrics)).unwrap();
    let longest = "b".repeat(MAX_ID_LEN - 4) + "ot-9";
    let ids: Vec<RobotId> = ["bot", "bot-1", "bot-10", longest.as_str()].iter().map(|s| s.parse().unwrap()).collect();
    let mut publishers: Vec<FramePublisher> =
        ids.iter().map(|r| FramePublisher::create(&fleet, r, SHAPE, &cfg).unwrap()).collect();
    let episode: EpisodeId = "ep".parse().unwrap();
    // Interleaved, robot i sends i + 2 frames: one stream's sequence numbers mixed into
    // another's would show up as gaps (a restart, then a jump).
    for step in 0..5 {
        for (i, p) in publishers.iter_mut().enumerate() {
            if step < i as u64 + 2 {
                send(p, &episode, step);
            }
        }
        while let Some(r) = sub.receive().unwrap() {
            assert_eq!(r.gap, 0, "{:?} at {}", r.header().robot().unwrap(), r.header().sequence);
        }
    }
    let counts = sub.counts();
    assert_eq!(counts.len(), 4, "{counts:?}");
    for (i, id) in ids.iter().enumerate() {
        let c = &counts[id.as_str()];
        assert_eq!((c.received, c.overflow, c.invalid), (i as u64 + 2, 0, 0), "{id}");
    }
    let text = metrics_text(&registry);
    assert!(text.contains(r#"wmwatch_test_frames_received_total{robot="bot"} 2"#), "{text}");
    assert!(text.contains(r#"wmwatch_test_frames_received_total{robot="bot-1"} 3"#), "{text}");
    assert!(text.contains(&format!(r#"wmwatch_test_frames_received_total{{robot="{longest}"}} 5"#)), "{text}");
    // Nothing lost: each robot's loss counter exists from its first frame on, and stays at 0.
    let dropped: Vec<&str> = text.lines().filter(|l| l.starts_with("wmwatch_test_frames_dropped_total{")).collect();
    assert_eq!(dropped.len(), ids.len(), "one overflow counter per robot: {text}");
    assert!(dropped.iter().all(|l| l.ends_with(r#",reason="overflow"} 0"#)), "nothing lost: {text}");
}

#[test]
fn a_burst_of_malformed_samples_logs_a_line_and_counts_every_sample() {
    const N: u64 = 50;
    let fleet = unique_fleet("burst");
    let cfg = ShmConfig::default();
    let mut registry = prometheus_client::registry::Registry::default();
    let metrics = SubscriberMetrics::register(&mut registry, "wmwatch_test", "frames");
    let mut sub = FrameSubscriber::open(&fleet, &cfg, Some(metrics)).unwrap();
    let (robot, episode): (RobotId, EpisodeId) = ("burst-bot".parse().unwrap(), "ep".parse().unwrap());
    let mut publisher = FramePublisher::create(&fleet, &robot, SHAPE, &cfg).unwrap();
    let ((), log) = wmwatch_runtime::telemetry::capture_log(|| {
        for seq in 0..N {
            let mut bad = FrameHeader::new(&robot, &episode, seq, seq, SHAPE);
            bad.views = 3; // a valid shape, but not the slot's size
            publisher.publish_raw_for_tests(bad, &vec![0u8; SHAPE.payload_len()]).unwrap();
            assert!(sub.receive().unwrap().is_none(), "a malformed frame is not handed out");
        }
    });
    let warned: Vec<&str> = log.lines().filter(|l| l.contains("dropping malformed sample")).collect();
    // One line for the burst (two if the machine is slow enough for the 10 s interval to pass).
    assert!((1..=2).contains(&warned.len()), "{log}");
    assert!(warned[0].contains(r#"robot="burst-bot""#) && warned[0].contains("suppressed=0"), "{log}");
    assert_eq!(sub.counts()["burst-bot"].invalid, N);
    let text = metrics_text(&registry);
    assert!(
        text.contains(&format!(r#"wmwatch_test_frames_dropped_total{{robot="burst-bot",reason="size_mismatch"}} {N}"#)),
        "{text}"
    );
}
