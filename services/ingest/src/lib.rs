//! `wmwatch-ingest`: camera ingest.
//!
//! Each configured robot stream runs on its own thread: the stream's [`source::FrameSource`]
//! writes every frame in place into a slot loaned from the fleet's iceoryx2 frame service,
//! paced in real time or as fast as possible. Each stream holds a Zenoh liveliness token
//! (`wmwatch/<fleet>/<robot>/alive/ingest`) and publishes a [`StreamStatus`] every
//! `status_interval_ms` on `wmwatch/<fleet>/<robot>/status`; Prometheus metrics are served on
//! `/metrics`.
//!
//! The subscriber side (what the tokenizer and `wmwatch frames` use) is
//! [`wmwatch_shm::frames::FrameSubscriber`], re-exported here.

pub mod cli;
mod launch;
pub use launch::launch;
pub mod config;
pub mod gst;
pub mod metrics;
pub mod replay;
pub mod ros2;
pub mod sim;
pub mod source;
pub mod stream;

use std::sync::Arc;
use std::sync::atomic::Ordering;
use std::time::{Duration, Instant};

use anyhow::Context;
use wmwatch_proto::keys::{self, Leaf, ServiceKind};
use wmwatch_proto::messages::StreamStatus;
use wmwatch_runtime::{SharedRegistry, Shutdown};

pub use config::{IngestConfig, Pacing, SourceSpec, StreamConfig};
pub use source::{FrameSource, SourceError};
pub use stream::StreamReport;
pub use wmwatch_shm::frames::{FrameSubscriber, Received};

/// What the service did, when it returns.
#[derive(Debug, Clone, Default)]
pub struct IngestReport {
    /// One entry per stream.
    pub streams: Vec<StreamReport>,
}

/// Runs the ingest service with the sources its config names, until `shutdown` or until every
/// stream has ended.
pub async fn run(config: IngestConfig, registry: SharedRegistry, shutdown: Shutdown) -> anyhow::Result<IngestReport> {
    config.validate()?;
    let mut sources = Vec::with_capacity(config.streams.len());
    for (i, s) in config.streams.iter().enumerate() {
        let src = source::build(s)
            .map_err(anyhow::Error::from_boxed)
            .with_context(|| format!("streams[{i}] (robot {})", s.robot))?;
        sources.push(src);
    }
    run_with_sources(config, sources, registry, shutdown).await
}

