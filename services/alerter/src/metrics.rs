//! The alerter's metrics, registered under `wmwatch_alerter_` where the service is built, and
//! each robot's label sets, built once.

use std::sync::atomic::AtomicU64;

use crate::detector::Rule;
use prometheus_client::encoding::EncodeLabelSet;
use prometheus_client::metrics::counter::Counter;
use prometheus_client::metrics::family::Family;
use prometheus_client::metrics::gauge::Gauge;
use prometheus_client::metrics::histogram::{Histogram, exponential_buckets};
use prometheus_client::registry::Registry;
use wmwatch_proto::RobotKey;
use wmwatch_runtime::metrics::{RobotLabels, RobotMetricLabels, RobotReasonLabels};

#[derive(Debug, Clone, Hash, PartialEq, Eq, EncodeLabelSet)]
pub(crate) struct RobotScoreLabels {
    pub(crate) robot: String,
    pub(crate) score: String,
}

#[derive(Debug, Clone, Hash, PartialEq, Eq, EncodeLabelSet)]
pub(crate) struct ScoreLabels {
    pub(crate) score: String,
}

/// A score under another robot's key (counted under robot `_overflow`).
pub(crate) const KEY_MISMATCH: &str = "key_mismatch";
/// A robot past `max_robots` (counted under robot `_overflow`).
pub(crate) const TOO_MANY_ROBOTS: &str = "too_many_robots";
/// Scores of another model than the thresholds'.
pub(crate) const MODEL_MISMATCH: &str = "model_mismatch";

/// Every alerter metric.
#[derive(Debug, Clone)]
pub struct AlerterMetrics {
    pub(crate) filtered: Family<RobotScoreLabels, Gauge<f64, AtomicU64>>,
    pub(crate) threshold: Family<ScoreLabels, Gauge<f64, AtomicU64>>,
    pub(crate) alarmed: Family<RobotScoreLabels, Gauge>,
    pub(crate) raised: Family<RobotScoreLabels, Counter>,
    pub(crate) cleared: Family<RobotScoreLabels, Counter>,
    pub(crate) scores_received: Family<RobotLabels, Counter>,
    pub(crate) scores_dropped: Family<RobotReasonLabels, Counter>,
    pub(crate) capture_to_alarm_seconds: Histogram,
    pub(crate) journal_errors: Counter,
    pub(crate) journal_healthy: Gauge,
}

impl AlerterMetrics {
    /// Every `reason` of `wmwatch_alerter_scores_dropped_total`, the one list its help text,
    /// the dashboard's panel and the rules' alert are checked against: how a score message
    /// fails to decode ([`wmwatch_proto::DecodeError::reason`]), then the alerter's own checks
    /// (`key_mismatch`: a score put under another robot's key; `too_many_robots`, as robot
    /// `_overflow`: more robots than `max_robots`; `model_mismatch`: scores of another model
    /// than the thresholds were calibrated on).
    pub const SCORE_DROP_REASONS: [&'static str; 11] = [
        "too_short",
        "bad_magic",
        "unsupported_version",
        "wrong_kind",
        "reserved",
        "malformed_body",
        "trailing_bytes",
        "invalid",
        KEY_MISMATCH,
        TOO_MANY_ROBOTS,
        MODEL_MISMATCH,
    ];

    /// Creates and registers the metrics under `wmwatch_alerter_`.
    pub fn register(registry: &mut Registry) -> Self {
        let r = registry.sub_registry_with_prefix("wmwatch_alerter");
        let m = Self {
            filtered: Family::default(),
            threshold: Family::default(),
            alarmed: Family::default(),
            raised: Family::default(),
            cleared: Family::default(),
            scores_received: Family::default(),
            scores_dropped: Family::default(),
            capture_to_alarm_seconds: Histogram::new(exponential_buckets(1e-4, 2.0, 20)),
            journal_errors: Counter::default(),
            journal_healthy: Gauge::default(),
        };
        r.register("filtered_score", "Current filtered (triangular) score per robot", m.filtered.clone());
        r.register("threshold", "Conformal threshold per score", m.threshold.clone());
        r.register("alarm_active", "1 while an alarm is raised and not cleared", m.alarmed.clone());
        r.register("alarms_raised", "Alarms raised", m.raised.clone());
        r.register("alarms_cleared", "Alarms cleared", m.cleared.clone());
        r.register("scores_received", "Score samples received", m.scores_received.clone());
        r.register(
            "scores_dropped",
            format!("Score samples refused, by reason: {}", Self::SCORE_DROP_REASONS.join(", ")),
            m.scores_dropped.clone(),
        );
        r.register(
            "capture_to_alarm_seconds",
            "Time from frame capture to the alarm's publication",
            m.capture_to_alarm_seconds.clone(),
        );
        r.register(
            "journal_errors",
            "Alarms that could not be written to the journal (published all the same, marked not journalled)",
            m.journal_errors.clone(),
        );
        r.register(
            "journal_healthy",
            "1 while the last alarm reached the journal on disk, 0 after a failed write",
            m.journal_healthy.clone(),
        );
        m
    }
}

