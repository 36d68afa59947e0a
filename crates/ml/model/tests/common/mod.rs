//! Shared helpers: a tiny model config, synthetic episodes (in memory and as latent-cache
//! files) and scratch folders.

#![allow(dead_code)]

use wmwatch_latents::{CacheHeader, EncoderIdentity, EpisodeLatents};
use wmwatch_model::synthetic::blob_episode;
use wmwatch_model::{DataShape, EpisodeSource, TrainConfig, TrainData, WorldModelConfig};

/// A model small enough to train in seconds: 8x8x2 latents, patch 4 (4 tokens per step), H = 3.
pub fn tiny_config() -> WorldModelConfig {
    WorldModelConfig {
        views: 1,
        channels: 2,
        latent_height: 8,
        latent_width: 8,
        state_dim: 2,
        action_dim: 2,
        history: 3,
        patch: 4,
        d_model: 32,
        heads: 2,
        blocks: 2,
        mlp_ratio: 2,
        ..Default::default()
    }
}

/// Training settings for the tiny model.
pub fn tiny_train(model: WorldModelConfig) -> TrainConfig {
    TrainConfig { model, seed: 7, batch_size: 16, lr: 3e-3, patience: 100, ..Default::default() }
}

pub fn encoder(model: &WorldModelConfig) -> EncoderIdentity {
    EncoderIdentity {
        name: "synthetic-blob".into(),
        hash: wmwatch_latents::fnv1a_hex(b"blob"),
        input: [32, 32],
        latent: [model.channels as u32, model.latent_height as u32, model.latent_width as u32],
    }
}

/// `n_train` + `n_val` in-memory blob episodes of `steps` steps.
pub fn blob_data(model: &WorldModelConfig, n_train: u64, n_val: u64, steps: usize) -> TrainData {
    let shape = DataShape::of_config(model);
    let ep = |seed| Box::new(blob_episode(shape, steps, seed)) as Box<dyn EpisodeSource>;
    TrainData {
        train: (0..n_train).map(ep).collect(),
        val: (100..100 + n_val).map(ep).collect(),
        dataset: "synthetic-blob".into(),
        encoder: encoder(model),
    }
}

/// A fresh scratch folder, removed when the returned guard drops.
pub fn scratch(name: &str) -> tempfile::TempDir {
    tempfile::Builder::new().prefix(&format!("wmwatch-model-{name}-")).tempdir().unwrap()
}

/// Writes a blob episode as a latent-cache file and maps it.
pub fn cached_episode(
    model: &WorldModelConfig,
    dir: &std::path::Path,
    id: &str,
    steps: usize,
    seed: u64,
) -> EpisodeLatents {
    let e = blob_episode(DataShape::of_config(model), steps, seed);
    let header = CacheHeader {
        format_version: 1,
        episode_id: id.into(),
        encoder: encoder(model),
        views: model.views as u32,
        steps: steps as u64,
        state_dim: model.state_dim as u32,
        action_dim: model.action_dim as u32,
        fps: 10.0,
    };
    let lat: Vec<f32> = (0..steps).flat_map(|t| e.latents(t).to_vec()).collect();
    let st: Vec<f32> = (0..steps).flat_map(|t| e.state(t).to_vec()).collect();
    let ac: Vec<f32> = (0..steps).flat_map(|t| e.action(t).to_vec()).collect();
    let path = dir.join(format!("{id}.latents"));
    wmwatch_latents::write_episode(&path, &header, &lat, &st, &ac).unwrap();
    EpisodeLatents::open(&path).unwrap()
}
