//! The GStreamer source against real pipelines, filling owned buffers (the shared-memory path
//! is in tests/gst_ingest.rs).

#![allow(clippy::unwrap_used)] // tests: a failed unwrap is a failed test

use std::mem::MaybeUninit;
use std::time::{Duration, Instant};

use wmwatch_proto::shm::{FrameHeader, FrameView};

use super::*;

/// What one `fill` gave: a frame (its episode, step and pixels) or a drop reason.
#[derive(Debug)]
enum Filled {
    Frame { episode: String, step: u64 },
    Dropped(&'static str, String),
    Ended,
}

fn fill(src: &mut GstSource) -> Filled {
    let shape = src.shape();
    let mut buf = vec![MaybeUninit::<u8>::uninit(); shape.payload_len()];
    match src.fill(&mut FrameWriter::new(shape, &mut buf)) {
        Ok(Some(meta)) => {
            // SAFETY: fill wrote every byte (views and vectors), as the trait requires.
            let bytes: Vec<u8> = buf.iter().map(|b| unsafe { b.assume_init() }).collect();
            let robot: RobotId = "r".parse().unwrap();
            let header = FrameHeader::new(&robot, &meta.episode, 0, meta.step, shape);
            let view = FrameView::parse(&header, &bytes).unwrap();
            assert_eq!(view.image(0).len(), 20 * 10 * 3);
            Filled::Frame { episode: meta.episode.to_string(), step: meta.step }
        }
        Ok(None) => Filled::Ended,
        Err(SourceError::BadInput { reason, source }) => Filled::Dropped(reason, source.to_string()),
        Err(SourceError::Fatal { source }) => panic!("fatal: {source}"),
    }
}

fn cfg(pipeline: &str, mode: CameraMode) -> GstSourceConfig {
    GstSourceConfig { mode, ..GstSourceConfig::live(pipeline, 20, 10) }
}

#[test]
fn the_config_parses_with_documented_defaults_and_knows_its_shape() {
    let text = r#"
        pipelines = ["v4l2src device=/dev/video0", "rtspsrc location=rtsp://cam/1 latency=100 ! decodebin"]
        width = 160
        height = 120
    "#;
    let c: GstSourceConfig = toml::from_str(text).unwrap();
    assert_eq!(c.shape(), FrameShape { views: 2, height: 120, width: 160, state_dim: 0, action_dim: 0 });
    assert_eq!((c.mode, c.max_buffers, c.sync), (CameraMode::Live, 4, None));
    assert_eq!((c.reconnect_initial_ms, c.reconnect_max_ms, c.stall_timeout_ms), (500, 10_000, 5_000));
    c.validate().unwrap();
    let e = toml::from_str::<GstSourceConfig>("pipelines = []\nwidth = 1\nheight = 1\nlatency = 3\n").unwrap_err();
    assert!(e.to_string().contains("unknown field `latency`"), "{e}");
    let c = GstSourceConfig { pipelines: vec![], ..c };
    assert!(c.validate().unwrap_err().contains("at least one pipeline"));
}

#[test]
fn a_live_pipeline_fills_each_view_with_its_own_colour() {
    let mut c = cfg("videotestsrc is-live=true pattern=solid-color foreground-color=0xff0000ff", CameraMode::Live);
    c.pipelines.push("videotestsrc is-live=true pattern=solid-color foreground-color=0xff00ff00".into());
    let mut src = GstSource::open(&"cam".parse().unwrap(), &c, None).unwrap();
    assert_eq!(src.shape().views, 2);
    let shape = src.shape();
    let mut buf = vec![MaybeUninit::<u8>::uninit(); shape.payload_len()];
    let meta = src.fill(&mut FrameWriter::new(shape, &mut buf)).unwrap().unwrap();
    // SAFETY: fill wrote every byte.
    let bytes: Vec<u8> = buf.iter().map(|b| unsafe { b.assume_init() }).collect();
    let header = FrameHeader::new(&"cam".parse().unwrap(), &meta.episode, 0, meta.step, shape);
    let view = FrameView::parse(&header, &bytes).unwrap();
    assert!(view.image(0).chunks(3).all(|p| p == [0, 0, 255]));
    assert!(view.image(1).chunks(3).all(|p| p == [0, 255, 0]));
    assert_eq!((meta.episode.as_str(), meta.step), ("cam-cam0000", 0));
    // A live frame's capture time is its capture, a little before now.
    let age = wmwatch_runtime::unix_time_ns() - meta.capture_time_ns;
    assert!(age < 1_000_000_000, "{age}");
}

#[test]
fn a_file_ends_the_stream_and_a_live_end_of_stream_reconnects_with_a_new_episode() {
    let mut src =
        GstSource::open(&"f".parse().unwrap(), &cfg("videotestsrc num-buffers=3", CameraMode::File), None).unwrap();
    let got: Vec<Filled> = (0..4).map(|_| fill(&mut src)).collect();
    assert!(matches!(got[..], [Filled::Frame { .. }, Filled::Frame { .. }, Filled::Frame { .. }, Filled::Ended]));

    let mut c = cfg("videotestsrc is-live=true num-buffers=3 ! video/x-raw,framerate=50/1", CameraMode::Live);
    c.reconnect_initial_ms = 300;
    let mut src = GstSource::open(&"l".parse().unwrap(), &c, None).unwrap();
    let start = Instant::now();
    let mut log = vec![];
    while log.iter().filter(|f| matches!(f, Filled::Frame { step: 2, .. })).count() < 2 {
        assert!(start.elapsed() < Duration::from_secs(20), "{log:?}");
        log.push(fill(&mut src));
    }
    let reasons: Vec<&str> =
        log.iter().filter_map(|f| if let Filled::Dropped(r, _) = f { Some(*r) } else { None }).collect();
    assert_eq!(reasons.first(), Some(&"source_reconnect"), "{log:?}");
    // 300 ms down at the camera's 50 fps: about 15 source_down, each one period long (no spin).
    let down = reasons.iter().filter(|r| **r == "source_down").count();
    assert!((8..=16).contains(&down), "{down} source_down: {log:?}");
    assert!(start.elapsed() >= Duration::from_millis(300));
    let Some(Filled::Dropped(_, why)) = log.iter().find(|f| matches!(f, Filled::Dropped("source_reconnect", _))) else {
        unreachable!()
    };
    assert!(why.starts_with("view 0: pipeline \"videotestsrc is-live=true num-buffers=3 ! video/x-raw,framerate=50/1\": pipeline: end of stream"), "{why}");
    let episodes: Vec<(&str, u64)> = log
        .iter()
        .filter_map(
            |f| if let Filled::Frame { episode, step, .. } = f { Some((episode.as_str(), *step)) } else { None },
        )
        .collect();
    assert_eq!(
        episodes,
        [("l-cam0000", 0), ("l-cam0000", 1), ("l-cam0000", 2), ("l-cam0001", 0), ("l-cam0001", 1), ("l-cam0001", 2)]
    );
}

#[test]
fn a_slow_consumer_of_a_live_camera_gets_every_lost_frame_counted() {
    let mut c = cfg("videotestsrc is-live=true ! video/x-raw,framerate=100/1", CameraMode::Live);
    c.max_buffers = 2;
    let mut src = GstSource::open(&"slow".parse().unwrap(), &c, None).unwrap();
    let (mut frames, mut dropped) = (0, 0);
    let start = Instant::now();
    while start.elapsed() < Duration::from_millis(600) {
        match fill(&mut src) {
            Filled::Frame { .. } => {
                frames += 1;
                std::thread::sleep(Duration::from_millis(40));
            }
            Filled::Dropped("camera_dropped", _) => dropped += 1,
            other => panic!("{other:?}"),
        }
    }
    // ~60 frames made in 600 ms, ~15 taken: the rest counted, give or take what is queued.
    assert!(frames >= 8 && dropped >= 30, "{frames} frames, {dropped} dropped");
    assert!((45..=70).contains(&(frames + dropped)), "{frames} frames + {dropped} dropped");
}

#[test]
fn a_pipeline_that_does_not_parse_is_refused_on_one_line() {
    let e = GstSource::open(&"bad".parse().unwrap(), &cfg("videotestsrc ! nosuchelement", CameraMode::Live), None)
        .unwrap_err()
        .to_string();
    assert!(e.starts_with(r#"view 0: pipeline "videotestsrc ! nosuchelement" does not parse: "#), "{e}");
    assert!(e.contains("nosuchelement") && !e.contains('\n'), "{e}");
    let e = GstSource::open(&"bad".parse().unwrap(), &cfg("  ! ", CameraMode::Live), None).unwrap_err().to_string();
    assert_eq!(e, "pipelines[0] is empty");
}

#[test]
fn fractions_and_episode_ids() {
    assert_eq!(fraction(30.0), (30, 1));
    assert_eq!(fraction(29.97), (29970, 1000));
    let long: RobotId = "r".repeat(48).parse().unwrap();
    let id = episode_id(&long, 12);
    assert!(id.as_str().ends_with("-cam0012") && id.as_str().len() == 48, "{id}");
}

#[test]
fn a_camera_that_cannot_connect_is_retried_and_logged_with_robot_pipeline_and_element() {
    // Nothing listens on this port: tcpclientsrc fails as it starts.
    let port = wmwatch_test_support::free_port();
    let head = format!("tcpclientsrc host=127.0.0.1 port={port} ! gdpdepay");
    let c = GstSourceConfig { reconnect_initial_ms: 100, reconnect_max_ms: 200, ..cfg(&head, CameraMode::Live) };
    let mut src = GstSource::open(&"ipcam-3".parse().unwrap(), &c, None).unwrap();
    let (got, log) = wmwatch_runtime::telemetry::capture_log(|| (0..30).map(|_| fill(&mut src)).collect::<Vec<_>>());
    let reasons: Vec<&str> = got.iter().map(|f| if let Filled::Dropped(r, _) = f { *r } else { "frame" }).collect();
    // Attempts at 0, +100 ms, +200 ms, +200 ms ...: each failure counted once, the waits in
    // between one frame period (30 fps) each.
    let failures = reasons.iter().filter(|r| **r == "source_reconnect").count();
    assert!((3..=7).contains(&failures), "{reasons:?}");
    assert!(reasons.iter().all(|r| ["source_reconnect", "source_down"].contains(r)), "{reasons:?}");
    let Filled::Dropped(_, why) = &got[0] else { unreachable!() };
    assert!(why.contains("GstTCPClientSrc") && why.contains(&head), "{why}");
    let line = log.lines().find(|l| l.contains("camera failed; reconnecting")).unwrap_or_else(|| panic!("{log}"));
    assert!(
        line.contains("WARN") && line.contains(r#"robot="ipcam-3""#) && line.contains(&format!("pipeline={head:?}")),
        "{line}"
    );
    assert!(line.contains("GstTCPClientSrc") && line.contains("retry_in_ms=100"), "{line}");
}
