//! The live view against a real Foxglove client: the Foxglove ecosystem's `@foxglove/ws-protocol`
//! client under node (`tests/foxglove-client/client.js`, installed by `scripts/setup`), over a
//! real Zenoh session on loopback and real iceoryx2 shared memory. The test publishes score
//! samples, alarms and a liveliness token on the pipeline's keys and frames through a
//! `FramePublisher`, and checks that what the client decodes from the view's channels is what
//! was published: the score and its filtered value and threshold, the alarm, the stage that is
//! alive, and the image's size and pixels after the downscale.

#![allow(clippy::unwrap_used)] // a test: a failed unwrap is a failed test

use std::io::Read;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::Duration;

use base64::Engine as _;
use wmwatch_proto::keys::{self, Leaf, ServiceKind};
use wmwatch_proto::messages::{Alarm, AlarmKind, Score, ScoreSample};
use wmwatch_proto::shm::{FrameShape, write_bytes};
use wmwatch_proto::{FleetId, RobotId};
use wmwatch_runtime::metrics::new_registry;
use wmwatch_runtime::{Shutdown, zenoh_session};
use wmwatch_shm::frames::{FrameMeta, FramePublisher, ShmConfig};
use wmwatch_view::{View, ViewConfig, ViewMetrics};

/// The thresholds' model, which the scores carry.
const MODEL: u64 = 0xaa;
/// The frame: one view of 6 x 4 pixels, downscaled by 2 to 3 x 2.
const SHAPE: FrameShape = FrameShape { views: 1, height: 4, width: 6, state_dim: 0, action_dim: 0 };

fn client_dir() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../../../tests/foxglove-client")
}

fn unique_fleet(tag: &str) -> FleetId {
    FleetId::new(format!("view{}-{tag}-{}", std::process::id(), wmwatch_runtime::monotonic_ns() % 1_000_000)).unwrap()
}

/// The node client, asked for `topics`; stdout piped.
fn client(url: &str, topics: &[String], extra: &[&str]) -> Child {
    let dir = client_dir();
    assert!(
        dir.join("node_modules/@foxglove/ws-protocol").is_dir(),
        "{} has no node_modules: run scripts/setup (it installs node and the client's npm packages)",
        dir.display()
    );
    let mut cmd = Command::new("node");
    cmd.arg(dir.join("client.js")).args(["--url", url, "--timeout-s", "60"]);
    for t in topics {
        cmd.args(["--topic", t]);
    }
    cmd.args(extra).stdout(Stdio::piped()).stderr(Stdio::inherit());
    cmd.spawn().unwrap_or_else(|e| panic!("cannot run node ({e}): run scripts/setup"))
}

/// Kills a client however the test ends.
struct Killed(Child);

