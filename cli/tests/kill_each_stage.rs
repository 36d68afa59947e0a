//! SIGKILL of each stage in turn under load: `wmwatch run` with the shipped world model on two
//! robots (one with a fault from 3 s, so that alarms are raised), and ingest, the tokenizer, the
//! scorer and the alerter are killed with SIGKILL one after the other. For each:
//! - `wmwatch run` restarts it (a `restarted` line with a new pid);
//! - the pipeline resumes: the time from the kill to the first score of a frame captured after
//!   the kill, for every robot (ingest, tokenizer, scorer), or to the restarted alerter's first
//!   score of every robot (alerter), is under 2 s (the first restart waits 0.25 s); the figures,
//!   and where the time went (the `restarted` line, the stage's readiness token, the capture of
//!   that first frame), are printed;
//! - no alarm is lost or raised twice: every alarm the technician's client (`wmwatch alarms
//!   --follow --json`) saw live is in the journal directory, as it was seen; the journal's
//!   sequence numbers run 1, 2, 3, ... with none twice; and no robot, episode and score has two
//!   `raised` without a `cleared` between. The restarted ingest replays its episodes from step 0
//!   under the same ids, so the run goes on until the faulty robot's replay is past the step of
//!   its first alarm, where a second `raised` would come.
//!
//! The run has a Zenoh rendezvous of its own (this test's session: every process gets a Zenoh
//! file that connects to it) and an iceoryx2 root of its own, so that other runs on the host
//! neither join it nor clean its files. The 2 s bound is a real-time property on a 2-core
//! machine that others build on: a stage is killed only once the pipeline keeps up (every
//! robot scored within 0.5 s of its frame's capture; a CPU-starved scorer queues seconds of
//! latents, and the kill would time the queue, not the restart). With the machine building,
//! the figures stay under 0.9 s (README); a machine so loaded that the pipeline never keeps up
//! fails the test, saying so.

#![allow(clippy::unwrap_used)] // a test: a failed unwrap is a failed test

mod support;

use std::collections::{BTreeMap, BTreeSet};
use std::path::{Path, PathBuf};
use std::process::Command;
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use rustix::process::{Pid, Signal, kill_process};
use support::{Running, ShmRoot, free_ports, pid_of};
use wmwatch_proto::keys::ServiceKind;
use wmwatch_proto::messages::{Alarm, AlarmKind, ScoreSample};
use wmwatch_proto::{FleetId, keys};

const ROBOTS: [&str; 2] = ["pusht-0", "pusht-1"];
const STAGES: [&str; 4] = ["ingest", "tokenizer", "scorer", "alerter"];

/// A stage's kind, by its subcommand.
fn kind(stage: &str) -> ServiceKind {
    match stage {
        "ingest" => ServiceKind::Ingest,
        "tokenizer" => ServiceKind::Tokenizer,
        "scorer" => ServiceKind::Scorer,
        _ => ServiceKind::Alerter,
    }
}
/// The kill-to-resume bound.
const RESUME_BOUND: Duration = Duration::from_secs(2);
/// Capture to score under which the pipeline counts as keeping up before a kill.
const KEEPING_UP: Duration = Duration::from_millis(500);

/// A score as it arrived here.
#[derive(Debug, Clone)]
struct Arrival {
    at: Instant,
    /// `at` on the Unix clock, ns.
    at_ns: u64,
    robot: String,
    step: u64,
    capture_time_ns: u64,
}

fn unix_ns() -> u64 {
    std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).unwrap().as_nanos() as u64
}

/// The repository root (the shipped model lives there).
fn repo() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("..").canonicalize().unwrap()
}

/// `GET /metrics` from a loopback port (None while nothing answers).
fn scrape(port: u16) -> Option<String> {
    use std::io::{Read, Write};
    let mut s = std::net::TcpStream::connect(("127.0.0.1", port)).ok()?;
    s.set_read_timeout(Some(Duration::from_secs(2))).ok()?;
    s.write_all(b"GET /metrics HTTP/1.1\r\nHost: x\r\nConnection: close\r\n\r\n").ok()?;
    let mut out = String::new();
    s.read_to_string(&mut out).ok()?;
    out.starts_with("HTTP/1.1 200").then_some(out)
}

