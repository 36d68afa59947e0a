#![allow(clippy::unwrap_used)] // tests fail loudly

use std::collections::BTreeMap;

use wmwatch_dataset::EpisodeReader;

use super::*;
use crate::msg::{Float64MultiArray, Header, Image, JointState, Time, encode_cdr};

const MS: u64 = 1_000_000;
const T0: u64 = 1_700_000_000_000_000_000;

/// Writes a one-file bag the way rosbag2 does (schema = ROS type, `ros2msg`; channel `cdr`).
fn write_bag(path: &Path, msgs: &[(&str, &str, u64, Vec<u8>)]) {
    let mut w = mcap::Writer::new(std::io::BufWriter::new(std::fs::File::create(path).unwrap())).unwrap();
    let mut channels: BTreeMap<String, u16> = BTreeMap::new();
    for (topic, ty, _, _) in msgs {
        if !channels.contains_key(*topic) {
            let schema = w.add_schema(ty, "ros2msg", b"").unwrap();
            channels.insert(topic.to_string(), w.add_channel(schema, topic, "cdr", &BTreeMap::new()).unwrap());
        }
    }
    for (seq, (topic, _, t, data)) in msgs.iter().enumerate() {
        let header = mcap::records::MessageHeader {
            channel_id: channels[*topic],
            sequence: seq as u32,
            log_time: *t,
            publish_time: *t,
        };
        w.write_to_known_channel(&header, data).unwrap();
    }
    w.finish().unwrap();
}

fn header(t: u64) -> Header {
    Header { stamp: Time::from_ns(t), frame_id: String::new() }
}

fn image(t: u64, encoding: &str, px: u8) -> Vec<u8> {
    encode_cdr(&Image {
        header: header(t),
        width: 4,
        height: 4,
        encoding: encoding.into(),
        step: 12,
        data: vec![px; 48],
        ..Default::default()
    })
}

fn joints(t: u64, v: f64) -> Vec<u8> {
    encode_cdr(&JointState {
        header: header(t),
        name: vec!["b".into(), "a".into()],
        position: vec![v, -v],
        ..Default::default()
    })
}

fn action(v: f64) -> Vec<u8> {
    encode_cdr(&Float64MultiArray { data: vec![v, 2.0 * v], ..Default::default() })
}

/// 2 s: camera at 10 Hz, joints and action at 50 Hz (log time = stamp + 1 ms); the camera is
/// silent in `silent` (ms), and message `bad` (camera index) is cut short.
fn bag(dir: &Path, silent: std::ops::Range<u64>, bad: Option<usize>, encoding: &str) -> Bag {
    let mut msgs = Vec::new();
    let mut cam = 0;
    for ms in (0..2000).step_by(20) {
        let t = T0 + ms * MS;
        if ms % 100 == 0 && !silent.contains(&ms) {
            let mut data = image(t, encoding, (ms / 10) as u8);
            if bad == Some(cam) {
                data.truncate(data.len() - 10);
            }
            msgs.push(("/cam", "sensor_msgs/msg/Image", t + MS, data));
            cam += 1;
        }
        msgs.push(("/joint_states", "sensor_msgs/msg/JointState", t + MS, joints(t, ms as f64)));
        msgs.push(("/cmd", "std_msgs/msg/Float64MultiArray", t + MS, action(ms as f64)));
        msgs.push(("/tf", "tf2_msgs/msg/TFMessage", t + MS, vec![0, 1, 0, 0]));
    }
    let path = dir.join("run-1.mcap");
    write_bag(&path, &msgs);
    Bag::open(&path).unwrap()
}

fn opts() -> ImportOptions {
    ImportOptions {
        cameras: vec!["/cam=top".parse().unwrap()],
        state: "/joint_states:position[a,b]".parse().unwrap(),
        action: "/cmd".parse().unwrap(),
        fps: 10.0,
        size: ImageSize { width: 2, height: 2 },
        policy: AlignPolicy::Nearest,
        max_gap: Duration::from_millis(150),
        stamp: StampSource::Header,
        max_bad_fraction: 0.1,
    }
}

fn label() -> EpisodeLabel {
    EpisodeLabel { label: Label::Nominal, fault_mode: "none".into(), fault_onset_step: None, success: Some(true) }
}

fn import(bag: &Bag, opts: &ImportOptions, dir: &Path) -> Result<ImportReport, ImportError> {
    import_bag(bag, opts, ("run-1".parse().unwrap(), None), &label(), &dir.join("run-1.mcap.out.mcap"), &mut |_| {})
}

