//! `wmwatch`'s exit codes (README, "Exit codes"), with the services started as subcommands
//! (their own `wmwatch-<service>` binaries are tested in their crates): `--help` exits 0, a bad
//! command line or service config file exits 2 with one line, a failed command exits 1.

#![allow(clippy::unwrap_used)] // a test: a failed unwrap is a failed test

use std::path::PathBuf;
use std::process::{Command, Output};

const SERVICES: [&str; 4] = ["ingest", "tokenizer", "scorer", "alerter"];

fn wmwatch(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_wmwatch")).args(args).env_remove("WMWATCH_CONFIG").output().expect("run wmwatch")
}

#[test]
fn help_exits_0() {
    for args in [vec!["--help"], vec!["--version"]].into_iter().chain(SERVICES.map(|s| vec![s, "--help"])) {
        let out = wmwatch(&args);
        assert_eq!(out.status.code(), Some(0), "wmwatch {args:?}: {}", String::from_utf8_lossy(&out.stderr));
    }
    for service in SERVICES {
        let stdout = String::from_utf8_lossy(&wmwatch(&[service, "--help"]).stdout).into_owned();
        assert!(stdout.contains(&format!("Usage: wmwatch {service}")), "{stdout}");
    }
}

#[test]
fn a_bad_service_config_file_exits_2_with_one_line() {
    let path = PathBuf::from(env!("CARGO_TARGET_TMPDIR")).join("exit-codes-wmwatch.toml");
    std::fs::write(&path, "no_such_key = 1\n").unwrap();
    for service in SERVICES {
        let out = wmwatch(&[service, "--config", path.to_str().unwrap()]);
        let stderr = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(2), "wmwatch {service}: {stderr}");
        assert_eq!(stderr.lines().count(), 1, "wmwatch {service}: {stderr}");
        assert!(stderr.starts_with(&format!("wmwatch {service}: ")) && stderr.contains("no_such_key"), "{stderr}");
    }
}

#[test]
fn a_bad_command_line_exits_2() {
    for args in [vec!["--no-such-flag"], vec!["no-such-command"], vec!["ingest", "--no-such-flag"]] {
        let out = wmwatch(&args);
        assert_eq!(out.status.code(), Some(2), "wmwatch {args:?}: {}", String::from_utf8_lossy(&out.stderr));
    }
}

#[test]
fn a_failed_offline_command_exits_1() {
    let missing = PathBuf::from(env!("CARGO_TARGET_TMPDIR")).join("exit-codes-no-such-data-set");
    let out = wmwatch(&["dataset", "info", missing.to_str().unwrap()]);
    assert_eq!(out.status.code(), Some(1), "{}", String::from_utf8_lossy(&out.stderr));
}
