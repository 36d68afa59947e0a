#![allow(clippy::unwrap_used)] // tests: a failed unwrap is a failed test

use std::mem::MaybeUninit;
use std::time::{Duration, Instant};

use wmwatch_ros::msg::{Header, Image, JointState, Time, encode_cdr};
use wmwatch_runtime::zenoh_session;
use zenoh::Wait;

use super::*;

const MS: u64 = 1_000_000;

fn parse(text: &str) -> Ros2SourceConfig {
    let spec: crate::SourceSpec = toml::from_str(text).unwrap();
    match spec {
        crate::SourceSpec::Ros2(c) => *c,
        other => panic!("{other:?}"),
    }
}

const BASE: &str = r#"
    kind = "ros2"
    width = 16
    height = 8
    state = "/joint_states:position[b,a]"
    cameras = [{ topic = "/cam/image_raw" }]
"#;

#[test]
fn the_config_gives_the_shape_and_the_keys() {
    let c = parse(&format!("{BASE}\naction = \"/cmd:data[0..3]\"\ndomain_id = 4"));
    assert_eq!(c.shape(), FrameShape { views: 1, height: 8, width: 16, state_dim: 2, action_dim: 3 });
    let topics = c.validate().unwrap();
    let keys: Vec<&str> = topics.iter().map(|t| t.key.as_str()).collect();
    // rmw_zenoh with no configured type: the type chunk is a wildcard and the key says it.
    assert_eq!(keys, ["4/cam/image_raw/*/*", "4/joint_states/*/*", "4/cmd/*/*"]);
    let c = parse(&format!(
        "{BASE}\nlayout = \"bridge\"\nnamespace = \"/bot1\"\nstate_type = \"sensor_msgs/msg/JointState\""
    ));
    let keys: Vec<String> = c.validate().unwrap().iter().map(|t| t.key.to_string()).collect();
    assert_eq!(keys, ["bot1/cam/image_raw", "bot1/joint_states"]);
    assert_eq!(wmwatch_ros::AlignPolicy::from(AlignPolicy::Last), wmwatch_ros::AlignPolicy::Last);
    assert_eq!(wmwatch_ros::AlignPolicy::from(AlignPolicy::Nearest), wmwatch_ros::AlignPolicy::Nearest);
    let c = parse(&format!("{BASE}\nstate_type = \"sensor_msgs::msg::dds_::JointState_\""));
    assert_eq!(c.validate().unwrap()[1].key.as_str(), "0/joint_states/sensor_msgs::msg::dds_::JointState_/*");
}

#[test]
fn config_errors_name_the_field() {
    let err = |extra: &str| {
        let text = match extra.strip_prefix("width = ") {
            Some(_) => BASE.replace("width = 16", extra),
            None => format!("{BASE}\n{extra}"),
        };
        match toml::from_str::<crate::SourceSpec>(&text) {
            Err(e) => e.to_string(),
            Ok(crate::SourceSpec::Ros2(c)) => c.validate().unwrap_err().to_string(),
            Ok(other) => panic!("{other:?}"),
        }
    };
    for (extra, starts) in [
        ("width = 4", "width: 4 is out of range"),
        ("namespace = \"/bot1\"", "namespace: is the bridge's setting"),
        ("layout = \"bridge\"\nstamp = \"attachment\"", "stamp: \"attachment\" needs"),
        ("state_dim = 3", "state_dim: 3, but"),
        ("action = \"/cmd\"", "action_dim: needed"),
        ("action = \"/cmd:data\"\naction_dim = 0", "action_dim: must be at least 1"),
        (
            "action_type = \"geometry_msgs/msg/Twist\"\naction = \"/cmd:data[0]\"",
            "action_type: \"geometry_msgs/msg/Twist\" is not",
        ),
        ("max_gap_ms = 0", "max_gap_ms: 0 is out of range"),
        ("zenoh = { connect = [\"nonsense\"] }", "zenoh: zenoh.connect:"),
        (
            "state_type = \"sensor_msgs/msg/Image\"",
            "state_type: topic /joint_states: sensor_msgs/msg/Image cannot be used",
        ),
    ] {
        let e = err(extra);
        assert!(e.starts_with(starts), "{extra}: {e}");
    }
    let mut c = parse(BASE);
    c.cameras[0].topic = "cam/image_raw".into();
    let e = c.validate().unwrap_err().to_string();
    assert!(e.starts_with("cameras[0].topic: \"cam/image_raw\" is not a fully qualified"), "{e}");
    c.cameras = vec![];
    assert!(c.validate().unwrap_err().to_string().starts_with("cameras: at least one"));
    let e = err("colour = true");
    assert!(e.contains("unknown field `colour`"), "{e}");
    let robot: RobotId = "r".parse().unwrap();
    let e = Ros2Source::open(&robot, &parse(BASE), None).unwrap_err().to_string();
    assert!(e.starts_with("fps: a ros2 stream needs"), "{e}");
}

