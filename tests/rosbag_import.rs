//! rosbag2 bags written by Python `rosbags` (no ROS installation; `tests/fixtures/write_rosbag.py`)
//! with two cameras at 15 and 10 Hz (bgr8 with padded rows, PNG), a 50 Hz JointState and a
//! 20 Hz JointTrajectory are imported with `wmwatch dataset import-rosbag`, and the episodes
//! are checked against what the fixture wrote, resampled by an independent, brute-force
//! reading of the clock rule of docs/rosbag.md: step times, the asked joints in the asked
//! order at the nearest stamp, the decoded and resized pixels, gap steps. The data set is then
//! split, encoded, trained, scored and evaluated like a simulator data set. Bad bags (unknown
//! image encoding, missing topic, unknown action type, missing joint, too many malformed
//! messages) fail with one line naming the bag, topic and message.

#![allow(clippy::unwrap_used)] // a test: a failed unwrap is a failed test

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::Command;

use serde::Deserialize;
use wmwatch_dataset::{Dataset, EpisodeReader, Label, Split};
use wmwatch_eval::{SCORES_FILE, ScoreFile};
use wmwatch_tests::{wm, wmwatch};

const CAM_A: &str = "/cam_a/image_raw";
const CAM_B: &str = "/cam_b/image_raw/compressed";
const JOINTS: &str = "/joint_states";
const TRAJ: &str = "/arm_controller/joint_trajectory";
const FPS: f64 = 10.0;
const MAX_GAP_NS: u64 = 250_000_000;

fn root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("..")
}

fn s(p: &Path) -> String {
    p.display().to_string()
}

fn write_bags(dir: &Path) {
    let py = root().join(".local/venv/bin/python");
    assert!(py.exists(), "{} is missing: run scripts/setup (scripts/test does)", py.display());
    let out = Command::new(py).arg(root().join("tests/fixtures/write_rosbag.py")).arg(dir).output().unwrap();
    assert!(out.status.success(), "write_rosbag.py failed: {}", String::from_utf8_lossy(&out.stderr));
}

/// What the fixture wrote: per topic, every well-formed message's header stamp and content.
#[derive(Debug, Deserialize)]
struct Truth {
    topics: BTreeMap<String, Vec<(u64, serde_json::Value)>>,
    bad: Vec<(String, u64)>,
}

/// One expected step: its time and the chosen message of each topic.
#[derive(Debug)]
struct Expected<'a> {
    time_ns: u64,
    chosen: [&'a serde_json::Value; 4],
}

/// The clock rule of docs/rosbag.md, read naively: t0 = the latest first stamp, steps
/// t0 + round(k * 1e9 / fps) up to the earliest last stamp, each topic's nearest message (ties
/// to the earlier), a step with any message farther than the max gap skipped.
fn expected_steps(truth: &Truth) -> (Vec<Expected<'_>>, usize) {
    let topics: Vec<&Vec<(u64, serde_json::Value)>> = [CAM_A, CAM_B, JOINTS, TRAJ].map(|t| &truth.topics[t]).into();
    let t0 = topics.iter().map(|m| m[0].0).max().unwrap();
    let end = topics.iter().map(|m| m.last().unwrap().0).min().unwrap();
    let (mut steps, mut gaps) = (Vec::new(), 0);
    for k in 0u64.. {
        let t = t0 + (k as f64 * 1e9 / FPS).round() as u64;
        if t > end {
            break;
        }
        let mut chosen = Vec::new();
        let mut gap = false;
        for msgs in &topics {
            let best = msgs.iter().min_by_key(|(stamp, _)| (stamp.abs_diff(t), *stamp)).unwrap();
            gap |= best.0.abs_diff(t) > MAX_GAP_NS;
            chosen.push(&best.1);
        }
        if gap {
            gaps += 1;
        } else {
            steps.push(Expected { time_ns: t, chosen: chosen.try_into().unwrap() });
        }
    }
    (steps, gaps)
}

fn f32s(v: &[&serde_json::Value]) -> Vec<f32> {
    v.iter().map(|x| x.as_f64().unwrap() as f32).collect()
}

fn rgb(v: &serde_json::Value) -> [u8; 3] {
    let a = v.as_array().unwrap();
    [0, 1, 2].map(|i| a[i].as_u64().unwrap() as u8)
}

