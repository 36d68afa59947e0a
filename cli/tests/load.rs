//! `wmwatch load` end to end, at its smallest: one robot through all four stages, a report
//! whose figures are the pipeline's (every frame scored, no gap, a latency, each process's CPU
//! and memory), in the three files it promises.

#![allow(clippy::unwrap_used)] // a test: a failed unwrap is a failed test

use std::process::Command;

#[test]
fn one_robot_through_every_stage_gives_a_full_report() {
    let dir = tempfile::tempdir().unwrap();
    let port = std::net::TcpListener::bind("127.0.0.1:0").unwrap().local_addr().unwrap().port();
    let out = Command::new(env!("CARGO_BIN_EXE_wmwatch"))
        .args(["load", "--robots", "1", "--seconds", "4", "--warmup", "3", "--episode-steps", "20"])
        .args(["--metrics-port", &port.to_string(), "--out"])
        .arg(dir.path())
        .current_dir(concat!(env!("CARGO_MANIFEST_DIR"), "/.."))
        .output()
        .unwrap();
    let text = String::from_utf8_lossy(&out.stdout).into_owned() + &String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "{text}");
    for f in ["report.json", "report.md", "latency.png"] {
        assert!(dir.path().join(f).is_file(), "no {f}:\n{text}");
    }
    let report: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.path().join("report.json")).unwrap()).unwrap();
    let level = &report[0];
    assert_eq!(level["robots"], 1);
    // 10 fps for 4 s: about 40 scores, every one of them (a sample in flight at either edge of
    // the window aside).
    let rate = level["scores_per_s"].as_f64().unwrap();
    assert!((8.0..=11.0).contains(&rate), "{rate} scores/s:\n{text}");
    assert_eq!(level["gaps"], 0, "{text}");
    let p50 = level["capture_to_score_ms"][0].as_f64().unwrap();
    assert!(p50 > 0.0 && p50 < 5_000.0, "capture->score p50 {p50} ms");
    // A threshold of 0 and episodes of 20 steps (2 s): an alarm in the 4 s window.
    assert!(level["alarms"].as_u64().unwrap() >= 1, "{text}");
    let cpu = level["cpu_percent"].as_array().unwrap();
    let rss = level["rss_mib"].as_array().unwrap();
    assert_eq!((cpu.len(), rss.len()), (4, 4), "{level}");
    assert!(rss.iter().all(|r| r[1].as_f64().unwrap() > 1.0), "{level}");
}
