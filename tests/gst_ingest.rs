//! Cameras through GStreamer into shared memory (issue 15, item 4): a live `videotestsrc` and an
//! mp4 played through `filesrc ! decodebin` arrive at their rates with no drop of any reason;
//! a network camera (`tcpclientsrc` of a `gst-launch-1.0 ... tcpserversink` in another process)
//! whose server is killed and restarted comes back after the back-off, with its reconnects
//! counted; a pipeline that does not parse is refused on one line naming the robot.
//!
//! Each test runs the ingest service in-process (`wmwatch_ingest::run`) and reads the frames
//! with a `FrameSubscriber`, as the tokenizer does.

#![allow(clippy::unwrap_used)] // a test: a failed unwrap is a failed test

use std::process::{Command, Stdio};
use std::sync::mpsc;
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use wmwatch_ingest::gst::{CameraMode, GstSourceConfig};
use wmwatch_ingest::{IngestConfig, IngestReport, Pacing, SourceSpec, StreamConfig};
use wmwatch_proto::FleetId;
use wmwatch_runtime::metrics::{SharedRegistry, new_registry, render, sample};
use wmwatch_runtime::{Shutdown, zenoh_session};
use wmwatch_shm::frames::{FrameSubscriber, ShmConfig};
use wmwatch_tests::{ChildGuard, unique_fleet, wait_for};

/// One received frame.
#[derive(Debug, Clone)]
struct Got {
    at: Instant,
    episode: String,
    step: u64,
    /// The first pixel of view 0.
    pixel: [u8; 3],
    /// A hash of view 0, to tell moving frames apart.
    digest: u64,
}

/// Receives frames until `stop` returns true for what has come (or 30 s pass), in a thread
/// whose subscriber is open when this returns.
fn receive(fleet: &FleetId, stop: impl Fn(&[Got]) -> bool + Send + 'static) -> JoinHandle<Vec<Got>> {
    let (ready_tx, ready_rx) = mpsc::channel();
    let fleet = fleet.clone();
    let handle = std::thread::spawn(move || {
        let mut sub = FrameSubscriber::open(&fleet, &ShmConfig::default(), None).unwrap();
        ready_tx.send(()).unwrap();
        let mut got = Vec::new();
        let deadline = Instant::now() + Duration::from_secs(30);
        while !stop(&got) && Instant::now() < deadline {
            if let Some(r) = sub.receive_timeout(Duration::from_millis(50), Duration::from_micros(200)).unwrap() {
                let at = Instant::now();
                let v = r.view();
                let image = v.image(0);
                let digest =
                    image.iter().fold(0xcbf2_9ce4_8422_2325u64, |h, b| (h ^ *b as u64).wrapping_mul(0x100_0000_01b3));
                got.push(Got {
                    at,
                    episode: r.header().episode().unwrap().to_string(),
                    step: r.header().step,
                    pixel: [image[0], image[1], image[2]],
                    digest,
                });
            }
        }
        got
    });
    ready_rx.recv_timeout(Duration::from_secs(10)).unwrap();
    handle
}

fn config(fleet: &FleetId, robot: &str, camera: GstSourceConfig, max_frames: Option<u64>) -> IngestConfig {
    let mut cfg = IngestConfig {
        streams: vec![StreamConfig {
            robot: robot.parse().unwrap(),
            source: SourceSpec::Gstreamer(camera),
            fps: None,
            // The camera paces itself.
            pacing: Pacing::Fast,
            max_frames,
            episode_steps: 0,
            phase: 0.0,
        }],
        ..IngestConfig::default()
    };
    cfg.service.fleet = fleet.clone();
    cfg.service.metrics_listen = None;
    cfg.service.zenoh = zenoh_session::loopback(None, &[wmwatch_tests::free_port()]);
    cfg
}

/// Runs the service until its streams end (or `shutdown`); its error as one string.
fn run_ingest(cfg: IngestConfig, registry: SharedRegistry, shutdown: Shutdown) -> Result<IngestReport, String> {
    let rt = tokio::runtime::Builder::new_multi_thread().worker_threads(2).enable_all().build().unwrap();
    rt.block_on(async {
        tokio::time::timeout(Duration::from_secs(40), wmwatch_ingest::run(cfg, registry, shutdown)).await.unwrap()
    })
    .map_err(|e| format!("{e:#}"))
}

/// Frames per second between the first and the last frame received.
fn received_rate(got: &[Got]) -> f64 {
    let span = got.last().unwrap().at - got[0].at;
    (got.len() - 1) as f64 / span.as_secs_f64()
}

