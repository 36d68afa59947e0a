//! The recorder's Prometheus metrics.

use prometheus_client::metrics::counter::Counter;
use prometheus_client::metrics::family::Family;
use prometheus_client::metrics::gauge::Gauge;
use prometheus_client::registry::Registry;
use wmwatch_shm::frames::SubscriberMetrics;

pub use wmwatch_runtime::metrics::ReasonLabels;

/// Every recorder metric.
#[derive(Debug, Clone)]
pub struct RecorderMetrics {
    /// Frames from shared memory (received; lost or refused by reason).
    pub frames: SubscriberMetrics,
    /// Bytes the ring buffers hold.
    pub ring_bytes: Gauge,
    /// Their bound.
    pub ring_limit_bytes: Gauge,
    /// Frames evicted before their time, by reason (`memory`).
    pub frames_evicted: Family<ReasonLabels, Counter>,
    /// Zenoh messages dropped, by reason (`malformed_score`, `malformed_alarm`, ...).
    pub messages_dropped: Family<ReasonLabels, Counter>,
    /// Clips written.
    pub clips_written: Counter,
    /// Of those, clips whose window was not all there.
    pub clips_incomplete: Counter,
    /// Clips not written, by reason.
    pub clip_errors: Family<ReasonLabels, Counter>,
    /// Clips removed by the disk bound.
    pub clips_removed: Counter,
    /// Bytes of the clips on disk.
    pub clips_bytes: Gauge,
    /// Their bound.
    pub clips_limit_bytes: Gauge,
    /// Clip queries, by result (`served`, `pending`, `unknown`, `error`).
    pub clip_queries: Family<ReasonLabels, Counter>,
}

impl RecorderMetrics {
    /// Registers every metric under `wmwatch_recorder_`.
    pub fn register(registry: &mut Registry) -> Self {
        let m = Self {
            frames: SubscriberMetrics::register(registry, "wmwatch_recorder", "frames"),
            ring_bytes: Gauge::default(),
            ring_limit_bytes: Gauge::default(),
            frames_evicted: Family::default(),
            messages_dropped: Family::default(),
            clips_written: Counter::default(),
            clips_incomplete: Counter::default(),
            clip_errors: Family::default(),
            clips_removed: Counter::default(),
            clips_bytes: Gauge::default(),
            clips_limit_bytes: Gauge::default(),
            clip_queries: Family::default(),
        };
        let r = registry;
        r.register("wmwatch_recorder_ring_bytes", "Bytes of frames the ring buffers hold", m.ring_bytes.clone());
        r.register("wmwatch_recorder_ring_limit_bytes", "Bound of the ring buffers, bytes", m.ring_limit_bytes.clone());
        r.register(
            "wmwatch_recorder_frames_evicted",
            "Frames evicted from the ring buffers before their time, by reason (memory: the host's bound)",
            m.frames_evicted.clone(),
        );
        r.register(
            "wmwatch_recorder_messages_dropped",
            "Zenoh messages dropped, by reason",
            m.messages_dropped.clone(),
        );
        r.register("wmwatch_recorder_clips_written", "Alarm clips written", m.clips_written.clone());
        r.register(
            "wmwatch_recorder_clips_incomplete",
            "Alarm clips written whose window was not all there (frames evicted, stream ended)",
            m.clips_incomplete.clone(),
        );
        r.register("wmwatch_recorder_clip_errors", "Alarm clips not written, by reason", m.clip_errors.clone());
        r.register("wmwatch_recorder_clips_removed", "Clips removed by the disk bound", m.clips_removed.clone());
        r.register("wmwatch_recorder_clips_bytes", "Bytes of the clips on disk", m.clips_bytes.clone());
        r.register(
            "wmwatch_recorder_clips_limit_bytes",
            "Bound of the clips on disk, bytes",
            m.clips_limit_bytes.clone(),
        );
        r.register("wmwatch_recorder_clip_queries", "Clip queries answered, by result", m.clip_queries.clone());
        // Present from the start, at 0.
        let _ = m.frames_evicted.get_or_create(&ReasonLabels::of("memory"));
        m
    }
}