impl Drop for Killed {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

/// Pixel (x, y), channel c of the published frame: each 2 x 2 block (bx, by) holds a, a + 2,
/// a + 4, a + 6 with a = 10 (bx + 3 by) + 50 c, so its mean is exactly a + 3.
fn pixel(x: usize, y: usize, c: usize) -> u8 {
    let a = 10 * (x / 2 + 3 * (y / 2)) + 50 * c;
    (a + 2 * (2 * (y % 2) + x % 2)) as u8
}

/// The downscaled image, by hand: 3 x 2 pixels, each its block's a + 3.
fn expected_image() -> Vec<u8> {
    let mut v = Vec::new();
    for by in 0..2 {
        for bx in 0..3 {
            for c in 0..3 {
                v.push((10 * (bx + 3 * by) + 50 * c + 3) as u8);
            }
        }
    }
    v
}

fn frame_pixels() -> Vec<u8> {
    (0..4).flat_map(|y| (0..6).flat_map(move |x| (0..3).map(move |c| pixel(x, y, c)))).collect()
}

/// The score published at `step`.
fn score_at(step: u64) -> f64 {
    0.125 * (step % 8) as f64
}

fn sample(robot: &RobotId, step: u64) -> ScoreSample {
    ScoreSample {
        robot: robot.clone(),
        episode: "ep-1".parse().unwrap(),
        sequence: step,
        step,
        capture_time_ns: 1_797_000_000_000_000_000 + step * 100_000_000,
        scored_time_ns: 1_797_000_000_000_000_000 + step * 100_000_000 + 1,
        model: MODEL,
        members: 1,
        scores: vec![
            Score { name: "wm_uncertainty".into(), value: score_at(step) },
            Score { name: "wm_prediction_error".into(), value: 2.0 + step as f64 },
        ],
    }
}

fn alarm(robot: &RobotId, seq: u64) -> Alarm {
    Alarm {
        seq,
        kind: AlarmKind::Raised,
        robot: robot.clone(),
        episode: "ep-1".parse().unwrap(),
        score: "wm_uncertainty".into(),
        filtered: 0.875,
        threshold: 0.5,
        alpha: 0.15,
        step: 7,
        capture_time_ns: 1_797_000_000_700_000_000,
        time_ns: 1_797_000_000_700_000_001,
        journaled: true,
    }
}

/// A view of `fleet` on the hub at `port`, showing robot r1 only (frames on, 50 Hz, halved),
/// its scores against a one-rule thresholds file: wm_uncertainty, threshold 0.5, window 1 (so
/// the filtered score is the score itself).
fn view_config(dir: &Path, fleet: &FleetId, port: u16) -> ViewConfig {
    let thresholds = dir.join("thresholds.json");
    std::fs::write(
        &thresholds,
        format!(
            r#"{{"format_version":1,"dataset":"d","model":"m","model_hash":"{MODEL:016x}","thresholds":[{{"score":"wm_uncertainty","alpha":0.15,"threshold":0.5,"n":7,"window":1}}]}}"#
        ),
    )
    .unwrap();
    let mut cfg = ViewConfig {
        listen: "127.0.0.1:0".parse().unwrap(),
        robots: vec!["r1".parse().unwrap()],
        thresholds: Some(thresholds),
        frames: true,
        frame_rate_hz: 50.0,
        downscale: 2,
        ..ViewConfig::default()
    };
    cfg.service.fleet = fleet.clone();
    cfg.service.zenoh = zenoh_session::loopback(None, &[port]);
    cfg
}

/// Publishes, every 50 ms until `client` exits (at most 90 s): a score of r1 and of r2, an
/// alarm of r1, a frame of r1; and once, first, a malformed score of r1. Returns the client's
/// stdout lines, parsed.
async fn publish_until_done(
    hub: &zenoh::Session,
    fleet: &FleetId,
    frames: &mut FramePublisher,
    mut client: Killed,
) -> Vec<serde_json::Value> {
    let (r1, r2): (RobotId, RobotId) = ("r1".parse().unwrap(), "r2".parse().unwrap());
    hub.put(keys::robot_key(fleet, &r1, Leaf::Score), b"not a score sample".to_vec()).await.unwrap();
    let pixels = frame_pixels();
    let deadline = tokio::time::Instant::now() + Duration::from_secs(90);
    let mut step = 0u64;
    let status = loop {
        if let Some(status) = client.0.try_wait().unwrap() {
            break status;
        }
        assert!(tokio::time::Instant::now() < deadline, "the client did not finish within 90 s");
        for r in [&r1, &r2] {
            let bytes = wmwatch_proto::encode(&sample(r, step)).unwrap();
            hub.put(keys::robot_key(fleet, r, Leaf::Score), bytes).await.unwrap();
        }
        let bytes = wmwatch_proto::encode(&alarm(&r1, step + 1)).unwrap();
        hub.put(keys::robot_key(fleet, &r1, Leaf::Alarm), bytes).await.unwrap();
        frames
            .publish_with(|w| {
                write_bytes(w.view_mut(0), &pixels);
                w.write_vectors(&[], &[]);
                Ok::<_, std::convert::Infallible>(Some(FrameMeta {
                    episode: "ep-1".parse().unwrap(),
                    step,
                    capture_time_ns: 1_797_000_000_000_000_000 + step,
                }))
            })
            .unwrap();
        step += 1;
        tokio::time::sleep(Duration::from_millis(50)).await;
    };
    let mut text = String::new();
    client.0.stdout.take().unwrap().read_to_string(&mut text).unwrap();
    assert!(status.success(), "the client failed ({status}); it printed:\n{text}");
    text.lines().map(|l| serde_json::from_str(l).unwrap_or_else(|e| panic!("{e}: {l}"))).collect()
}

/// The first message the client decoded on `topic`.
fn first<'a>(lines: &'a [serde_json::Value], topic: &str) -> &'a serde_json::Value {
    lines.iter().find(|l| l["topic"] == topic).unwrap_or_else(|| panic!("no message on {topic}: {lines:#?}"))
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_foxglove_client_decodes_scores_thresholds_alarms_liveliness_and_images() {
    let dir = tempfile::tempdir().unwrap();
    let fleet = unique_fleet("fox");
    let port = wmwatch_test_support::free_port();
    let hub = zenoh_session::loopback(Some(port), &[]).open().await.unwrap();
    let r1: RobotId = "r1".parse().unwrap();
    // The robot's scorer is up (declared before the view starts: the view's history sees it).
    let _token = hub.liveliness().declare_token(keys::liveliness_key(&fleet, &r1, ServiceKind::Scorer)).await.unwrap();
    let shutdown = Shutdown::new();
    let view = View::start(&view_config(dir.path(), &fleet, port), new_registry(), &shutdown).await.unwrap();
    let (url, metrics): (String, ViewMetrics) = (view.url(), view.metrics().clone());
    assert!(url.starts_with("ws://127.0.0.1:"), "{url}");
    let served = tokio::spawn(view.run(shutdown.clone()));
    let mut frames = FramePublisher::create(&fleet, &r1, SHAPE, &ShmConfig::default()).unwrap();

    let topics = ["/r1/scores", "/r1/camera/0", "/r1/alarm", "/r1/alive", "/alarms"].map(String::from);
    let lines = publish_until_done(&hub, &fleet, &mut frames, Killed(client(&url, &topics, &[]))).await;

    // Scores: the value published at that step, and the rule's filtered value and threshold.
    let scores = first(&lines, "/r1/scores");
    assert_eq!((scores["encoding"].as_str(), scores["schemaName"].as_str()), (Some("json"), Some("wmwatch.Scores")));
    let m = &scores["message"];
    let step = m["step"].as_u64().unwrap();
    assert_eq!(m["robot"], "r1");
    assert_eq!(m["scores"]["wm_uncertainty"].as_f64(), Some(score_at(step)), "{m}");
    assert_eq!(m["scores"]["wm_prediction_error"].as_f64(), Some(2.0 + step as f64), "{m}");
    assert_eq!(m["filtered"]["wm_uncertainty"].as_f64(), Some(score_at(step)), "window 1: {m}");
    assert_eq!(m["threshold"]["wm_uncertainty"].as_f64(), Some(0.5), "{m}");
    let capture = sample(&r1, step).capture_time_ns;
    assert_eq!(scores["logTime"].as_str(), Some(capture.to_string().as_str()));
    assert_eq!(m["timestamp"]["sec"].as_u64(), Some(capture / 1_000_000_000));

    // The image: a protobuf foxglove.RawImage of 3 x 2 pixels, each its block's mean.
    let image = first(&lines, "/r1/camera/0");
    assert_eq!(
        (image["encoding"].as_str(), image["schemaName"].as_str()),
        (Some("protobuf"), Some("foxglove.RawImage"))
    );
    let m = &image["message"];
    assert_eq!((m["width"].as_u64(), m["height"].as_u64(), m["step"].as_u64()), (Some(3), Some(2), Some(9)), "{m}");
    assert_eq!(m["encoding"], "rgb8");
    assert_eq!(m["frame_id"], "r1/camera/0");
    let data = base64::engine::general_purpose::STANDARD.decode(m["data"].as_str().unwrap()).unwrap();
    assert_eq!(data, expected_image());

    // The alarm, as the alerter would publish it, and its line in the fleet's log.
    let a = &first(&lines, "/r1/alarm")["message"];
    let seq = a["seq"].as_u64().unwrap();
    // Its fields as published; the ns times as exact as a JavaScript number holds them (about
    // 16 digits), the exact time in `timestamp`.
    let mut want = alarm(&r1, seq);
    let got: Alarm = serde_json::from_value(a.clone()).unwrap();
    assert!(got.time_ns.abs_diff(want.time_ns) < 1_000 && got.capture_time_ns.abs_diff(want.capture_time_ns) < 1_000);
    (want.time_ns, want.capture_time_ns) = (got.time_ns, got.capture_time_ns);
    assert_eq!(got, want, "{a}");
    assert_eq!(
        (a["timestamp"]["sec"].as_u64(), a["timestamp"]["nsec"].as_u64()),
        (Some(1_797_000_000), Some(700_000_000))
    );
    let log = &first(&lines, "/alarms")["message"];
    assert_eq!((log["level"].as_str(), log["name"].as_str()), (Some("WARNING"), Some("r1")), "{log}");
    assert!(log["message"].as_str().unwrap().contains("raised robot r1 episode ep-1 step 7"), "{log}");

    // Liveliness: the scorer's token.
    let alive = &first(&lines, "/r1/alive")["message"];
    assert_eq!(alive["stages"]["scorer"], true, "{alive}");

    // Robot r2 is not shown; the malformed score was dropped and counted, and the view served on.
    let advertised = lines.last().unwrap()["advertised"].as_array().unwrap();
    assert!(!advertised.iter().any(|t| t.as_str().unwrap().starts_with("/r2/")), "{advertised:?}");
    assert_eq!(metrics.dropped("malformed"), 1);
    assert!(metrics.sent("image") >= 1 && metrics.sent("score") >= 1);

    shutdown.trigger();
    let report = tokio::time::timeout(Duration::from_secs(30), served).await.unwrap().unwrap().unwrap();
    assert!(report.scores > step, "{report:?}");
    hub.close().await.unwrap();
}