/// Every drop counter of `robot` in the metrics, as (reason, value).
fn drop_counters(registry: &SharedRegistry, robot: &str) -> Vec<(String, f64)> {
    let text = render(registry);
    let prefix = format!("wmwatch_ingest_frames_dropped_total{{robot=\"{robot}\",reason=\"");
    text.lines()
        .filter_map(|l| l.strip_prefix(&prefix))
        .map(|rest| {
            let (reason, value) = rest.split_once("\"} ").unwrap();
            (reason.to_string(), value.parse().unwrap())
        })
        .collect()
}

#[test]
fn a_live_test_source_is_ingested_at_its_rate_with_no_drops() {
    const FRAMES: u64 = 90;
    let fleet = unique_fleet("gst-live");
    let camera = GstSourceConfig::live(
        "videotestsrc is-live=true pattern=ball ! video/x-raw,width=160,height=120,framerate=30/1",
        64,
        48,
    );
    let reader = receive(&fleet, |g| g.len() as u64 >= FRAMES);
    let registry = new_registry();
    let report = run_ingest(config(&fleet, "cam-live", camera, Some(FRAMES)), registry.clone(), Shutdown::new());
    let got = reader.join().unwrap();
    let s = &report.unwrap().streams[0];
    assert_eq!((s.ended.as_str(), s.published), ("max_frames", FRAMES), "{s:?}");
    assert!(s.dropped.is_empty(), "{s:?}");
    let counters = drop_counters(&registry, "cam-live");
    assert!(counters.len() >= 3 && counters.iter().all(|(_, v)| *v == 0.0), "{counters:?}");
    assert_eq!(got.len() as u64, FRAMES);
    // The camera's clock times the frames: on a busy machine only the first and last arrivals
    // jitter, by milliseconds over 3 s.
    let rate = received_rate(&got);
    eprintln!("live videotestsrc: {} frames received at {rate:.2} fps (nominal 30)", got.len());
    assert!((rate / 30.0 - 1.0).abs() < 0.04, "received at {rate:.2} fps, nominal 30");
    assert!(got.iter().enumerate().all(|(i, g)| g.step == i as u64 && g.episode == "cam-live-cam0000"));
    // The ball moves: the frames are the camera's, not one frame repeated.
    assert!(got.windows(2).filter(|w| w[0].digest != w[1].digest).count() as u64 > FRAMES * 9 / 10);
}

#[test]
fn an_mp4_file_is_played_at_its_rate_with_every_frame() {
    const FRAMES: u64 = 60;
    let scratch = tempfile::Builder::new().prefix("wmwatch-gst-").tempdir().unwrap();
    let mp4 = scratch.path().join("ball-20fps.mp4");
    wmwatch_gst::TestVideo::new(FRAMES as u32, 20, 96, 72).write(&mp4).unwrap();
    let fleet = unique_fleet("gst-file");
    let camera = GstSourceConfig {
        mode: CameraMode::File,
        ..GstSourceConfig::live(format!("filesrc location={} ! decodebin", mp4.display()), 48, 36)
    };
    let reader = receive(&fleet, |g| g.len() as u64 >= FRAMES);
    let registry = new_registry();
    let report = run_ingest(config(&fleet, "cam-file", camera, None), registry.clone(), Shutdown::new());
    let got = reader.join().unwrap();
    let s = &report.unwrap().streams[0];
    assert_eq!((s.ended.as_str(), s.published), ("source_ended", FRAMES), "{s:?}");
    assert!(s.dropped.is_empty(), "{s:?}");
    let counters = drop_counters(&registry, "cam-file");
    assert!(counters.len() >= 3 && counters.iter().all(|(_, v)| *v == 0.0), "{counters:?}");
    assert_eq!(got.len() as u64, FRAMES, "every frame of the file");
    assert!(got.iter().enumerate().all(|(i, g)| g.step == i as u64));
    // Played against the pipeline clock at the file's 20 fps, not as fast as it decodes.
    let rate = received_rate(&got);
    eprintln!("mp4 filesrc: {} frames received at {rate:.2} fps (nominal 20)", got.len());
    assert!((rate / 20.0 - 1.0).abs() < 0.04, "received at {rate:.2} fps, nominal 20");
}

/// `gst-launch-1.0` serving raw `width`x`height` frames of one colour over TCP on `port`.
fn tcp_camera(port: u16, rgb: u32) -> ChildGuard {
    let child = Command::new("gst-launch-1.0")
        .args(["-q", "videotestsrc", "is-live=true", "pattern=solid-color"])
        .arg(format!("foreground-color=0xff{rgb:06x}"))
        .args(["!", "video/x-raw,format=RGB,width=32,height=24,framerate=30/1", "!", "gdppay", "!", "tcpserversink"])
        .args(["host=127.0.0.1".to_string(), format!("port={port}"), "sync=false".into()])
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .expect("gst-launch-1.0 (Debian: gstreamer1.0-tools) runs");
    ChildGuard(child)
}

