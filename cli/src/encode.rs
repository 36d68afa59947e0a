//! `wmwatch encode`: encode a whole data set once into a latent cache.

use std::path::PathBuf;
use std::time::Instant;

use wmwatch_dataset::latent_cache::{self, CacheHeader, CacheIndex, EncoderIdentity, LatentCache, fnv1a_hex};
use wmwatch_dataset::{Dataset, EpisodeReader};
use wmwatch_encoder::Encoder;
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

/// The identity a cache records for an encoder.
pub fn identity(encoder: &Encoder) -> EncoderIdentity {
    let (h, w) = encoder.input_size();
    let (c, lh, lw) = encoder.latent_shape();
    let name = encoder.file().file_name().map(|f| f.to_string_lossy().into_owned()).unwrap_or_default();
    EncoderIdentity {
        name,
        hash: format!("{:016x}", encoder.content_hash()),
        input: [h as u32, w as u32],
        latent: [c as u32, lh as u32, lw as u32],
    }
}

/// The encoder config for `--encoder` and an image size.
pub fn encoder_config(spec: &str, image_size: u32, threads: usize) -> EncoderConfig {
    let input_size = if matches!(image_size, 96 | 128) { image_size } else { 128 };
    EncoderConfig { model: spec.into(), input_size, threads, ..EncoderConfig::default() }
}

/// Runs `wmwatch encode`.
pub fn run(a: EncodeArgs) -> anyhow::Result<()> {
    let ds = Dataset::open(&a.dataset)?;
    anyhow::ensure!(!ds.manifest.episodes.is_empty(), "{}: the data set has no episodes", a.dataset.display());
    let first = EpisodeReader::open(&ds.path_of(&ds.manifest.episodes[0]))?;
    let image_size = first.meta().image_height;
    let cfg = encoder_config(&a.encoder, image_size, a.threads);
    let mut encoder = wmwatch_tokenizer::load_encoder(&cfg, a.batch.max(1))?;
    let id = identity(&encoder);
    fs_err::create_dir_all(&a.out)?;
    if a.out.join(latent_cache::INDEX_FILE).exists() {
        // Refuses a cache of another encoder; the same encoder resumes.
        LatentCache::open(&a.out, Some(&id))?;
    }
    let manifest_bytes = fs_err::read(a.dataset.join(wmwatch_dataset::manifest::MANIFEST_FILE))?;
    let bar = indicatif::ProgressBar::new(ds.manifest.episodes.len() as u64).with_style(
        indicatif::ProgressStyle::with_template("{elapsed_precise} [{bar:40}] {pos}/{len} episodes, {msg}")
            .expect("valid template")
            .progress_chars("=> "),
    );
    let start = Instant::now();
    let (mut frames, mut bytes, mut done, mut reused) = (0u64, 0u64, Vec::new(), 0usize);
    let mut skipped: Vec<String> = Vec::new();
    let mut batch = encoder.input_batch();
    let mut out = encoder.latents();
    for e in &ds.manifest.episodes {
        bar.inc(1);
        let path = LatentCache::episode_path(&a.out, &e.id);
        if latent_cache::EpisodeLatents::open(&path).is_ok_and(|existing| existing.header().encoder == id) {
            done.push(e.id.clone());
            reused += 1;
            continue;
        }
        let reader = match EpisodeReader::open(&ds.path_of(e)) {
            Ok(r) => r,
            Err(err) => {
                crate::say(&bar, format!("skipped {}: {err}", e.id));
                skipped.push(e.id.clone());
                continue;
            }
        };
        let (steps, errors) = reader.read_all();
        if let Some(err) = errors.first() {
            // A gap in an episode would break its time series: keep only whole episodes.
            crate::say(&bar, format!("skipped {} ({} bad steps): {err}", e.id, errors.len()));
            skipped.push(e.id.clone());
            continue;
        }
        let m = reader.meta();
        let (h, w) = (m.image_height as usize, m.image_width as usize);
        let views = m.cameras.len();
        let mut latents = Vec::with_capacity(steps.len() * views * out.frame_len());
        let mut pending = 0;
        for (i, step) in steps.iter().enumerate() {
            for img in &step.images {
                batch.push_rgb8(img, h, w)?;
                pending += 1;
            }
            let last = i + 1 == steps.len();
            if last || batch.len() + views > batch.capacity() {
                encoder.encode_batch(&mut batch, &mut out)?;
                for k in 0..pending {
                    latents.extend_from_slice(out.frame(k));
                }
                batch.clear();
                pending = 0;
            }
        }
        let states: Vec<f32> = steps.iter().flat_map(|s| s.state.iter().copied()).collect();
        let actions: Vec<f32> = steps.iter().flat_map(|s| s.action.iter().copied()).collect();
        let header = CacheHeader {
            format_version: 1,
            episode_id: e.id.clone(),
            encoder: id.clone(),
            views: views as u32,
            steps: steps.len() as u64,
            state_dim: m.state_dim,
            action_dim: m.action_dim,
            fps: m.fps,
        };
        latent_cache::write_episode(&path, &header, &latents, &states, &actions)?;
        frames += (steps.len() * views) as u64;
        bytes += fs_err::metadata(&path).map(|m| m.len()).unwrap_or(0);
        done.push(e.id.clone());
        let secs = start.elapsed().as_secs_f64().max(1e-9);
        bar.set_message(format!("{frames} frames, {:.0} frames/s", frames as f64 / secs));
    }
    bar.finish_and_clear();
    done.sort();
    let index = CacheIndex {
        format_version: 1,
        dataset: a.dataset.display().to_string(),
        manifest_hash: fnv1a_hex(&manifest_bytes),
        encoder: id.clone(),
        episodes: done.clone(),
    };
    LatentCache::write_index(&a.out, &index)?;
    let secs = start.elapsed().as_secs_f64();
    println!(
        "encoded {} episodes ({frames} frames) in {secs:.1} s: {:.0} frames/s including decoding, {:.1} MB written; \
         {reused} already cached, {} skipped",
        done.len() - reused,
        frames as f64 / secs.max(1e-9),
        bytes as f64 / 1e6,
        skipped.len()
    );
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
    if !skipped.is_empty() {
        println!("skipped: {}", skipped.join(", "));
    }
    Ok(())
}
