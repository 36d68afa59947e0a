//! A flood of robot ids and scores under another robot's key: the alerter keeps state and
//! metric series for at most `max_robots` robots (the rest count under `_overflow`), and takes
//! a score's robot from its key as well as its payload (one put under another robot's key is
//! dropped, raises nothing, and is counted).

#![allow(clippy::unwrap_used)] // a test: a failed unwrap is a failed test

mod support;

use std::time::Duration;

use wmwatch_proto::keys::{self, Leaf};
use wmwatch_runtime::metrics::{new_registry, render, sample};
use wmwatch_runtime::{Shutdown, zenoh_session};
use wmwatch_test_support::free_port;

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn robots_past_max_robots_and_scores_under_another_key_are_dropped_and_counted() {
    let scratch = tempfile::Builder::new().prefix("wmwatch-alerter-flood-").tempdir().unwrap();
    let port = free_port();
    let hub = zenoh_session::loopback(Some(port), &[]).open().await.unwrap();
    let fleet: wmwatch_proto::FleetId = format!("af{}", std::process::id()).parse().unwrap();
    let mut cfg = support::config(scratch.path(), "journal", &fleet, port);
    cfg.max_robots = 3;
    let registry = new_registry();
    let shutdown = Shutdown::new();
    let task = tokio::spawn(wmwatch_alerter::run(cfg, registry.clone(), shutdown.clone()));
    let alarms = hub.declare_subscriber(keys::fleet_key(&fleet, Leaf::Alarm)).await.unwrap();
    let put = |robot: &str, key_robot: &str, step: u64, value: f64| {
        let key = keys::robot_key(&fleet, &key_robot.parse().unwrap(), Leaf::Score);
        let bytes = wmwatch_proto::encode(&support::score(robot, step, value)).unwrap();
        let hub = &hub;
        async move { hub.put(key, bytes).await.unwrap() }
    };
    // Until the alerter listens: robot r0's low scores (no alarm).
    let received = |text: &str| sample(text, r#"wmwatch_alerter_scores_received_total{robot="r0"}"#).unwrap_or(0.0);
    tokio::time::timeout(Duration::from_secs(30), async {
        let mut step = 0;
        while received(&render(&registry)) == 0.0 {
            put("r0", "r0", step, 0.1).await;
            step += 1;
            tokio::time::sleep(Duration::from_millis(50)).await;
        }
    })
    .await
    .unwrap();
    // Twenty more robots, one low score each: two of them get state, eighteen do not.
    for i in 1..=20 {
        put(&format!("r{i}"), &format!("r{i}"), 0, 0.1).await;
    }
    // A score of r0 above the threshold, but under r1's key: dropped, no alarm.
    put("r0", "r1", 1_000, 9.0).await;
    let overflow = r#"wmwatch_alerter_scores_dropped_total{robot="_overflow",reason="too_many_robots"}"#;
    let mismatch = r#"wmwatch_alerter_scores_dropped_total{robot="_overflow",reason="key_mismatch"}"#;
    let text = tokio::time::timeout(Duration::from_secs(30), async {
        loop {
            let text = render(&registry);
            if sample(&text, overflow) == Some(18.0) && sample(&text, mismatch) == Some(1.0) {
                return text;
            }
            tokio::time::sleep(Duration::from_millis(20)).await;
        }
    })
    .await
    .unwrap_or_else(|_| panic!("drops not counted:\n{}", render(&registry)));
    assert!(no_alarm(&alarms).await, "the mismatched score raised an alarm");
    let reasons = support::drop_reasons(&text);
    assert!(reasons.contains("too_many_robots") && reasons.contains("key_mismatch"), "{reasons:?}");
    let robots: std::collections::BTreeSet<&str> = text
        .lines()
        .filter(|l| l.starts_with("wmwatch_alerter_"))
        .filter_map(|l| l.split("robot=\"").nth(1)?.split('"').next())
        .collect();
    assert_eq!(robots, ["_overflow", "r0", "r1", "r2"].into_iter().collect(), "series of {robots:?}");
    shutdown.trigger();
    task.await.unwrap().unwrap();
}

async fn no_alarm(
    alarms: &zenoh::pubsub::Subscriber<zenoh::handlers::FifoChannelHandler<zenoh::sample::Sample>>,
) -> bool {
    support::next_alarm(alarms, Duration::from_millis(500)).await.is_none()
}
