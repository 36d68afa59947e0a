//! `wmwatch-alerter`'s exit codes (README, "Exit codes"; `wmwatch alerter` is tested with the
//! `wmwatch` binary): `--help` exits 0, a bad command line or config file exits 2 with one line.

#![allow(clippy::unwrap_used)] // a test: a failed unwrap is a failed test

use std::path::PathBuf;
use std::process::{Command, Output};

const BIN: &str = env!("CARGO_BIN_EXE_wmwatch-alerter");

fn run(args: &[&str]) -> Output {
    Command::new(BIN).args(args).env_remove("WMWATCH_CONFIG").output().expect("run wmwatch-alerter")
}

#[test]
fn help_exits_0() {
    let out = run(&["--help"]);
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert_eq!(out.status.code(), Some(0), "{stdout}");
    assert!(stdout.contains("Usage: wmwatch-alerter"), "{stdout}");
}

#[test]
fn a_bad_config_file_exits_2_with_one_line() {
    let path = PathBuf::from(env!("CARGO_TARGET_TMPDIR")).join("exit-codes-wmwatch-alerter.toml");
    std::fs::write(&path, "no_such_key = 1\n").unwrap();
    let out = run(&["--config", path.to_str().unwrap()]);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(2), "{stderr}");
    assert_eq!(stderr.lines().count(), 1, "{stderr}");
    assert!(stderr.starts_with("wmwatch-alerter: ") && stderr.contains("no_such_key"), "{stderr}");
}

#[test]
fn an_unknown_flag_exits_2() {
    let out = run(&["--no-such-flag"]);
    assert_eq!(out.status.code(), Some(2), "{}", String::from_utf8_lossy(&out.stderr));
}
