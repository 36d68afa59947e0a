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
            "Score samples refused, by reason (malformed, model_mismatch)",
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
        labels.zero_reasons(&metrics.scores_dropped, &["model_mismatch"]);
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
