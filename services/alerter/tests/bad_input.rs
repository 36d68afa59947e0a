//! The alerter refuses what it cannot trust and keeps serving: a malformed score message and
//! scores of another model are dropped and counted; a thresholds file with an alpha outside
//! (0, 1) stops it at start with the field named.

#![allow(clippy::unwrap_used)] // a test: a failed unwrap is a failed test

mod support;

use std::time::Duration;

use wmwatch_alerter::AlerterConfig;
use wmwatch_proto::keys::{self, Leaf};
use wmwatch_proto::messages::ScoreSample;
use wmwatch_runtime::metrics::{new_registry, render, sample};
use wmwatch_runtime::{Shutdown, zenoh_session};
use wmwatch_test_support::free_port;

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn malformed_and_foreign_scores_are_counted_and_good_ones_alarm() {
    // Removed when the test ends.
    let scratch_dir = tempfile::Builder::new().prefix("wmwatch-alerter-bad-").tempdir().unwrap();
    let dir = scratch_dir.path().to_path_buf();
    let port = free_port();
    let hub = zenoh_session::loopback(Some(port), &[]).open().await.unwrap();
    let fleet: wmwatch_proto::FleetId = format!("ab{}", std::process::id()).parse().unwrap();
    let cfg = support::config(&dir, "j.journal", &fleet, port);
    let registry = new_registry();
    let shutdown = Shutdown::new();
    let task = tokio::spawn(wmwatch_alerter::run(cfg, registry.clone(), shutdown.clone()));
    let alarms = hub.declare_subscriber(keys::fleet_key(&fleet, Leaf::Alarm)).await.unwrap();
    let robot: wmwatch_proto::RobotId = "r1".parse().unwrap();
    let key = keys::robot_key(&fleet, &robot, Leaf::Score);
    let sample_of =
        |model: u64, step: u64, value: f64| ScoreSample { model, ..support::score(robot.as_str(), step, value) };
    // Keep sending until the alerter has seen a good alarm-raising sample.
    let got = tokio::time::timeout(Duration::from_secs(30), async {
        let mut step = 0;
        loop {
            hub.put(&key, b"not a wmwatch message".to_vec()).await.unwrap();
            hub.put(&key, wmwatch_proto::encode(&sample_of(0xbb, step, 9.0)).unwrap()).await.unwrap();
            hub.put(&key, wmwatch_proto::encode(&sample_of(0xaa, step, 9.0)).unwrap()).await.unwrap();
            step += 1;
            if let Ok(Ok(s)) = tokio::time::timeout(Duration::from_millis(200), alarms.recv_async()).await {
                return wmwatch_proto::decode::<wmwatch_proto::messages::Alarm>(&s.payload().to_bytes()).unwrap();
            }
        }
    })
    .await
    .unwrap();
    assert_eq!((got.seq, got.score.as_str(), got.threshold), (1, "wm_uncertainty", 0.5));
    let text = render(&registry);
    assert!(
        sample(&text, r#"wmwatch_alerter_scores_dropped_total{robot="r1",reason="model_mismatch"}"#).unwrap() >= 1.0,
        "{text}"
    );
    assert!(
        sample(&text, r#"wmwatch_alerter_scores_dropped_total{robot="r1",reason="bad_magic"}"#).unwrap() >= 1.0,
        "{text}"
    );
    let reasons = support::drop_reasons(&text);
    assert!(reasons.contains("bad_magic") && reasons.contains("model_mismatch"), "{reasons:?}");
    // History: a good query gets the journal's alarm; a bad value gets an error reply naming it,
    // not the whole history.
    let history = |params: &'static str| {
        let hub = &hub;
        let selector = format!("{}?{params}", keys::alarm_history_key(&fleet));
        async move {
            let replies = hub.get(selector.as_str()).timeout(Duration::from_secs(5)).await.unwrap();
            let mut got = Vec::new();
            while let Ok(reply) = replies.recv_async().await {
                got.push(match reply.result() {
                    Ok(s) => Ok(wmwatch_proto::decode::<wmwatch_proto::messages::Alarm>(&s.payload().to_bytes())
                        .unwrap()
                        .seq),
                    Err(e) => Err(e.payload().try_to_string().unwrap().into_owned()),
                });
            }
            got
        }
    };
    assert_eq!(history("since_seq=0;robot=r1").await, vec![Ok(1)]);
    assert_eq!(history("since_seq=1").await, vec![]);
    for (params, named) in [
        ("since_seq=one", "since_seq"),
        ("since_ns=yesterday", "since_ns"),
        ("robot=no%20such", "robot"),
        ("count=3", "count"),
    ] {
        let refused = history(params).await;
        assert!(matches!(refused.as_slice(), [Err(e)] if e.contains(named)), "{params}: {refused:?}");
    }

    shutdown.trigger();
    tokio::time::timeout(Duration::from_secs(20), task).await.unwrap().unwrap().unwrap();

    // An alpha outside (0, 1): refused before anything is opened.
    let mut bad = AlerterConfig {
        thresholds: support::thresholds(&dir, 1.5),
        journal: dir.join("k.journal"),
        ..AlerterConfig::default()
    };
    bad.service.metrics_listen = None;
    // (A timeout, so that an alpha let through fails the test instead of serving forever.)
    let e = tokio::time::timeout(Duration::from_secs(20), wmwatch_alerter::run(bad, new_registry(), Shutdown::new()))
        .await
        .expect("the bad alpha was not refused")
        .unwrap_err()
        .to_string();
    assert!(e.contains("alpha"), "{e}");
}
