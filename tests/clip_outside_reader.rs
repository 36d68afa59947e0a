//! A clip written by `wmwatch_clip::write` reads in an outside tool: Python's `mcap` package
//! (`tests/fixtures/read_clip.py`, which knows the clip only from docs/clips.md) finds every
//! topic under its Foxglove schema name, decodes every message, and gives back what was
//! written: the metadata, each view's images (by SHA-256 of the rgb bytes, computed here by a
//! hash of the test's own), the state, the scores, the rules' statistics, the alarms. Clips
//! with one thing wrong (an image a row short, a timestamp off by 1 ns, a frame without its
//! state, a camera under another schema) make the reader fail, naming the topic.

#![allow(clippy::unwrap_used)] // a test: a failed unwrap is a failed test

use std::collections::HashMap;
use std::fs::File;
use std::io::BufWriter;
use std::path::{Path, PathBuf};
use std::process::{Command, Output};

use serde_json::{Value, json};
use wmwatch_clip::{Clip, ClipFrame, ClipMeta, ClipScore, FORMAT_VERSION, Filtered};
use wmwatch_proto::messages::{Alarm, AlarmKind};

fn root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("..")
}

fn read_clip(path: &Path) -> Output {
    let py = root().join(".local/venv/bin/python");
    assert!(py.exists(), "{} is missing: run scripts/setup (scripts/test does)", py.display());
    Command::new(py).arg(root().join("tests/fixtures/read_clip.py")).arg(path).output().unwrap()
}

/// SHA-256 (FIPS 180-4), short and slow: the test's own, to check the reader's hashes.
fn sha256(data: &[u8]) -> String {
    const K: [u32; 64] = [
        0x428a2f98, 0x71374491, 0xb5c0fbcf, 0xe9b5dba5, 0x3956c25b, 0x59f111f1, 0x923f82a4, 0xab1c5ed5, 0xd807aa98,
        0x12835b01, 0x243185be, 0x550c7dc3, 0x72be5d74, 0x80deb1fe, 0x9bdc06a7, 0xc19bf174, 0xe49b69c1, 0xefbe4786,
        0x0fc19dc6, 0x240ca1cc, 0x2de92c6f, 0x4a7484aa, 0x5cb0a9dc, 0x76f988da, 0x983e5152, 0xa831c66d, 0xb00327c8,
        0xbf597fc7, 0xc6e00bf3, 0xd5a79147, 0x06ca6351, 0x14292967, 0x27b70a85, 0x2e1b2138, 0x4d2c6dfc, 0x53380d13,
        0x650a7354, 0x766a0abb, 0x81c2c92e, 0x92722c85, 0xa2bfe8a1, 0xa81a664b, 0xc24b8b70, 0xc76c51a3, 0xd192e819,
        0xd6990624, 0xf40e3585, 0x106aa070, 0x19a4c116, 0x1e376c08, 0x2748774c, 0x34b0bcb5, 0x391c0cb3, 0x4ed8aa4a,
        0x5b9cca4f, 0x682e6ff3, 0x748f82ee, 0x78a5636f, 0x84c87814, 0x8cc70208, 0x90befffa, 0xa4506ceb, 0xbef9a3f7,
        0xc67178f2,
    ];
    let mut h: [u32; 8] =
        [0x6a09e667, 0xbb67ae85, 0x3c6ef372, 0xa54ff53a, 0x510e527f, 0x9b05688c, 0x1f83d9ab, 0x5be0cd19];
    let mut msg = data.to_vec();
    msg.push(0x80);
    while msg.len() % 64 != 56 {
        msg.push(0);
    }
    msg.extend_from_slice(&(data.len() as u64 * 8).to_be_bytes());
    for block in msg.chunks(64) {
        let mut w = [0u32; 64];
        for (i, word) in block.chunks(4).enumerate() {
            w[i] = u32::from_be_bytes(word.try_into().unwrap());
        }
        for i in 16..64 {
            let s0 = w[i - 15].rotate_right(7) ^ w[i - 15].rotate_right(18) ^ (w[i - 15] >> 3);
            let s1 = w[i - 2].rotate_right(17) ^ w[i - 2].rotate_right(19) ^ (w[i - 2] >> 10);
            w[i] = w[i - 16].wrapping_add(s0).wrapping_add(w[i - 7]).wrapping_add(s1);
        }
        let [mut a, mut b, mut c, mut d, mut e, mut f, mut g, mut hh] = h;
        for i in 0..64 {
            let s1 = e.rotate_right(6) ^ e.rotate_right(11) ^ e.rotate_right(25);
            let ch = (e & f) ^ (!e & g);
            let t1 = hh.wrapping_add(s1).wrapping_add(ch).wrapping_add(K[i]).wrapping_add(w[i]);
            let s0 = a.rotate_right(2) ^ a.rotate_right(13) ^ a.rotate_right(22);
            let maj = (a & b) ^ (a & c) ^ (b & c);
            let t2 = s0.wrapping_add(maj);
            (hh, g, f, e, d, c, b, a) = (g, f, e, d.wrapping_add(t1), c, b, a, t1.wrapping_add(t2));
        }
        for (x, y) in h.iter_mut().zip([a, b, c, d, e, f, g, hh]) {
            *x = x.wrapping_add(y);
        }
    }
    h.iter().map(|x| format!("{x:08x}")).collect()
}

