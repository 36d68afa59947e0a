//! Silence is an alarm: with `stale_after_s`, a robot whose scores stop gets a `stale` alarm,
//! journalled and published like any other, and its next score clears it, across a restart of
//! the alerter too; while scores flow there is none.

#![allow(clippy::unwrap_used)] // a test: a failed unwrap is a failed test

mod support;

use std::time::{Duration, Instant};

use wmwatch_alerter::{AlerterConfig, STALE_SCORE};
use wmwatch_proto::keys::{self, Leaf};
use wmwatch_proto::messages::AlarmKind;
use wmwatch_runtime::metrics::new_registry;
use wmwatch_runtime::{Shutdown, zenoh_session};
use wmwatch_test_support::free_port;

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_robot_whose_scores_stop_raises_stale_and_its_next_score_clears_it() {
    // Removed when the test ends.
    let scratch = tempfile::Builder::new().prefix("wmwatch-alerter-stale-").tempdir().unwrap();
    let dir = scratch.path();
    let port = free_port();
    let hub = zenoh_session::loopback(Some(port), &[]).open().await.unwrap();
    let fleet: wmwatch_proto::FleetId = format!("st{}", std::process::id()).parse().unwrap();
    let cfg = AlerterConfig { stale_after_s: Some(0.5), ..support::config(dir, "j.journal", &fleet, port) };
    let shutdown = Shutdown::new();
    let task = tokio::spawn(wmwatch_alerter::run(cfg.clone(), new_registry(), shutdown.clone()));
    let alarms = hub.declare_subscriber(keys::fleet_key(&fleet, Leaf::Alarm)).await.unwrap();
    let robot: wmwatch_proto::RobotId = "r1".parse().unwrap();
    let key = keys::robot_key(&fleet, &robot, Leaf::Score);
    let put = |step: u64| {
        // Below the threshold: no score alarm, only silence can raise one.
        let sample = support::score(robot.as_str(), step, 0.1);
        let hub = &hub;
        let key = key.clone();
        async move { hub.put(&key, wmwatch_proto::encode(&sample).unwrap()).await.unwrap() }
    };
    let next_alarm = |within: Duration| support::next_alarm(&alarms, within);
    // Scores at 10 Hz for 2 s (the alerter may join late: keep going until it surely listens).
    let mut step = 0;
    let flowing_since = Instant::now();
    while flowing_since.elapsed() < Duration::from_secs(2) {
        put(step).await;
        step += 1;
        assert_eq!(next_alarm(Duration::from_millis(100)).await, None, "an alarm while scores flow");
    }
    // Silence: a stale alarm after about 0.5 s.
    let silent_since = Instant::now();
    let Some(raised) = next_alarm(Duration::from_secs(10)).await else {
        if task.is_finished() {
            panic!("the alerter stopped: {:?}", task.await);
        }
        panic!("no stale alarm after the scores stopped");
    };
    let waited = silent_since.elapsed();
    assert_eq!((raised.kind, raised.score.as_str(), raised.robot.as_str()), (AlarmKind::Raised, STALE_SCORE, "r1"));
    assert_eq!(raised.step, step - 1, "it names the last step seen");
    assert!(raised.filtered > 0.5 && raised.threshold == 0.5, "{raised:?}");
    assert!(waited >= Duration::from_millis(400), "raised after {waited:?}, before the 0.5 s had passed");
    // Once only, however long the silence.
    assert_eq!(next_alarm(Duration::from_millis(1500)).await, None);
    // A restart in between (same journal): the alarm stays open, and the next score clears it.
    shutdown.trigger();
    tokio::time::timeout(Duration::from_secs(20), task).await.unwrap().unwrap().unwrap();
    let shutdown = Shutdown::new();
    let task = tokio::spawn(wmwatch_alerter::run(cfg.clone(), new_registry(), shutdown.clone()));
    // Until the new alerter listens, a score may go unheard: send one every 200 ms.
    let resumed = step;
    let cleared = loop {
        put(step).await;
        step += 1;
        assert!(step < resumed + 100, "the stale alarm was not cleared after the restart");
        if let Some(a) = next_alarm(Duration::from_millis(200)).await {
            break a;
        }
    };
    assert_eq!((cleared.kind, cleared.score.as_str(), cleared.seq), (AlarmKind::Cleared, STALE_SCORE, raised.seq + 1));
    shutdown.trigger();
    tokio::time::timeout(Duration::from_secs(20), task).await.unwrap().unwrap().unwrap();
    // Both are in the journal.
    let journal = wmwatch_alerter::journal::Journal::open(&cfg.journal_options()).unwrap();
    let kept: Vec<_> = journal.replay().map(|a| a.unwrap()).map(|a| (a.seq, a.kind, a.journaled)).collect();
    assert_eq!(kept, [(raised.seq, AlarmKind::Raised, true), (cleared.seq, AlarmKind::Cleared, true)]);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_robot_whose_scorer_token_goes_is_stale_at_once_and_its_next_score_clears_it() {
    let scratch = tempfile::Builder::new().prefix("wmwatch-alerter-token-").tempdir().unwrap();
    let port = free_port();
    let hub = zenoh_session::loopback(Some(port), &[]).open().await.unwrap();
    let fleet: wmwatch_proto::FleetId = format!("sl{}", std::process::id()).parse().unwrap();
    // A wait of 60 s: only the token can make it stale within the test.
    let cfg = AlerterConfig { stale_after_s: Some(60.0), ..support::config(scratch.path(), "journal", &fleet, port) };
    let shutdown = Shutdown::new();
    let task = tokio::spawn(wmwatch_alerter::run(cfg, new_registry(), shutdown.clone()));
    let alarms = hub.declare_subscriber(keys::fleet_key(&fleet, Leaf::Alarm)).await.unwrap();
    let robot: wmwatch_proto::RobotId = "r2".parse().unwrap();
    let token =
        hub.liveliness().declare_token(keys::liveliness_key(&fleet, &robot, keys::ServiceKind::Scorer)).await.unwrap();
    let key = keys::robot_key(&fleet, &robot, Leaf::Score);
    let put = |step: u64| {
        let sample = support::score(robot.as_str(), step, 0.1);
        let (hub, key) = (&hub, key.clone());
        async move { hub.put(&key, wmwatch_proto::encode(&sample).unwrap()).await.unwrap() }
    };
    for step in 0..20 {
        put(step).await;
        assert_eq!(support::next_alarm(&alarms, Duration::from_millis(100)).await, None, "an alarm while scores flow");
    }
    // The scorer goes (its token with it); its last score was a moment ago.
    let gone = Instant::now();
    drop(token);
    let raised =
        support::next_alarm(&alarms, Duration::from_secs(10)).await.expect("no stale alarm when the token went");
    assert_eq!((raised.kind, raised.score.as_str(), raised.robot.as_str()), (AlarmKind::Raised, STALE_SCORE, "r2"));
    assert!(gone.elapsed() < Duration::from_secs(10), "raised after {:?}", gone.elapsed());
    // Scores again (a new scorer): cleared.
    put(20).await;
    let cleared = support::next_alarm(&alarms, Duration::from_secs(10)).await.expect("not cleared");
    assert_eq!((cleared.kind, cleared.score.as_str()), (AlarmKind::Cleared, STALE_SCORE));
    shutdown.trigger();
    tokio::time::timeout(Duration::from_secs(20), task).await.unwrap().unwrap().unwrap();
}
