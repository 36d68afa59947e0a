//! What the alerter's service tests share: a thresholds file, an alerter config on a loopback
//! Zenoh hub, and a wait for the next alarm.

#![allow(dead_code)] // each test file uses its own part

use std::path::{Path, PathBuf};
use std::time::Duration;

use wmwatch_alerter::AlerterConfig;
use wmwatch_proto::messages::{Alarm, Score, ScoreSample};
use wmwatch_runtime::zenoh_session;

/// A thresholds file of one rule, `wm_uncertainty` > 0.5 (window 1), for model `..aa`.
pub fn thresholds(dir: &Path, alpha: f64) -> PathBuf {
    let p = dir.join(format!("thresholds-{alpha}.json"));
    let text = format!(
        r#"{{"format_version":1,"dataset":"d","model":"m","model_hash":"00000000000000aa","thresholds":[{{"score":"wm_uncertainty","alpha":{alpha},"threshold":0.5,"n":7,"window":1}}]}}"#
    );
    std::fs::write(&p, text).unwrap();
    p
}

/// A score sample of `robot` (episode `e`, step and times `step`) for model `..aa`, with one
/// score: `wm_uncertainty` = `value` (the rule of [`thresholds`] alarms above 0.5).
pub fn score(robot: &str, step: u64, value: f64) -> ScoreSample {
    ScoreSample {
        robot: robot.parse().unwrap(),
        episode: "e".parse().unwrap(),
        sequence: step,
        step,
        capture_time_ns: step,
        scored_time_ns: step,
        model: 0xaa,
        members: 1,
        scores: vec![Score { name: "wm_uncertainty".into(), value }],
    }
}

/// An alerter of `fleet` on the hub at `port`, its journal `dir/<journal>`, no metrics endpoint.
pub fn config(dir: &Path, journal: &str, fleet: &wmwatch_proto::FleetId, port: u16) -> AlerterConfig {
    let mut cfg =
        AlerterConfig { thresholds: thresholds(dir, 0.15), journal: dir.join(journal), ..AlerterConfig::default() };
    cfg.service.fleet = fleet.clone();
    cfg.service.metrics_listen = None;
    cfg.service.zenoh = zenoh_session::loopback(None, &[port]);
    cfg
}

/// The next alarm on `alarms` within `within`, if any.
pub async fn next_alarm(
    alarms: &zenoh::pubsub::Subscriber<zenoh::handlers::FifoChannelHandler<zenoh::sample::Sample>>,
    within: Duration,
) -> Option<Alarm> {
    tokio::time::timeout(within, alarms.recv_async())
        .await
        .ok()
        .map(|s| wmwatch_proto::decode::<Alarm>(&s.unwrap().payload().to_bytes()).unwrap())
}

/// The `reason`s of the page's `wmwatch_alerter_scores_dropped_total` series, each asserted to
/// be one the counter's help lists ([`wmwatch_alerter::AlerterMetrics::SCORE_DROP_REASONS`]).
pub fn drop_reasons(text: &str) -> std::collections::BTreeSet<String> {
    let reasons: std::collections::BTreeSet<String> = text
        .lines()
        .filter(|l| l.starts_with("wmwatch_alerter_scores_dropped_total{"))
        .filter_map(|l| Some(l.split("reason=\"").nth(1)?.split('"').next()?.to_string()))
        .collect();
    for r in &reasons {
        assert!(
            wmwatch_alerter::AlerterMetrics::SCORE_DROP_REASONS.contains(&r.as_str()),
            "reason {r:?} is not listed"
        );
    }
    reasons
}
