//! Command-line flags of the scorer, shared by `wmwatch-scorer` and `wmwatch scorer`.

use std::path::PathBuf;

use wmwatch_runtime::config::CommonArgs;

use crate::ScorerConfig;

/// Runs the scorer service: latents through the world model into non-conformity scores.
/// Layering: defaults, --config FILE, WMWATCH_* variables, flags.
#[derive(Debug, Clone, clap::Args)]
pub struct ScorerArgs {
    #[command(flatten)]
    pub common: CommonArgs,
    /// World model folder (overrides `model`).
    #[arg(long, env = "WMWATCH_MODEL")]
    pub model: Option<PathBuf>,
    /// Check at start-up that the model was trained on this encoder: `bundled` or a path.
    #[arg(long)]
    pub encoder: Option<String>,
    /// Input size of the bundled encoder named by --encoder.
    #[arg(long, default_value_t = 128)]
    pub input_size: u32,
    /// Most robots per scoring batch (overrides `max_batch`).
    #[arg(long)]
    pub max_batch: Option<usize>,
    /// Threads a batch's robots are scored on (overrides `threads`).
    #[arg(long)]
    pub threads: Option<usize>,
    /// `engine` or `candle` (overrides `scoring_path`).
    #[arg(long, value_enum)]
    pub scoring_path: Option<crate::ScoringPath>,
    /// A baseline's method directory to score beside the world model (repeatable; replaces
    /// `baselines`): any `wmwatch baseline train` directory trained on the same encoder's latents (ae-recon and ae-zsim: the scorer then reads the frames too).
    #[arg(long = "baseline", value_name = "DIR")]
    pub baselines: Vec<PathBuf>,
    /// Where the latents come from: `shm` (this host's tokenizer) or `zenoh` (tokenizers on
    /// other hosts run with --zenoh-latents) (overrides `latents_from`).
    #[arg(long, value_enum)]
    pub latents_from: Option<crate::LatentSource>,
}

impl ScorerArgs {
    /// The layered, validated config.
    pub fn into_config(self) -> anyhow::Result<ScorerConfig> {
        let mut c: ScorerConfig = self.common.load()?;
        if let Some(m) = self.model {
            c.model = m;
        }
        if let Some(e) = self.encoder {
            c.encoder = Some(wmwatch_encoder_config::EncoderConfig {
                model: e,
                input_size: self.input_size,
                ..Default::default()
            });
        }
        if let Some(b) = self.max_batch {
            c.max_batch = b;
        }
        if let Some(t) = self.threads {
            c.threads = t;
        }
        if let Some(p) = self.scoring_path {
            c.scoring_path = p;
        }
        if !self.baselines.is_empty() {
            c.baselines = self.baselines;
        }
        if let Some(l) = self.latents_from {
            c.latents_from = l;
        }
        c.validate()?;
        Ok(c)
    }
}
