//! `wmwatch run` as a supervisor: a stage killed with SIGKILL is started again (with back-off)
//! and the frames flow through it again; a SIGKILLed `wmwatch run` takes its stages with it.

#![allow(clippy::unwrap_used)] // a test: a failed unwrap is a failed test

use std::io::{BufRead, BufReader};
use std::process::{Command, Stdio};
use std::sync::mpsc;
use std::time::{Duration, Instant};

use rustix::process::{Pid, Signal, kill_process};

/// `wmwatch run` on one simulated robot, ingest and tokenizer only, its stdout lines on a
/// channel.
fn run(seconds: u32) -> (std::process::Child, mpsc::Receiver<String>) {
    // Four metrics ports from a free one.
    let port = std::net::TcpListener::bind("127.0.0.1:0").unwrap().local_addr().unwrap().port();
    let mut child = Command::new(env!("CARGO_BIN_EXE_wmwatch"))
        .args(["run", "--robots", "1", "--no-detection", "--seconds", &seconds.to_string()])
        .args(["--metrics-port", &port.to_string()])
        .stdin(Stdio::null())
        .stdout(Stdio::piped())
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    let out = child.stdout.take().unwrap();
    let (tx, rx) = mpsc::channel();
    std::thread::spawn(move || {
        for line in BufReader::new(out).lines().map_while(Result::ok) {
            if tx.send(line).is_err() {
                break;
            }
        }
    });
    (child, rx)
}

/// Lines until one contains `needle` (which is returned), within `within`.
fn until(rx: &mpsc::Receiver<String>, needle: &str, within: Duration, seen: &mut Vec<String>) -> String {
    let deadline = Instant::now() + within;
    loop {
        let left = deadline.saturating_duration_since(Instant::now());
        let line =
            rx.recv_timeout(left).unwrap_or_else(|_| panic!("no line with {needle:?}; saw:\n{}", seen.join("\n")));
        seen.push(line.clone());
        if line.contains(needle) {
            return line;
        }
    }
}

/// The pid after `<name> pid ` in the start line.
fn pid_of(start: &str, name: &str) -> Pid {
    let rest = start.split(&format!("{name} pid ")).nth(1).unwrap();
    let n: i32 = rest.split(|c: char| !c.is_ascii_digit()).next().unwrap().parse().unwrap();
    Pid::from_raw(n).unwrap()
}

/// Whether the process runs: it has a /proc entry that is not a zombie (an orphan's zombie
/// lingers where the init of a container does not reap).
fn alive(pid: Pid) -> bool {
    let Ok(stat) = std::fs::read_to_string(format!("/proc/{}/stat", pid.as_raw_nonzero())) else { return false };
    // `pid (comm) state ...`: the state follows the last ')'.
    stat.rsplit_once(')').and_then(|(_, rest)| rest.split_whitespace().next()).is_some_and(|state| state != "Z")
}

#[test]
fn a_killed_stage_is_restarted_and_the_latents_flow_again() {
    let (mut child, rx) = run(14);
    let mut seen = Vec::new();
    let start = until(&rx, "tokenizer pid", Duration::from_secs(60), &mut seen);
    let tokenizer = pid_of(&start, "tokenizer");
    // Latents flow, then the tokenizer is killed.
    until(&rx, "latents   1", Duration::from_secs(30), &mut seen);
    kill_process(tokenizer, Signal::KILL).unwrap();
    until(&rx, "tokenizer exited (signal: 9", Duration::from_secs(5), &mut seen);
    let restarted = until(&rx, "tokenizer restarted (restart 1), pid", Duration::from_secs(5), &mut seen);
    assert!(!restarted.ends_with(&format!("pid {}", tokenizer.as_raw_nonzero())), "{restarted}");
    // The new tokenizer's latents arrive (a per-second line with a nonzero latent rate).
    let flowing =
        |l: &String| l.split("latents").nth(1).and_then(|r| r.split_whitespace().next()).is_some_and(|n| n != "0/s");
    let deadline = Instant::now() + Duration::from_secs(10);
    loop {
        let line = rx
            .recv_timeout(deadline.saturating_duration_since(Instant::now()))
            .unwrap_or_else(|_| panic!("no latents after the restart; saw:\n{}", seen.join("\n")));
        seen.push(line.clone());
        if line.contains("pusht-0") && flowing(&line) {
            break;
        }
    }
    until(&rx, "restarts: ingest 0, tokenizer 1", Duration::from_secs(30), &mut seen);
    assert!(child.wait().unwrap().success(), "{}", seen.join("\n"));
}

#[test]
fn the_stages_die_with_a_killed_supervisor() {
    let (mut child, rx) = run(60);
    let mut seen = Vec::new();
    let start = until(&rx, "tokenizer pid", Duration::from_secs(60), &mut seen);
    let stages = [pid_of(&start, "ingest"), pid_of(&start, "tokenizer")];
    assert!(stages.iter().all(|&p| alive(p)));
    child.kill().unwrap(); // SIGKILL: no handler of its own runs
    child.wait().unwrap();
    let deadline = Instant::now() + Duration::from_secs(10);
    while stages.iter().any(|&p| alive(p)) {
        assert!(Instant::now() < deadline, "a stage outlived its SIGKILLed supervisor: {stages:?}");
        std::thread::sleep(Duration::from_millis(50));
    }
}