#[test]
fn the_tests_sha256_gives_the_standards_digests() {
    // FIPS 180-4's examples, and the empty message.
    assert_eq!(sha256(b"abc"), "ba7816bf8f01cfea414140de5dae2223b00361a396177a9cb410ff61f20015ad");
    assert_eq!(
        sha256(b"abcdbcdecdefdefgefghfghighijhijkijkljklmklmnlmnomnopnopq"),
        "248d6a61d20638b8e5c026930c3e6039a33ce45964ff2167f6ecedd419db06c1"
    );
    assert_eq!(sha256(b""), "e3b0c44298fc1c149afbf4c8996fb92427ae41e4649b934ca495991b7852b855");
}

const T0: u64 = 1_700_000_000_000_000_000;
const DT: u64 = 100_000_000;
const W: u32 = 6;
const H: u32 = 4;

fn alarm(seq: u64, kind: AlarmKind, at: u64) -> Alarm {
    Alarm {
        seq,
        kind,
        robot: "pusht-3".parse().unwrap(),
        episode: "ep-4".parse().unwrap(),
        score: "wm_uncertainty".into(),
        filtered: 0.71,
        threshold: 0.7,
        alpha: 0.05,
        step: 50 + at,
        capture_time_ns: T0 + at * DT,
        time_ns: T0 + at * DT + 3_000_000,
        journaled: true,
    }
}

/// 12 frames of two views, two scores and two rules per frame, the alarm at the 5th frame and
/// its clear at the 11th; the second rule's statistic only on every other frame.
fn clip() -> Clip {
    let frames: Vec<ClipFrame> = (0..12u64)
        .map(|i| ClipFrame {
            step: 50 + i,
            capture_time_ns: T0 + i * DT,
            images: (0..2u64)
                .map(|v| (0..W * H * 3).map(|p| (u64::from(p) * 11 + i * 3 + v * 101) as u8).collect())
                .collect(),
            state: vec![0.1 * i as f32, -2.5, 1e-3],
            action: vec![1.0 / 3.0, i as f32],
        })
        .collect();
    let scores = frames
        .iter()
        .map(|f| {
            let x = (f.step - 50) as f64;
            let mut filtered = vec![Filtered { rule: "wm_uncertainty".into(), value: 0.1 * x + 0.31, threshold: 0.7 }];
            if f.step % 2 == 0 {
                filtered.push(Filtered { rule: "ensemble".into(), value: -0.25 * x, threshold: 1.0 / 7.0 });
            }
            ClipScore {
                step: f.step,
                capture_time_ns: f.capture_time_ns,
                scores: vec![("wm_uncertainty".into(), 0.3 * x), ("wm_pred_error".into(), std::f64::consts::PI * x)],
                filtered,
            }
        })
        .collect();
    Clip {
        meta: ClipMeta {
            format_version: FORMAT_VERSION,
            fleet: "demo".into(),
            robot: "pusht-3".into(),
            episode: "ep-4".into(),
            alarm_seq: 21,
            rule: "wm_uncertainty".into(),
            alarm_step: 54,
            alarm_capture_ns: T0 + 4 * DT,
            filtered: 0.71,
            threshold: 0.7,
            pre_s: 0.4,
            post_s: 0.7,
            cameras: vec!["top".into(), "wrist".into()],
            width: W,
            height: H,
            state_dim: 3,
            action_dim: 2,
            frames: 12,
            scores: 12,
            complete: false,
            model: 0x0123_4567_89ab_cdef,
        },
        frames,
        scores,
        alarms: vec![alarm(21, AlarmKind::Raised, 4), alarm(22, AlarmKind::Cleared, 10)],
    }
}