/// A viewer that stops reading (a link too slow for what it asked for) while the view streams
/// full-size frames at it: the view keeps reading and handing messages to the server, a second
/// viewer still gets the newest scores at once, and the stalled one stays connected, losing
/// only its own messages (its queue in the server drops its oldest).
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_stalled_viewer_slows_neither_the_view_nor_another_viewer() {
    let dir = tempfile::tempdir().unwrap();
    let fleet = unique_fleet("slow");
    let port = wmwatch_test_support::free_port();
    let hub = zenoh_session::loopback(Some(port), &[]).open().await.unwrap();
    let r1: RobotId = "r1".parse().unwrap();
    let shape = FrameShape { views: 1, height: 512, width: 512, state_dim: 0, action_dim: 0 };
    let cfg =
        ViewConfig { downscale: 1, frame_rate_hz: 120.0, client_backlog: 16, ..view_config(dir.path(), &fleet, port) };
    let shutdown = Shutdown::new();
    let view = View::start(&cfg, new_registry(), &shutdown).await.unwrap();
    let (url, metrics) = (view.url(), view.metrics().clone());
    let served = tokio::spawn(view.run(shutdown.clone()));
    let mut frames = FramePublisher::create(&fleet, &r1, shape, &ShmConfig::default()).unwrap();

    let mut stalled = Killed(client(&url, &["/r1/scores".into(), "/r1/camera/0".into()], &["--stall"]));
    // Scores until the stalled client says it stopped reading (its channels are advertised
    // once the robot is seen).
    let mut out = std::io::BufReader::new(stalled.0.stdout.take().unwrap());
    let (seen_tx, seen_rx) = std::sync::mpsc::channel::<String>();
    std::thread::spawn(move || {
        use std::io::BufRead;
        let mut line = String::new();
        while out.read_line(&mut line).map(|n| n > 0).unwrap_or(false) {
            let _ = seen_tx.send(std::mem::take(&mut line));
        }
    });
    let pixels: Vec<u8> = (0..shape.view_len()).map(|i| (i % 251) as u8).collect();
    let mut step = 0u64;
    let publish = async |step: u64, frames: &mut FramePublisher| {
        let bytes = wmwatch_proto::encode(&sample(&r1, step)).unwrap();
        hub.put(keys::robot_key(&fleet, &r1, Leaf::Score), bytes).await.unwrap();
        frames
            .publish_with(|w| {
                write_bytes(w.view_mut(0), &pixels);
                w.write_vectors(&[], &[]);
                Ok::<_, std::convert::Infallible>(Some(FrameMeta {
                    episode: "ep-1".parse().unwrap(),
                    step,
                    capture_time_ns: 1,
                }))
            })
            .unwrap();
    };
    let deadline = tokio::time::Instant::now() + Duration::from_secs(60);
    loop {
        if seen_rx.try_iter().any(|l| l.contains("\"stalled\":true")) {
            break;
        }
        assert!(tokio::time::Instant::now() < deadline, "the stalled client never subscribed");
        publish(step, &mut frames).await;
        step += 1;
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
    // 200 frames of 768 KiB for a client that reads none: far past the socket buffers and its
    // queue of 16 in the server.
    let (stalled_from, images_before) = (step, metrics.sent("image"));
    for _ in 0..200 {
        publish(step, &mut frames).await;
        step += 1;
        tokio::time::sleep(Duration::from_millis(10)).await;
    }
    // Handed to the server all the while (a quarter of them at least: the frame thread of a
    // loaded machine may miss some, which shared memory then overwrites).
    let images_sent = metrics.sent("image") - images_before;
    assert!(
        images_sent >= 50,
        "the view handed only {images_sent} of 200 images to the server while a client stalled ({} frames read)",
        metrics.received("frame")
    );
    // A second viewer gets scores published after all that, at once.
    let last = step;
    let fresh = Killed(client(&url, &["/r1/scores".into()], &["--count", "3"]));
    let lines = publish_until_done_scores(&hub, &fleet, fresh, &mut step).await;
    let steps: Vec<u64> = lines.iter().filter_map(|l| l["message"]["step"].as_u64()).collect();
    assert!(steps.len() >= 3 && steps.iter().all(|s| *s >= last), "steps {steps:?}, published before it: {last}");
    // The stalled viewer is still connected (it lost data, not its connection), and the view
    // read every score published meanwhile.
    assert!(stalled.0.try_wait().unwrap().is_none(), "the stalled client was disconnected");
    assert!(metrics.received("score") >= step - stalled_from);
    shutdown.trigger();
    tokio::time::timeout(Duration::from_secs(30), served).await.unwrap().unwrap().unwrap();
    drop(stalled);
    hub.close().await.unwrap();
}

/// Scores every 50 ms until `client` exits; its stdout lines.
async fn publish_until_done_scores(
    hub: &zenoh::Session,
    fleet: &FleetId,
    mut client: Killed,
    step: &mut u64,
) -> Vec<serde_json::Value> {
    let r1: RobotId = "r1".parse().unwrap();
    let deadline = tokio::time::Instant::now() + Duration::from_secs(60);
    let status = loop {
        if let Some(status) = client.0.try_wait().unwrap() {
            break status;
        }
        assert!(tokio::time::Instant::now() < deadline, "the client did not finish within 60 s");
        let bytes = wmwatch_proto::encode(&sample(&r1, *step)).unwrap();
        hub.put(keys::robot_key(fleet, &r1, Leaf::Score), bytes).await.unwrap();
        *step += 1;
        tokio::time::sleep(Duration::from_millis(50)).await;
    };
    let mut text = String::new();
    client.0.stdout.take().unwrap().read_to_string(&mut text).unwrap();
    assert!(status.success(), "the client failed ({status}); it printed:\n{text}");
    text.lines().map(|l| serde_json::from_str(l).unwrap()).collect()
}

/// Over TLS: a client that trusts the server's certificate decodes the scores on `wss://`.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_client_over_tls_decodes_the_scores() {
    let dir = tempfile::tempdir().unwrap();
    let fleet = unique_fleet("tls");
    let port = wmwatch_test_support::free_port();
    let hub = zenoh_session::loopback(Some(port), &[]).open().await.unwrap();
    let certified = rcgen::generate_simple_self_signed(vec!["127.0.0.1".to_string()]).unwrap();
    let (cert, key) = (dir.path().join("view.pem"), dir.path().join("view.key"));
    std::fs::write(&cert, certified.cert.pem()).unwrap();
    std::fs::write(&key, certified.key_pair.serialize_pem()).unwrap();
    let cfg = ViewConfig {
        tls_cert: Some(cert.clone()),
        tls_key: Some(key),
        frames: false,
        ..view_config(dir.path(), &fleet, port)
    };
    let shutdown = Shutdown::new();
    let view = View::start(&cfg, new_registry(), &shutdown).await.unwrap();
    let url = view.url();
    assert!(url.starts_with("wss://127.0.0.1:"), "{url}");
    let served = tokio::spawn(view.run(shutdown.clone()));
    let ca = cert.display().to_string();
    let mut step = 0;
    let lines = publish_until_done_scores(
        &hub,
        &fleet,
        Killed(client(&url, &["/r1/scores".into()], &["--ca", &ca])),
        &mut step,
    )
    .await;
    let m = &first(&lines, "/r1/scores")["message"];
    let s = m["step"].as_u64().unwrap();
    assert_eq!(m["scores"]["wm_uncertainty"].as_f64(), Some(score_at(s)), "{m}");
    // A plain ws:// client is refused.
    let plain = url.replacen("wss://", "ws://", 1);
    let mut refused = Killed(client(&plain, &["/r1/scores".into()], &[]));
    let status = tokio::task::spawn_blocking(move || refused.0.wait().unwrap()).await.unwrap();
    assert!(!status.success(), "a ws:// client got through to a wss:// view");
    shutdown.trigger();
    tokio::time::timeout(Duration::from_secs(30), served).await.unwrap().unwrap().unwrap();
    hub.close().await.unwrap();
}
