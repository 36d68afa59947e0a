//! Command-line flags of the tokenizer, shared by `wmwatch-tokenizer` and `wmwatch tokenizer`.

use wmwatch_runtime::config::CommonArgs;

use crate::TokenizerConfig;

/// Runs the tokenizer service: frames from shared memory through the ONNX image encoder into
/// latents in shared memory. Layering: defaults, --config FILE, WMWATCH_* variables, flags.
#[derive(Debug, Clone, clap::Args)]
pub struct TokenizerArgs {
    #[command(flatten)]
    pub common: CommonArgs,
    /// Encoder: `bundled` (8x8 DCT), `mobilenet` (pretrained MobileNetV2 trunk) or a path to an
    /// ONNX encoder (overrides `encoder.model`).
    #[arg(long, env = "WMWATCH_ENCODER")]
    pub encoder: Option<String>,
    /// Input size of the bundled encoder, 96 or 128 (overrides `encoder.input_size`).
    #[arg(long)]
    pub input_size: Option<u32>,
    /// ONNX Runtime threads, 0 = one per core (overrides `encoder.threads`).
    #[arg(long)]
    pub threads: Option<usize>,
    /// Most views per batch (overrides `max_batch`).
    #[arg(long)]
    pub max_batch: Option<usize>,
    /// Most frames per ONNX Runtime run inside a batch (overrides `encoder.run_frames`; default:
    /// the whole batch).
    #[arg(long)]
    pub run_frames: Option<usize>,
    /// Longest wait for a batch to fill, ms (overrides `max_wait_ms`).
    #[arg(long)]
    pub max_wait_ms: Option<f64>,
    /// Also publish the latents on Zenoh, for a scorer on another host (sets `zenoh_latents`).
    #[arg(long)]
    pub zenoh_latents: bool,
}

impl TokenizerArgs {
    /// The layered, validated config.
    pub fn into_config(self) -> anyhow::Result<TokenizerConfig> {
        let mut c: TokenizerConfig = self.common.load()?;
        if let Some(e) = self.encoder {
            c.encoder.model = e;
        }
        if let Some(s) = self.input_size {
            c.encoder.input_size = s;
        }
        if let Some(t) = self.threads {
            c.encoder.threads = t;
        }
        if let Some(b) = self.max_batch {
            c.max_batch = b;
        }
        if let Some(r) = self.run_frames {
            c.encoder.run_frames = Some(r);
        }
        if let Some(w) = self.max_wait_ms {
            c.max_wait_ms = w;
        }
        if self.zenoh_latents {
            c.zenoh_latents = true;
        }
        c.validate()?;
        Ok(c)
    }
}
