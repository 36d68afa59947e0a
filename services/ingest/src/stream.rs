//! One robot stream: pace the source, publish in place, account for every frame.

use std::collections::BTreeMap;
use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};
use std::time::{Duration, Instant};

use wmwatch_proto::FleetId;
use wmwatch_runtime::Shutdown;
use wmwatch_runtime::log_limit::{LogLimit, PER_SAMPLE_INTERVAL};
use wmwatch_runtime::metrics::RobotLabels;
use wmwatch_shm::frames::{FramePublisher, PublishError, ShmConfig};

use crate::config::{Pacing, StreamConfig};
use crate::metrics::{DROP_REASONS, IngestMetrics};
use crate::source::{FrameSource, SourceError};

/// Live counters of a stream, read by the status task.
#[derive(Debug, Default)]
pub struct StreamCounters {
    /// Frames published.
    pub published: AtomicU64,
    /// Bytes published.
    pub bytes: AtomicU64,
    /// Frames dropped, any reason.
    pub dropped: AtomicU64,
    /// Lag of the last frame, ns.
    pub lag_ns: AtomicU64,
}

/// What a stream did, when it ends.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct StreamReport {
    /// The robot.
    pub robot: String,
    /// Frames published.
    pub published: u64,
    /// Bytes published.
    pub bytes: u64,
    /// Drops by reason.
    pub dropped: BTreeMap<String, u64>,
    /// Why the stream ended: `shutdown`, `max_frames`, `source_ended` or `error: ...`.
    pub ended: String,
}

/// Runs a stream on the calling thread until shutdown, `max_frames`, or the source ends.
pub fn run_stream(
    fleet: &FleetId,
    shm: &ShmConfig,
    cfg: &StreamConfig,
    mut source: Box<dyn FrameSource>,
    metrics: &IngestMetrics,
    counters: &Arc<StreamCounters>,
    shutdown: &Shutdown,
) -> StreamReport {
    let robot = cfg.robot.to_string();
    let mut report = StreamReport { robot: robot.clone(), ..Default::default() };
    let mut publisher = match FramePublisher::create(fleet, &cfg.robot, source.shape(), shm) {
        Ok(p) => p,
        Err(e) => {
            tracing::error!(robot, error = %e, "cannot create the frame publisher");
            report.ended = format!("error: {e}");
            return report;
        }
    };
    let labels = RobotLabels { robot: robot.clone() };
    let (published, bytes) = (
        metrics.frames_published.get_or_create(&labels).clone(),
        metrics.published_bytes.get_or_create(&labels).clone(),
    );
    let (lag_gauge, fill_hist) = (
        metrics.source_lag_seconds.get_or_create(&labels).clone(),
        metrics.fill_seconds.get_or_create(&labels).clone(),
    );
    for reason in DROP_REASONS {
        metrics.drop(&robot, reason, 0);
    }
    let count_drop = |report: &mut StreamReport, reason: &str, n: u64| {
        metrics.drop(&robot, reason, n);
        counters.dropped.fetch_add(n, Ordering::Relaxed);
        match report.dropped.get_mut(reason) {
            Some(total) => *total += n,
            None => {
                report.dropped.insert(reason.to_string(), n);
            }
        }
    };
    // Per-frame warnings, once per reason per interval (the stream is one robot's).
    let log = LogLimit::every(PER_SAMPLE_INTERVAL);

    let fps = cfg.fps.unwrap_or_else(|| source.native_fps());
    let period = Duration::from_secs_f64(1.0 / fps);
    // Slot 0 is due `phase` of a period after the stream starts (see `StreamConfig::phase`).
    let start = Instant::now() + period.mul_f64(cfg.phase);
    let mut slot: u64 = 0;
    tracing::info!(robot, shape = ?source.shape(), fps, pacing = ?cfg.pacing, phase = cfg.phase, "stream started");
    report.ended = loop {
        if shutdown.is_triggered() {
            break "shutdown".into();
        }
        if cfg.max_frames.is_some_and(|m| report.published >= m) {
            break "max_frames".into();
        }
        let mut lag = Duration::ZERO;
        if cfg.pacing != Pacing::Fast {
            let due = start + period.mul_f64(slot as f64);
            let now = Instant::now();
            if now < due {
                sleep_until(due, shutdown);
                if shutdown.is_triggered() {
                    break "shutdown".into();
                }
            } else {
                lag = now - due;
                // A camera does not wait: slots whose time has fully passed are lost. A paced
                // stream sends every slot, late.
                let missed =
                    if cfg.pacing == Pacing::Realtime { (lag.as_secs_f64() / period.as_secs_f64()) as u64 } else { 0 };
                if missed > 0 {
                    if let Some(suppressed) = log.allow("source_behind") {
                        tracing::warn!(
                            robot,
                            late_ms = lag.as_secs_f64() * 1e3,
                            skipped = missed,
                            suppressed,
                            "stream fell behind its schedule"
                        );
                    }
                    count_drop(&mut report, "source_behind", missed);
                    slot += missed;
                    lag = now.saturating_duration_since(start + period.mul_f64(slot as f64));
                }
            }
        }
        let fill_start = Instant::now();
        let result = publisher.publish_with(|w| source.fill(w));
        match result {
            Ok(Some(sent)) => {
                fill_hist.observe(fill_start.elapsed().as_secs_f64());
                published.inc();
                bytes.inc_by(sent.bytes as u64);
                lag_gauge.set(lag.as_secs_f64());
                report.published += 1;
                report.bytes += sent.bytes as u64;
                counters.published.fetch_add(1, Ordering::Relaxed);
                counters.bytes.fetch_add(sent.bytes as u64, Ordering::Relaxed);
                counters.lag_ns.store(lag.as_nanos() as u64, Ordering::Relaxed);
            }
            Ok(None) => break "source_ended".into(),
            Err(PublishError::Loan(e)) => {
                count_drop(&mut report, "no_free_slot", 1);
                tracing::debug!(robot, error = %e, "no free slot");
            }
            Err(PublishError::Source(SourceError::BadInput { reason, source })) => {
                count_drop(&mut report, reason, 1);
                if let Some(suppressed) = log.allow(reason) {
                    tracing::warn!(robot, reason, error = %source, suppressed, "dropping one bad input");
                }
            }
            Err(PublishError::Source(SourceError::Fatal { source })) => {
                tracing::error!(robot, error = %source, "source failed; stream stops");
                break format!("error: {source}");
            }
            Err(PublishError::Send(e)) => {
                count_drop(&mut report, "send_failed", 1);
                if let Some(suppressed) = log.allow("send_failed") {
                    tracing::warn!(robot, error = %e, suppressed, "send failed");
                }
            }
        }
        slot += 1;
    };
    tracing::info!(robot, published = report.published, dropped = ?report.dropped, ended = report.ended, "stream stopped");
    report
}

