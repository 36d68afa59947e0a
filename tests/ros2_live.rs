//! Live ROS 2 over Zenoh, with no ROS installed: `tests/fixtures/ros2_publisher.py`, another
//! process, publishes real CDR (Python `rosbags`) `sensor_msgs/msg/Image` from two cameras at 20
//! and 10 Hz, `JointState` at 50 Hz and a `Float64MultiArray` action at 20 Hz, on rmw_zenoh keys
//! (and, in the second test, on zenoh-bridge-ros2dds keys under a namespace, aligned with
//! `nearest` instead of `last`). The ingest source
//! of `deploy/examples/ingest-ros2.toml` subscribes over a Zenoh session of its own, aligns the
//! topics on its 10 fps step clock and writes frames into shared memory: every frame's images
//! are the camera messages the `last` policy picks at its step time (the publisher writes its
//! message number into the pixels), its state the asked joints in the asked order; the
//! tokenizer (`wmwatch tokenizer`, bundled encoder) encodes them; a truncated payload, an
//! unknown encoding and a NaN joint are each one counted drop and the stream goes on.

#![allow(clippy::unwrap_used)] // a test: a failed unwrap is a failed test

use std::io::{BufRead, BufReader};
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::sync::mpsc::{Receiver, channel};
use std::time::{Duration, Instant};

use wmwatch_ingest::{IngestConfig, SourceSpec};
use wmwatch_proto::FleetId;
use wmwatch_proto::keys::ServiceKind;
use wmwatch_runtime::metrics::new_registry;
use wmwatch_runtime::{Shutdown, zenoh_session};
use wmwatch_shm::frames::{FrameSubscriber, ShmConfig};
use wmwatch_shm::latents::LatentSubscriber;
use wmwatch_tests::{ChildGuard, bin, free_port, unique_fleet};

const MS: u64 = 1_000_000;
const ROBOT: &str = "arm-0";

fn root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("..")
}

fn example_path() -> PathBuf {
    root().join("deploy/examples/ingest-ros2.toml")
}

/// Queues that hold a whole run, in every process, so that a reader descheduled for a while
/// on a loaded machine loses nothing.
fn roomy_shm() -> ShmConfig {
    ShmConfig { subscriber_buffer: 64, fan_in_buffer: 128, ..ShmConfig::default() }
}

/// The publisher process, once it has said when its clock starts.
struct Publisher {
    _child: ChildGuard,
    t0_ns: u64,
    lines: Receiver<String>,
}

fn publisher(port: u16, args: &[&str]) -> Publisher {
    let py = root().join(".local/venv/bin/python");
    assert!(py.exists(), "{} is missing: run scripts/setup (scripts/test does)", py.display());
    let mut child = Command::new(py)
        .arg(root().join("tests/fixtures/ros2_publisher.py"))
        .args(["--listen", &format!("tcp/127.0.0.1:{port}")])
        .args(args)
        .stdin(Stdio::null())
        .stdout(Stdio::piped())
        .spawn()
        .unwrap();
    let stdout = child.stdout.take().unwrap();
    let guard = ChildGuard(child);
    let (tx, lines) = channel();
    std::thread::spawn(move || {
        for line in BufReader::new(stdout).lines().map_while(Result::ok) {
            eprintln!("ros2_publisher.py: {line}");
            let _ = tx.send(line);
        }
    });
    let ready = lines.recv_timeout(Duration::from_secs(60)).expect("ros2_publisher.py never said ready");
    let t0_ns = ready.strip_prefix("ready t0_ns=").and_then(|r| r.split(' ').next()).unwrap().parse().unwrap();
    Publisher { _child: guard, t0_ns, lines }
}

/// A `wmwatch` service process of `stage` (`args[0]` its subcommand) on `hub`'s Zenoh, once its
/// readiness token is up.
fn ready_service(
    rt: &tokio::runtime::Runtime,
    hub: &zenoh::Session,
    fleet: &FleetId,
    stage: ServiceKind,
    args: &[String],
) -> ChildGuard {
    let mut cmd = Command::new(bin("wmwatch"));
    cmd.args(args);
    rt.block_on(wmwatch_tests::ready_service(cmd, hub, fleet, stage, Duration::from_secs(120)))
}

