//! `wmwatch-view`: the live view in Foxglove (`wmwatch view`).
//!
//! A Foxglove WebSocket server (the Foxglove SDK's, on loopback by default, `wss://` with a
//! TLS identity) streams, for the robots it shows, per robot:
//!
//! | topic | encoding | what |
//! |---|---|---|
//! | `/<robot>/scores` | JSON (`wmwatch.Scores`) | every score of a step; with a thresholds file, each rule's filtered statistic and threshold |
//! | `/<robot>/alarm` | JSON (`wmwatch.Alarm`) | alarms raised and cleared, as the alerter publishes them |
//! | `/<robot>/alive` | JSON (`wmwatch.Alive`) | which of the robot's stages hold their liveliness token, and the alerter's |
//! | `/<robot>/camera/<view>` | protobuf `foxglove.RawImage` | camera views, downscaled, at a chosen rate (only with frames) |
//! | `/alarms` | protobuf `foxglove.Log` | every shown robot's alarms as log lines |
//!
//! Scores, alarms and liveliness come from Zenoh, so the view runs wherever its Zenoh identity
//! may subscribe to them; frames come from the host's shared memory, so only a view on the
//! robot's host has them. The view only subscribes: the readers queue what they get on a
//! bounded queue ([`intake`]) that drops its oldest when full (counted), and each client's
//! queue in the SDK drops that client's oldest, so a slow viewer loses its own messages and
//! slows neither Zenoh nor shared memory nor any other viewer.

mod config;
mod image;
mod intake;
mod messages;
mod metrics;
mod publish;
mod sources;

pub use config::{Checked, DEFAULT_PORT, TlsPem, ViewConfig};
pub use image::{Rgb8, downscale};
pub use messages::{AlarmMessage, AliveMessage, ScoresMessage, Time};
pub use metrics::ViewMetrics;
pub use publish::{ALARMS_LOG_TOPIC, camera_topic, topic};

use std::net::SocketAddr;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};
use std::time::Duration;

use anyhow::Context as _;
use wmwatch_runtime::{SharedRegistry, Shutdown};

use crate::publish::{Input, Publisher};
use crate::sources::{FrameReader, ZenohReaders};

/// What the view did.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct ViewReport {
    /// Score samples read.
    pub scores: u64,
    /// Alarms read.
    pub alarms: u64,
    /// Frames read and shrunk.
    pub frames: u64,
    /// Messages dropped before the server, for any reason.
    pub dropped: u64,
}

/// A started view: the server listens, the readers read.
#[derive(Debug)]
pub struct View {
    addr: SocketAddr,
    tls: bool,
    server: foxglove::WebSocketServerHandle,
    session: zenoh::Session,
    zenoh_readers: ZenohReaders,
    frames: Option<std::thread::JoinHandle<()>>,
    publisher: std::thread::JoinHandle<()>,
    outlet: Arc<intake::Outlet<Input>>,
    clients: Arc<AtomicUsize>,
    stop: Arc<AtomicBool>,
    metrics: ViewMetrics,
}

