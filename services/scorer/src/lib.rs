//! `wmwatch-scorer`: latents from shared memory through the world model into the paper's
//! non-conformity scores, per robot, batched across robots.
//!
//! Each robot has a streaming [`ScoreState`](wmwatch_model::ScoreState) (its history window,
//! reset on a new episode). Latents of many robots are gathered (one per robot per batch, at
//! most `max_batch`, waiting at most `max_wait_ms`) and scored together (`score_batch`); each
//! robot's [`ScoreSample`] (`wm_uncertainty`, and `wm_prediction_error` from its second step
//! on) goes out on Zenoh at `wmwatch/<fleet>/<robot>/score` (reliable, blocking) and into
//! iceoryx2 at `wmwatch/<fleet>/scores`. Latents of another encoder or shape than the model's
//! are dropped and counted. Metrics on `/metrics` (default 127.0.0.1:9103).
//!
//! The parts: the metrics ([`ScorerMetrics`]); the per-robot state (`robot`); the scoring loop
//! ([`run_worker`]); loading the model and baselines ([`load`], [`load_baselines`]); latents over
//! Zenoh ([`subscribe_latents`]); and [`run`], which ties them to Zenoh.
//!
//! Baselines (`baselines`, method directories of `wmwatch baseline train`) are scored per robot
//! beside the world model, each from its own stream, and their scores join the same Zenoh
//! sample; a method in pixel space gets the step's frame from the frame service.

pub mod cli;
pub mod config;
mod launch;
pub use launch::launch;
mod load;
mod metrics;
mod robot;
mod subscription;
mod worker;

use std::collections::HashMap;
use std::collections::hash_map::Entry;

use anyhow::Context;
use wmwatch_proto::RobotKey;
use wmwatch_proto::keys::{self, Leaf, ServiceKind};
use wmwatch_proto::messages::ScoreSample;
use wmwatch_runtime::log_limit::{LogLimit, PER_SAMPLE_INTERVAL};
use wmwatch_runtime::{SharedRegistry, Shutdown};

pub use config::{LatentSource, ScorerConfig, ScoringPath};
pub use load::{load, load_baselines};
pub use metrics::{DROP_REASONS, ScorerMetrics};
pub use subscription::subscribe_latents;
use worker::run_worker_ready;
pub use worker::{ScorerReport, run_worker};

/// Sets up a scoring process; call it at the top of `main`, before any other thread exists.
///
/// - candle's matmul runs on one thread unless `RAYON_NUM_THREADS` is set: at the world model's
///   sizes a second thread makes a step slower (README, world-model bench) and it leaves a core
///   to the other stages. candle reads the variable at every matmul.
/// - the allocator keeps freed memory ([`wmwatch_model::retain_freed_memory`]), so a step's
///   activations are not page-faulted in afresh at every step.
///
/// # Safety
///
/// It sets an environment variable ([`std::env::set_var`]): call it before any other thread
/// starts (first thing in `main`, before an async runtime or a thread pool), while no other
/// thread can read or write the environment.
pub unsafe fn prepare_scoring_process() {
    if std::env::var_os("RAYON_NUM_THREADS").is_none() {
        // SAFETY: the caller promises that no other thread exists yet (this function's contract).
        unsafe { std::env::set_var("RAYON_NUM_THREADS", "1") };
    }
    wmwatch_model::retain_freed_memory();
}

/// Names of the scores, in publishing order.
pub const SCORE_NAMES: [&str; 7] = wmwatch_proto::latent::SCORE_ORDER;

pub use wmwatch_runtime::metrics::OVERFLOW_ROBOT;

