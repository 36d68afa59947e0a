//! `wmwatch load` end to end, at its smallest: one robot through all four stages, a report
//! whose figures are the pipeline's (every frame scored, no gap, a latency, each process's CPU
//! and memory), in the three files it promises; with the shipped detector (the default) and
//! with the paper's synthetic model (`--paper-model`).

#![allow(clippy::unwrap_used)] // a test: a failed unwrap is a failed test

use std::process::Command;

/// One `wmwatch load` at a time: each puts its four stages' metrics on consecutive ports, and two
/// at once could pick overlapping ones.
static ONE_AT_A_TIME: std::sync::Mutex<()> = std::sync::Mutex::new(());

/// `wmwatch load --robots 1 --seconds 4 --warmup 3 ARGS`: its text and report.json.
fn load(dir: &std::path::Path, args: &[&str]) -> (String, serde_json::Value) {
    let _one = ONE_AT_A_TIME.lock().unwrap_or_else(|p| p.into_inner());
    let port = wmwatch_test_support::free_ports(4);
    let out = Command::new(env!("CARGO_BIN_EXE_wmwatch"))
        .args(["load", "--robots", "1", "--seconds", "4", "--warmup", "3"])
        .args(args)
        .args(["--metrics-port", &port.to_string(), "--out"])
        .arg(dir)
        .current_dir(concat!(env!("CARGO_MANIFEST_DIR"), "/.."))
        .output()
        .unwrap();
    let text = String::from_utf8_lossy(&out.stdout).into_owned() + &String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "{text}");
    for f in ["report.json", "report.md", "latency.png"] {
        assert!(dir.join(f).is_file(), "no {f}:\n{text}");
    }
    let report: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.join("report.json")).unwrap()).unwrap();
    (text, report)
}

/// The figures every level must have: 10 fps for 4 s, about 40 scores, every one of them (a
/// sample in flight at either edge of the window aside), a latency, each process's CPU and
/// memory, and at least one alarm in the window.
fn check_level(level: &serde_json::Value, text: &str) {
    assert_eq!(level["robots"], 1);
    let rate = level["scores_per_s"].as_f64().unwrap();
    assert!((8.0..=11.0).contains(&rate), "{rate} scores/s:\n{text}");
    assert_eq!(level["gaps"], 0, "{text}");
    let p50 = level["capture_to_score_ms"][0].as_f64().unwrap();
    assert!(p50 > 0.0 && p50 < 5_000.0, "capture->score p50 {p50} ms");
    assert!(level["alarms"].as_u64().unwrap() >= 1, "{text}");
    let cpu = level["cpu_percent"].as_array().unwrap();
    let rss = level["rss_mib"].as_array().unwrap();
    assert_eq!((cpu.len(), rss.len()), (4, 4), "{level}");
    assert!(rss.iter().all(|r| r[1].as_f64().unwrap() > 1.0), "{level}");
}

#[test]
fn the_shipped_detector_is_what_load_runs_by_default() {
    let dir = tempfile::tempdir().unwrap();
    // A camera blackout 4 s into the stream, inside the measured window (3 s to 7 s): the
    // shipped detector raises its alarm within a step or two.
    let (text, report) = load(dir.path(), &["--fault", "camera-blackout@4"]);
    let setup = &report["setup"];
    assert_eq!(setup["model"], "models/pusht-wm-fast", "{text}");
    assert_eq!(setup["encoder"], "mobilenet-int8", "{text}");
    assert_eq!(setup["source"], "sim", "{text}");
    let root = std::path::Path::new(concat!(env!("CARGO_MANIFEST_DIR"), "/.."));
    let hash = format!("{:016x}", wmwatch_model::model_hash(&root.join("models/pusht-wm-fast")).unwrap());
    assert_eq!(setup["model_hash"], hash.as_str());
    check_level(&report["levels"][0], &text);
    let md = std::fs::read_to_string(dir.path().join("report.md")).unwrap();
    assert!(md.contains(&format!("The model models/pusht-wm-fast ({hash})")), "{md}");
}

#[test]
fn the_paper_model_raises_one_alarm_per_episode() {
    let dir = tempfile::tempdir().unwrap();
    // A threshold of 0 and episodes of 20 steps (2 s): an alarm in the 4 s window.
    let (text, report) = load(dir.path(), &["--paper-model", "--episode-steps", "20"]);
    assert_eq!(report["setup"]["encoder"], "bundled", "{text}");
    assert_eq!(report["setup"]["views"], 2, "{text}");
    check_level(&report["levels"][0], &text);
}
