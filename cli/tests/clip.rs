//! `wmwatch clip show` and `wmwatch clip info` on a clip written by `wmwatch_clip::write`, and
//! on a file that is not a clip.

#![allow(clippy::unwrap_used)] // a test: a failed unwrap is a failed test

use std::path::Path;
use std::process::{Command, Output};

use wmwatch_clip::{Clip, ClipFrame, ClipMeta, ClipScore, FORMAT_VERSION, Filtered};
use wmwatch_proto::messages::{Alarm, AlarmKind};

fn wmwatch(args: &[&str], file: &Path) -> Output {
    Command::new(env!("CARGO_BIN_EXE_wmwatch")).args(args).arg(file).output().unwrap()
}

const T0: u64 = 1_700_000_000_000_000_000;
const DT: u64 = 100_000_000;
const W: u32 = 32;
const H: u32 = 24;

/// 40 frames of two views at 10 fps, the alarm at the 26th (step 125, 2.5 s in).
fn clip() -> Clip {
    let frames: Vec<ClipFrame> = (0..40u64)
        .map(|i| ClipFrame {
            step: 100 + i,
            capture_time_ns: T0 + i * DT,
            images: (0..2u64)
                .map(|v| (0..W * H * 3).map(|p| (u64::from(p) * 3 + i * 5 + v * 90) as u8).collect())
                .collect(),
            state: vec![i as f32, 1.0],
            action: vec![0.5],
        })
        .collect();
    let scores = frames
        .iter()
        .map(|f| {
            let x = (f.step - 100) as f64;
            ClipScore {
                step: f.step,
                capture_time_ns: f.capture_time_ns,
                scores: vec![("wm_uncertainty".into(), 0.02 * x), ("wm_pred_error".into(), 0.5 + 0.01 * x)],
                filtered: vec![Filtered { rule: "wm_uncertainty".into(), value: 0.02 * x, threshold: 0.49 }],
            }
        })
        .collect();
    let alarm = Alarm {
        seq: 3,
        kind: AlarmKind::Raised,
        robot: "pusht-2".parse().unwrap(),
        episode: "ep-9".parse().unwrap(),
        score: "wm_uncertainty".into(),
        filtered: 0.5,
        threshold: 0.49,
        alpha: 0.01,
        step: 125,
        capture_time_ns: T0 + 25 * DT,
        time_ns: T0 + 25 * DT + 4_000_000,
        journaled: true,
    };
    Clip {
        meta: ClipMeta {
            format_version: FORMAT_VERSION,
            fleet: "demo".into(),
            robot: "pusht-2".into(),
            episode: "ep-9".into(),
            alarm_seq: 3,
            rule: "wm_uncertainty".into(),
            alarm_step: 125,
            alarm_capture_ns: T0 + 25 * DT,
            filtered: 0.5,
            threshold: 0.49,
            pre_s: 2.5,
            post_s: 1.4,
            cameras: vec!["top".into(), "wrist".into()],
            width: W,
            height: H,
            state_dim: 2,
            action_dim: 1,
            frames: frames.len() as u64,
            scores: frames.len() as u64,
            complete: true,
            model: 0xabc,
        },
        frames,
        scores,
        alarms: vec![alarm],
    }
}

#[test]
fn show_draws_a_png_next_to_the_clip_and_info_counts_each_topic() {
    let dir = tempfile::tempdir().unwrap();
    let file = dir.path().join("3.mcap");
    wmwatch_clip::write(&file, &clip()).unwrap();

    let out = wmwatch(&["clip", "show"], &file);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let png = dir.path().join("3.png");
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(stdout.contains(&format!("wrote {}", png.display())) && stdout.contains("12 of 40 frames"), "{stdout}");
    let mut reader =
        png::Decoder::new(std::io::BufReader::new(std::fs::File::open(&png).unwrap())).read_info().unwrap();
    let mut px = vec![0; reader.output_buffer_size().unwrap()];
    let info = reader.next_frame(&mut px).unwrap();
    // 12 tiles of two 32x24 views enlarged x3 (to fit 119 px each) wrap into 2 rows of 6.
    assert!(info.width >= 900 && info.height > 2 * 72 + 300, "{}x{}", info.width, info.height);
    assert!(px.chunks(3).any(|p| p == [220, 20, 20]), "the alarm's outline is drawn");

    let other = dir.path().join("sheet.png");
    let out = Command::new(env!("CARGO_BIN_EXE_wmwatch"))
        .args(["clip", "show", "--frames", "3", "--out"])
        .arg(&other)
        .arg(&file)
        .output()
        .unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    assert!(String::from_utf8_lossy(&out.stdout).contains("3 of 40 frames"));
    assert!(std::fs::read(&other).unwrap().starts_with(b"\x89PNG\r\n\x1a\n"));

    let out = wmwatch(&["clip", "info"], &file);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let text = String::from_utf8_lossy(&out.stdout);
    let count = |topic: &str| {
        let line =
            text.lines().find(|l| l.split_whitespace().next() == Some(topic)).unwrap_or_else(|| panic!("{text}"));
        line.split_whitespace().nth(1).unwrap().parse::<u64>().unwrap()
    };
    for (topic, n) in [
        ("/camera/top", 40),
        ("/camera/wrist", 40),
        ("/proprio", 40),
        ("/action", 40),
        ("/score/wm_uncertainty", 40),
        ("/score/wm_pred_error", 40),
        ("/filtered/wm_uncertainty", 40),
        ("/alarm", 1),
        ("/log", 1),
    ] {
        assert_eq!(count(topic), n, "{topic}: {text}");
    }
    assert!(text.contains("2023-11-14 22:13:22.500 UTC") && text.contains("steps 100..139"), "{text}");
}

#[test]
fn a_file_that_is_not_a_clip_is_one_line_naming_it() {
    let dir = tempfile::tempdir().unwrap();
    let file = dir.path().join("notes.mcap");
    std::fs::write(&file, "not an MCAP file\n").unwrap();
    for sub in ["show", "info"] {
        let out = wmwatch(&["clip", sub], &file);
        assert!(!out.status.success(), "clip {sub} succeeded");
        let err = String::from_utf8_lossy(&out.stderr);
        let lines: Vec<&str> = err.lines().filter(|l| l.starts_with("wmwatch:")).collect();
        assert_eq!(lines.len(), 1, "{err}");
        assert!(lines[0].contains(&file.display().to_string()), "{err}");
    }
    assert!(!dir.path().join("notes.png").exists(), "no sheet for a file that is not a clip");
    let out = wmwatch(&["clip", "show"], &dir.path().join("missing.mcap"));
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("missing.mcap"));
}
