//! The scorer's metrics, registered under `wmwatch_scorer_` where the service is built.

use prometheus_client::metrics::counter::Counter;
use prometheus_client::metrics::family::Family;
use prometheus_client::metrics::histogram::{Histogram, exponential_buckets};
use prometheus_client::registry::Registry;
use wmwatch_runtime::metrics::{RobotLabels, RobotReasonLabels};
use wmwatch_shm::RobotMetricLabels;
use wmwatch_shm::frames::SubscriberMetrics;

/// The reasons of `latents_dropped`, whose counters start at zero for each robot seen.
pub const DROP_REASONS: [&str; 4] = ["encoder_mismatch", "shape_mismatch", "score_error", "queue_full"];

/// Every scorer metric.
#[derive(Debug, Clone)]
pub struct ScorerMetrics {
    /// Latents in (received, lost or malformed on the shared-memory path).
    pub latents: SubscriberMetrics,
    /// Latents taken from Zenoh (`latents_from = "zenoh"`), per robot.
    pub zenoh_latents: Family<RobotLabels, Counter>,
    /// Latents refused here (encoder or shape mismatch, scoring errors).
    pub latents_dropped: Family<RobotReasonLabels, Counter>,
    /// Score samples published.
    pub scores_published: Family<RobotLabels, Counter>,
    /// Robots per scoring batch.
    pub batch_robots: Histogram,
    /// Time to score one batch.
    pub forward_seconds: Histogram,
    /// Capture of the frame to its scores published.
    pub capture_to_score_seconds: Histogram,
    /// Baseline scores that failed, by robot and method (the step's other scores go out).
    pub baseline_errors: Family<RobotReasonLabels, Counter>,
    /// Time of one baseline's score of one step.
    pub baseline_seconds: Histogram,
}

impl ScorerMetrics {
    /// Creates and registers the metrics under `wmwatch_scorer_`.
    pub fn register(registry: &mut Registry) -> Self {
        let r = registry.sub_registry_with_prefix("wmwatch_scorer");
        let m = Self {
            latents: SubscriberMetrics::register(r, "in", "latents"),
            zenoh_latents: Family::default(),
            latents_dropped: Family::default(),
            scores_published: Family::default(),
            batch_robots: Histogram::new(exponential_buckets(1.0, 2.0, 12)),
            forward_seconds: Histogram::new(exponential_buckets(1e-5, 2.0, 20)),
            capture_to_score_seconds: Histogram::new(exponential_buckets(1e-5, 2.0, 22)),
            baseline_errors: Family::default(),
            baseline_seconds: Histogram::new(exponential_buckets(1e-6, 2.0, 24)),
        };
        r.register("baseline_errors", "Baseline scores that failed, by method (reason)", m.baseline_errors.clone());
        r.register("baseline_seconds", "Time of one baseline's score of one step", m.baseline_seconds.clone());
        r.register("zenoh_latents", "Latent samples taken from Zenoh", m.zenoh_latents.clone());
        r.register("latents_dropped", "Latents refused by the scorer, by reason", m.latents_dropped.clone());
        r.register("scores_published", "Score samples published", m.scores_published.clone());
        r.register("batch_robots", "Robots per scoring batch", m.batch_robots.clone());
        r.register("forward_seconds", "Time to score one batch through the world model", m.forward_seconds.clone());
        r.register(
            "capture_to_score_seconds",
            "Frame capture to its scores published",
            m.capture_to_score_seconds.clone(),
        );
        m
    }

    /// Counts a latent sample of the robot of `labels` refused for `reason`.
    pub(crate) fn drop(&self, labels: &mut RobotMetricLabels, reason: &str) {
        self.latents_dropped.get_or_create(labels.reason(reason)).inc();
    }
}