#[test]
fn the_python_mcap_package_reads_back_what_was_written() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("21.mcap");
    let c = clip();
    wmwatch_clip::write(&path, &c).unwrap();
    let out = read_clip(&path);
    assert!(out.status.success(), "read_clip.py failed: {}", String::from_utf8_lossy(&out.stderr));
    let got: Value = serde_json::from_slice(&out.stdout).unwrap();

    assert_eq!(got["meta"], serde_json::to_value(&c.meta).unwrap());
    for (v, cam) in c.meta.cameras.iter().enumerate() {
        let want: Vec<Value> =
            c.frames.iter().map(|f| json!([f.capture_time_ns, sha256(&f.images[v]), W, H])).collect();
        assert_eq!(got["cameras"][cam], Value::Array(want), "{cam}");
    }
    // f32 state and action written as JSON numbers: compared as the f32 they were.
    let vectors = |key: &str, of: fn(&ClipFrame) -> &Vec<f32>| {
        let rows = got[key].as_array().unwrap();
        assert_eq!(rows.len(), c.frames.len(), "{key}");
        for (row, f) in rows.iter().zip(&c.frames) {
            assert_eq!((row[0].as_u64(), row[1].as_u64()), (Some(f.step), Some(f.capture_time_ns)), "{key}");
            let values: Vec<f32> = row[2].as_array().unwrap().iter().map(|x| x.as_f64().unwrap() as f32).collect();
            assert_eq!(&values, of(f), "{key} at step {}", f.step);
        }
    };
    vectors("proprio", |f| &f.state);
    vectors("action", |f| &f.action);
    for name in ["wm_uncertainty", "wm_pred_error"] {
        let want: Vec<Value> = c
            .scores
            .iter()
            .map(|s| {
                let v = s.scores.iter().find(|(n, _)| n == name).unwrap().1;
                json!([s.step, s.capture_time_ns, v])
            })
            .collect();
        assert_eq!(got["scores"][name], Value::Array(want), "{name}");
    }
    for rule in ["wm_uncertainty", "ensemble"] {
        let want: Vec<Value> = c
            .scores
            .iter()
            .filter_map(|s| s.filtered.iter().find(|f| f.rule == rule).map(|f| json!([s.step, f.value, f.threshold])))
            .collect();
        assert_eq!(got["filtered"][rule], Value::Array(want), "{rule}");
    }
    assert_eq!(got["filtered"]["ensemble"].as_array().unwrap().len(), 6);
    let alarms: Vec<Value> = c.alarms.iter().map(|a| serde_json::to_value(a).unwrap()).collect();
    assert_eq!(got["alarms"], Value::Array(alarms));
    let logs = got["logs"].as_array().unwrap();
    assert_eq!(logs.len(), 2);
    // Raised is a warning (4), cleared an info line (2), as foxglove.Log numbers them.
    assert_eq!((logs[0][0].as_u64(), logs[0][1].as_u64()), (Some(T0 + 4 * DT), Some(4)));
    assert_eq!(logs[1][1].as_u64(), Some(2));
    assert!(logs[0][2].as_str().unwrap().starts_with("alarm 21 raised on pusht-3"), "{}", logs[0][2]);
}

