//! The recorder service with real shared memory and a real Zenoh: a flood of alarms keeps the
//! ring buffers and the clip folder within their bounds, every clip it keeps is served over
//! Zenoh and reads back as a clip of the alarm asked for, a clip it no longer holds (or never
//! had) is an error reply, and a malformed alarm is dropped and counted while it goes on.

#![allow(clippy::unwrap_used)] // a test: a failed unwrap is a failed test

use std::path::Path;
use std::time::{Duration, Instant};

use wmwatch_proto::keys::{self, Leaf};
use wmwatch_proto::messages::{Alarm, AlarmKind, Score, ScoreSample};
use wmwatch_proto::shm::{FrameHeader, FrameShape};
use wmwatch_proto::{EpisodeId, FleetId, RobotId};
use wmwatch_recorder::RecorderConfig;
use wmwatch_runtime::metrics::{new_registry, render, sample};
use wmwatch_runtime::{Shutdown, zenoh_session};
use wmwatch_shm::frames::{FramePublisher, ShmConfig};
use wmwatch_test_support::free_port;

const MIB: u64 = 1 << 20;

fn fleet() -> FleetId {
    FleetId::new(format!("rec{}-{}", std::process::id(), wmwatch_runtime::monotonic_ns() % 1_000_000)).unwrap()
}

fn bytes_under(dir: &Path) -> u64 {
    let Ok(entries) = std::fs::read_dir(dir) else { return 0 };
    entries
        .flatten()
        .map(|e| if e.path().is_dir() { bytes_under(&e.path()) } else { e.metadata().map_or(0, |m| m.len()) })
        .sum()
}