fn import_args<'a>(out: &'a str, extra: &[&'a str]) -> Vec<&'a str> {
    let mut v = vec![
        "dataset",
        "import-rosbag",
        "--out",
        out,
        "--camera",
        "/cam_a/image_raw=a",
        "--camera",
        "/cam_b/image_raw/compressed=b",
        "--state",
        // Asked in another order than the message's (elbow, wrist, shoulder, gripper).
        "/joint_states:position[shoulder,elbow,wrist],velocity[shoulder]",
        "--action",
        "/arm_controller/joint_trajectory:positions",
        "--fps",
        "10",
        "--size",
        "32x32",
    ];
    v.extend_from_slice(extra);
    v
}

#[test]
fn rosbag2_bags_import_and_evaluate_like_a_simulator_data_set() {
    // Removed when the test ends, passed or failed.
    let scratch = tempfile::Builder::new().prefix("wmwatch-rosbag-").tempdir().unwrap();
    let dir = scratch.path().to_path_buf();
    let bags = dir.join("bags");
    write_bags(&bags);
    let (data, cache, model, out, report) =
        (dir.join("data"), dir.join("cache"), dir.join("model"), dir.join("out"), dir.join("report"));

    let names: Vec<String> =
        (0..10).map(|i| format!("nominal-{i}")).chain((0..3).map(|i| format!("failure-{i}"))).collect();
    let bag_paths: Vec<String> = names.iter().map(|n| s(&bags.join(n))).collect();
    let data_s = s(&data);
    let labels = s(&bags.join("labels.csv"));
    let mut args = import_args(&data_s, &["--labels", &labels]);
    args.extend(bag_paths.iter().map(String::as_str));
    let stdout = wm(&args);
    eprintln!("{stdout}");
    // The summary: the cut-short message is a counted skip naming topic and index, the silent
    // camera a counted gap naming the topic and the time range.
    let last = stdout.lines().find(|l| l.starts_with("imported ")).unwrap();
    assert!(last.starts_with("imported 13 of 13 bags") && last.ends_with(", 6 steps skipped in gaps"), "{last}");
    let block = |bag: &str| -> String {
        let mut lines = stdout.lines().skip_while(|l| !l.starts_with(&format!("{bag}: ")));
        let first = lines.next().unwrap();
        std::iter::once(first).chain(lines.take_while(|l| l.starts_with(' '))).collect::<Vec<_>>().join("\n")
    };
    let n2 = block("nominal-2");
    assert!(n2.contains("1 skipped (malformed_cdr 1)"), "{n2}");
    assert!(n2.contains("topic /cam_a/image_raw, message 7: malformed CDR for sensor_msgs/msg/Image"), "{n2}");
    let n3 = block("nominal-3");
    assert!(n3.contains("34 steps") && n3.contains("6 steps skipped in gaps"), "{n3}");
    assert!(
        n3.contains("gap: /cam_b/image_raw/compressed has no message within the max gap at 1.700..2.200 s after t0"),
        "{n3}"
    );

    let ds = Dataset::open(&data).unwrap();
    assert_eq!(ds.manifest.episodes.len(), 13);
    for name in &names {
        let truth: Truth =
            serde_json::from_str(&std::fs::read_to_string(bags.join("truth").join(format!("{name}.json"))).unwrap())
                .unwrap();
        let (want, gaps) = expected_steps(&truth);
        let entry = ds.manifest.episodes.iter().find(|e| &e.id == name).unwrap();
        let ep = EpisodeReader::open(&ds.path_of(entry)).unwrap();
        let meta = ep.meta();
        assert_eq!(meta.cameras.iter().map(|c| c.as_str()).collect::<Vec<_>>(), ["a", "b"]);
        assert_eq!((meta.image_width, meta.image_height, meta.state_dim, meta.action_dim), (32, 32, 4, 3));
        assert_eq!(meta.fps, FPS);
        if name.starts_with("failure") {
            assert_eq!((meta.label, meta.fault_onset_step, meta.success), (Label::Failure, Some(15), Some(false)));
            let mode = if name == "failure-2" { "joint-freeze" } else { "camera-recolor" };
            assert_eq!(meta.fault_mode, mode);
        } else {
            assert_eq!((meta.label, meta.fault_mode.as_str(), meta.success), (Label::Nominal, "none", Some(true)));
        }
        // 4 s bags: t0 = 0.03 s (cam_b's first stamp), the last step at most 3.93 s (cam_b's
        // last, the earliest last stamp): floor(3.9 * 10) + 1 = 40 steps, minus the gap steps of nominal-3's silent
        // cam_b (1.5 to 2.5 s: steps at 1.73 .. 2.23 s are more than 0.25 s from a message).
        assert_eq!((want.len(), gaps), if name == "nominal-3" { (34, 6) } else { (40, 0) }, "{name}");
        let (steps, errors) = ep.read_all();
        assert!(errors.is_empty(), "{name}: {errors:?}");
        assert_eq!(steps.len(), want.len(), "{name}");
        assert_eq!(entry.steps, want.len() as u64);
        for (got, want) in steps.iter().zip(&want) {
            let at = format!("{name} step {} at {}", got.index, got.time_ns);
            assert_eq!(got.time_ns, want.time_ns, "{at}");
            let [a, b, joints, traj] = want.chosen;
            let (pos, vel) = (&joints["position"], &joints["velocity"]);
            let state = f32s(&[&pos["shoulder"], &pos["elbow"], &pos["wrist"], &vel["shoulder"]]);
            for (g, w) in got.state.iter().zip(&state) {
                assert!((g - w).abs() <= 1e-6 * w.abs().max(1.0), "{at}: state {:?}, want {state:?}", got.state);
            }
            let action = f32s(&traj.as_array().unwrap().iter().collect::<Vec<_>>());
            for (g, w) in got.action.iter().zip(&action) {
                assert!((g - w).abs() <= 1e-6 * w.abs().max(1.0), "{at}: action {:?}, want {action:?}", got.action);
            }
            // cam_a's left half (input x < 24 of 48) is one colour: output pixel (4, 16) of the
            // 32x32 image averages only that colour, so it is exact, and in RGB order although
            // the topic is bgr8.
            let px = |img: &[u8], x: usize, y: usize| [0, 1, 2].map(|c| img[(y * 32 + x) * 3 + c]);
            assert_eq!(px(&got.images[0], 4, 16), rgb(a), "{at}: cam_a");
            // The bar (white, 6 of 48 columns) is somewhere in the right half of every frame.
            let row: Vec<[u8; 3]> = (16..32).map(|x| px(&got.images[0], x, 10)).collect();
            assert!(row.iter().any(|p| p[0] > 120) && row.contains(&[40, 40, 40]), "{at}: {row:?}");
            // cam_b is one colour: every pixel of the decoded, enlarged PNG.
            assert_eq!(got.images[1], rgb(b).repeat(32 * 32), "{at}: cam_b");
        }
        assert_eq!(truth.bad.len(), usize::from(name == "nominal-2"));
    }

    // Then like a simulator data set.
    wm(&["dataset", "split", &data_s, "--weights", "2:1:3:4"]);
    wm(&["encode", &data_s, "--out", &s(&cache), "--threads", "1"]);
    wm(&[
        "train",
        &data_s,
        "--cache",
        &s(&cache),
        "--out",
        &s(&model),
        "--epochs",
        "2",
        "--samples-per-epoch",
        "64",
        "--val-samples",
        "16",
        "--batch",
        "16",
        "--d-model",
        "32",
        "--members",
        "1",
        "--nominal-windows",
        "256",
    ]);
    wm(&["score", &data_s, "--model", &s(&model), "--cache", &s(&cache), "--out", &s(&out), "--splits", "evaluation"]);
    let scored = ScoreFile::load(&out.join(SCORES_FILE)).unwrap();
    assert_eq!(scored.episodes.len(), 7, "4 nominal + 3 failures in evaluation");
    wm(&[
        "eval",
        &data_s,
        "--model",
        &s(&model),
        "--cache",
        &s(&cache),
        "--out",
        &s(&report),
        "--alpha",
        "0.3",
        "--folds",
        "4",
    ]);
    let r: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(report.join("report.json")).unwrap()).unwrap();
    assert_eq!(r["n_nominal"], 7);
    assert_eq!(r["n_failure"], serde_json::json!({"camera-recolor": 2, "joint-freeze": 1}));
    assert!(r["methods"].as_array().unwrap().iter().any(|m| m["score"] == "wm_uncertainty"));
    // Every held-out episode is scored at every step.
    let ds = Dataset::open(&data).unwrap();
    let evaluated = ScoreFile::load(&report.join(SCORES_FILE)).unwrap();
    let held_out: Vec<_> = ds
        .manifest
        .episodes
        .iter()
        .filter(|e| matches!(e.split, Some(Split::Calibration | Split::Evaluation)))
        .collect();
    assert_eq!(evaluated.episodes.len(), held_out.len());
    for e in held_out {
        let got = evaluated.episodes.iter().find(|x| x.id == e.id).unwrap_or_else(|| panic!("{} not scored", e.id));
        assert_eq!(got.scores["wm_uncertainty"].len() as u64, e.steps, "{}", e.id);
    }
}

