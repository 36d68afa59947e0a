//! `wmwatch-tokenizer`: frames from shared memory through a frozen ONNX image encoder into
//! latents in shared memory.
//!
//! Frames of every robot of the fleet are taken from `wmwatch/<fleet>/frames`, each view is
//! resized to the encoder's input and converted to f32 CHW in [-1, 1] straight into the input
//! tensor, views of several frames and robots are batched (up to `max_batch` views, waiting at
//! most `max_wait_ms`), and each frame's `[V, C, h, w]` latents (C: the encoder's channel
//! count), with its state and action, are written in place into `wmwatch/<fleet>/latents`. A liveliness token
//! `wmwatch/<fleet>/<robot>/alive/tokenizer` is declared for every robot seen; Prometheus
//! metrics on `/metrics` (default 127.0.0.1:9102).

pub mod cli;
mod launch;
pub use launch::launch;
pub mod config;
pub mod metrics;
pub mod worker;

use std::time::Duration;

use anyhow::Context;
use wmwatch_encoder::{Encoder, EncoderOptions, ExecutionProvider};
use wmwatch_proto::keys::{self, ServiceKind};
use wmwatch_runtime::{SharedRegistry, Shutdown};

pub use config::{EncoderConfig, TokenizerConfig};
/// Which encoder a config names and where its file is (ONNX-Runtime-free, shared with the scorer).
pub use wmwatch_encoder_config::{model_path, models_dir, shipped_encoder_name};
pub use worker::WorkerReport;

// Every channel count an encoder may have fits the latent header and layout.
const _: () = assert!(wmwatch_encoder::MAX_LATENT_CHANNELS == wmwatch_proto::latent::MAX_CHANNELS as usize);

/// Loads the encoder a config names, checking its shapes.
pub fn load_encoder(cfg: &EncoderConfig, max_batch: usize) -> anyhow::Result<Encoder> {
    let path = model_path(cfg)?;
    let provider = match cfg.provider.as_str() {
        "cuda" => ExecutionProvider::Cuda { device: 0 },
        _ => ExecutionProvider::Cpu,
    };
    let options = EncoderOptions {
        threads: cfg.threads,
        provider,
        batch: Some(max_batch),
        run_frames: cfg.run_frames,
        ort_library: cfg.ort_library.clone(),
        ..EncoderOptions::default()
    };
    Encoder::load(&path, &options).with_context(|| format!("cannot load the encoder {}", path.display()))
}