/// A frame as the test saw it in shared memory.
#[derive(Debug, Clone)]
struct Seen {
    episode: String,
    step: u64,
    time_ns: u64,
    /// Message number and marker of each view.
    views: Vec<(u64, u8)>,
    state: Vec<f32>,
    action: Vec<f32>,
}

/// The message number and camera marker of a uniform image (see the publisher).
fn pixel_number(img: &[u8]) -> (u64, u8) {
    let px = &img[..3];
    assert!(img.chunks(3).all(|p| p == px), "a uniform image stays uniform after conversion and resizing");
    (px[0] as u64 + 256 * px[1] as u64, px[2])
}

/// The message of a topic with `period` and `phase` (ms) that the policy picks at `t`: under
/// `last` the one at or before `t`, n = floor((t - t0 - phase) / period); under `nearest` the
/// nearest one, a tie going to the earlier.
fn picked(nearest: bool, t: u64, t0: u64, period_ms: u64, phase_ms: u64) -> u64 {
    let (d, p) = (t - t0 - phase_ms * MS, period_ms * MS);
    d / p + u64::from(nearest && d % p > p / 2)
}

fn check_frame(f: &Seen, t0: u64, nearest: bool) {
    let at = format!("frame {} step {} at t0 + {} ms", f.episode, f.step, (f.time_ns - t0) / MS);
    let pick = |period, phase| picked(nearest, f.time_ns, t0, period, phase);
    assert_eq!(f.views, vec![(pick(50, 0), 10), (pick(100, 25), 20)], "{at}");
    let n = pick(20, 13) as f32;
    assert_eq!(f.state, vec![1000.0 + n, 2000.0 + n, 3000.0 + n], "{at}: shoulder, elbow, wrist, in that order");
    // The action has no header: it is placed at its receive time in the robot's clock, within
    // a message of its nominal time.
    let a = pick(50, 0) as f32;
    assert!(f.action.len() == 2 && f.action[1] == f.action[0] / 2.0, "{at}: {:?}", f.action);
    assert!((f.action[0] - a).abs() <= 1.0, "{at}: action {:?}, nominal {a}", f.action);
}

/// Latent samples as read: (capture time in ns, the state vector they carry).
type Latents = Vec<(u64, Vec<f32>)>;

/// Reads frames (and, with `latents`, the tokenizer's latents of the robot) until `frames`
/// frames and `want_latents` latents have come or `timeout` passes.
fn read_frames(
    fleet: wmwatch_proto::FleetId,
    frames: usize,
    want_latents: usize,
    timeout: Duration,
) -> std::thread::JoinHandle<(Vec<Seen>, Latents)> {
    // Subscribed before this returns, so before the ingest starts: no frame is missed.
    let (ready, subscribed) = channel();
    let handle = std::thread::spawn(move || {
        let mut sub = FrameSubscriber::open(&fleet, &roomy_shm(), None).unwrap();
        let mut lat = (want_latents > 0).then(|| LatentSubscriber::open(&fleet, &roomy_shm(), None).unwrap());
        ready.send(()).unwrap();
        let (mut seen, mut latents) = (Vec::new(), Vec::new());
        let deadline = Instant::now() + timeout;
        while (seen.len() < frames || latents.len() < want_latents) && Instant::now() < deadline {
            while let Some(r) = sub.receive().unwrap() {
                let (h, v) = (r.header(), r.view());
                if h.robot().unwrap().as_str() != ROBOT {
                    continue;
                }
                seen.push(Seen {
                    episode: h.episode().unwrap().to_string(),
                    step: h.step,
                    time_ns: h.capture_time_ns,
                    views: (0..v.shape().views as usize).map(|i| pixel_number(v.image(i))).collect(),
                    state: v.state().collect(),
                    action: v.action().collect(),
                });
            }
            if let Some(lat) = lat.as_mut() {
                while let Some(r) = lat.receive().unwrap() {
                    let v = r.view();
                    if v.header().robot().unwrap().as_str() == ROBOT {
                        assert_eq!(v.shape().views, 2, "one latent map per camera");
                        assert!(v.latents().iter().all(|x| x.is_finite()));
                        latents.push((v.header().capture_time_ns, v.state().to_vec()));
                    }
                }
            }
            std::thread::sleep(Duration::from_millis(5));
        }
        (seen, latents)
    });
    subscribed.recv_timeout(Duration::from_secs(30)).expect("the reader subscribed");
    handle
}

