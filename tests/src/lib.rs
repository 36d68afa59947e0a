//! Helpers for the end-to-end tests: finding the built binaries, unique names, bounded waits.

use std::path::PathBuf;
use std::time::{Duration, Instant};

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

/// Starts a service process (`cmd`, whose stdin is closed and stderr taken here) and waits
/// up to `timeout` for its ready line, `<stage> running` (logged once its shared-memory and
/// Zenoh endpoints are open); its log still goes to this test's stderr.
pub fn ready_service(mut cmd: std::process::Command, stage: &str, timeout: Duration) -> ChildGuard {
    use std::io::BufRead;
    use std::process::Stdio;
    let mut child = cmd.stdin(Stdio::null()).stderr(Stdio::piped()).spawn().expect("spawn a service");
    let stderr = child.stderr.take().expect("piped");
    let marker = format!("{stage} running");
    let (tx, rx) = std::sync::mpsc::channel::<()>();
    std::thread::spawn(move || {
        for line in std::io::BufReader::new(stderr).lines().map_while(Result::ok) {
            eprintln!("{line}");
            if line.contains(&marker) {
                let _ = tx.send(());
            }
        }
    });
    let guard = ChildGuard(child);
    rx.recv_timeout(timeout).unwrap_or_else(|_| panic!("{stage} never logged its ready line"));
    guard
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

/// Polls `f` until it returns `Some`, or panics after `timeout` naming `what`.
pub fn wait_for<T>(what: &str, timeout: Duration, mut f: impl FnMut() -> Option<T>) -> T {
    let deadline = Instant::now() + timeout;
    loop {
        if let Some(v) = f() {
            return v;
        }
        assert!(Instant::now() < deadline, "timed out after {timeout:?} waiting for {what}");
        std::thread::sleep(Duration::from_millis(20));
    }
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

/// Kills a child process on drop, so a failing test leaves nothing running.
#[derive(Debug)]
pub struct ChildGuard(pub std::process::Child);

impl Drop for ChildGuard {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}
