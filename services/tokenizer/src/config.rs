//! The tokenizer service's configuration.

use std::path::PathBuf;

use serde::{Deserialize, Serialize};
use wmwatch_runtime::config::{HasCommon, ServiceCommon};
use wmwatch_shm::frames::ShmConfig;

pub use wmwatch_encoder_config::EncoderConfig;

/// The tokenizer service.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct TokenizerConfig {
    /// Fleet, metrics endpoint, Zenoh.
    pub service: ServiceCommon,
    /// Shared-memory limits (same on every process of the host).
    pub shm: ShmConfig,
    /// The encoder.
    pub encoder: EncoderConfig,
    /// Most camera views per encoder run (frames are batched across views and robots). A batch
    /// is run once the next frame might not fit (a frame has up to `MAX_VIEWS` = 8 views), and
    /// its latents are published when the whole batch is encoded. The default, 8, is therefore
    /// one frame per run, published at once: on this project's 2-core machine with the shipped
    /// detector (`wmwatch load`, README "Load") it sustained 56 robots (capture->score p99 57.8
    /// ms, tokenizer 55 % of a core) where 32 (a run once 25 single-view frames wait) failed at 48 (p99
    /// 147 ms, tokenizer 78 %): a MobileNetV2 pass over one 128 px frame keeps its activations
    /// in the core's cache, a batch of many does not, and the scorer starts on the first robots
    /// while the tokenizer encodes the next.
    pub max_batch: usize,
    /// Longest a view waits for its batch to fill, in milliseconds.
    pub max_wait_ms: f64,
    /// Also publish every frame's latents on Zenoh (`wmwatch/<fleet>/<robot>/latents`), for a
    /// scorer on another host (`latents_from = "zenoh"` there). Shared memory stays the path
    /// on this host.
    pub zenoh_latents: bool,
    /// Latent samples waiting for Zenoh at most; past it a sample is dropped and counted
    /// (`wmwatch_tokenizer_frames_dropped{reason="zenoh_queue_full"}`), not the encoder held up.
    pub zenoh_queue: usize,
}

impl Default for TokenizerConfig {
    fn default() -> Self {
        Self {
            service: ServiceCommon::with_metrics_port(9102),
            shm: ShmConfig::default(),
            encoder: EncoderConfig::default(),
            max_batch: wmwatch_proto::shm::MAX_VIEWS as usize,
            max_wait_ms: 5.0,
            zenoh_latents: false,
            zenoh_queue: 256,
        }
    }
}

impl HasCommon for TokenizerConfig {
    fn common_mut(&mut self) -> &mut ServiceCommon {
        &mut self.service
    }
}

impl TokenizerConfig {
    /// Checks what can be checked before anything is opened.
    pub fn validate(&self) -> anyhow::Result<()> {
        self.service.zenoh.validate()?;
        self.shm.validate()?;
        let max_views = wmwatch_proto::shm::MAX_VIEWS as usize;
        anyhow::ensure!(
            (max_views..=1024).contains(&self.max_batch),
            "max_batch = {} is out of range {max_views}..=1024 (a frame's views are encoded together)",
            self.max_batch
        );
        anyhow::ensure!(
            self.max_wait_ms.is_finite() && (0.0..=10_000.0).contains(&self.max_wait_ms),
            "max_wait_ms = {} is out of range 0..=10000",
            self.max_wait_ms
        );
        anyhow::ensure!(
            (1..=65_536).contains(&self.zenoh_queue),
            "zenoh_queue = {} is out of range 1..=65536",
            self.zenoh_queue
        );
        anyhow::ensure!(
            matches!(self.encoder.provider.as_str(), "cpu" | "cuda"),
            "encoder.provider = {:?}: expected \"cpu\" or \"cuda\"",
            self.encoder.provider
        );
        if let Some(table) = wmwatch_encoder_config::shipped_encoder(&self.encoder.model) {
            anyhow::ensure!(
                table.iter().any(|(s, _)| *s as u32 == self.encoder.input_size),
                "encoder.input_size = {}: the {} encoder comes in 96 and 128",
                self.encoder.input_size,
                self.encoder.model
            );
        } else {
            anyhow::ensure!(
                PathBuf::from(&self.encoder.model).exists(),
                "encoder.model {}: no such file",
                self.encoder.model
            );
        }
        Ok(())
    }
}
