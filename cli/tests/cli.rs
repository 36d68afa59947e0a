//! The `wmwatch` binary: help, bad configs exit with a one-line message and a non-zero code.

#![allow(clippy::unwrap_used)] // a test: a failed unwrap is a failed test

use std::process::Command;

fn wmwatch() -> Command {
    Command::new(env!("CARGO_BIN_EXE_wmwatch"))
}

#[test]
fn help_lists_the_subcommands() {
    let out = wmwatch().arg("--help").output().unwrap();
    assert!(out.status.success());
    let text = String::from_utf8_lossy(&out.stdout);
    for cmd in ["run", "ingest", "frames"] {
        assert!(text.contains(cmd), "{text}");
    }
}

#[test]
fn bad_config_is_one_line_naming_file_and_field() {
    // Removed when the test ends.
    let scratch_dir = tempfile::Builder::new().prefix("wmwatch-cli-").tempdir().unwrap();
    let dir = scratch_dir.path().to_path_buf();
    let path = dir.join("bad.toml");
    std::fs::write(&path, "[[streams]]\nrobot = \"r\"\nfsp = 3\n").unwrap();
    let out = wmwatch().args(["ingest", "--config"]).arg(&path).output().unwrap();
    assert_eq!(out.status.code(), Some(2));
    let err = String::from_utf8_lossy(&out.stderr);
    let line = err.lines().find(|l| l.starts_with("wmwatch ingest:")).unwrap_or_else(|| panic!("{err}"));
    assert!(line.contains("bad.toml:3:1") && line.contains("unknown field `fsp`"), "{err}");

    let out = wmwatch().args(["ingest", "--source", "pattern", "--views", "9"]).output().unwrap();
    assert_eq!(out.status.code(), Some(2));
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("views = 9 is out of range 1..=8"), "{err}");
}

/// A fresh scratch folder, removed when the returned guard drops.
fn tmp(tag: &str) -> tempfile::TempDir {
    tempfile::Builder::new().prefix(&format!("wmwatch-cli-{tag}-")).tempdir().unwrap()
}

fn files(dir: &std::path::Path) -> Vec<(String, Vec<u8>)> {
    let mut out = vec![];
    for sub in ["", "episodes"] {
        for e in std::fs::read_dir(dir.join(sub)).unwrap() {
            let p = e.unwrap().path();
            if p.is_file() {
                out.push((p.strip_prefix(dir).unwrap().display().to_string(), std::fs::read(&p).unwrap()));
            }
        }
    }
    out.sort();
    out
}

#[test]
fn sim_record_twice_gives_byte_identical_data_sets() {
    let (scratch_a, scratch_b) = (tmp("rec-a"), tmp("rec-b"));
    let (a, b) = (scratch_a.path().join("ds"), scratch_b.path().join("ds"));
    for dir in [&a, &b] {
        let out = wmwatch()
            .args(["sim", "record", "--nominal", "3", "--fault", "friction-zero:1@10", "--fault", "camera-freeze:1"])
            .args(["--steps", "40", "--size", "64", "--seed", "5", "--out"])
            .arg(dir)
            .output()
            .unwrap();
        assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
        let text = String::from_utf8_lossy(&out.stdout);
        assert!(text.contains("recorded 5 episodes of 40 steps"), "{text}");
    }
    let (fa, fb) = (files(&a), files(&b));
    assert_eq!(fa.len(), 6, "manifest + 5 episodes: {:?}", fa.iter().map(|f| &f.0).collect::<Vec<_>>());
    for (x, y) in fa.iter().zip(&fb) {
        assert_eq!(x.0, y.0);
        assert!(x.1 == y.1, "{} differs between the two runs", x.0);
    }
    // And the data set reads back: info names every mode.
    let out = wmwatch().args(["dataset", "info"]).arg(&a).output().unwrap();
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(text.contains("friction-zero") && text.contains("camera-freeze") && text.contains("nominal"), "{text}");
    // A second record into the same folder is refused.
    let out = wmwatch().args(["sim", "record", "--nominal", "1", "--out"]).arg(&a).output().unwrap();
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("already holds a data set"));
}

#[test]
fn a_failed_file_operation_names_the_path() {
    // Removed when the test ends.
    let scratch_dir = tempfile::Builder::new().prefix("wmwatch-cli-io-").tempdir().unwrap();
    let blocker = scratch_dir.path().join("a-file");
    std::fs::write(&blocker, b"not a folder").unwrap();
    let out = wmwatch().args(["sim", "record", "--nominal", "1", "--out"]).arg(&blocker).output().unwrap();
    assert_eq!(out.status.code(), Some(1));
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains(&blocker.join("episodes").display().to_string()), "{err}");
}