/// A 128 x 128 frame of noise (incompressible, so that clips are as large as their pixels).
fn payload(shape: FrameShape, seed: u64) -> Vec<u8> {
    let mut x = seed.wrapping_mul(0x9e37_79b9_7f4a_7c15) | 1;
    let mut p: Vec<u8> = (0..shape.images_len())
        .map(|_| {
            x ^= x << 13;
            x ^= x >> 7;
            x ^= x << 17;
            x as u8
        })
        .collect();
    for v in [seed as f32, 0.5, 1.0, -1.0] {
        p.extend_from_slice(&v.to_le_bytes());
    }
    p
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_flood_of_alarms_stays_within_memory_and_disk_and_every_clip_kept_is_served() {
    let fleet = fleet();
    let port = free_port();
    let hub = zenoh_session::loopback(Some(port), &[]).open().await.unwrap();
    let dir = tempfile::tempdir().unwrap();
    let clips = dir.path().join("clips");
    let mut config = RecorderConfig {
        clips: clips.clone(),
        pre_s: 1.0,
        post_s: 0.5,
        memory_bytes: 2 * MIB,
        disk_bytes: 8 * MIB,
        post_grace_s: 1.0,
        ..RecorderConfig::default()
    };
    config.service.fleet = fleet.clone();
    config.service.metrics_listen = None;
    config.service.zenoh = zenoh_session::loopback(None, &[port]);
    let registry = new_registry();
    let shutdown = Shutdown::new();
    let recorder = tokio::spawn(wmwatch_recorder::run(config, registry.clone(), shutdown.clone()));

    // The recorder's readiness, then frames of robot r1 at 40 fps (49 KB each: the 2 MiB of
    // memory hold about 42, a second, of the 140 its window of 3.5 s would keep; a clip of
    // noise is about 2.7 MB, so the 8 MiB of disk hold three).
    let ready = keys::service_liveliness_key(&fleet, keys::ServiceKind::Recorder);
    let deadline = Instant::now() + Duration::from_secs(30);
    loop {
        let r = hub.liveliness().get(&ready).await.unwrap();
        if r.recv_async().await.is_ok() {
            break;
        }
        assert!(Instant::now() < deadline, "the recorder never became ready");
        tokio::time::sleep(Duration::from_millis(100)).await;
    }
    let robot: RobotId = "r1".parse().unwrap();
    let episode: EpisodeId = "r1-e0".parse().unwrap();
    let shape = FrameShape { views: 1, height: 128, width: 128, state_dim: 2, action_dim: 2 };
    let mut publisher = FramePublisher::create(&fleet, &robot, shape, &ShmConfig::default()).unwrap();
    let scores = hub.declare_publisher(keys::robot_key(&fleet, &robot, Leaf::Score)).await.unwrap();
    let alarms = hub.declare_publisher(keys::robot_key(&fleet, &robot, Leaf::Alarm)).await.unwrap();
    let mut sent: Vec<(u64, u64)> = Vec::new();
    let mut seq = 0u64;
    let mut peak_ring = 0f64;
    for step in 0..200u64 {
        let now = wmwatch_runtime::unix_time_ns();
        let mut h = FrameHeader::new(&robot, &episode, step, step, shape);
        h.capture_time_ns = now;
        publisher.publish_raw_for_tests(h, &payload(shape, step)).unwrap();
        sent.push((step, now));
        let s = ScoreSample {
            robot: robot.clone(),
            episode: episode.clone(),
            sequence: step,
            step,
            capture_time_ns: now,
            scored_time_ns: now,
            model: 7,
            members: 1,
            scores: vec![Score { name: "wm_uncertainty".into(), value: step as f64 / 8.0 }],
        };
        scores.put(wmwatch_proto::encode(&s).unwrap()).await.unwrap();
        // From step 60 on, an alarm every other step (70 in all), each at the step before.
        if step >= 60 && step % 2 == 0 {
            seq += 1;
            let (at_step, at) = sent[step as usize - 1];
            let a = Alarm {
                seq,
                kind: AlarmKind::Raised,
                robot: robot.clone(),
                episode: episode.clone(),
                score: "wm_uncertainty".into(),
                filtered: 1.0,
                threshold: 0.5,
                alpha: 0.01,
                step: at_step,
                capture_time_ns: at,
                time_ns: now,
                journaled: true,
            };
            alarms.put(wmwatch_proto::encode(&a).unwrap()).await.unwrap();
            if seq == 1 {
                // Published twice (an alerter restarted): one clip.
                alarms.put(wmwatch_proto::encode(&a).unwrap()).await.unwrap();
            }
        }
        if step == 66 {
            // Its seconds after have not passed: the first clip is being recorded.
            let key = keys::clip_key(&fleet, &robot, 1);
            let replies = hub.get(key.as_str()).timeout(Duration::from_secs(5)).await.unwrap();
            let reply = replies.recv_async().await.unwrap();
            let text = reply.result().err().map(|e| e.payload().try_to_string().unwrap().to_string());
            assert!(
                text.as_deref().is_some_and(|t| t.contains(wmwatch_recorder::BEING_RECORDED)),
                "a clip still waiting for its seconds after: {text:?}"
            );
        }
        if step == 101 {
            // A malformed score, and one of another robot under r1's key: dropped and counted.
            scores.put(b"not a score".to_vec()).await.unwrap();
            let other = ScoreSample { robot: "r2".parse().unwrap(), ..s.clone() };
            scores.put(wmwatch_proto::encode(&other).unwrap()).await.unwrap();
        }
        if step == 100 {
            // A malformed alarm: dropped and counted, nothing else changes.
            alarms.put(b"not an alarm".to_vec()).await.unwrap();
        }
        let text = render(&registry);
        let ring = sample(&text, "wmwatch_recorder_ring_bytes").unwrap_or(0.0);
        peak_ring = peak_ring.max(ring);
        assert!(ring <= (2 * MIB) as f64, "the rings hold {ring} bytes, over their 2 MiB");
        assert!(bytes_under(&clips) <= 8 * MIB, "the clips take {} bytes, over their 8 MiB", bytes_under(&clips));
        tokio::time::sleep(Duration::from_millis(25)).await;
    }
    // Every clip written once its half second after has passed (or the grace).
    let wait_until = Instant::now() + Duration::from_secs(30);
    loop {
        let text = render(&registry);
        let written = sample(&text, "wmwatch_recorder_clips_written_total").unwrap_or(0.0);
        let errors = sample(&text, "wmwatch_recorder_clip_errors_total").unwrap_or(0.0);
        if written + errors >= seq as f64 {
            break;
        }
        assert!(Instant::now() < wait_until, "{written} clips of {seq} written:\n{text}");
        tokio::time::sleep(Duration::from_millis(100)).await;
    }
    let text = render(&registry);
    assert_eq!(sample(&text, "wmwatch_recorder_clips_written_total"), Some(seq as f64), "{text}");
    assert!(peak_ring > MIB as f64, "the rings never filled: {peak_ring}");
    assert!(sample(&text, "wmwatch_recorder_frames_evicted_total{reason=\"memory\"}").unwrap() > 100.0, "{text}");
    let removed = sample(&text, "wmwatch_recorder_clips_removed_total").unwrap();
    assert!(removed > 0.0, "the disk bound never removed a clip:\n{text}");
    assert!(bytes_under(&clips) <= 8 * MIB);
    for reason in ["malformed_alarm", "malformed_score", "key_mismatch"] {
        let series = format!("wmwatch_recorder_messages_dropped_total{{reason=\"{reason}\"}}");
        assert_eq!(sample(&text, &series), Some(1.0), "{reason}:\n{text}");
    }
    assert_eq!(sample(&text, "wmwatch_recorder_clip_queries_total{reason=\"pending\"}"), Some(1.0), "{text}");
    // Incomplete: the memory bound took frames of the second before the alarms.
    assert!(sample(&text, "wmwatch_recorder_clips_incomplete_total").unwrap() > 0.0, "{text}");

    // The newest clip is served and is the clip of that alarm; the first was removed.
    let ask = |seq: u64| {
        let key = keys::clip_key(&fleet, &robot, seq);
        let hub = &hub;
        async move {
            let replies = hub.get(key.as_str()).timeout(Duration::from_secs(5)).await.unwrap();
            let mut out = Vec::new();
            while let Ok(r) = replies.recv_async().await {
                out.push(
                    r.result()
                        .map(|s| s.payload().to_bytes().to_vec())
                        .map_err(|e| e.payload().try_to_string().map(|s| s.to_string()).unwrap_or_default()),
                );
            }
            out
        }
    };
    let got = ask(seq).await;
    assert_eq!(got.len(), 1, "{got:?}");
    let bytes = got[0].clone().unwrap();
    let clip = wmwatch_clip::Clip::from_bytes(Path::new("served"), &bytes).unwrap();
    assert_eq!((clip.meta.robot.as_str(), clip.meta.alarm_seq), ("r1", seq));
    assert_eq!(clip.meta.fleet, fleet.to_string());
    assert!(clip.alarm_frame().is_some(), "{:?}", clip.meta);
    let f = clip.alarm_frame().unwrap();
    assert_eq!(f.images[0], payload(shape, f.step)[..shape.images_len()], "the alarm's frame is the one published");
    assert_eq!(
        clip.scores.iter().find(|s| s.step == f.step).unwrap().scores,
        vec![("wm_uncertainty".into(), f.step as f64 / 8.0)]
    );
    let got = ask(1).await;
    assert!(
        matches!(&got[..], [Err(m)] if m.contains("no clip of alarm 1 for r1")),
        "the first clip should be gone (disk bound): {got:?}"
    );
    let got = ask(10_000).await;
    assert!(matches!(&got[..], [Err(m)] if m.contains("no clip of alarm 10000")), "{got:?}");

    shutdown.trigger();
    let report = recorder.await.unwrap().unwrap();
    assert_eq!(report.clips, seq);
}