/// A counter's value for one robot in a metrics page.
fn robot_counter(text: &str, name: &str, robot: &str) -> Option<f64> {
    let prefix = format!("{name}{{robot=\"{robot}\"}} ");
    text.lines().find_map(|l| l.strip_prefix(&prefix)?.trim().parse().ok())
}

/// What one kill took, from the SIGKILL.
#[derive(Debug)]
struct Resume {
    stage: &'static str,
    /// To `wmwatch run`'s `restarted` line (its notice plus the back-off).
    restarted: Duration,
    /// To the restarted stage's readiness token (`wmwatch/<fleet>/<stage>/alive/<stage>`).
    ready: Duration,
    /// To the capture of the first frame scored after the kill (the latest over the robots;
    /// zero for the alerter, which scores nothing).
    captured: Duration,
    /// To the pipeline's resumption: per robot.
    robots: BTreeMap<String, Duration>,
}

impl Resume {
    fn worst(&self) -> Duration {
        self.robots.values().copied().max().unwrap_or(Duration::MAX)
    }
}

#[test]
fn each_stage_killed_in_turn_is_restarted_and_loses_no_alarm() {
    let dir = tempfile::tempdir().unwrap();
    let _shm = ShmRoot::create(dir.path(), true);
    let fleet: FleetId = format!("kill{}", std::process::id()).parse().unwrap();
    let model = repo().join("models/pusht-wm");
    let journal = dir.path().join("journal");
    let metrics = free_ports(5);

    // This test's Zenoh session is the run's rendezvous.
    let (rendezvous, zenoh_file) = support::rendezvous_file(dir.path());
    let rt = tokio::runtime::Runtime::new().unwrap();
    let session =
        rt.block_on(wmwatch_runtime::zenoh_session::loopback(Some(rendezvous), &[]).open()).expect("the rendezvous");
    let scores: Arc<Mutex<Vec<Arrival>>> = Arc::default();
    let sink = scores.clone();
    let on_score = move |s: zenoh::sample::Sample| {
        if let Ok(score) = wmwatch_proto::decode::<ScoreSample>(&s.payload().to_bytes()) {
            let (robot, step, capture_time_ns) = (score.robot.to_string(), score.step, score.capture_time_ns);
            let a = Arrival { at: Instant::now(), at_ns: unix_ns(), robot, step, capture_time_ns };
            sink.lock().unwrap().push(a);
        }
    };
    let _scores_sub = rt
        .block_on(async {
            session.declare_subscriber(keys::fleet_key(&fleet, keys::Leaf::Score)).callback(on_score).await
        })
        .unwrap();
    // Every liveliness token declared, with when it arrived: the stages' readiness.
    let declared: Arc<Mutex<Vec<(Instant, String)>>> = Arc::default();
    let sink = declared.clone();
    let on_token = move |s: zenoh::sample::Sample| {
        if s.kind() == zenoh::sample::SampleKind::Put {
            sink.lock().unwrap().push((Instant::now(), s.key_expr().to_string()));
        }
    };
    let _tokens_sub = rt
        .block_on(async {
            session.liveliness().declare_subscriber(keys::fleet_liveliness(&fleet)).callback(on_token).await
        })
        .unwrap();

    let mut cmd = Command::new(env!("CARGO_BIN_EXE_wmwatch"));
    cmd.current_dir(dir.path()).env_remove("RUST_LOG").args([
        "run",
        "--robots",
        "2",
        "--fault",
        "pusht-1=recolor-orange@3",
    ]);
    cmd.arg("--model").arg(&model).arg("--thresholds").arg(model.join("thresholds.json"));
    cmd.arg("--journal").arg(&journal).arg("--zenoh-config").arg(&zenoh_file);
    cmd.args(["--fleet", fleet.as_str(), "--metrics-port", &metrics.to_string(), "--seconds", "100"]);
    let mut run = Running::start(cmd);
    let (_, start) = run.until("alerter pid", Duration::from_secs(120));
    let mut pids: BTreeMap<&str, i32> = STAGES.iter().map(|s| (*s, pid_of(&start, s))).collect();

    // The technician's client, following the live alarms (and the history it missed).
    let mut client = Command::new(env!("CARGO_BIN_EXE_wmwatch"));
    client.env_remove("RUST_LOG").args(["alarms", "--follow", "--json", "--fleet", fleet.as_str()]);
    client.arg("--zenoh-config").arg(&zenoh_file).args(["--seconds", "100"]);
    let mut client = Running::start(client);

    // Scores flow for every robot, and the faulty robot's alarm is raised.
    let fresh_since =
        |since: Instant, robot: &str| scores.lock().unwrap().iter().any(|a| a.at >= since && a.robot == robot);
    let begin = Instant::now();
    wait("scores of every robot", Duration::from_secs(120), || ROBOTS.iter().all(|r| fresh_since(begin, r)));
    client.until_line("the first alarm (raised)", Duration::from_secs(60), |l| {
        l.starts_with('{') && l.contains("\"raised\"")
    });

    let mut resumes = Vec::new();
    let mut kill_times = Vec::new();
    for stage in STAGES {
        // Killed in a steady state: every robot's last score came less than KEEPING_UP after
        // its frame's capture (a CPU-starved pipeline queues seconds of latents; a kill then
        // would measure the queue, not the restart).
        let lags = || -> Vec<(String, f64)> {
            let now = unix_ns();
            let s = scores.lock().unwrap();
            let last = |r: &str| s.iter().rev().find(|a| a.robot == r && now.saturating_sub(a.at_ns) < 300_000_000);
            ROBOTS
                .iter()
                .map(|r| {
                    (
                        r.to_string(),
                        last(r).map_or(f64::INFINITY, |a| a.at_ns.saturating_sub(a.capture_time_ns) as f64 * 1e-9),
                    )
                })
                .collect()
        };
        let steady_by = Instant::now() + Duration::from_secs(30);
        while lags().iter().any(|(_, lag)| *lag >= KEEPING_UP.as_secs_f64()) {
            assert!(
                Instant::now() < steady_by,
                "before killing {stage}: the pipeline does not keep up (capture to score, s: {:?}); the machine is too loaded to time a restart",
                lags()
            );
            std::thread::sleep(Duration::from_millis(20));
        }
        let pid = pids[stage];
        let (kill_at, kill_ns) = (Instant::now(), unix_ns());
        kill_process(Pid::from_raw(pid).unwrap(), Signal::KILL).unwrap();
        kill_times.push(kill_ns);
        run.until(&format!("{stage} exited (signal: 9"), Duration::from_secs(10));
        let (restart_at, line) = run.until(&format!("{stage} restarted (restart 1), pid"), Duration::from_secs(10));
        let new = pid_of(&line, "pid");
        assert_ne!(new, pid, "{line}");
        pids.insert(stage, new);

        // Resumed: for ingest, the tokenizer and the scorer, a score of a frame captured after
        // the kill for every robot; for the alerter, the restarted alerter's first score of
        // every robot (its /metrics answers only once it is up).
        let mut robots = BTreeMap::new();
        let mut captured = Duration::ZERO;
        let deadline = kill_at + Duration::from_secs(30);
        while robots.len() < ROBOTS.len() {
            assert!(Instant::now() < deadline, "{stage}: no resumption within 30 s of the kill: {robots:?}");
            if stage == "alerter" {
                if let Some(text) = scrape(metrics + 3) {
                    let now = Instant::now();
                    for r in ROBOTS {
                        if robot_counter(&text, "wmwatch_alerter_scores_received_total", r).is_some_and(|v| v >= 1.0) {
                            robots.entry(r.to_string()).or_insert(now - kill_at);
                        }
                    }
                }
            } else {
                for a in scores.lock().unwrap().iter().filter(|a| a.capture_time_ns > kill_ns && a.at > kill_at) {
                    if !robots.contains_key(&a.robot) {
                        robots.insert(a.robot.clone(), a.at - kill_at);
                        captured = captured.max(Duration::from_nanos(a.capture_time_ns - kill_ns));
                    }
                }
            }
            std::thread::sleep(Duration::from_millis(10));
        }
        let ready_key = keys::service_liveliness_key(&fleet, kind(stage));
        let mut ready = None;
        let ready_by = kill_at + Duration::from_secs(30);
        while ready.is_none() {
            ready = declared.lock().unwrap().iter().find(|(at, k)| *at > kill_at && *k == ready_key).map(|(at, _)| *at);
            assert!(
                ready.is_some() || Instant::now() < ready_by,
                "{stage}: no readiness token {ready_key} after its restart"
            );
            std::thread::sleep(Duration::from_millis(10));
        }
        let ready = ready.expect("found above");
        resumes.push(Resume { stage, restarted: restart_at - kill_at, ready: ready - kill_at, captured, robots });
    }
    // The restarted ingest replays its episodes from step 0 under the same ids: go on until
    // the faulty robot's replayed episode is past the step its first alarm was raised at (so
    // that a second `raised` would be seen), then end the run.
    let ingest_killed_ns = kill_times[0];
    wait("the faulty robot's replay past its first alarm", Duration::from_secs(60), || {
        scores
            .lock()
            .unwrap()
            .iter()
            .any(|a| a.robot == "pusht-1" && a.capture_time_ns > ingest_killed_ns && a.step >= 110)
    });
    std::thread::sleep(Duration::from_secs(1));
    run.signal(Signal::TERM);
    assert!(run.wait(Duration::from_secs(60)).success(), "{}", run.seen.join("\n"));
    assert!(
        run.seen.iter().any(|l| l.contains("restarts: ingest 1, tokenizer 1, scorer 1, alerter 1")),
        "{}",
        run.seen.join("\n")
    );
    std::thread::sleep(Duration::from_millis(500));
    client.signal(Signal::TERM);
    client.wait(Duration::from_secs(10));

    // The figures.
    let mut table = String::from("stage      restarted  ready  fresh frame  resumed (per robot)\n");
    for r in &resumes {
        let per: Vec<String> = r.robots.iter().map(|(k, v)| format!("{k} {:.2} s", v.as_secs_f64())).collect();
        let captured =
            if r.stage == "alerter" { "-".to_string() } else { format!("{:.2} s", r.captured.as_secs_f64()) };
        table.push_str(&format!(
            "{:<10} {:>7.2} s {:>4.2} s {:>12}  {}\n",
            r.stage,
            r.restarted.as_secs_f64(),
            r.ready.as_secs_f64(),
            captured,
            per.join(", ")
        ));
    }
    eprintln!(
        "from the SIGKILL to `restarted`, to the stage's readiness token, to the capture of the first frame scored after the kill, and to that score's arrival (alerter: the restarted alerter's first score of every robot):\n{table}"
    );

    // No alarm lost, none twice.
    let live: Vec<Alarm> =
        client.seen.iter().filter(|l| l.starts_with('{')).map(|l| serde_json::from_str(l).unwrap()).collect();
    let journal = wmwatch_alerter::journal::Journal::open(&wmwatch_alerter::journal::JournalOptions::new(&journal))
        .unwrap()
        .replay()
        .collect::<Result<Vec<Alarm>, _>>()
        .unwrap();
    let seqs: Vec<u64> = journal.iter().map(|a| a.seq).collect();
    assert_eq!(seqs, (1..=journal.len() as u64).collect::<Vec<_>>(), "journal sequence numbers");
    assert!(!live.is_empty() && live.iter().any(|a| a.kind == AlarmKind::Raised && a.robot.as_str() == "pusht-1"));
    let by_seq: BTreeMap<u64, &Alarm> = journal.iter().map(|a| (a.seq, a)).collect();
    for a in &live {
        assert!(a.journaled, "{a:?}");
        assert_eq!(by_seq.get(&a.seq), Some(&a), "seen live, not so in the journal");
    }
    let mut open: BTreeSet<(String, String, String)> = BTreeSet::new();
    for a in &journal {
        let key = (a.robot.to_string(), a.episode.to_string(), a.score.clone());
        match a.kind {
            AlarmKind::Raised => {
                assert!(open.insert(key), "raised twice without a clear: {a:?}\njournal: {journal:#?}")
            }
            AlarmKind::Cleared => {
                open.remove(&key);
            }
            _ => {}
        }
    }
    eprintln!("alarms: {} journalled, {} seen live", journal.len(), live.len());
    for a in &journal {
        eprintln!("  #{} {:?} {} {} step {} {}", a.seq, a.kind, a.robot, a.episode, a.step, a.score);
    }

    for r in &resumes {
        assert!(r.worst() < RESUME_BOUND, "{} took {:?} to resume after its SIGKILL:\n{table}", r.stage, r.worst());
    }
}

/// Polls `f` every 20 ms until it holds, or panics after `within` naming `what`.
fn wait(what: &str, within: Duration, mut f: impl FnMut() -> bool) {
    let deadline = Instant::now() + within;
    while !f() {
        assert!(Instant::now() < deadline, "timed out after {within:?} waiting for {what}");
        std::thread::sleep(Duration::from_millis(20));
    }
}