#[test]
fn a_network_camera_that_goes_away_is_reconnected_after_the_back_off() {
    const RED: [u8; 3] = [255, 0, 0];
    const BLUE: [u8; 3] = [0, 0, 255];
    let port = wmwatch_tests::free_port();
    let mut server = tcp_camera(port, 0xff0000);
    let fleet = unique_fleet("gst-tcp");
    let camera = GstSourceConfig {
        reconnect_initial_ms: 200,
        reconnect_max_ms: 800,
        ..GstSourceConfig::live(format!("tcpclientsrc host=127.0.0.1 port={port} ! gdpdepay"), 16, 12)
    };
    let cfg = config(&fleet, "cam-tcp", camera, None);
    let shutdown = Shutdown::new();
    let stop = shutdown.clone();
    let reader = receive(&fleet, move |g| {
        let blue = g.iter().filter(|g| g.pixel == BLUE).count();
        if blue >= 15 {
            stop.trigger();
        }
        blue >= 15
    });
    let registry = new_registry();
    let ingest = {
        let (registry, shutdown) = (registry.clone(), shutdown.clone());
        std::thread::spawn(move || run_ingest(cfg, registry, shutdown))
    };
    let reconnects = |r: &SharedRegistry| {
        sample(&render(r), r#"wmwatch_ingest_frames_dropped_total{robot="cam-tcp",reason="source_reconnect"}"#)
    };
    // The server may not listen yet when the ingest first connects: wait for red frames.
    let red_published =
        |r: &SharedRegistry| sample(&render(r), r#"wmwatch_ingest_frames_published_total{robot="cam-tcp"}"#);
    wait_for("frames from the first server", Duration::from_secs(15), || {
        red_published(&registry).filter(|n| *n >= 15.0)
    });
    let before = reconnects(&registry).unwrap_or(0.0);
    // The camera goes away: its end of stream, then at least one refused connection.
    server.0.kill().unwrap();
    server.0.wait().unwrap();
    let killed = Instant::now();
    wait_for("two reconnects", Duration::from_secs(10), || reconnects(&registry).filter(|n| *n >= before + 2.0));
    let _server = tcp_camera(port, 0x0000ff);
    let got = reader.join().unwrap();
    let report = ingest.join().unwrap().unwrap();
    let s = &report.streams[0];
    eprintln!("tcp camera: {s:?}, back after {:?}", got.iter().find(|g| g.pixel == BLUE).unwrap().at - killed);
    assert_eq!(s.ended, "shutdown", "{s:?}");
    assert!(s.dropped.get("source_reconnect").is_some_and(|n| *n as f64 >= before + 2.0), "{s:?}");
    // While down, fill waited one frame period per source_down, not spinning: about 30 a
    // second of outage at most.
    let down = s.dropped.get("source_down").copied().unwrap_or(0);
    assert!(down < 30 * 12, "{s:?}");
    // Red frames, then blue ones in a new episode starting at step 0; nothing else.
    let first_blue = got.iter().position(|g| g.pixel == BLUE).unwrap();
    assert!(first_blue >= 15 && got[..first_blue].iter().all(|g| g.pixel == RED), "{:?}", &got[..first_blue]);
    assert!(got[first_blue..].iter().all(|g| g.pixel == BLUE));
    assert_ne!(got[first_blue].episode, got[0].episode);
    assert_eq!(got[first_blue].step, 0);
}

#[test]
fn a_pipeline_that_does_not_parse_is_refused_on_one_line_naming_the_robot() {
    let fleet = unique_fleet("gst-bad");
    let camera = GstSourceConfig::live("videotestsrc ! nosuchelement", 32, 32);
    let e = run_ingest(config(&fleet, "cam-bad", camera, None), new_registry(), Shutdown::new()).unwrap_err();
    assert!(!e.contains('\n'), "{e}");
    assert!(e.contains("robot cam-bad") && e.contains(r#"no element "nosuchelement""#), "{e}");
}

#[test]
fn the_example_camera_config_validates_and_its_pipelines_parse() {
    let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../deploy/examples/ingest-camera.toml");
    let cfg: IngestConfig = wmwatch_runtime::config::load_toml(&path).unwrap();
    cfg.validate().unwrap();
    assert_eq!(cfg.streams.len(), 2);
    for s in &cfg.streams {
        assert_eq!(s.pacing, Pacing::Fast, "{}", s.robot);
        let SourceSpec::Gstreamer(c) = &s.source else { panic!("{}: {:?}", s.robot, s.source) };
        assert_eq!((c.shape().state_dim, c.shape().action_dim), (0, 0));
        // Parsing builds every element (v4l2src, rtspsrc, jpegdec ...) without opening a device.
        let source = wmwatch_ingest::source::build(s).unwrap_or_else(|e| panic!("{}: {e}", s.robot));
        assert_eq!(source.shape(), c.shape());
    }
}