const CAM_KEY: &str = "0/cam/image_raw/sensor_msgs::msg::dds_::Image_/RIHS01_x";
const JOINT_KEY: &str = "0/joint_states/sensor_msgs::msg::dds_::JointState_/TypeHashNotSupported";

/// The ROS side: a Zenoh peer listening on `port`, for [`source`] to connect to.
fn ros_peer(port: u16) -> zenoh::Session {
    zenoh_session::loopback(Some(port), &[]).to_zenoh().map(|c| zenoh::open(c).wait().unwrap()).unwrap()
}

/// Waits (until `deadline`) for the source's subscriptions to reach the ROS side.
fn wait_subscribed(ros: &zenoh::Session, deadline: Instant) {
    let probe = ros.declare_publisher(CAM_KEY).wait().unwrap();
    while !probe.matching_status().wait().unwrap().matching() {
        assert!(Instant::now() < deadline, "the source never subscribed");
        std::thread::sleep(Duration::from_millis(20));
    }
}

/// Joint states every 20 ms, numbered from `n` and stamped `stamp(now)`, until stopped.
struct Joints {
    stop: std::sync::Arc<std::sync::atomic::AtomicBool>,
    thread: std::thread::JoinHandle<()>,
}

impl Joints {
    fn publish(ros: zenoh::Session, mut n: u64, stamp: fn(u64) -> u64) -> Self {
        let stop = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
        let thread = {
            let stop = stop.clone();
            std::thread::spawn(move || {
                while !stop.load(std::sync::atomic::Ordering::Relaxed) {
                    ros.put(JOINT_KEY, joints(stamp(wmwatch_runtime::unix_time_ns()), n)).wait().unwrap();
                    n += 1;
                    std::thread::sleep(Duration::from_millis(20));
                }
            })
        };
        Self { stop, thread }
    }

    fn stop(self) {
        self.stop.store(true, std::sync::atomic::Ordering::Relaxed);
        self.thread.join().unwrap();
    }
}

/// A peer of the ROS side on a loopback port of its own, and a source connected to it.
fn source(port: u16, extra: &str) -> Ros2Source {
    let mut c = parse(&format!("{BASE}\n{extra}"));
    c.zenoh = zenoh_session::loopback(None, &[port]);
    Ros2Source::open(&"arm".parse().unwrap(), &c, Some(20.0)).unwrap()
}

fn image(stamp_ns: u64, value: u8) -> Vec<u8> {
    encode_cdr(&Image {
        header: Header { stamp: Time::from_ns(stamp_ns), frame_id: String::new() },
        width: 4,
        height: 2,
        encoding: "mono8".into(),
        is_bigendian: 0,
        step: 4,
        data: vec![value; 8],
    })
}

fn joints(stamp_ns: u64, n: u64) -> Vec<u8> {
    encode_cdr(&JointState {
        header: Header { stamp: Time::from_ns(stamp_ns), frame_id: String::new() },
        name: vec!["a".into(), "b".into()],
        position: vec![n as f64, -(n as f64)],
        ..Default::default()
    })
}