impl View {
    /// Validates `config`, starts the server, opens Zenoh (and shared memory with frames) and
    /// starts reading. The metrics go into `registry` (served at `metrics_listen` if set).
    pub async fn start(config: &ViewConfig, registry: SharedRegistry, shutdown: &Shutdown) -> anyhow::Result<View> {
        let checked = config.validate()?;
        let metrics = ViewMetrics::register(&mut registry.lock().unwrap_or_else(|p| p.into_inner()));
        if let Some(addr) = config.service.metrics_listen {
            wmwatch_runtime::metrics::serve(addr, registry.clone(), shutdown.clone()).await?;
        }
        if !config.listen.ip().is_loopback() && checked.tls.is_none() {
            tracing::warn!(listen = %config.listen, "the view listens beyond loopback without TLS: anyone who reaches the port sees the fleet");
        }
        // A context of its own: channels of this view reach this server only.
        let ctx = foxglove::Context::new();
        let mut server = foxglove::WebSocketServer::new()
            .name("wmwatch view")
            .context(&ctx)
            .bind(config.listen.ip().to_string(), config.listen.port())
            .message_backlog_size(config.client_backlog);
        let tls = checked.tls.is_some();
        if let Some(t) = checked.tls {
            server = server.tls(foxglove::websocket::TlsIdentity { cert: t.cert, key: t.key });
        }
        let server = server.start().await.with_context(|| {
            format!("cannot start the Foxglove WebSocket server on {} (listen; tls_cert, tls_key)", config.listen)
        })?;
        let addr = SocketAddr::new(config.listen.ip(), server.port());

        let (intake, outlet) = intake::bounded::<Input>(config.queue, config.frame_queue, metrics.clone());
        let outlet = Arc::new(outlet);
        let stop = Arc::new(AtomicBool::new(false));
        let clients = Arc::new(AtomicUsize::new(0));
        let mut publisher = Publisher::new(ctx, metrics.clone(), config.max_robots, checked.thresholds.as_ref());
        let publisher = {
            let outlet = outlet.clone();
            std::thread::Builder::new()
                .name("view-publish".into())
                .spawn(move || {
                    while let Ok(next) = outlet.next(Duration::from_millis(200)) {
                        if let Some(input) = next {
                            publisher.handle(input);
                        }
                        publisher.tick();
                    }
                })
                .context("cannot start the view's publishing thread")?
        };
        let frames = if config.frames {
            let reader = FrameReader {
                fleet: config.service.fleet.clone(),
                shm: config.shm.clone(),
                robots: config.robots.clone(),
                max_robots: config.max_robots,
                frame_rate_hz: config.frame_rate_hz,
                downscale: config.downscale,
                clients: clients.clone(),
                stop: stop.clone(),
            };
            Some(reader.spawn(intake.clone())?)
        } else {
            None
        };
        let session = config.service.zenoh.open().await?;
        let zenoh_readers = sources::subscribe(&session, &config.service.fleet, &config.robots, &intake).await?;
        tracing::info!(%addr, tls, fleet = %config.service.fleet, frames = config.frames, "live view serving");
        Ok(View { addr, tls, server, session, zenoh_readers, frames, publisher, outlet, clients, stop, metrics })
    }

    /// The address the server listens on (its port, when the config asked for port 0).
    pub fn addr(&self) -> SocketAddr {
        self.addr
    }

    /// The WebSocket URL a client connects to (`ws://` or `wss://`).
    pub fn url(&self) -> String {
        format!("{}://{}", if self.tls { "wss" } else { "ws" }, self.addr)
    }

    /// The link that opens this view in the Foxglove app.
    pub fn app_url(&self) -> String {
        self.server.app_url().to_string()
    }

    /// The view's metrics.
    pub fn metrics(&self) -> &ViewMetrics {
        &self.metrics
    }

    /// Serves until `shutdown`, then stops the readers, the server and the session.
    pub async fn run(self, shutdown: Shutdown) -> anyhow::Result<ViewReport> {
        let mut tick = tokio::time::interval(Duration::from_millis(250));
        loop {
            tokio::select! {
                _ = shutdown.wait() => break,
                _ = tick.tick() => {
                    let n = self.server.client_count();
                    self.clients.store(n, Ordering::Relaxed);
                    self.metrics.clients.set(n as i64);
                }
            }
        }
        self.stop.store(true, Ordering::Relaxed);
        drop(self.zenoh_readers);
        if let Some(t) = self.frames {
            let _ = tokio::task::spawn_blocking(move || t.join()).await;
        }
        self.outlet.close();
        let publisher = self.publisher;
        let _ = tokio::task::spawn_blocking(move || publisher.join()).await;
        // A client that reads nothing would hold a graceful close for ever: give the clients
        // a moment, then drop them.
        if tokio::time::timeout(Duration::from_secs(2), self.server.stop().wait()).await.is_err() {
            tracing::info!("a client did not take the close in 2 s; dropped");
        }
        self.session.close().await.ok();
        let m = &self.metrics;
        let report = ViewReport {
            scores: m.received("score"),
            alarms: m.received("alarm"),
            frames: m.received("frame"),
            dropped: ViewMetrics::DROP_REASONS.iter().map(|r| m.dropped(r)).sum(),
        };
        tracing::info!(?report, "live view stopped");
        Ok(report)
    }
}

/// Starts the view and serves until `shutdown`; `started` is told the view's WebSocket URL
/// once it listens.
pub async fn run(
    config: ViewConfig,
    registry: SharedRegistry,
    shutdown: Shutdown,
    started: impl FnOnce(&View),
) -> anyhow::Result<ViewReport> {
    let view = View::start(&config, registry, &shutdown).await?;
    started(&view);
    view.run(shutdown).await
}
