//! Loads an ONNX encoder through wmwatch's own loader, checks it against the contract and
//! runs one batch of structured frames, printing the latent shape.
//!
//! ```sh
//! cargo run -p wmwatch-encoder --example check_encoder -- models/bundled-dct8-128.onnx --height 128 --width 128
//! ```
//! Exits non-zero with the loader's one-line error if the model does not fit.

#![allow(clippy::unwrap_used)] // an example: a failed unwrap stops a run nobody serves

use anyhow::Context;
use clap::Parser;
use wmwatch_encoder::{Encoder, EncoderOptions};

/// Check an ONNX image encoder against the wmwatch contract.
#[derive(Debug, Parser)]
struct Args {
    /// The ONNX model.
    model: std::path::PathBuf,
    /// Input height (required for models with a dynamic size; must match a fixed one).
    #[arg(long)]
    height: Option<usize>,
    /// Input width.
    #[arg(long)]
    width: Option<usize>,
    /// Frames to encode in the trial batch (and the encoder's maximum batch).
    #[arg(long)]
    batch: Option<usize>,
    /// Expected downsampling factor (8 or 16 when left out).
    #[arg(long)]
    downsample: Option<usize>,
    /// ONNX Runtime intra-op threads (0: ONNX Runtime's choice).
    #[arg(long, default_value_t = 0)]
    threads: usize,
}

fn main() {
    if let Err(e) = run(Args::parse()) {
        eprintln!("check_encoder: {e:#}");
        std::process::exit(1);
    }
}

fn run(args: Args) -> anyhow::Result<()> {
    let input_size = match (args.height, args.width) {
        (Some(h), Some(w)) => Some((h, w)),
        (None, None) => None,
        _ => anyhow::bail!("give both --height and --width, or neither"),
    };
    let options = EncoderOptions {
        threads: args.threads,
        batch: args.batch,
        input_size,
        downsample: args.downsample,
        ..EncoderOptions::default()
    };
    let mut encoder =
        Encoder::load(&args.model, &options).with_context(|| format!("loading {}", args.model.display()))?;
    let (h, w) = encoder.input_size();
    let frames = args.batch.or(encoder.fixed_batch()).unwrap_or(2);
    // Gradients with a bright square, one shade per frame.
    let views: Vec<Vec<u8>> = (0..frames)
        .map(|k| {
            (0..h * w * 3)
                .map(|i| {
                    let (y, x, c) = (i / (w * 3), (i / 3) % w, i % 3);
                    let square = y > h / 4 && y < h / 2 && x > w / 4 && x < w / 2;
                    if square { 250 } else { ((x * 255 / w + y * 255 / h) / 2 + 30 * c + 17 * k) as u8 }
                })
                .collect()
        })
        .collect();
    let refs: Vec<&[u8]> = views.iter().map(Vec::as_slice).collect();
    let start = std::time::Instant::now();
    let latents = encoder.encode(&refs, h, w).context("encoding a trial batch")?;
    let elapsed = start.elapsed();
    let finite = latents.as_slice().iter().all(|v| v.is_finite());
    anyhow::ensure!(finite, "the latents hold NaN or infinite values");
    let (min, max) =
        latents.as_slice().iter().fold((f32::INFINITY, f32::NEG_INFINITY), |(lo, hi), &v| (lo.min(v), hi.max(v)));
    println!("encoder      {}", encoder.identity());
    println!(
        "input        [B, 3, {h}, {w}] (batch {})",
        encoder.fixed_batch().map_or("dynamic".to_string(), |b| b.to_string())
    );
    println!("downsample   {}", encoder.downsample());
    println!("latent shape {:?}", latents.shape());
    println!("latent range [{min:.4}, {max:.4}], {frames} frames in {:.1} ms", elapsed.as_secs_f64() * 1e3);
    Ok(())
}
