//! `wmwatch encode`: encode a whole data set once into a latent cache (`wmwatch_pipeline::encode`).

use std::path::PathBuf;
use std::time::Instant;

use wmwatch_tokenizer::EncoderConfig;

/// Flags of `wmwatch encode`.
#[derive(Debug, clap::Args)]
pub struct EncodeArgs {
    /// Data set folder.
    pub dataset: PathBuf,
    /// `bundled` (the shipped 8x8 DCT encoder), `mobilenet` (the shipped pretrained MobileNetV2
    /// trunk, 32 channels), each at the episodes' image size, or an ONNX file.
    #[arg(long, default_value = "bundled")]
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
    let id = &r.encoder;
    println!(
        "encoder {} ({}; input {}x{}, latent {}x{}x{}) -> {}",
        id.name,
        id.hash,
        id.input[0],
        id.input[1],
        id.latent[0],
        id.latent[1],
        id.latent[2],
        a.out.display()
    );
    if !r.skipped.is_empty() {
        let ids: Vec<&str> = r.skipped.iter().map(|s| s.id.as_str()).collect();
        println!("skipped: {}", ids.join(", "));
    }
    Ok(())
}
