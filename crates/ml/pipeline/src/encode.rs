//! A data set encoded once into a latent cache (`wmwatch encode`): every episode's frames
//! through the image encoder, in batches across steps and views, one memory-mappable file per
//! episode and an index naming the encoder. An episode already cached by the same encoder is
//! kept; one with a bad step is skipped whole (a gap would break its time series).

use std::path::{Path, PathBuf};
use std::time::Instant;

use wmwatch_dataset::manifest::MANIFEST_FILE;
use wmwatch_dataset::{Dataset, DatasetError, EpisodeError, EpisodeReader};
use wmwatch_encoder::Encoder;
use wmwatch_latents::{CacheError, CacheHeader, CacheIndex, EncoderIdentity, EpisodeLatents, LatentCache, fnv1a_hex};

use crate::Progress;

/// The identity a cache records for an encoder: its file's name, content hash and shapes.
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

/// The input size of a shipped encoder for frames of `image_size` px: the same where the
/// encoder comes in it (96 or 128), else 128.
pub fn input_size_for(image_size: u32) -> u32 {
    if matches!(image_size, 96 | 128) { image_size } else { 128 }
}

/// Why a data set cannot be encoded.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum EncodeDatasetError {
    /// The data set does not open.
    #[error(transparent)]
    Dataset(#[from] DatasetError),
    /// The data set has no episode.
    #[error("{}: the data set has no episodes", dataset.display())]
    Empty {
        /// The data set folder.
        dataset: PathBuf,
    },
    /// The first episode (whose frames size the encoder) does not open.
    #[error(transparent)]
    Episode(#[from] EpisodeError),
    /// A file cannot be read or written.
    #[error("{}", path.display())]
    Io {
        /// The file or folder.
        path: PathBuf,
        /// Why.
        source: std::io::Error,
    },
    /// The cache holds another encoder's latents, or a file of it cannot be written.
    #[error(transparent)]
    Cache(#[from] CacheError),
    /// The encoder failed on a batch.
    #[error("episode {id}")]
    Encode {
        /// The episode.
        id: String,
        /// Why.
        source: wmwatch_encoder::EncodeError,
    },
}

/// The frame size of a data set's first episode (the size the encoder is chosen for).
pub fn image_size(dataset: &Path) -> Result<u32, EncodeDatasetError> {
    let ds = Dataset::open(dataset)?;
    let first = ds.manifest.episodes.first().ok_or_else(|| EncodeDatasetError::Empty { dataset: dataset.into() })?;
    Ok(EpisodeReader::open(&ds.path_of(first))?.meta().image_height)
}

/// An episode left out of the cache.
#[derive(Debug, Clone, PartialEq)]
pub struct Skipped {
    /// The episode.
    pub id: String,
    /// Its steps that did not read (0: the file did not open).
    pub bad_steps: usize,
    /// The (first) error.
    pub error: String,
}

/// What encoding a data set did.
#[derive(Debug, Clone, PartialEq)]
pub struct EncodeReport {
    /// The encoder's identity, as the cache records it.
    pub encoder: EncoderIdentity,
    /// Episodes in the cache now (encoded or kept), sorted.
    pub cached: Vec<String>,
    /// Of them, kept from an earlier run with the same encoder.
    pub reused: usize,
    /// Episodes skipped, with why.
    pub skipped: Vec<Skipped>,
    /// Frames encoded (steps x views).
    pub frames: u64,
    /// Bytes written.
    pub bytes: u64,
}

/// Encodes every episode of `dataset` with `encoder` into the cache folder `out` (created if
/// missing; a cache of another encoder is refused, one of the same encoder resumed) and writes
/// its index. `progress` hears of each episode, with the frames encoded and the rate.
pub fn encode_dataset(
    dataset: &Path,
    encoder: &mut Encoder,
    out: &Path,
    progress: &dyn Progress,
) -> Result<EncodeReport, EncodeDatasetError> {
    let io = |path: &Path| {
        let path = path.to_path_buf();
        move |source| EncodeDatasetError::Io { path, source }
    };
    let ds = Dataset::open(dataset)?;
    let id = identity(encoder);
    std::fs::create_dir_all(out).map_err(io(out))?;
    if out.join(wmwatch_latents::INDEX_FILE).exists() {
        // Refuses a cache of another encoder; the same encoder resumes.
        LatentCache::open(out, Some(&id))?;
    }
    let manifest = dataset.join(MANIFEST_FILE);
    let manifest_bytes = std::fs::read(&manifest).map_err(io(&manifest))?;
    progress.start("encoding", "episode", ds.manifest.episodes.len() as u64);
    let start = Instant::now();
    let mut report =
        EncodeReport { encoder: id.clone(), cached: vec![], reused: 0, skipped: vec![], frames: 0, bytes: 0 };
    let mut batch = encoder.input_batch();
    let mut out_latents = encoder.latents();
    for e in &ds.manifest.episodes {
        progress.inc();
        let path = LatentCache::episode_path(out, &e.id);
        if EpisodeLatents::open(&path).is_ok_and(|existing| existing.header().encoder == id) {
            report.cached.push(e.id.clone());
            report.reused += 1;
            continue;
        }
        let reader = match EpisodeReader::open(&ds.path_of(e)) {
            Ok(r) => r,
            Err(err) => {
                report.skipped.push(Skipped { id: e.id.clone(), bad_steps: 0, error: err.to_string() });
                continue;
            }
        };
        let (steps, errors) = reader.read_all();
        if let Some(err) = errors.first() {
            // A gap in an episode would break its time series: keep only whole episodes.
            report.skipped.push(Skipped { id: e.id.clone(), bad_steps: errors.len(), error: err.to_string() });
            continue;
        }
        let m = reader.meta();
        let (h, w) = (m.image_height as usize, m.image_width as usize);
        let views = m.cameras.len();
        let encode = |source| EncodeDatasetError::Encode { id: e.id.clone(), source };
        let mut latents = Vec::with_capacity(steps.len() * views * out_latents.frame_len());
        let mut pending = 0;
        for (i, step) in steps.iter().enumerate() {
            for img in &step.images {
                batch.push_rgb8(img, h, w).map_err(encode)?;
                pending += 1;
            }
            let last = i + 1 == steps.len();
            if last || batch.len() + views > batch.capacity() {
                encoder.encode_batch(&mut batch, &mut out_latents).map_err(encode)?;
                for k in 0..pending {
                    latents.extend_from_slice(out_latents.frame(k));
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
        wmwatch_latents::write_episode(&path, &header, &latents, &states, &actions)?;
        report.frames += (steps.len() * views) as u64;
        report.bytes += std::fs::metadata(&path).map(|m| m.len()).unwrap_or(0);
        report.cached.push(e.id.clone());
        let secs = start.elapsed().as_secs_f64().max(1e-9);
        progress.message(format!("{} frames, {:.0} frames/s", report.frames, report.frames as f64 / secs));
    }
    progress.finish();
    report.cached.sort();
    let index = CacheIndex {
        format_version: 1,
        dataset: dataset.display().to_string(),
        manifest_hash: fnv1a_hex(&manifest_bytes),
        encoder: id,
        episodes: report.cached.clone(),
    };
    LatentCache::write_index(out, &index)?;
    Ok(report)
}

#[cfg(test)]
mod tests {
    use wmwatch_encoder::EncoderOptions;
    use wmwatch_encoder_config::EncoderConfig;

    use super::*;
    use crate::fixture::Fixture;

    fn bundled() -> Encoder {
        let cfg = EncoderConfig { model: "bundled".into(), input_size: 96, threads: 1, ..EncoderConfig::default() };
        let path = wmwatch_encoder_config::model_path(&cfg).unwrap();
        Encoder::load(path, &EncoderOptions { threads: 1, batch: Some(4), ..EncoderOptions::default() }).unwrap()
    }

    #[test]
    fn every_episode_is_encoded_as_the_encoder_encodes_its_frames_and_kept_on_a_rerun() {
        assert_eq!((input_size_for(96), input_size_for(128), input_size_for(64)), (96, 128, 128));
        let f = Fixture::new();
        assert_eq!(image_size(&f.dataset).unwrap(), Fixture::SIDE);
        let mut encoder = bundled();
        let out = f.cache.with_file_name("encoded");
        let report = encode_dataset(&f.dataset, &mut encoder, &out, &crate::Silent).unwrap();
        let ds = Dataset::open(&f.dataset).unwrap();
        let n = ds.manifest.episodes.len();
        assert_eq!((report.cached.len(), report.reused, report.skipped.len()), (n, 0, 0));
        assert_eq!(report.frames, (n * Fixture::STEPS) as u64);
        assert_eq!(report.encoder, identity(&encoder));

        // Step 3 of episode 1: the encoder's own latents of that frame, and the recorded state.
        let cache = LatentCache::open(&out, Some(&identity(&encoder))).unwrap();
        let id = "nominal-00001";
        let lat = cache.episode(id).unwrap();
        assert_eq!(lat.steps(), Fixture::STEPS);
        let (mut batch, mut direct) = (encoder.input_batch(), encoder.latents());
        batch.push_rgb8(&Fixture::image(1, 3), 8, 8).unwrap();
        encoder.encode_batch(&mut batch, &mut direct).unwrap();
        // Batched with other frames the encoder may sum in another order: equal to float noise.
        let (a, b) = (lat.latents(3), direct.frame(0));
        assert_eq!(a.len(), b.len());
        let worst = a.iter().zip(b).map(|(x, y)| (x - y).abs() / y.abs().max(1.0)).fold(0.0f32, f32::max);
        assert!(worst < 1e-4, "latents differ by {worst}");
        let steps = EpisodeReader::open(&ds.episode_path(id)).unwrap().read_all().0;
        assert_eq!(lat.state(3), steps[3].state.as_slice());

        // Again: every episode kept, nothing encoded.
        let again = encode_dataset(&f.dataset, &mut encoder, &out, &crate::Silent).unwrap();
        assert_eq!((again.reused, again.frames), (n, 0));
        // Another encoder's cache is refused.
        let e = encode_dataset(&f.dataset, &mut encoder, &f.cache, &crate::Silent).unwrap_err();
        assert!(matches!(e, EncodeDatasetError::Cache(CacheError::EncoderMismatch { .. })), "{e}");
    }
}