type Filled = Result<(FrameMeta, u8, Vec<f32>), (&'static str, String)>;

fn fill_once(src: &mut Ros2Source) -> Filled {
    let shape = src.shape();
    let mut buf = vec![MaybeUninit::<u8>::uninit(); shape.payload_len()];
    let mut w = FrameWriter::new(shape, &mut buf);
    match src.fill(&mut w) {
        Ok(Some(meta)) => {
            // SAFETY: fill wrote every byte of the payload (FrameSource's contract).
            let bytes: Vec<u8> = buf.iter().map(|b| unsafe { b.assume_init() }).collect();
            let px = bytes[0];
            assert!(bytes[..shape.view_len()].iter().all(|&b| b == px), "a uniform image stays uniform");
            let so = shape.state_offset();
            let state = bytes[so..so + 8].chunks(4).map(|c| f32::from_le_bytes(c.try_into().unwrap())).collect();
            Ok((meta, px, state))
        }
        Ok(None) => panic!("a live source does not end"),
        Err(SourceError::BadInput { reason, source }) => Err((reason, source.to_string())),
        Err(SourceError::Fatal { source }) => panic!("{source}"),
    }
}

/// Camera at 20 Hz (image value = message number), joints at 50 Hz, stamped now: frames
/// take the last message of each topic at their step; a truncated payload is one drop naming
/// the key; a camera that goes quiet gives gap drops naming it and a new episode after; a
/// publisher that stops gives gaps, not stale frames.
#[test]
fn live_topics_become_aligned_frames_with_gaps_and_drops_counted() {
    let port = wmwatch_test_support::free_port();
    let ros = ros_peer(port);
    let mut src = source(port, "episode_gap_s = 0.2\nmax_gap_ms = 60");
    let deadline = Instant::now() + Duration::from_secs(20);
    wait_subscribed(&ros, deadline);
    let t0 = wmwatch_runtime::unix_time_ns() / MS * MS;
    let publisher = std::thread::spawn(move || {
        // 0..1.4 s: joints every 20 ms; camera every 50 ms but silent in [0.6, 1.0) s.
        for ms in (0..1400u64).step_by(10) {
            let t = t0 + ms * MS;
            if let Some(wait) =
                Duration::from_nanos(t).checked_sub(Duration::from_nanos(wmwatch_runtime::unix_time_ns()))
            {
                std::thread::sleep(wait);
            }
            if ms % 20 == 0 {
                ros.put(JOINT_KEY, joints(t, ms / 20)).wait().unwrap();
            }
            if ms % 50 == 0 && !(600..1000).contains(&ms) {
                ros.put(CAM_KEY, image(t, (ms / 50) as u8)).wait().unwrap();
            }
            if ms == 200 {
                ros.put(CAM_KEY, image(t, 99)[..30].to_vec()).wait().unwrap();
            }
        }
        ros
    });
    let mut out = Vec::new();
    while wmwatch_runtime::unix_time_ns() < t0 + 1_800 * MS {
        out.push(fill_once(&mut src));
    }
    let _ros = publisher.join().unwrap();

    let frames: Vec<&(FrameMeta, u8, Vec<f32>)> = out.iter().filter_map(|r| r.as_ref().ok()).collect();
    let drops: Vec<&(&str, String)> = out.iter().filter_map(|r| r.as_ref().err()).collect();
    assert!(frames.len() >= 15, "{} frames: {drops:?}", frames.len());
    for (meta, px, state) in &frames {
        let t = meta.capture_time_ns - t0;
        // Last: the camera message at or before t (every 50 ms but none in [0.6, 1.0) s),
        // the joints likewise (every 20 ms).
        let mut cam = (t / (50 * MS) * 50).min(1350);
        while (600..1000).contains(&cam) {
            cam -= 50;
        }
        assert_eq!(*px as u64, cam / 50, "step at {} ms took camera message {px}", t / MS);
        let n = (t / (20 * MS)).min(69) as f32;
        assert_eq!(state, &vec![-n, n], "b, a in the spec's order, at {} ms", t / MS);
    }
    let malformed: Vec<&&(&str, String)> = drops.iter().filter(|d| d.0 == "malformed_cdr").collect();
    assert_eq!(malformed.len(), 1, "{drops:?}");
    assert!(
        malformed[0].1.starts_with(&format!("key {CAM_KEY}: topic /cam/image_raw, message ")),
        "{}",
        malformed[0].1
    );
    // The camera is quiet from 0.6 s (last message 0.55 s): steps from 0.65 s on are more
    // than 60 ms from it until it is back at 1.0 s.
    let gaps: Vec<&&(&str, String)> = drops.iter().filter(|d| d.0 == "gap").collect();
    assert!(gaps.len() >= 5, "{drops:?}");
    assert!(
        gaps[0].1.contains("/cam/image_raw has no message within the max gap")
            && gaps[0].1.contains("(keys 0/cam/image_raw/*/*)"),
        "{}",
        gaps[0].1
    );
    let episodes: Vec<&str> = frames.iter().map(|f| f.0.episode.as_str()).collect();
    let first = episodes[0];
    let after = frames.iter().find(|f| f.0.episode.as_str() != first).expect("a new episode after the camera gap");
    assert_eq!(after.0.step, 0);
    assert!(after.0.capture_time_ns >= t0 + 1_000 * MS, "{}", (after.0.capture_time_ns - t0) / MS);
    // Nothing is published after 1.4 s: the last steps are gaps, no frame is later than the
    // last messages allow.
    assert!(frames.iter().all(|f| f.0.capture_time_ns <= t0 + 1_380 * MS + 60 * MS));
    assert!(matches!(out.last(), Some(Err(("gap", _)))), "{:?}", out.last());
}

#[test]
fn before_the_first_messages_it_says_which_topics_are_silent() {
    let port = wmwatch_test_support::free_port();
    let _ros = ros_peer(port);
    let mut src = source(port, "layout = \"bridge\"\nnamespace = \"/bot\"");
    let (reason, text) = fill_once(&mut src).unwrap_err();
    assert_eq!(reason, "ros_waiting");
    assert!(text.contains("/cam/image_raw (bot/cam/image_raw), /joint_states (bot/joint_states)"), "{text}");
}

/// Joints every 20 ms, the camera silent: the wait is still reported (once a second) and the
/// call returns, so the stream loop counts it and sees a shutdown. Before the fix the joint
/// messages kept the call waiting for ever.
#[test]
fn a_fast_topic_does_not_hide_a_silent_one() {
    let port = wmwatch_test_support::free_port();
    let ros = ros_peer(port);
    let mut src = source(port, "");
    let publisher = Joints::publish(ros, 0, |t| t);
    let (tx, rx) = std::sync::mpsc::channel();
    let filler = std::thread::spawn(move || {
        for _ in 0..2 {
            tx.send(fill_once(&mut src)).unwrap();
        }
    });
    for _ in 0..2 {
        let got = rx.recv_timeout(Duration::from_secs(20)).expect("fill never returned while the camera was silent");
        let (reason, text) = got.unwrap_err();
        assert_eq!(reason, "ros_waiting", "{text}");
        assert!(text.contains("/cam/image_raw") && !text.contains("/joint_states ("), "{text}");
    }
    publisher.stop();
    filler.join().unwrap();
}

/// After a clock jump every topic must speak again: the wait names the topics that have not
/// since the jump (here the camera), not none because each spoke once before it.
#[test]
fn after_a_clock_jump_the_wait_names_the_topics_not_heard_since() {
    let port = wmwatch_test_support::free_port();
    let ros = ros_peer(port);
    let mut src = source(port, "");
    let deadline = Instant::now() + Duration::from_secs(20);
    wait_subscribed(&ros, deadline);
    // Both topics, stamped now, until a frame comes out.
    let mut n = 0;
    let frame = loop {
        let t = wmwatch_runtime::unix_time_ns();
        ros.put(CAM_KEY, image(t, 1)).wait().unwrap();
        ros.put(JOINT_KEY, joints(t, n)).wait().unwrap();
        n += 1;
        std::thread::sleep(Duration::from_millis(20));
        // Each fill returns once a step is decided (or a gap or wait is counted).
        if let Ok(f) = fill_once(&mut src) {
            break f;
        }
        assert!(Instant::now() < deadline, "no frame from both topics");
    };
    assert_eq!(frame.1, 1);
    // The robot's clock jumps back a minute; from then on only the joints speak.
    let jumped = |t: u64| t - 60_000 * MS;
    let publisher = Joints::publish(ros, n, jumped);
    let mut reasons = Vec::new();
    let waiting = loop {
        match fill_once(&mut src) {
            Err(("ros_waiting", text)) => break text,
            Err((reason, _)) => reasons.push(reason),
            Ok(_) => {}
        }
        assert!(Instant::now() < deadline + Duration::from_secs(20), "never waiting: {reasons:?}");
    };
    publisher.stop();
    assert!(reasons.contains(&"time_jump"), "{reasons:?}");
    assert!(waiting.contains("/cam/image_raw (") && !waiting.contains("/joint_states ("), "{waiting}");
}