/// Sleeps until `due`, waking at least every 50 ms to notice shutdown.
fn sleep_until(due: Instant, shutdown: &Shutdown) {
    loop {
        let now = Instant::now();
        if now >= due || shutdown.is_triggered() {
            return;
        }
        std::thread::sleep((due - now).min(Duration::from_millis(50)));
    }
}

#[cfg(test)]
mod tests {
    use prometheus_client::registry::Registry;
    use wmwatch_proto::shm::{FrameShape, FrameWriter};
    use wmwatch_shm::frames::FrameMeta;

    use super::*;
    use crate::source::BoxError;

    /// Refuses its first `bad` inputs, then ends.
    struct BadInputs {
        bad: u64,
    }

    impl FrameSource for BadInputs {
        fn shape(&self) -> FrameShape {
            FrameShape { views: 1, height: 4, width: 4, state_dim: 0, action_dim: 0 }
        }
        fn native_fps(&self) -> f64 {
            1000.0
        }
        fn fill(&mut self, _out: &mut FrameWriter<'_>) -> Result<Option<FrameMeta>, SourceError> {
            if self.bad == 0 {
                return Ok(None);
            }
            self.bad -= 1;
            let source: BoxError = format!("record {} is corrupt", self.bad).into();
            Err(SourceError::BadInput { reason: "corrupt", source })
        }
    }

    #[test]
    fn a_burst_of_bad_inputs_logs_a_line_and_counts_every_input() {
        const N: u64 = 40;
        let fleet =
            FleetId::new(format!("ig{}-burst-{}", std::process::id(), wmwatch_runtime::monotonic_ns() % 1_000_000))
                .unwrap();
        let cfg = StreamConfig { robot: "burst-bot".parse().unwrap(), pacing: Pacing::Fast, ..StreamConfig::default() };
        let mut registry = Registry::default();
        let metrics = IngestMetrics::register(&mut registry);
        let counters = Arc::new(StreamCounters::default());
        let (report, log) = wmwatch_runtime::telemetry::capture_log(|| {
            run_stream(
                &fleet,
                &ShmConfig::default(),
                &cfg,
                Box::new(BadInputs { bad: N }),
                &metrics,
                &counters,
                &Shutdown::new(),
            )
        });
        assert_eq!(report.ended, "source_ended");
        assert_eq!(report.dropped.get("corrupt"), Some(&N));
        assert_eq!(counters.dropped.load(Ordering::Relaxed), N);
        let mut text = String::new();
        prometheus_client::encoding::text::encode(&mut text, &registry).unwrap();
        assert!(text.contains(&format!(r#"frames_dropped_total{{robot="burst-bot",reason="corrupt"}} {N}"#)), "{text}");
        let warned: Vec<&str> = log.lines().filter(|l| l.contains("dropping one bad input")).collect();
        // One line for the burst (two if the machine is slow enough for the 10 s interval to pass).
        assert!((1..=2).contains(&warned.len()), "{log}");
        assert!(warned[0].contains("suppressed=0") && warned[0].contains("record 39 is corrupt"), "{log}");
    }

    #[test]
    fn a_stream_keeps_its_phase_of_the_frame_period() {
        // At 20 fps (50 ms a frame) and phase 0.5, the two frames are due 25 and 75 ms after the
        // start; at phase 0 they would be due at 0 and 50 ms.
        let fleet =
            FleetId::new(format!("ig{}-phase-{}", std::process::id(), wmwatch_runtime::monotonic_ns() % 1_000_000))
                .unwrap();
        let robot: wmwatch_proto::RobotId = "phase-bot".parse().unwrap();
        let cfg = StreamConfig {
            robot: robot.clone(),
            fps: Some(20.0),
            max_frames: Some(2),
            phase: 0.5,
            ..StreamConfig::default()
        };
        let shape = FrameShape { views: 1, height: 8, width: 8, state_dim: 2, action_dim: 2 };
        let mut registry = Registry::default();
        let metrics = IngestMetrics::register(&mut registry);
        let counters = Arc::new(StreamCounters::default());
        let start = Instant::now();
        let report = run_stream(
            &fleet,
            &ShmConfig::default(),
            &cfg,
            Box::new(crate::source::pattern::PatternSource::new(&robot, shape, 0)),
            &metrics,
            &counters,
            &Shutdown::new(),
        );
        let took = start.elapsed();
        assert_eq!((report.ended.as_str(), report.published), ("max_frames", 2), "{report:?}");
        assert!(took >= Duration::from_millis(75), "the second frame went out {took:?} after the start");
    }
}
