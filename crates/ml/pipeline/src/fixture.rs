//! A tiny data set for the tests: MCAP episodes (one 8 x 8 camera), their latent cache (the
//! model crate's synthetic blobs, of a made-up encoder) and, where asked, a world model trained
//! one short epoch on them.

use std::path::PathBuf;
use std::sync::atomic::{AtomicU64, Ordering};

use wmwatch_dataset::manifest::{EPISODES_DIR, entry};
use wmwatch_dataset::{Dataset, EpisodeMeta, EpisodeWriter, ImageEncoding, Label, Split};
use wmwatch_latents::{CacheHeader, CacheIndex, EncoderIdentity, LatentCache};
use wmwatch_model::{DataShape, EpisodeSource, WorldModelConfig};

/// The folders of a fixture, removed with it.
#[derive(Debug)]
pub struct Fixture {
    _dir: tempfile::TempDir,
    /// The data set.
    pub dataset: PathBuf,
    /// Its latent cache.
    pub cache: PathBuf,
    /// A world model (trained by [`Fixture::with_model`] only).
    pub model: PathBuf,
}

impl Fixture {
    /// Steps per episode.
    pub const STEPS: usize = 16;
    /// Nominal train episodes (then 1 val, 2 calibration, 1 evaluation, and one failure).
    pub const TRAIN: usize = 4;
    /// The camera's side, px.
    pub const SIDE: u32 = 8;

    fn shape() -> DataShape {
        DataShape { views: 1, latent: [2, 4, 4], state_dim: 2, action_dim: 2 }
    }

    fn encoder() -> EncoderIdentity {
        EncoderIdentity { name: "fixture".into(), hash: "0".into(), input: [8, 8], latent: [2, 4, 4] }
    }

    /// The data set and its cache.
    pub fn new() -> Self {
        let dir = tempfile::Builder::new().prefix("wmwatch-pipeline-").tempdir().unwrap();
        let (dataset, cache) = (dir.path().join("ds"), dir.path().join("cache"));
        std::fs::create_dir_all(dataset.join(EPISODES_DIR)).unwrap();
        std::fs::create_dir_all(&cache).unwrap();
        let mut ds = Dataset::new(&dataset);
        let splits = [vec![Split::Train; Self::TRAIN], vec![Split::Val], vec![Split::Calibration; 2]].concat();
        let mut episodes: Vec<(String, Split, Option<u64>)> = splits
            .into_iter()
            .chain([Split::Evaluation])
            .enumerate()
            .map(|(i, s)| (format!("nominal-{i:05}"), s, None))
            .collect();
        episodes.push(("friction-zero-00000".into(), Split::Evaluation, Some(5)));
        for (k, (id, split, onset)) in episodes.iter().enumerate() {
            let blob = wmwatch_model::synthetic::blob_episode(Self::shape(), Self::STEPS, k as u64);
            let meta = EpisodeMeta {
                episode_id: id.parse().unwrap(),
                label: if onset.is_some() { Label::Failure } else { Label::Nominal },
                fault_mode: if onset.is_some() { "friction-zero".into() } else { "none".into() },
                fault_onset_step: *onset,
                fault_strength: None,
                first_evidence_step: onset.map(|o| o + 1),
                start_delay_steps: None,
                pace: None,
                seed: Some(k as u64),
                fps: 10.0,
                cameras: vec!["top".parse().unwrap()],
                image_width: Self::SIDE,
                image_height: Self::SIDE,
                state_dim: 2,
                action_dim: 2,
                success: None,
                robot: None,
                source: Some("wmwatch-pipeline fixture".into()),
            };
            let mut w = EpisodeWriter::create(&ds.episode_path(id), &meta, ImageEncoding::Raw).unwrap();
            let (mut latents, mut states, mut actions) = (Vec::new(), Vec::new(), Vec::new());
            for t in 0..Self::STEPS {
                let image = Self::image(k, t);
                w.write_step(t as u64 * 100_000_000, &[&image], blob.state(t), blob.action(t)).unwrap();
                latents.extend_from_slice(blob.latents(t));
                states.extend_from_slice(blob.state(t));
                actions.extend_from_slice(blob.action(t));
            }
            w.finish().unwrap();
            let header = CacheHeader {
                format_version: 1,
                episode_id: id.clone(),
                encoder: Self::encoder(),
                views: 1,
                steps: Self::STEPS as u64,
                state_dim: 2,
                action_dim: 2,
                fps: 10.0,
            };
            wmwatch_latents::write_episode(
                &LatentCache::episode_path(&cache, id),
                &header,
                &latents,
                &states,
                &actions,
            )
            .unwrap();
            let mut e = entry(&meta, format!("{EPISODES_DIR}/{id}.mcap"), Self::STEPS as u64);
            e.split = Some(*split);
            ds.manifest.episodes.push(e);
        }
        ds.save().unwrap();
        let index = CacheIndex {
            format_version: 1,
            dataset: dataset.display().to_string(),
            manifest_hash: "0".into(),
            encoder: Self::encoder(),
            episodes: episodes.iter().map(|(id, _, _)| id.clone()).collect(),
        };
        LatentCache::write_index(&cache, &index).unwrap();
        let model = dir.path().join("wm");
        Self { _dir: dir, dataset, cache, model }
    }

    /// Step `t` of episode `k`'s camera image: a gradient that moves with both.
    pub fn image(k: usize, t: usize) -> Vec<u8> {
        let side = Self::SIDE as usize;
        (0..side * side * 3).map(|i| ((i * 7 + t * 13 + k * 29) % 256) as u8).collect()
    }

    /// The data set, its cache and one small world model trained one epoch into `model`.
    pub fn with_model() -> Self {
        let f = Self::new();
        let nominal = crate::NominalData::open(&f.dataset, &f.cache).unwrap();
        let [c, h, w] = Self::shape().latent;
        let model = WorldModelConfig {
            views: 1,
            channels: c,
            latent_height: h,
            latent_width: w,
            state_dim: 2,
            action_dim: 2,
            d_model: 16,
            ..WorldModelConfig::default()
        };
        let cfg = wmwatch_model::TrainConfig {
            model,
            batch_size: 8,
            max_epochs: 1,
            samples_per_epoch: Some(16),
            val_samples: Some(4),
            ..Default::default()
        };
        let mut t = wmwatch_model::Trainer::new(cfg, &nominal.data, &wmwatch_model::Device::Cpu).unwrap();
        t.run(&mut |_| {}).unwrap();
        t.save(&f.model).unwrap();
        f
    }
}

/// A [`crate::Progress`] that counts: items, the length announced, stages finished.
#[derive(Debug, Default)]
pub struct Counter {
    items: AtomicU64,
    len: AtomicU64,
    finished: AtomicU64,
}

impl Counter {
    /// (items, length announced, stages finished).
    pub fn get(&self) -> (u64, u64, u64) {
        (self.items.load(Ordering::Relaxed), self.len.load(Ordering::Relaxed), self.finished.load(Ordering::Relaxed))
    }
}

impl crate::Progress for Counter {
    fn start(&self, _what: &str, _unit: &str, len: u64) {
        self.len.fetch_add(len, Ordering::Relaxed);
    }
    fn inc(&self) {
        self.items.fetch_add(1, Ordering::Relaxed);
    }
    fn message(&self, _text: String) {}
    fn finish(&self) {
        self.finished.fetch_add(1, Ordering::Relaxed);
    }
}
