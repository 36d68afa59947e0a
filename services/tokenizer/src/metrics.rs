//! The tokenizer's Prometheus metrics.

use prometheus_client::encoding::EncodeLabelSet;
use prometheus_client::metrics::counter::Counter;
use prometheus_client::metrics::family::Family;
use prometheus_client::metrics::histogram::{Histogram, exponential_buckets};
use prometheus_client::registry::Registry;
use wmwatch_proto::RobotKey;
use wmwatch_runtime::metrics::{RobotLabels, RobotMetricLabels, RobotReasonLabels};
use wmwatch_shm::frames::SubscriberMetrics;

/// Stage of the per-frame latency breakdown.
#[derive(Debug, Clone, Hash, PartialEq, Eq, EncodeLabelSet)]
pub struct StageLabels {
    /// `frame_hop` (ingest publish -> taken here), `batch_wait` (taken -> batch runs),
    /// `preprocess`, `encode` (per batch), `publish`, `capture_to_latent` (end to end).
    pub stage: String,
}

/// The reasons of `frames_dropped` on every tokenizer's path, whose counters start at zero for
/// each robot seen (those of the Zenoh latents, `zenoh_*`, appear with their first drop).
pub const DROP_REASONS: [&str; 3] = ["preprocess_error", "encoder_error", "no_free_slot"];

/// Every tokenizer metric.
#[derive(Debug, Clone)]
pub struct TokenizerMetrics {
    /// Frames in (received, dropped on the shared-memory path by reason).
    pub frames: SubscriberMetrics,
    /// Frames encoded and published as latents, per robot.
    pub frames_encoded: Family<RobotLabels, Counter>,
    /// Frames dropped here, by reason (`encoder_error`, `preprocess_error`, `no_free_slot`, ...).
    pub frames_dropped: Family<RobotReasonLabels, Counter>,
    /// Views per encoder run.
    pub batch_size: Histogram,
    /// Time of one encoder run.
    pub encode_seconds: Histogram,
    /// Per-frame latency by stage.
    pub stage_seconds: Family<StageLabels, Histogram>,
}

impl TokenizerMetrics {
    /// Creates and registers the metrics under `wmwatch_tokenizer_`.
    pub fn register(registry: &mut Registry) -> Self {
        let r = registry.sub_registry_with_prefix("wmwatch_tokenizer");
        let m = Self {
            frames: SubscriberMetrics::register(r, "in", "frames"),
            frames_encoded: Family::default(),
            frames_dropped: Family::default(),
            batch_size: Histogram::new(exponential_buckets(1.0, 2.0, 11)),
            encode_seconds: Histogram::new(exponential_buckets(1e-5, 2.0, 20)),
            stage_seconds: Family::new_with_constructor(|| Histogram::new(exponential_buckets(1e-6, 2.0, 24))),
        };
        r.register("frames_encoded", "Frames encoded and published as latents", m.frames_encoded.clone());
        r.register("frames_dropped", "Frames dropped in the tokenizer, by reason", m.frames_dropped.clone());
        r.register("batch_size_views", "Camera views per encoder run", m.batch_size.clone());
        r.register("encode_seconds", "Time of one encoder run", m.encode_seconds.clone());
        r.register("stage_seconds", "Per-frame latency by pipeline stage", m.stage_seconds.clone());
        m
    }

    /// A robot's metric labels, built once when the robot is first seen; its drop counters
    /// start at zero, so that the first drop shows in a `rate()`.
    pub fn robot_labels(&self, robot: RobotKey) -> RobotMetricLabels {
        let mut labels = RobotMetricLabels::new(robot);
        labels.zero_reasons(&self.frames_dropped, &DROP_REASONS);
        labels
    }

    /// Observes one stage's latency.
    pub fn stage(&self, stage: &str, seconds: f64) {
        self.stage_seconds.get_or_create(&StageLabels { stage: stage.into() }).observe(seconds);
    }

    /// Counts a drop.
    pub fn drop(&self, robot: &str, reason: &str) {
        self.frames_dropped.get_or_create(&RobotReasonLabels { robot: robot.into(), reason: reason.into() }).inc();
    }
}
