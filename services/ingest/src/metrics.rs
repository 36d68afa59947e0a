//! The ingest service's Prometheus metrics.

use std::sync::atomic::AtomicU64;

use prometheus_client::metrics::counter::Counter;
use prometheus_client::metrics::family::Family;
use prometheus_client::metrics::gauge::Gauge;
use prometheus_client::metrics::histogram::{Histogram, exponential_buckets};
use prometheus_client::registry::Registry;
use wmwatch_runtime::metrics::{RobotLabels, RobotReasonLabels};

/// The drop reasons of every stream, whose counters each stream starts at zero (a bad input's
/// reason is the source's, and its counter appears with the first one).
pub const DROP_REASONS: [&str; 3] = ["source_behind", "no_free_slot", "send_failed"];

/// Every ingest metric, labelled by robot (and reason for drops).
#[derive(Debug, Clone)]
pub struct IngestMetrics {
    /// Frames published into shared memory.
    pub frames_published: Family<RobotLabels, Counter>,
    /// Payload bytes published.
    pub published_bytes: Family<RobotLabels, Counter>,
    /// Frames not published, by reason.
    pub frames_dropped: Family<RobotReasonLabels, Counter>,
    /// How late the last frame was against its schedule.
    pub source_lag_seconds: Family<RobotLabels, Gauge<f64, AtomicU64>>,
    /// Time the source took to write one frame into its slot.
    pub fill_seconds: Family<RobotLabels, Histogram>,
}

impl IngestMetrics {
    /// Creates and registers the metrics.
    pub fn register(registry: &mut Registry) -> Self {
        let m = Self {
            frames_published: Family::default(),
            published_bytes: Family::default(),
            frames_dropped: Family::default(),
            source_lag_seconds: Family::default(),
            fill_seconds: Family::new_with_constructor(|| Histogram::new(exponential_buckets(1e-5, 2.0, 18))),
        };
        let r = registry.sub_registry_with_prefix("wmwatch_ingest");
        r.register("frames_published", "Frames published into shared memory", m.frames_published.clone());
        r.register("published_bytes", "Frame payload bytes published into shared memory", m.published_bytes.clone());
        r.register(
            "frames_dropped",
            "Frames not published, by reason (source_behind: schedule missed; no_free_slot: all slots loaned; \
             bad_input: the source refused one input; send_failed)",
            m.frames_dropped.clone(),
        );
        r.register(
            "source_lag_seconds",
            "Delay of the last published frame behind its schedule",
            m.source_lag_seconds.clone(),
        );
        r.register("fill_seconds", "Time for the source to write one frame in place", m.fill_seconds.clone());
        m
    }

    /// Counts `n` drops of `robot` for `reason`.
    pub fn drop(&self, robot: &str, reason: &str, n: u64) {
        self.frames_dropped.get_or_create(&RobotReasonLabels { robot: robot.into(), reason: reason.into() }).inc_by(n);
    }
}