#[test]
fn bad_bags_fail_with_one_line_naming_bag_topic_and_message() {
    let scratch = tempfile::Builder::new().prefix("wmwatch-rosbag-bad-").tempdir().unwrap();
    let dir = scratch.path().to_path_buf();
    let bags = dir.join("bags");
    write_bags(&bags);
    let out = s(&dir.join("data"));
    let fails = |extra: &[&str], bag: &str| -> String {
        let mut args = import_args(&out, &[]);
        // --state and --action are given once: an extra one replaces the default.
        for flag in extra.iter().filter(|f| ["--state", "--action"].contains(f)) {
            let at = args.iter().position(|a| a == flag).unwrap();
            args.drain(at..at + 2);
        }
        args.extend_from_slice(extra);
        let path = s(&bags.join(bag));
        args.push(&path);
        let o = wmwatch(&args);
        assert!(!o.status.success(), "{args:?} succeeded");
        let err = String::from_utf8_lossy(&o.stderr).into_owned();
        assert!(err.contains(&format!("bags/{bag}:")), "{err}");
        err
    };
    let e = fails(&[], "bad-encoding");
    assert!(e.contains("topic /cam_a/image_raw, message 0: unknown image encoding \"yuv422\""), "{e}");
    let e = fails(&["--camera", "/cam_c/image_raw"], "nominal-0");
    assert!(
        e.contains(
            "topic /cam_c/image_raw is not in the bag; it has /arm_controller/joint_trajectory, /cam_a/image_raw, \
             /cam_b/image_raw/compressed, /joint_states, /rosout_like"
        ),
        "{e}"
    );
    let e = fails(&["--action", "/rosout_like"], "nominal-0");
    assert!(e.contains("topic /rosout_like: message type \"std_msgs/msg/String\" is not one wmwatch reads"), "{e}");
    let e = fails(&["--state", "/joint_states:position[shoulder,hand]"], "nominal-0");
    assert!(e.contains("topic /joint_states: 200 of 200 messages unusable"), "{e}");
    assert!(e.contains("topic /joint_states, message 0: joint \"hand\" is not in the message"), "{e}");
    let e = fails(&["--max-bad-fraction", "0.01"], "nominal-2");
    assert!(e.contains("topic /cam_a/image_raw: 1 of 60 messages unusable (more than 1%)"), "{e}");
    assert!(e.contains("message 7: malformed CDR"), "{e}");
    // Nothing half-written is left, and the failed bags are not in a manifest.
    let episodes = dir.join("data/episodes");
    assert_eq!(
        std::fs::read_dir(&episodes).unwrap().count(),
        0,
        "{:?}",
        std::fs::read_dir(&episodes).unwrap().collect::<Vec<_>>()
    );
}

