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

use std::path::PathBuf;
use std::time::Duration;

use anyhow::Context;
use wmwatch_encoder::{Encoder, EncoderOptions, ExecutionProvider};
use wmwatch_proto::keys::{self, ServiceKind};
use wmwatch_runtime::{SharedRegistry, Shutdown};

pub use config::{EncoderConfig, TokenizerConfig};
pub use worker::WorkerReport;

// Every channel count an encoder may have fits the latent header and layout.
const _: () = assert!(wmwatch_encoder::MAX_LATENT_CHANNELS == wmwatch_proto::latent::MAX_CHANNELS as usize);

/// Where the bundled models are: `$WMWATCH_MODELS`, `./models`, next to the executable's
/// workspace (`<exe>/../../models`), or the source tree this was built from.
pub fn models_dir() -> PathBuf {
    if let Ok(d) = std::env::var("WMWATCH_MODELS") {
        return PathBuf::from(d);
    }
    let mut candidates = vec![PathBuf::from("models")];
    let exe = std::env::current_exe().ok();
    if let Some(root) = exe.as_deref().and_then(|e| e.parent()).and_then(|d| d.parent()).and_then(|d| d.parent()) {
        candidates.push(root.join("models"));
    }
    candidates.push(wmwatch_encoder::workspace_root().join("models"));
    candidates.into_iter().find(|d| d.join("bundled-dct8-128.onnx").exists()).unwrap_or_else(|| PathBuf::from("models"))
}

/// The shipped encoders by the name a config gives them, each with its files by input size.
const SHIPPED_ENCODERS: [(&str, &[(usize, &str)]); 2] =
    [("bundled", &wmwatch_encoder::BUNDLED_ENCODERS), ("mobilenet", &wmwatch_encoder::PRETRAINED_ENCODERS)];

/// The config name (`bundled`, `mobilenet`) of the shipped encoder whose file is called
/// `file_name` (as a model card records it), if it is one.
pub fn shipped_encoder_name(file_name: &str) -> Option<&'static str> {
    SHIPPED_ENCODERS.iter().find_map(|(name, table)| {
        table
            .iter()
            .any(|(_, rel)| std::path::Path::new(rel).file_name().is_some_and(|f| f == file_name))
            .then_some(*name)
    })
}

/// The files by input size of the shipped encoder a config calls `name`, if it is one.
pub(crate) fn shipped_encoder(name: &str) -> Option<&'static [(usize, &'static str)]> {
    SHIPPED_ENCODERS.iter().find(|(n, _)| *n == name).map(|(_, table)| *table)
}

/// The model file an encoder config names.
pub fn model_path(cfg: &EncoderConfig) -> anyhow::Result<PathBuf> {
    let Some(table) = shipped_encoder(&cfg.model) else {
        return Ok(PathBuf::from(&cfg.model));
    };
    let (_, rel) = table
        .iter()
        .find(|(s, _)| *s as u32 == cfg.input_size)
        .ok_or_else(|| anyhow::anyhow!("no {} encoder for input size {} (96 or 128)", cfg.model, cfg.input_size))?;
    let file = PathBuf::from(rel).file_name().map(PathBuf::from).expect("a file name");
    Ok(models_dir().join(file))
}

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
    let worker = {
        let (fleet, shm, stop) = (fleet.clone(), config.shm.clone(), shutdown.clone());
        let (max_batch, max_wait) = (config.max_batch, Duration::from_secs_f64(config.max_wait_ms / 1e3));
        std::thread::Builder::new().name("tokenizer".into()).spawn(move || {
            let r = worker::run_worker(&fleet, &shm, encoder, max_batch, max_wait, &metrics, &stop, |robot| {
                let _ = robots_tx.send(robot.to_string());
            });
            stop.trigger();
            r
        })?
    };
    let mut tokens = Vec::new();
    loop {
        tokio::select! {
            _ = shutdown.wait() => break,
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
    drop(tokens);
    session.close().await.ok();
    tracing::info!(?report, "tokenizer stopped");
    Ok(report)
}

#[cfg(test)]
mod tests {
    #[test]
    fn a_card_s_encoder_file_maps_back_to_its_config_name() {
        assert_eq!(super::shipped_encoder_name("mobilenetv2-s8-128.onnx"), Some("mobilenet"));
        assert_eq!(super::shipped_encoder_name("bundled-dct8-96.onnx"), Some("bundled"));
        assert_eq!(super::shipped_encoder_name("cosmos-ci8x8.onnx"), None);
    }
}