#[test]
fn rmw_zenoh_topics_are_aligned_into_shared_memory_and_encoded() {
    let fleet = unique_fleet("ros2");
    let (hub_port, ros_port) = (free_port(), free_port());
    let rt = tokio::runtime::Builder::new_multi_thread().worker_threads(2).enable_all().build().unwrap();
    let hub = rt.block_on(zenoh_session::loopback(Some(hub_port), &[]).open()).unwrap();

    // The tokenizer first: it creates the frame service with the roomy queues.
    let scratch = tempfile::Builder::new().prefix("wmwatch-ros2-").tempdir().unwrap();
    let tokenizer_cfg = scratch.path().join("tokenizer.toml");
    std::fs::write(&tokenizer_cfg, "[shm]\nsubscriber_buffer = 64\nfan_in_buffer = 128\n").unwrap();
    let _tokenizer = ready_service(
        &rt,
        &hub,
        &fleet,
        ServiceKind::Tokenizer,
        &[
            "tokenizer".into(),
            "--fleet".into(),
            fleet.to_string(),
            "--zenoh-connect".into(),
            format!("tcp/127.0.0.1:{hub_port}"),
            "--zenoh-listen".into(),
            "tcp/127.0.0.1:0".into(),
            "--config".into(),
            tokenizer_cfg.display().to_string(),
            "--input-size".into(),
            "96".into(),
            "--threads".into(),
            "1".into(),
            "--metrics-listen".into(),
            format!("127.0.0.1:{}", free_port()),
        ],
    );
    const FRAMES: u64 = 40;
    let reader = read_frames(fleet.clone(), FRAMES as usize, FRAMES as usize - 5, Duration::from_secs(40));

    // The shipped example, pointed at this test's fleet and publisher.
    let mut cfg: IngestConfig = wmwatch_runtime::config::load_toml(&example_path()).unwrap();
    cfg.service.fleet = fleet.clone();
    cfg.service.metrics_listen = None;
    cfg.service.zenoh = zenoh_session::loopback(None, &[hub_port]);
    cfg.shm = roomy_shm();
    cfg.streams[0].max_frames = Some(FRAMES);
    let SourceSpec::Ros2(ros) = &mut cfg.streams[0].source else { panic!("{:?}", cfg.streams[0].source) };
    ros.zenoh = zenoh_session::loopback(None, &[ros_port]);
    // A loaded machine may hold the Python publisher up for a while: a message is late, or a
    // step a gap, only beyond a second.
    ros.max_gap_ms = 1000.0;

    // The first messages 2 s from now: the source has subscribed by then, so its clock starts
    // at the wrist camera's first message, where `last` and `nearest` differ.
    let publisher = publisher(ros_port, &["--start-in", "2", "--seconds", "12", "--bad-at", "2.0"]);
    let t0 = publisher.t0_ns;
    let report = rt
        .block_on(async {
            tokio::time::timeout(Duration::from_secs(40), wmwatch_ingest::run(cfg, new_registry(), Shutdown::new()))
                .await
        })
        .expect("the ingest ends after max_frames")
        .unwrap();
    let (frames, latents) = reader.join().unwrap();

    let s = &report.streams[0];
    assert_eq!((s.ended.as_str(), s.published), ("max_frames", FRAMES), "{s:?}");
    assert_eq!(frames.len() as u64, FRAMES, "{s:?}");
    for f in &frames {
        check_frame(f, t0, false);
    }
    // Consecutive steps of one episode, 100 ms apart.
    assert!(frames.windows(2).all(|w| w[1].step == w[0].step + 1 && w[1].time_ns - w[0].time_ns == 100 * MS));
    assert_eq!(frames[0].step, 0);

    // The three bad messages at t0 + 2 s: one drop each, and frames after them.
    let bad_line = publisher.lines.recv_timeout(Duration::from_secs(10)).unwrap();
    assert!(bad_line.starts_with("bad stamp_ns="), "{bad_line}");
    for reason in ["malformed_cdr", "unknown_encoding", "bad_vector"] {
        assert_eq!(s.dropped.get(reason), Some(&1), "{reason}: {s:?}");
    }
    assert!(frames.last().unwrap().time_ns > t0 + 2_500 * MS, "the stream went on after the bad messages");

    // The tokenizer encoded the frames: latents of this robot with each frame's state.
    assert!(latents.len() >= FRAMES as usize - 5, "{} latents", latents.len());
    for (time, state) in &latents {
        let f = frames.iter().find(|f| f.time_ns == *time).expect("a latent of a frame that was published");
        assert_eq!(state, &f.state);
    }
}

