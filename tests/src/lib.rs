//! Helpers for the end-to-end tests: finding the built binaries, unique names, scraping
//! metrics; ports, readiness, bounded waits and child guards are `wmwatch-test-support`'s (the
//! one test-support crate), re-exported here.

use std::path::PathBuf;
use std::time::Duration;

pub use wmwatch_test_support::{ChildGuard, ReadyWatch, free_port, free_ports, ready_service, wait_for};

/// Path of a workspace binary built by the same `cargo test` run (`cargo test --workspace`
/// builds every service binary before running tests).
pub fn bin(name: &str) -> PathBuf {
    let exe = std::env::current_exe().expect("current_exe");
    let dir = exe.parent().and_then(|d| d.parent()).expect("target/<profile>/deps/..");
    let path = dir.join(name);
    assert!(
        path.exists(),
        "{} is not built: run `cargo test --workspace` (or `cargo build -p wmwatch`) first",
        path.display()
    );
    path
}

/// Runs `wmwatch ARGS` (the binary of this `cargo test` run) to its end.
pub fn wmwatch(args: &[&str]) -> std::process::Output {
    std::process::Command::new(bin("wmwatch")).args(args).output().expect("run wmwatch")
}

/// The stdout and stderr of a `wmwatch ARGS` that must have succeeded; a failure panics with
/// both.
pub fn succeeded(args: &[&str], out: &std::process::Output) -> (String, String) {
    let (stdout, stderr) =
        (String::from_utf8_lossy(&out.stdout).into_owned(), String::from_utf8_lossy(&out.stderr).into_owned());
    assert!(out.status.success(), "wmwatch {args:?} failed:\n{stdout}\n{stderr}");
    (stdout, stderr)
}

/// Runs `wmwatch ARGS`, which must succeed; its stdout.
pub fn wm(args: &[&str]) -> String {
    succeeded(args, &wmwatch(args)).0
}

/// A fleet id no other test or run uses.
pub fn unique_fleet(tag: &str) -> wmwatch_proto::FleetId {
    wmwatch_proto::FleetId::new(format!(
        "e2e{}-{tag}-{}",
        std::process::id(),
        wmwatch_runtime::monotonic_ns() % 1_000_000
    ))
    .expect("valid")
}

/// `GET /metrics` from a loopback endpoint, as text (None if it is not up).
pub fn scrape(port: u16) -> Option<String> {
    use std::io::{Read, Write};
    let mut s = std::net::TcpStream::connect(("127.0.0.1", port)).ok()?;
    s.set_read_timeout(Some(Duration::from_secs(5))).ok()?;
    s.write_all(b"GET /metrics HTTP/1.1\r\nHost: x\r\nConnection: close\r\n\r\n").ok()?;
    let mut out = String::new();
    s.read_to_string(&mut out).ok()?;
    out.starts_with("HTTP/1.1 200").then_some(out)
}
