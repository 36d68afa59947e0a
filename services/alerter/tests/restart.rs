//! A restarted alerter rebuilds its open alarms from the journal: an alarm raised before the
//! restart is not raised again by the same episode's next high scores, and clears normally once
//! the scores stay low.

#![allow(clippy::unwrap_used)] // a test: a failed unwrap is a failed test

mod support;

use std::time::Duration;

use wmwatch_alerter::AlerterConfig;
use wmwatch_proto::keys::{self, Leaf};
use wmwatch_proto::messages::{AlarmKind, ScoreSample};
use wmwatch_runtime::metrics::new_registry;
use wmwatch_runtime::{Shutdown, zenoh_session};
use wmwatch_test_support::free_port;

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn an_open_alarm_stays_open_across_a_restart_and_clears_normally() {
    // Removed when the test ends.
    let scratch = tempfile::Builder::new().prefix("wmwatch-alerter-restart-").tempdir().unwrap();
    let dir = scratch.path();
    let port = free_port();
    let hub = zenoh_session::loopback(Some(port), &[]).open().await.unwrap();
    let fleet: wmwatch_proto::FleetId = format!("rs{}", std::process::id()).parse().unwrap();
    let cfg = AlerterConfig { clear_after_s: 0.2, ..support::config(dir, "j.journal", &fleet, port) };
    let alarms = hub.declare_subscriber(keys::fleet_key(&fleet, Leaf::Alarm)).await.unwrap();
    let robot: wmwatch_proto::RobotId = "r1".parse().unwrap();
    let key = keys::robot_key(&fleet, &robot, Leaf::Score);
    let sample = |step: u64, value: f64| ScoreSample {
        // 0.1 s per step.
        capture_time_ns: step * 100_000_000,
        scored_time_ns: 0,
        ..support::score(robot.as_str(), step, value)
    };
    let next_alarm = |within: Duration| support::next_alarm(&alarms, within);

    // First life: high scores until the alarm is raised.
    let shutdown = Shutdown::new();
    let task = tokio::spawn(wmwatch_alerter::run(cfg.clone(), new_registry(), shutdown.clone()));
    let mut step = 0;
    let raised = loop {
        hub.put(&key, wmwatch_proto::encode(&sample(step, 9.0)).unwrap()).await.unwrap();
        step += 1;
        assert!(step < 300, "no alarm raised");
        if let Some(a) = next_alarm(Duration::from_millis(100)).await {
            break a;
        }
    };
    assert_eq!((raised.kind, raised.seq), (AlarmKind::Raised, 1));
    shutdown.trigger();
    tokio::time::timeout(Duration::from_secs(20), task).await.unwrap().unwrap().unwrap();

    // Second life, same journal: the same episode goes on high, then low.
    let shutdown = Shutdown::new();
    let task = tokio::spawn(wmwatch_alerter::run(cfg, new_registry(), shutdown.clone()));
    // Until the new alerter listens, a high score raises nothing either way: send high scores
    // for 2 s; any alarm in that time is the bug (raised a second time).
    let until = tokio::time::Instant::now() + Duration::from_secs(2);
    while tokio::time::Instant::now() < until {
        hub.put(&key, wmwatch_proto::encode(&sample(step, 9.0)).unwrap()).await.unwrap();
        step += 1;
        assert_eq!(next_alarm(Duration::from_millis(50)).await, None, "the open alarm was raised again");
    }
    // Low scores for more than clear_after: the alarm clears, as the next one in the journal.
    let cleared = loop {
        hub.put(&key, wmwatch_proto::encode(&sample(step, 0.1)).unwrap()).await.unwrap();
        step += 1;
        assert!(step < 1000, "the restored alarm never cleared");
        if let Some(a) = next_alarm(Duration::from_millis(50)).await {
            break a;
        }
    };
    assert_eq!((cleared.kind, cleared.seq, cleared.score.as_str()), (AlarmKind::Cleared, 2, "wm_uncertainty"));
    shutdown.trigger();
    tokio::time::timeout(Duration::from_secs(20), task).await.unwrap().unwrap().unwrap();
}
