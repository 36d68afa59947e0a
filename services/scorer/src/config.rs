//! The scorer service's configuration.

use std::path::PathBuf;

use serde::{Deserialize, Serialize};
use wmwatch_encoder_config::EncoderConfig;
use wmwatch_runtime::config::{HasCommon, ServiceCommon};
use wmwatch_shm::frames::ShmConfig;

/// The scorer service.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ScorerConfig {
    /// Fleet, metrics endpoint, Zenoh.
    pub service: ServiceCommon,
    /// Shared-memory limits (same on every process of the host).
    pub shm: ShmConfig,
    /// The world model folder (`wmwatch train`).
    pub model: PathBuf,
    /// The encoder the tokenizer runs; at start-up its file's hash must equal the one the
    /// model was trained on (absent: checked only against each latent sample's encoder hash).
    pub encoder: Option<EncoderConfig>,
    /// Most robots per scoring batch (scored in world-model forward passes of at most
    /// `wmwatch_model::FORWARD_ROWS`).
    pub max_batch: usize,
    /// Longest a latent waits for its batch, in milliseconds.
    pub max_wait_ms: f64,
    /// Threads a batch's robots are scored on (shards of the batch, one per thread): more
    /// than 1 only where the host has cores to spare beside the other services.
    pub threads: usize,
    /// How a step is computed: `engine` (wmwatch-model's scoring engine, the default) or
    /// `candle` (candle's ops, the path before the engine; the same scores, kept to measure
    /// one against the other, e.g. `wmwatch load --scoring-path candle`).
    pub scoring_path: ScoringPath,
    /// Baseline method directories (`wmwatch baseline train`) scored beside the world model on
    /// the same latents, each under its score name (e.g. `logpzo`) in every score sample.
    /// For a method in pixel space (ae-recon, ae-zsim) the scorer subscribes to the frames too.
    pub baselines: Vec<PathBuf>,
    /// Where the latents come from: `shm` (the tokenizer on this host) or `zenoh` (tokenizers on
    /// other hosts, run with `zenoh_latents = true`).
    pub latents_from: LatentSource,
    /// Latent samples from Zenoh waiting for the scoring thread at most; past it a sample is
    /// dropped and counted (`latents_dropped{reason="queue_full"}`).
    pub zenoh_queue: usize,
    /// Most robots scored: a robot past it is dropped (`latents_dropped{robot="_overflow",
    /// reason="too_many_robots"}`), so a flood of robot ids grows neither memory nor series.
    pub max_robots: usize,
    /// Most steps of one robot waiting to be scored; past it a step is dropped
    /// (`reason="queue_full"`).
    pub max_queue: usize,
}

/// How the scorer computes a step ([`ScorerConfig::scoring_path`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "lowercase")]
pub enum ScoringPath {
    /// wmwatch-model's scoring engine.
    #[default]
    Engine,
    /// candle's ops.
    Candle,
    /// The scoring engine with its large matrix products in bf16 (AVX512-BF16 CPUs only; the
    /// scorer refuses to start elsewhere): faster, and the scores differ from f32's in the
    /// third or fourth digit (README, "Load").
    #[serde(rename = "engine-bf16")]
    EngineBf16,
}

/// Where the scorer takes its latents.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "lowercase")]
pub enum LatentSource {
    /// iceoryx2 shared memory, from the tokenizer on this host.
    #[default]
    Shm,
    /// Zenoh, from tokenizers anywhere.
    Zenoh,
}

impl Default for ScorerConfig {
    fn default() -> Self {
        Self {
            service: ServiceCommon::with_metrics_port(9103),
            shm: ShmConfig::default(),
            model: PathBuf::from("model"),
            encoder: None,
            max_batch: 64,
            max_wait_ms: 5.0,
            threads: 1,
            scoring_path: ScoringPath::Engine,
            baselines: Vec::new(),
            latents_from: LatentSource::Shm,
            zenoh_queue: 1024,
            max_robots: 256,
            max_queue: 64,
        }
    }
}

impl HasCommon for ScorerConfig {
    fn common_mut(&mut self) -> &mut ServiceCommon {
        &mut self.service
    }
}

impl ScorerConfig {
    /// Checks what can be checked before anything is opened.
    pub fn validate(&self) -> anyhow::Result<()> {
        self.service.zenoh.validate()?;
        self.shm.validate()?;
        anyhow::ensure!(
            (1..=4096).contains(&self.max_batch),
            "max_batch = {} is out of range 1..=4096",
            self.max_batch
        );
        anyhow::ensure!(
            (1..=wmwatch_model::MAX_SCORING_THREADS).contains(&self.threads),
            "threads = {} is out of range 1..={}",
            self.threads,
            wmwatch_model::MAX_SCORING_THREADS
        );
        anyhow::ensure!(
            self.max_wait_ms.is_finite() && (0.0..=10_000.0).contains(&self.max_wait_ms),
            "max_wait_ms = {} is out of range 0..=10000",
            self.max_wait_ms
        );
        anyhow::ensure!(
            self.model.join("model.json").exists() || self.model.join(wmwatch_model::ensemble::ENSEMBLE_FILE).exists(),
            "model {}: no model.json or ensemble.json (train one with wmwatch train)",
            self.model.display()
        );
        anyhow::ensure!(
            (1..=1 << 20).contains(&self.zenoh_queue),
            "zenoh_queue = {} is out of range 1..=1048576",
            self.zenoh_queue
        );
        anyhow::ensure!(
            (1..=65_536).contains(&self.max_robots),
            "max_robots = {} is out of range 1..=65536",
            self.max_robots
        );
        anyhow::ensure!(
            (1..=65_536).contains(&self.max_queue),
            "max_queue = {} is out of range 1..=65536",
            self.max_queue
        );
        for dir in &self.baselines {
            anyhow::ensure!(
                dir.join(wmwatch_baselines::CARD_FILE).exists(),
                "baseline {}: no {} (train one with wmwatch baseline train)",
                dir.display(),
                wmwatch_baselines::CARD_FILE
            );
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_scoring_path_has_its_config_and_flag_name() {
        for (name, path) in
            [("engine", ScoringPath::Engine), ("candle", ScoringPath::Candle), ("engine-bf16", ScoringPath::EngineBf16)]
        {
            let c: ScorerConfig =
                wmwatch_runtime::config::parse_toml(&format!("scoring_path = \"{name}\"\n"), "scorer.toml").unwrap();
            assert_eq!(c.scoring_path, path);
            let flag = clap::ValueEnum::to_possible_value(&path).unwrap();
            assert_eq!(flag.get_name(), name);
        }
        let e = wmwatch_runtime::config::parse_toml::<ScorerConfig>("scoring_path = \"bf16\"\n", "scorer.toml")
            .unwrap_err()
            .to_string();
        assert!(e.starts_with("scorer.toml:1:"), "{e}");
    }
}