/// Runs the scorer until `shutdown`.
pub async fn run(config: ScorerConfig, registry: SharedRegistry, shutdown: Shutdown) -> anyhow::Result<ScorerReport> {
    config.validate()?;
    let (model, encoder_hash, model_hash) = load(&config)?;
    let baselines = load_baselines(&config)?;
    let metrics = ScorerMetrics::register(&mut registry.lock().unwrap_or_else(|p| p.into_inner()));
    if let Some(addr) = config.service.metrics_listen {
        wmwatch_runtime::metrics::serve(addr, registry.clone(), shutdown.clone()).await?;
    }
    let session = config.service.zenoh.open().await?;
    let fleet = config.service.fleet.clone();
    let (zenoh_sub, zenoh_rx) = match config.latents_from {
        LatentSource::Zenoh => {
            let (sub, rx) =
                subscribe_latents(&session, &fleet, config.zenoh_queue, config.max_robots, &metrics).await?;
            (Some(sub), Some(rx))
        }
        LatentSource::Shm => (None, None),
    };
    let (tx, mut rx) = tokio::sync::mpsc::unbounded_channel::<ScoreSample>();
    let (ready_tx, mut ready_rx) = tokio::sync::oneshot::channel::<()>();
    let worker = {
        let (cfg, stop) = (config.clone(), shutdown.clone());
        std::thread::Builder::new().name("scorer".into()).spawn(move || {
            let r = run_worker_ready(
                &cfg,
                &model,
                &baselines,
                encoder_hash,
                model_hash,
                &metrics,
                &stop,
                zenoh_rx.as_ref(),
                || {
                    let _ = ready_tx.send(());
                },
                |s| {
                    let _ = tx.send(s);
                },
            );
            stop.trigger();
            r
        })?
    };
    let mut publishers = HashMap::new();
    let mut tokens = Vec::new();
    // Declared once the worker's endpoints are open (None until then, or if it never opens them).
    let mut ready = None;
    let mut waiting_ready = true;
    let log = LogLimit::every(PER_SAMPLE_INTERVAL);
    loop {
        let sample = tokio::select! {
            _ = shutdown.wait() => None,
            opened = &mut ready_rx, if waiting_ready => {
                waiting_ready = false;
                if opened.is_ok() {
                    match wmwatch_runtime::ready::declare(&session, &fleet, ServiceKind::Scorer).await {
                        Ok(t) => ready = Some(t),
                        Err(e) => tracing::warn!(error = format!("{e:#}"), "cannot declare readiness"),
                    }
                }
                continue;
            }
            s = rx.recv() => s,
        };
        let Some(sample) = sample else { break };
        let robot = &sample.robot;
        let robot_key = RobotKey::new(robot);
        let publisher = match publishers.entry(robot_key) {
            Entry::Occupied(p) => p.into_mut(),
            Entry::Vacant(slot) => {
                let key = keys::robot_key(&fleet, robot, Leaf::Score);
                let p = session
                    .declare_publisher(key.clone())
                    .congestion_control(zenoh::qos::CongestionControl::Block)
                    .await
                    .map_err(anyhow::Error::from_boxed)
                    .with_context(|| format!("publisher {key}"))?;
                let live = keys::liveliness_key(&fleet, robot, ServiceKind::Scorer);
                match session.liveliness().declare_token(live.clone()).await {
                    Ok(t) => tokens.push(t),
                    Err(e) => tracing::warn!(key = live, error = %e, "cannot declare liveliness"),
                }
                slot.insert(p)
            }
        };
        match wmwatch_proto::encode(&sample) {
            Ok(bytes) => {
                if let Err(e) = publisher.put(bytes).await
                    && let Some(suppressed) = log.allow((robot_key, "publish"))
                {
                    tracing::warn!(robot = %robot, error = %e, suppressed, "cannot publish scores");
                }
            }
            Err(e) => {
                if let Some(suppressed) = log.allow((robot_key, "encode")) {
                    tracing::warn!(robot = %robot, error = %e, suppressed, "cannot encode scores");
                }
            }
        }
    }
    // Publish what the worker scored before it stopped.
    while let Ok(sample) = rx.try_recv() {
        if let (Some(p), Ok(bytes)) = (publishers.get(&RobotKey::new(&sample.robot)), wmwatch_proto::encode(&sample)) {
            let _ = p.put(bytes).await;
        }
    }
    let report = tokio::task::spawn_blocking(move || worker.join())
        .await?
        .map_err(|_| anyhow::anyhow!("the scorer thread panicked"))??;
    drop(ready);
    drop(tokens);
    drop(publishers);
    drop(zenoh_sub);
    session.close().await.ok();
    tracing::info!(?report, "scorer stopped");
    Ok(report)
}