/// Runs the tokenizer until `shutdown`.
pub async fn run(
    config: TokenizerConfig,
    registry: SharedRegistry,
    shutdown: Shutdown,
) -> anyhow::Result<WorkerReport> {
    config.validate()?;
    // Load (and check) the encoder before anything is opened.
    let encoder = load_encoder(&config.encoder, config.max_batch)?;
    let metrics = metrics::TokenizerMetrics::register(&mut registry.lock().unwrap_or_else(|p| p.into_inner()));
    if let Some(addr) = config.service.metrics_listen {
        wmwatch_runtime::metrics::serve(addr, registry.clone(), shutdown.clone()).await?;
    }
    let session = config.service.zenoh.open().await?;
    let fleet = config.service.fleet.clone();
    let (robots_tx, mut robots_rx) = tokio::sync::mpsc::unbounded_channel::<String>();
    let (ready_tx, mut ready_rx) = tokio::sync::oneshot::channel::<()>();
    // Latents for Zenoh, when asked for: a bounded queue, so a slow network drops (and counts)
    // samples instead of holding up the encoder.
    let (zenoh_tx, mut zenoh_rx) = match config.zenoh_latents {
        true => {
            let (tx, rx) = tokio::sync::mpsc::channel(config.zenoh_queue);
            (Some(tx), Some(rx))
        }
        false => (None, None),
    };
    let worker = {
        let (fleet, shm, stop) = (fleet.clone(), config.shm.clone(), shutdown.clone());
        let (max_batch, max_wait) = (config.max_batch, Duration::from_secs_f64(config.max_wait_ms / 1e3));
        let worker_metrics = metrics.clone();
        std::thread::Builder::new().name("tokenizer".into()).spawn(move || {
            let r = worker::run_worker(
                &fleet,
                &shm,
                encoder,
                max_batch,
                max_wait,
                &worker_metrics,
                &stop,
                zenoh_tx.as_ref(),
                || {
                    let _ = ready_tx.send(());
                },
                |robot| {
                    let _ = robots_tx.send(robot.to_string());
                },
            );
            stop.trigger();
            r
        })?
    };
    let mut tokens = Vec::new();
    // Declared once the worker's endpoints are open (None until then, or if it never opens them).
    let mut ready: Option<zenoh::liveliness::LivelinessToken> = None;
    let mut waiting_ready = true;
    let mut publishers: std::collections::HashMap<wmwatch_proto::RobotKey, zenoh::pubsub::Publisher<'static>> =
        std::collections::HashMap::new();
    let log = wmwatch_runtime::log_limit::LogLimit::every(wmwatch_runtime::log_limit::PER_SAMPLE_INTERVAL);
    loop {
        tokio::select! {
            _ = shutdown.wait() => break,
            opened = &mut ready_rx, if waiting_ready => {
                waiting_ready = false;
                if opened.is_ok() {
                    match wmwatch_runtime::ready::declare(&session, &fleet, ServiceKind::Tokenizer).await {
                        Ok(t) => ready = Some(t),
                        Err(e) => tracing::warn!(error = format!("{e:#}"), "cannot declare readiness"),
                    }
                }
            }
            sample = async { zenoh_rx.as_mut()?.recv().await }, if zenoh_rx.is_some() => {
                let Some(sample) = sample else { break };
                let robot = wmwatch_proto::RobotKey::new(&sample.robot);
                if let Err(e) = publish_latents(&session, &fleet, &mut publishers, &sample).await {
                    metrics.drop(sample.robot.as_str(), "zenoh_error");
                    if let Some(suppressed) = log.allow((robot, "zenoh")) {
                        tracing::warn!(robot = %sample.robot, error = format!("{e:#}"), suppressed, "cannot publish latents on Zenoh");
                    }
                }
            }
            robot = robots_rx.recv() => {
                let Some(robot) = robot else { break };
                let Ok(robot) = robot.parse() else { continue };
                let key = keys::liveliness_key(&fleet, &robot, ServiceKind::Tokenizer);
                match session.liveliness().declare_token(key.clone()).await {
                    Ok(t) => tokens.push(t),
                    Err(e) => tracing::warn!(key, error = %e, "cannot declare liveliness"),
                }
            }
        }
    }
    let report = tokio::task::spawn_blocking(move || worker.join())
        .await?
        .map_err(|_| anyhow::anyhow!("the tokenizer thread panicked"))??;
    drop(ready);
    drop(tokens);
    drop(publishers);
    session.close().await.ok();
    tracing::info!(?report, "tokenizer stopped");
    Ok(report)
}

/// Puts one latent sample on `wmwatch/<fleet>/<robot>/latents` (a publisher per robot, made
/// on its first sample).
async fn publish_latents(
    session: &zenoh::Session,
    fleet: &wmwatch_proto::FleetId,
    publishers: &mut std::collections::HashMap<wmwatch_proto::RobotKey, zenoh::pubsub::Publisher<'static>>,
    sample: &wmwatch_proto::messages::LatentSample,
) -> anyhow::Result<()> {
    let robot = wmwatch_proto::RobotKey::new(&sample.robot);
    let publisher = match publishers.entry(robot) {
        std::collections::hash_map::Entry::Occupied(p) => p.into_mut(),
        std::collections::hash_map::Entry::Vacant(slot) => {
            let key = keys::robot_key(fleet, &sample.robot, keys::Leaf::Latents);
            let p = session
                .declare_publisher(key.clone())
                .congestion_control(zenoh::qos::CongestionControl::Block)
                .await
                .map_err(anyhow::Error::from_boxed)
                .with_context(|| format!("publisher {key}"))?;
            slot.insert(p)
        }
    };
    let bytes = wmwatch_proto::encode(sample)?;
    publisher.put(bytes).await.map_err(anyhow::Error::from_boxed).context("publishing latents")
}