#[test]
fn bridge_topics_under_a_namespace_through_the_ingest_process_aligned_to_the_nearest() {
    let fleet = unique_fleet("ros2b");
    let (hub_port, ros_port) = (free_port(), free_port());
    let rt = tokio::runtime::Builder::new_multi_thread().worker_threads(2).enable_all().build().unwrap();
    let _hub = rt.block_on(zenoh_session::loopback(Some(hub_port), &[]).open()).unwrap();

    // The example with the bridge layout (keys `bot1/<topic>`, types from the config) and the
    // other policy.
    const FRAMES: u64 = 15;
    let text = std::fs::read_to_string(example_path()).unwrap();
    let mut edited = text.clone();
    for (from, to) in [
        ("layout = \"rmw-zenoh\"", "layout = \"bridge\""),
        ("# namespace = \"/bot1\"", "namespace = \"/bot1\""),
        ("connect = [\"tcp/127.0.0.1:7447\"]", &format!("connect = [\"tcp/127.0.0.1:{ros_port}\"]")),
        ("pacing = \"fast\"", &format!("pacing = \"fast\"\nmax_frames = {FRAMES}")),
        ("max_gap_ms = 250", "max_gap_ms = 1000"),
        ("align = \"last\"", "align = \"nearest\""),
        ("fleet = \"site-a\"", &format!("fleet = \"{fleet}\"")),
        ("metrics_listen = \"127.0.0.1:9101\"", &format!("metrics_listen = \"127.0.0.1:{}\"", free_port())),
    ] {
        assert!(edited.contains(from), "the example no longer has {from}");
        edited = edited.replace(from, to);
    }
    edited.push_str("\n[shm]\nsubscriber_buffer = 64\nfan_in_buffer = 128\n");
    let scratch = tempfile::Builder::new().prefix("wmwatch-ros2b-").tempdir().unwrap();
    let file = scratch.path().join("ingest-ros2-bridge.toml");
    std::fs::write(&file, &edited).unwrap();
    let cfg: IngestConfig = wmwatch_runtime::config::load_toml(&file).unwrap();
    let SourceSpec::Ros2(ros) = &cfg.streams[0].source else { panic!() };
    assert_eq!(ros.layout, wmwatch_ingest::ros2::KeyLayout::Bridge);

    let reader = read_frames(fleet.clone(), FRAMES as usize, 0, Duration::from_secs(40));
    let publisher =
        publisher(ros_port, &["--layout", "bridge", "--namespace", "/bot1", "--start-in", "2", "--seconds", "10"]);
    let out = Command::new(bin("wmwatch"))
        .args(["ingest", "--config", &file.display().to_string()])
        .args(["--zenoh-connect", &format!("tcp/127.0.0.1:{hub_port}"), "--zenoh-listen", "tcp/127.0.0.1:0"])
        .stdin(Stdio::null())
        .stderr(Stdio::piped())
        .output()
        .unwrap();
    let log = String::from_utf8_lossy(&out.stderr);
    eprint!("{log}");
    assert!(out.status.success(), "wmwatch ingest failed");
    assert!(log.contains("keys=[\"bot1/cam/front/image_raw\", \"bot1/cam/wrist/image_raw\", \"bot1/joint_states\", \"bot1/arm/command\"]"), "{log}");
    let (frames, _) = reader.join().unwrap();
    assert_eq!(frames.len() as u64, FRAMES);
    for f in &frames {
        check_frame(f, publisher.t0_ns, true);
    }
}