/// Copies the clip at `src` to `dst` through the `mcap` crate: metadata as it is, each message's
/// JSON through `edit` (dropped when it returns false), `schema_of` renaming schemas by topic.
fn tamper(
    src: &Path,
    dst: &Path,
    edit: impl Fn(&str, u64, &mut Value) -> bool,
    schema_of: impl Fn(&str, &str) -> String,
) {
    let bytes = std::fs::read(src).unwrap();
    let summary = mcap::Summary::read(&bytes).unwrap().unwrap();
    let mut w =
        mcap::WriteOptions::new().profile("wmwatch-clip").create(BufWriter::new(File::create(dst).unwrap())).unwrap();
    for index in &summary.metadata_indexes {
        w.write_metadata(&mcap::read::metadata(&bytes, index).unwrap()).unwrap();
    }
    let mut channels: HashMap<u16, u16> = HashMap::new();
    for m in mcap::MessageStream::new(&bytes).unwrap() {
        let m = m.unwrap();
        let ch = m.channel.clone();
        let id = *channels.entry(ch.id).or_insert_with(|| {
            let s = ch.schema.as_ref().unwrap();
            let schema = w.add_schema(&schema_of(&ch.topic, &s.name), &s.encoding, &s.data).unwrap();
            w.add_channel(schema, &ch.topic, &ch.message_encoding, &ch.metadata).unwrap()
        });
        let mut msg: Value = serde_json::from_slice(&m.data).unwrap();
        if edit(&ch.topic, m.log_time, &mut msg) {
            let header = mcap::records::MessageHeader {
                channel_id: id,
                sequence: m.sequence,
                log_time: m.log_time,
                publish_time: m.publish_time,
            };
            w.write_to_known_channel(&header, msg.to_string().as_bytes()).unwrap();
        }
    }
    w.finish().unwrap();
}

/// A message's change, and a schema's new name, for [`tamper`].
type Edit = Box<dyn Fn(&str, u64, &mut Value) -> bool>;
type Rename = Box<dyn Fn(&str, &str) -> String>;

#[test]
fn the_reader_fails_on_what_it_can_check_itself() {
    let dir = tempfile::tempdir().unwrap();
    let good = dir.path().join("21.mcap");
    wmwatch_clip::write(&good, &clip()).unwrap();
    let same = |_: &str, name: &str| name.to_string();
    let at = T0 + 6 * DT;
    // An untouched copy reads: what fails below fails for the one thing changed.
    let copy = dir.path().join("copy.mcap");
    tamper(&good, &copy, |_, _, _| true, same);
    assert!(read_clip(&copy).status.success(), "{}", String::from_utf8_lossy(&read_clip(&copy).stderr));

    let cases: Vec<(&str, Edit, Rename, &str)> = vec![
        (
            "short",
            // A 6x4 image of 69 bytes, not 72: 23 groups of "AAAA" are 69 zero bytes.
            Box::new(move |topic, t, msg| {
                if topic == "/camera/wrist" && t == at {
                    msg["data"] = Value::String("AAAA".repeat(23));
                }
                true
            }),
            Box::new(same),
            "/camera/wrist at 1700000000600000000: 69 bytes of rgb8, not 6x4x3",
        ),
        (
            "late",
            Box::new(move |topic, t, msg| {
                if topic == "/proprio" && t == at {
                    msg["timestamp"]["nsec"] = json!(600_000_001);
                }
                true
            }),
            Box::new(same),
            "/proprio at 1700000000600000000: timestamp",
        ),
        (
            "stateless",
            Box::new(move |topic, t, _| !((topic == "/proprio" || topic == "/action") && t == at)),
            Box::new(same),
            "/camera/top at 1700000000600000000: no /proprio message at that log time",
        ),
        (
            "compressed",
            Box::new(|_, _, _| true),
            Box::new(
                |topic, name| if topic == "/camera/top" { "foxglove.CompressedImage".into() } else { name.into() },
            ),
            "/camera/top: schema 'foxglove.CompressedImage', the format says 'foxglove.RawImage'",
        ),
    ];
    for (name, edit, schema_of, want) in cases {
        let path = dir.path().join(format!("{name}.mcap"));
        tamper(&good, &path, edit, schema_of);
        let out = read_clip(&path);
        let err = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(1), "{name}: {err}");
        assert!(err.starts_with(&format!("read_clip.py: {}: ", path.display())) && err.contains(want), "{name}: {err}");
        assert!(out.stdout.is_empty(), "{name}: printed a result");
    }
}