/// A robot the alerter has heard from: the label sets of its metrics, built once (not per
/// score sample).
#[derive(Debug)]
pub(crate) struct RobotLabelSets {
    pub(crate) labels: RobotMetricLabels,
    /// One per rule, in the detector's order.
    pub(crate) scores: Vec<RobotScoreLabels>,
}

impl RobotLabelSets {
    /// A robot first heard from; its `alarm_active` (unless a journalled open alarm set it
    /// already) and its alarm and drop counters start at zero, so that a dashboard shows the
    /// robot and the first alarm or drop shows in a `rate()` or `increase()`.
    pub(crate) fn new(robot: RobotKey, rules: &[Rule], metrics: &AlerterMetrics) -> Self {
        let mut labels = RobotMetricLabels::new(robot);
        labels.zero_reasons(&metrics.scores_dropped, &[MODEL_MISMATCH]);
        let scores: Vec<RobotScoreLabels> = rules
            .iter()
            .map(|r| RobotScoreLabels { robot: labels.name().to_string(), score: r.name().to_string() })
            .collect();
        for s in &scores {
            drop(metrics.alarmed.get_or_create(s));
            drop(metrics.raised.get_or_create(s));
            drop(metrics.cleared.get_or_create(s));
        }
        Self { labels, scores }
    }

    pub(crate) fn name(&self) -> &str {
        self.labels.name()
    }

    pub(crate) fn reason(&mut self, reason: &str) -> &RobotReasonLabels {
        self.labels.reason(reason)
    }
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)] // a test: a failed unwrap is a failed test

    use wmwatch_proto::codec::MAGIC;
    use wmwatch_proto::messages::{MessageKind, Score, ScoreSample};

    use super::*;

    /// Every reason the counter counts, by hand: the decoder's eight, then the alerter's three.
    const BY_HAND: [&str; 11] = [
        "too_short",
        "bad_magic",
        "unsupported_version",
        "wrong_kind",
        "reserved",
        "malformed_body",
        "trailing_bytes",
        "invalid",
        "key_mismatch",
        "too_many_robots",
        "model_mismatch",
    ];

    #[test]
    fn the_drop_counter_help_lists_the_reasons_it_counts() {
        let mut registry = Registry::default();
        let m = AlerterMetrics::register(&mut registry);
        // A family shows (help included) once it has a series.
        m.scores_dropped.get_or_create(&RobotReasonLabels { robot: "r".into(), reason: "bad_magic".into() }).inc();
        let mut text = String::new();
        prometheus_client::encoding::text::encode(&mut text, &registry).unwrap();
        let help = text
            .lines()
            .find(|l| l.starts_with("# HELP wmwatch_alerter_scores_dropped "))
            .unwrap_or_else(|| panic!("{text}"));
        let (_, list) = help.split_once("by reason: ").unwrap_or_else(|| panic!("no list of reasons: {help}"));
        assert_eq!(list.trim_end_matches('.').split(", ").collect::<Vec<_>>(), BY_HAND, "{help}");
        assert_eq!(AlerterMetrics::SCORE_DROP_REASONS, BY_HAND);
    }

    #[test]
    fn every_way_a_score_message_fails_to_decode_is_a_listed_reason() {
        let sample = ScoreSample {
            robot: "r1".parse().unwrap(),
            episode: "e".parse().unwrap(),
            sequence: 0,
            step: 0,
            capture_time_ns: 0,
            scored_time_ns: 0,
            model: 0xaa,
            members: 1,
            scores: vec![Score { name: "wm_uncertainty".into(), value: 1.0 }],
        };
        let good = wmwatch_proto::encode(&sample).unwrap();
        let envelope = |version: u8, kind: u8, reserved: u8| {
            let mut b = MAGIC.to_vec();
            b.extend([version, kind, reserved, 0]);
            b
        };
        let (v, k) = (wmwatch_proto::WIRE_VERSION, MessageKind::ScoreSample as u8);
        let mut trailing = good.clone();
        trailing.push(0);
        // members (u32) after the envelope, robot and episode (u64 length + bytes) and five u64s.
        let mut invalid = good.clone();
        let members = 8 + (8 + 2) + (8 + 1) + 5 * 8;
        assert_eq!(invalid[members..members + 4], 1u32.to_le_bytes());
        invalid[members..members + 4].copy_from_slice(&0u32.to_le_bytes());
        let cases: [&[u8]; 8] = [
            b"WMW",
            b"XMWT\x01\x05\0\0",
            &envelope(v + 1, k, 0),
            &envelope(v, MessageKind::Alarm as u8, 0),
            &envelope(v, k, 1),
            &envelope(v, k, 0),
            &trailing,
            &invalid,
        ];
        let reasons: Vec<&str> =
            cases.iter().map(|b| wmwatch_proto::decode::<ScoreSample>(b).unwrap_err().reason()).collect();
        assert_eq!(reasons, BY_HAND[..8]);
    }
}