/// The MCAP record offsets of a file: (offset, opcode), from after the magic to the footer.
fn records(bytes: &[u8]) -> Vec<(usize, u8)> {
    let mut at = 8;
    let mut out = Vec::new();
    while at + 9 <= bytes.len() {
        let len = u64::from_le_bytes(bytes[at + 1..at + 9].try_into().unwrap()) as usize;
        out.push((at, bytes[at]));
        at += 9 + len;
    }
    out
}

/// What a killed recorder and a damaged disk leave, in one command with a good bag: the bag cut
/// short imports its whole steps and says so, the corrupt one is refused in one line with
/// nothing left behind, the good one imports, and the new data set's manifest holds the two.
#[test]
fn a_cut_bag_imports_a_corrupt_one_is_refused_and_the_next_bag_imports() {
    let scratch = tempfile::Builder::new().prefix("wmwatch-rosbag-damaged-").tempdir().unwrap();
    let dir = scratch.path().to_path_buf();
    let bags = dir.join("bags");
    write_bags(&bags);
    // A bag is a folder with its metadata.yaml and one MCAP file; the damaged ones are files.
    let mcap = std::fs::read_dir(bags.join("nominal-0"))
        .unwrap()
        .map(|e| e.unwrap().path())
        .find(|p| p.extension().is_some_and(|x| x == "mcap"))
        .unwrap();
    // Rewritten by Python `mcap` in 16 KiB chunks, as a recorder writes a long bag: a cut at half
    // its size then leaves whole chunks before it.
    let chunked = bags.join("chunked.mcap");
    let rewrite = "import sys\nfrom mcap.reader import make_reader\nfrom mcap.writer import Writer\n\
        r = make_reader(open(sys.argv[1], 'rb'))\nw = Writer(open(sys.argv[2], 'wb'), chunk_size=16384)\n\
        w.start(profile='ros2')\nschemas, channels = {}, {}\n\
        for schema, channel, m in r.iter_messages():\n\
        \x20   if schema.id not in schemas:\n\
        \x20       schemas[schema.id] = w.register_schema(schema.name, schema.encoding, schema.data)\n\
        \x20   if channel.id not in channels:\n\
        \x20       channels[channel.id] = w.register_channel(channel.topic, channel.message_encoding, schemas[schema.id])\n\
        \x20   w.add_message(channels[channel.id], m.log_time, m.data, m.publish_time)\nw.finish()\n";
    let py = root().join(".local/venv/bin/python");
    let o = Command::new(py).args(["-c", rewrite]).arg(&mcap).arg(&chunked).output().unwrap();
    assert!(o.status.success(), "rewriting in chunks: {}", String::from_utf8_lossy(&o.stderr));
    let whole = std::fs::read(&chunked).unwrap();
    let chunks: Vec<usize> = records(&whole).into_iter().filter(|(_, op)| *op == 0x06).map(|(at, _)| at).collect();
    assert!(chunks.len() >= 2, "the fixture bag is chunked: {} chunks", chunks.len());
    std::fs::write(bags.join("cut.mcap"), &whole[..whole.len() / 2]).unwrap();
    let mut corrupt = whole.clone();
    corrupt[chunks[1]..chunks[1] + 16].fill(0xff);
    std::fs::write(bags.join("corrupt.mcap"), &corrupt).unwrap();

    let out = s(&dir.join("data"));
    let mut args = import_args(&out, &[]);
    let paths = ["cut.mcap", "corrupt.mcap", "nominal-1"].map(|b| s(&bags.join(b)));
    args.extend(paths.iter().map(String::as_str));
    let o = wmwatch(&args);
    let (stdout, stderr) = (String::from_utf8_lossy(&o.stdout), String::from_utf8_lossy(&o.stderr));
    assert!(!o.status.success(), "a failed bag fails the command:\n{stdout}\n{stderr}");
    assert_ne!(o.status.code(), Some(101), "a panic:\n{stderr}");
    assert!(stdout.contains("cut short"), "{stdout}");
    let refused: Vec<&str> = stderr.lines().filter(|l| l.contains("bags/corrupt.mcap")).collect();
    assert!(!refused.is_empty() && refused[0].contains("corrupt MCAP at byte"), "{stderr}");
    assert!(stdout.contains("imported 2 of 3 bags"), "{stdout}");
    let ds = Dataset::open(&dir.join("data")).unwrap();
    assert_eq!(ds.manifest.episodes.len(), 2, "{:?}", ds.manifest.episodes);
    let cut_steps = ds.manifest.episodes.iter().find(|e| e.file.contains("cut")).map(|e| e.steps).unwrap();
    let full_steps = ds.manifest.episodes.iter().find(|e| e.file.contains("nominal-1")).map(|e| e.steps).unwrap();
    assert!(cut_steps > 0 && cut_steps < full_steps, "cut {cut_steps} steps, whole {full_steps}");
    let left: Vec<_> = std::fs::read_dir(dir.join("data/episodes"))
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .filter(|n| n.ends_with(".tmp"))
        .collect();
    assert!(left.is_empty(), "left behind: {left:?}");
}
