//! `wmwatch encode`: encode a whole data set once into a latent cache (`wmwatch_pipeline::encode`).

use std::path::PathBuf;
use std::time::Instant;

use wmwatch_tokenizer::EncoderConfig;

/// The default `--encoder`: the one the shipped model (`models/pusht-wm-fast`, which `wmwatch
/// run` scores with by default) was trained on, so that a cache made with the defaults is one
/// it can score, and a model trained on it follows the shipped model's recipe (the pretrained
/// encoder is what made the WM uncertainty detect: docs/pusht/ablation.md; its int8 copy is
/// what the default runs since issue 25).
pub const DEFAULT_ENCODER: &str = "mobilenet-int8";

/// Flags of `wmwatch encode`.
#[derive(Debug, clap::Args)]
pub struct EncodeArgs {
    /// Data set folder.
    pub dataset: PathBuf,
    /// `mobilenet-int8` (the int8 copy of the shipped pretrained MobileNetV2 trunk, 32 channels:
    /// the encoder of the default detector `models/pusht-wm-fast`), `mobilenet` (the
    /// float trunk: `models/pusht-wm`'s), `bundled` (the shipped 8x8 DCT encoder, 16 channels,
    /// the paper-setting experiment's), each at the episodes' image size, or an ONNX file. A
    /// model scores only a cache of the encoder it was trained on.
    #[arg(long, default_value = DEFAULT_ENCODER)]
    pub encoder: String,
    /// Output cache folder.
    #[arg(long)]
    pub out: PathBuf,
    /// ONNX Runtime threads (0: one per core).
    #[arg(long, default_value_t = 0)]
    pub threads: usize,
    /// Frames per encoder run.
    #[arg(long, default_value_t = 32)]
    pub batch: usize,
}

/// The encoder config for `--encoder` and an image size.
fn encoder_config(spec: &str, image_size: u32, threads: usize) -> EncoderConfig {
    let input_size = wmwatch_pipeline::encode::input_size_for(image_size);
    EncoderConfig { model: spec.into(), input_size, threads, ..EncoderConfig::default() }
}

/// Runs `wmwatch encode`.
pub fn run(a: EncodeArgs) -> anyhow::Result<()> {
    let image_size = wmwatch_pipeline::encode::image_size(&a.dataset)?;
    let cfg = encoder_config(&a.encoder, image_size, a.threads);
    let mut encoder = wmwatch_tokenizer::load_encoder(&cfg, a.batch.max(1))?;
    let start = Instant::now();
    let r = wmwatch_pipeline::encode::encode_dataset(&a.dataset, &mut encoder, &a.out, &crate::Bars::default())?;
    for s in &r.skipped {
        match s.bad_steps {
            0 => println!("skipped {}: {}", s.id, s.error),
            n => println!("skipped {} ({n} bad steps): {}", s.id, s.error),
        }
    }
    let secs = start.elapsed().as_secs_f64();
    println!(
        "encoded {} episodes ({} frames) in {secs:.1} s: {:.0} frames/s including decoding, {:.1} MB written; \
         {} already cached, {} skipped",
        r.cached.len() - r.reused,
        r.frames,
        r.frames as f64 / secs.max(1e-9),
        r.bytes as f64 / 1e6,
        r.reused,
        r.skipped.len()
    );
    println!("encoder {} -> {}", r.encoder, a.out.display());
    if !r.skipped.is_empty() {
        let ids: Vec<&str> = r.skipped.iter().map(|s| s.id.as_str()).collect();
        println!("skipped: {}", ids.join(", "));
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)] // a test: a failed unwrap is a failed test

    use clap::Parser;

    use super::*;

    #[derive(Debug, Parser)]
    struct Cli {
        #[command(flatten)]
        encode: EncodeArgs,
    }

    /// A cache made with the defaults is one the shipped model (`wmwatch run`'s default, the
    /// README's detector) can score.
    #[test]
    fn the_default_encoder_is_the_one_the_shipped_model_was_trained_on() {
        let model = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../models/pusht-wm-fast");
        let card = wmwatch_model::ModelCard::read(&wmwatch_model::ensemble::member_dirs(&model).unwrap()[0]).unwrap();
        let shipped = wmwatch_tokenizer::shipped_encoder_name(&card.encoder.name).unwrap();
        let parsed = Cli::try_parse_from(["encode", "data", "--out", "cache"]).unwrap();
        assert_eq!(parsed.encode.encoder, shipped, "the shipped model's card: {:?}", card.encoder);
    }
}