/// Runs the service with caller-provided sources, one per `config.streams` entry, in order
/// (the plug-in point for embedders and tests).
pub async fn run_with_sources(
    config: IngestConfig,
    sources: Vec<Box<dyn FrameSource>>,
    registry: SharedRegistry,
    shutdown: Shutdown,
) -> anyhow::Result<IngestReport> {
    config.validate()?;
    anyhow::ensure!(
        sources.len() == config.streams.len(),
        "{} sources for {} streams",
        sources.len(),
        config.streams.len()
    );
    let mut shm_bytes = 0;
    for (i, (s, src)) in config.streams.iter().zip(&sources).enumerate() {
        if let Some(declared) = s.source.shape() {
            anyhow::ensure!(
                src.shape() == declared,
                "streams[{i}] (robot {}): the source produces {:?}, the config declares {declared:?}",
                s.robot,
                src.shape(),
            );
        }
        src.shape().validate().with_context(|| format!("streams[{i}] (robot {})", s.robot))?;
        shm_bytes += config.shm.publisher_segment_bytes(&src.shape());
    }
    config.check_shm_budget(shm_bytes)?;
    let metrics = metrics::IngestMetrics::register(&mut registry.lock().unwrap_or_else(|p| p.into_inner()));
    if let Some(addr) = config.service.metrics_listen {
        wmwatch_runtime::metrics::serve(addr, registry.clone(), shutdown.clone()).await?;
    }
    let session = config.service.zenoh.open().await?;
    let fleet = config.service.fleet.clone();

    // Streams stop on the service's shutdown, or when the service itself is done.
    let streams_stop = Shutdown::new();
    {
        let (outer, inner) = (shutdown.clone(), streams_stop.clone());
        tokio::spawn(async move {
            outer.wait().await;
            inner.trigger();
        });
    }

    let mut tokens = Vec::new();
    let mut status_publishers = Vec::new();
    let mut handles = Vec::new();
    let mut all_counters = Vec::new();
    for (stream_cfg, source) in config.streams.iter().cloned().zip(sources) {
        let live = keys::liveliness_key(&fleet, &stream_cfg.robot, ServiceKind::Ingest);
        tokens.push(
            session
                .liveliness()
                .declare_token(live.clone())
                .await
                .map_err(anyhow::Error::from_boxed)
                .with_context(|| format!("liveliness token {live}"))?,
        );
        let status_key = keys::robot_key(&fleet, &stream_cfg.robot, Leaf::Status);
        status_publishers.push(
            session
                .declare_publisher(status_key.clone())
                .await
                .map_err(anyhow::Error::from_boxed)
                .with_context(|| format!("publisher {status_key}"))?,
        );
        let counters = Arc::new(stream::StreamCounters::default());
        all_counters.push((stream_cfg.robot.clone(), counters.clone()));
        let (fleet, shm, metrics, stop) = (fleet.clone(), config.shm.clone(), metrics.clone(), streams_stop.clone());
        let handle = std::thread::Builder::new()
            .name(format!("ingest-{}", stream_cfg.robot))
            .spawn(move || stream::run_stream(&fleet, &shm, &stream_cfg, source, &metrics, &counters, &stop))
            .context("cannot spawn a stream thread")?;
        handles.push(handle);
    }
    tracing::info!(fleet = %fleet, streams = handles.len(), "ingest running");
    tokens.push(wmwatch_runtime::ready::declare(&session, &fleet, ServiceKind::Ingest).await?);

    // Status: one StreamStatus per stream per interval, until every stream has ended.
    let interval = Duration::from_millis(config.status_interval_ms);
    // Per stream: frames and time at the last rate sample, and that rate.
    let mut last: Vec<(u64, Instant, f64)> = all_counters.iter().map(|_| (0, Instant::now(), 0.0)).collect();
    // A failing status publish repeats every interval: log it once per stream per 10 s.
    let status_log = wmwatch_runtime::log_limit::LogLimit::every(wmwatch_runtime::log_limit::PER_SAMPLE_INTERVAL);
    let mut ticker = tokio::time::interval(interval);
    ticker.tick().await;
    while !handles.iter().all(|h| h.is_finished()) {
        tokio::select! {
            _ = ticker.tick() => {}
            _ = streams_stop.wait() => {}
        }
        for (i, (robot, c)) in all_counters.iter().enumerate() {
            let published = c.published.load(Ordering::Relaxed);
            let now = Instant::now();
            let dt = now.duration_since(last[i].1);
            // The final report after a stop comes early: keep the last full-interval rate.
            if dt >= interval / 2 {
                last[i] = (published, now, (published - last[i].0) as f64 / dt.as_secs_f64());
            }
            let rate = last[i].2;
            let status = StreamStatus {
                robot: robot.clone(),
                time_ns: wmwatch_runtime::unix_time_ns(),
                frames_published: published,
                bytes_published: c.bytes.load(Ordering::Relaxed),
                frames_dropped: c.dropped.load(Ordering::Relaxed),
                rate_hz: rate,
                source_lag_seconds: c.lag_ns.load(Ordering::Relaxed) as f64 * 1e-9,
            };
            tracing::debug!(?status, "stream status");
            match wmwatch_proto::encode(&status) {
                Ok(bytes) => {
                    if let Err(e) = status_publishers[i].put(bytes).await
                        && let Some(suppressed) = status_log.allow((i, "publish"))
                    {
                        tracing::warn!(robot = %robot, error = %e, suppressed, "cannot publish status");
                    }
                }
                Err(e) => {
                    if let Some(suppressed) = status_log.allow((i, "encode")) {
                        tracing::warn!(robot = %robot, error = %e, suppressed, "cannot encode status");
                    }
                }
            }
        }
        if streams_stop.is_triggered() {
            break;
        }
    }
    streams_stop.trigger();
    let mut report = IngestReport::default();
    for h in handles {
        let r = tokio::task::spawn_blocking(move || h.join()).await?;
        report.streams.push(r.map_err(|_| anyhow::anyhow!("a stream thread panicked"))?);
    }
    drop(tokens);
    drop(status_publishers);
    if let Err(e) = session.close().await {
        tracing::debug!(error = %e, "closing the Zenoh session");
    }
    Ok(report)
}
