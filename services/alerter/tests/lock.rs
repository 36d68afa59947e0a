//! One writer per journal: while an alerter runs, a second `wmwatch-alerter` on the same
//! journal directory exits at once with code 2 (a supervisor does not restart it) and one line
//! naming the directory, and the first goes on alarming into its journal.

#![allow(clippy::unwrap_used)] // a test: a failed unwrap is a failed test

mod support;

use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use wmwatch_proto::keys::{self, Leaf};
use wmwatch_runtime::metrics::new_registry;
use wmwatch_runtime::{Shutdown, zenoh_session};
use wmwatch_test_support::{ReadyWatch, free_port};

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_second_alerter_on_the_journal_exits_2_naming_the_directory() {
    // Removed when the test ends.
    let scratch = tempfile::Builder::new().prefix("wmwatch-alerter-lock-").tempdir().unwrap();
    let dir = scratch.path();
    let port = free_port();
    let hub = zenoh_session::loopback(Some(port), &[]).open().await.unwrap();
    let fleet: wmwatch_proto::FleetId = format!("lk{}", std::process::id()).parse().unwrap();
    let cfg = support::config(dir, "journal", &fleet, port);
    let alarms = hub.declare_subscriber(keys::fleet_key(&fleet, Leaf::Alarm)).await.unwrap();
    let shutdown = Shutdown::new();
    let task = tokio::spawn(wmwatch_alerter::run(cfg.clone(), new_registry(), shutdown.clone()));
    // Ready once its token is up (the journal is locked before anything is opened).
    let ready = ReadyWatch::new(&hub, &fleet, keys::ServiceKind::Alerter).await;
    assert!(ready.wait(Duration::from_secs(30)).await, "the alerter never came up");

    // The second one, as a supervisor would start it.
    let started = Instant::now();
    let mut second = Command::new(env!("CARGO_BIN_EXE_wmwatch-alerter"))
        .args(["--thresholds", &cfg.thresholds.display().to_string(), "--journal", &cfg.journal.display().to_string()])
        .args(["--zenoh-listen", "tcp/127.0.0.1:0", "--zenoh-connect", &format!("tcp/127.0.0.1:{port}")])
        .args(["--fleet", fleet.as_str()])
        .env_remove("WMWATCH_CONFIG")
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    // (A bound, so that a second alerter let through fails the test instead of running on.)
    let status = loop {
        if let Some(s) = second.try_wait().unwrap() {
            break s;
        }
        if started.elapsed() > Duration::from_secs(30) {
            second.kill().unwrap();
            panic!("a second alerter runs on the locked journal");
        }
        tokio::time::sleep(Duration::from_millis(50)).await;
    };
    let stderr = std::io::read_to_string(second.stderr.take().unwrap()).unwrap();
    assert_eq!(status.code(), Some(2), "{stderr}");
    assert_eq!(stderr.lines().count(), 1, "{stderr}");
    assert!(stderr.starts_with("wmwatch-alerter: "), "{stderr}");
    assert!(stderr.contains(&cfg.journal.display().to_string()), "{stderr}");
    assert!(stderr.contains(&format!("process {}", std::process::id())), "it names the holder: {stderr}");

    // The first alerter was not disturbed: it still alarms, into its journal.
    let key = keys::robot_key(&fleet, &"r1".parse().unwrap(), Leaf::Score);
    let mut step = 0;
    let raised = loop {
        let sample = support::score("r1", step, 9.0);
        hub.put(&key, wmwatch_proto::encode(&sample).unwrap()).await.unwrap();
        step += 1;
        assert!(step < 300, "no alarm raised");
        if let Some(a) = support::next_alarm(&alarms, Duration::from_millis(100)).await {
            break a;
        }
    };
    assert_eq!((raised.seq, raised.journaled), (1, true));
    shutdown.trigger();
    tokio::time::timeout(Duration::from_secs(20), task).await.unwrap().unwrap().unwrap();
}