#[test]
fn a_bag_becomes_an_episode() {
    let dir = tempfile::tempdir().unwrap();
    let b = bag(dir.path(), 0..0, None, "rgb8");
    let r = import(&b, &opts(), dir.path()).unwrap();
    // The action has no header, so it is placed at its log time, 1 ms after the stamps: t0 =
    // T0 + 1 ms. The last camera message at 1.9 s ends the clock: steps at 0.001 .. 1.801 s, 19.
    assert_eq!((r.steps, r.gap_steps, r.t0_ns), (19, 0, T0 + MS));
    assert_eq!(r.topics[0].messages, 20);
    assert_eq!(r.topics[1].used, 100);
    assert_eq!(r.other_messages, 100);
    let ep = EpisodeReader::open(&r.file).unwrap();
    assert_eq!((ep.meta().state_dim, ep.meta().action_dim), (2, 2));
    let steps: Vec<_> = ep.steps().map(Result::unwrap).collect();
    assert_eq!(steps.len(), 19);
    // Step 3 at 0.301 s: image value 30, joints a = -300, b = 300 (asked a then b), action 300, 600.
    let s = &steps[3];
    assert_eq!(s.time_ns, T0 + 301 * MS);
    assert_eq!(s.state, [-300.0, 300.0]);
    assert_eq!(s.action, [300.0, 600.0]);
    assert_eq!(s.images[0], [30u8; 12]);
}

#[test]
fn a_silent_camera_gives_counted_gap_steps() {
    let dir = tempfile::tempdir().unwrap();
    // Camera silent from 0.5 s to 1.4 s (messages at 0.4 and 1.5 s remain).
    let b = bag(dir.path(), 500..1500, None, "rgb8");
    let r = import(&b, &opts(), dir.path()).unwrap();
    // Nearest camera message more than 150 ms away: t = 0.601 .. 1.301 s -> 8 steps.
    assert_eq!((r.steps, r.gap_steps), (11, 8));
    assert_eq!(r.gaps.len(), 1);
    let g = &r.gaps[0];
    assert_eq!((g.topic.as_str(), g.first_step, g.last_step), ("/cam", 6, 13));
    assert!((g.from_s - 0.6).abs() < 1e-9 && (g.to_s - 1.3).abs() < 1e-9, "{g:?}");
}

#[test]
fn malformed_cdr_is_a_counted_skip_naming_topic_and_index() {
    let dir = tempfile::tempdir().unwrap();
    let b = bag(dir.path(), 0..0, Some(7), "rgb8");
    let r = import(&b, &opts(), dir.path()).unwrap();
    assert_eq!(r.topics[0].skipped.get("malformed_cdr"), Some(&1));
    assert!(r.topics[0].first_errors[0].starts_with("topic /cam, message 7: malformed CDR"), "{:?}", r.topics[0]);
    // Step 7 takes the camera message at 0.6 or 0.8 s instead; none is a gap at 150 ms.
    assert_eq!(r.steps, 19);
    // 1 of 20 is 5%: under a 1% threshold the bag fails, naming topic and the first error.
    let strict = ImportOptions { max_bad_fraction: 0.01, ..opts() };
    let e = import(&b, &strict, dir.path()).unwrap_err().to_string();
    assert!(e.contains("topic /cam: 1 of 20 messages unusable") && e.contains("message 7"), "{e}");
    assert!(!dir.path().join("run-1.mcap.out.mcap.tmp").exists(), "the partial file is removed");
}

#[test]
fn unknown_encoding_missing_topic_and_wrong_types_are_errors() {
    let dir = tempfile::tempdir().unwrap();
    let b = bag(dir.path(), 0..0, None, "yuv422");
    let e = import(&b, &opts(), dir.path()).unwrap_err().to_string();
    assert!(e.contains("topic /cam, message 0: unknown image encoding \"yuv422\""), "{e}");
    let b = bag(dir.path(), 0..0, None, "rgb8");
    let o = ImportOptions { cameras: vec!["/camera/left".parse().unwrap()], ..opts() };
    let e = import(&b, &o, dir.path()).unwrap_err().to_string();
    assert!(e.contains("topic /camera/left is not in the bag; it has /cam, /cmd, /joint_states, /tf"), "{e}");
    let o = ImportOptions { action: "/tf".parse().unwrap(), ..opts() };
    let e = import(&b, &o, dir.path()).unwrap_err().to_string();
    assert!(e.contains("topic /tf: message type \"tf2_msgs/msg/TFMessage\" is not one wmwatch reads"), "{e}");
    let o = ImportOptions { action: "/cam".parse().unwrap(), ..opts() };
    let e = import(&b, &o, dir.path()).unwrap_err().to_string();
    assert!(e.contains("sensor_msgs/msg/Image cannot be used as a numeric vector"), "{e}");
    let o = ImportOptions { state: "/joint_states:position[a,wrist]".parse().unwrap(), ..opts() };
    let e = import(&b, &o, dir.path()).unwrap_err().to_string();
    assert!(e.contains("topic /joint_states: 100 of 100 messages unusable") && e.contains("\"wrist\""), "{e}");
}

#[test]
fn camera_ids_from_topics() {
    let c: CameraSpec = "/camera/front/image_raw".parse().unwrap();
    assert_eq!(c.id.as_str(), "camera_front_image_raw");
    let c: CameraSpec = "/cam=left".parse().unwrap();
    assert_eq!((c.topic.as_str(), c.id.as_str()), ("/cam", "left"));
    assert!("/cam=a/b".parse::<CameraSpec>().is_err());
}
