//! Training end to end on synthetic blob dynamics: the loss falls, checkpoints resume exactly,
//! early stopping, and shapes that do not match are refused.

#![allow(clippy::unwrap_used)] // a test: a failed unwrap is a failed test

mod common;

use candle_core::Device;
use common::{blob_data, scratch, tiny_config, tiny_train};
use wmwatch_model::card::{self, ModelCard};
use wmwatch_model::{
    Curriculum, DataShape, Ensemble, EpisodeSource, MemoryEpisode, ModelError, StopReason, TrainError, TrainEvent,
    Trainer, WorldModel, WorldModelConfig, score_episode, synthetic::blob_episode, train,
};

#[test]
fn a_tiny_model_learns_the_blob_dynamics() {
    let model = tiny_config();
    let data = blob_data(&model, 16, 3, 40);
    let cfg = wmwatch_model::TrainConfig { max_epochs: 15, ..tiny_train(model) };
    let mut batches = Vec::new();
    let mut epochs = Vec::new();
    let out = train(cfg, &data, &mut |e| match e {
        TrainEvent::Batch { loss, .. } => batches.push(*loss),
        TrainEvent::EpochFinished { record, .. } => epochs.push(record.clone()),
        _ => {}
    })
    .unwrap();
    for e in &epochs {
        println!("epoch {} train {:.4} val {:.4} val latent {:.6}", e.epoch, e.train.total, e.val.total, e.val.latent);
    }
    let first = batches[0];
    let last = epochs.last().unwrap();
    println!("first batch {first:?}\nlast epoch train {:?}\nlast epoch val {:?}", last.train, last.val);
    assert!(last.train.total < first.total - 0.5, "{} vs {}", last.train.total, first.total);
    // The mean learns the motion, not only the spread: the latent MSE falls well below the
    // start's (which is close to "nothing moves", the residual form's initial prediction).
    assert!(last.train.latent < 0.8 * first.latent, "latent MSE {} vs {}", last.train.latent, first.latent);
    assert!(last.val.latent < 0.7 * epochs[0].val.latent, "{} vs {}", last.val.latent, epochs[0].val.latent);
    assert!(last.val.total < epochs[0].val.total);
    assert_eq!(out.card.epochs.len(), 15);
    assert_eq!(out.card.stopped, Some(StopReason::MaxEpochs { epochs: 15 }));
    assert_eq!(out.card.pixel_term, "omitted (no decoder)");
    // A fault: the recorded actions are the opposite of what moved the blob. The trained
    // model's prediction error is higher on it than on the nominal episode.
    let nominal = data.val[0].as_ref();
    let steps = nominal.steps();
    let collect = |f: &dyn Fn(usize) -> Vec<f32>| (0..steps).flat_map(f).collect::<Vec<f32>>();
    let faulty = MemoryEpisode::new(
        nominal.shape(),
        collect(&|t| nominal.latents(t).to_vec()),
        collect(&|t| nominal.state(t).to_vec()),
        collect(&|t| nominal.action(t).iter().map(|a| -a).collect()),
    )
    .unwrap();
    let mean = |s: &[wmwatch_model::StepScores]| {
        let e: Vec<f32> = s.iter().filter_map(|x| x.prediction_error).collect();
        (e.iter().sum::<f32>() / e.len() as f32, s.iter().map(|x| x.uncertainty).sum::<f32>() / s.len() as f32)
    };
    let model = Ensemble::single(out.model.clone()).unwrap();
    let (err_nominal, unc_nominal) = mean(&score_episode(&model, nominal).unwrap());
    let (err_faulty, unc_faulty) = mean(&score_episode(&model, &faulty).unwrap());
    println!(
        "prediction error nominal {err_nominal:.6} faulty {err_faulty:.6}; uncertainty {unc_nominal:.4} vs {unc_faulty:.4}"
    );
    assert!(err_faulty > 1.5 * err_nominal);
    assert_eq!(
        out.card.best_epoch,
        Some(
            out.card.epochs.iter().enumerate().min_by(|a, b| a.1.val.total.total_cmp(&b.1.val.total)).unwrap().0 as u32
        )
    );
}

/// Trains `epochs` epochs with a checkpoint in `dir` (resuming if one is there).
fn run_epochs(dir: &std::path::Path, epochs: usize, data: &wmwatch_model::TrainData) {
    let model = tiny_config();
    let cfg = wmwatch_model::TrainConfig {
        max_epochs: 10,
        // Horizons 1, 2, 4 in epochs 0, 1, 2: the resume crosses a curriculum step.
        curriculum: Curriculum { start_horizon: 1, double_every: 1, max_horizon: 4 },
        samples_per_epoch: Some(40),
        checkpoint_dir: Some(dir.to_path_buf()),
        resume: true,
        ..tiny_train(model)
    };
    let mut t = Trainer::new(cfg, data, &Device::Cpu).unwrap();
    for _ in 0..epochs {
        t.run_epoch(&mut |_| {}).unwrap();
    }
}

#[test]
fn resuming_from_a_checkpoint_equals_an_uninterrupted_run() {
    let data = blob_data(&tiny_config(), 4, 1, 30);
    let (scratch_a, scratch_b) = (scratch("resume-a"), scratch("resume-b"));
    let (a, b) = (scratch_a.path().to_path_buf(), scratch_b.path().to_path_buf());
    run_epochs(&a, 3, &data);
    run_epochs(&b, 2, &data);
    run_epochs(&b, 1, &data);
    for f in [card::LAST_WEIGHTS_FILE, card::WEIGHTS_FILE, card::OPTIMIZER_FILE] {
        assert_eq!(std::fs::read(a.join(f)).unwrap(), std::fs::read(b.join(f)).unwrap(), "{f} differs");
    }
    let (ca, cb) = (ModelCard::read(&a).unwrap(), ModelCard::read(&b).unwrap());
    let losses = |c: &ModelCard| c.epochs.iter().map(|e| (e.horizon, e.train, e.val)).collect::<Vec<_>>();
    assert_eq!(losses(&ca), losses(&cb));
    assert_eq!(ca.epochs.iter().map(|e| e.horizon).collect::<Vec<_>>(), vec![1, 2, 4]);
    // The saved best model loads and scores like the trainer's copy.
    let (m, card) = WorldModel::load(&b).unwrap();
    assert_eq!(card.best_epoch, cb.best_epoch);
    // The config is the one asked for, plus the training split's standardisation.
    assert_eq!(m.config().latent_mean.len(), 2);
    assert_eq!((m.config().state_mean.len(), m.config().action_std.len()), (2, 2));
    assert_eq!(
        m.config(),
        &WorldModelConfig {
            latent_mean: m.config().latent_mean.clone(),
            latent_std: m.config().latent_std.clone(),
            state_mean: m.config().state_mean.clone(),
            state_std: m.config().state_std.clone(),
            action_mean: m.config().action_mean.clone(),
            action_std: m.config().action_std.clone(),
            ..tiny_config()
        }
    );
    let s = score_episode(&Ensemble::single(m).unwrap(), data.val[0].as_ref()).unwrap();
    assert_eq!(s.len(), 30);
    // A checkpoint is not overwritten unless resuming is asked for.
    let cfg = wmwatch_model::TrainConfig { checkpoint_dir: Some(b.clone()), ..tiny_train(tiny_config()) };
    assert!(matches!(Trainer::new(cfg, &data, &Device::Cpu), Err(TrainError::CheckpointExists { .. })));
    for d in [a, b] {
        std::fs::remove_dir_all(d).unwrap();
    }
}

#[test]
fn early_stopping_after_patience_epochs_without_improvement() {
    // A learning rate so small that f32 weights cannot change: the validation loss never
    // improves after epoch 0, so patience 2 stops after epoch 2.
    let data = blob_data(&tiny_config(), 2, 1, 20);
    let cfg = wmwatch_model::TrainConfig { lr: 1e-30, patience: 2, max_epochs: 50, ..tiny_train(tiny_config()) };
    let mut stops = Vec::new();
    let out = train(cfg, &data, &mut |e| {
        if let TrainEvent::Stopped(r) = e {
            stops.push(r.clone())
        }
    })
    .unwrap();
    let want = StopReason::EarlyStopped { best_epoch: 0, patience: 2 };
    assert_eq!(stops, vec![want.clone()]);
    assert_eq!(out.card.epochs.len(), 3);
    assert_eq!(out.card.stopped, Some(want));
}

#[test]
fn shapes_that_do_not_match_are_refused() {
    let model = tiny_config();
    let scratch_dir = scratch("mismatch");
    let dir = scratch_dir.path().to_path_buf();
    let data = blob_data(&model, 2, 1, 12);
    let cfg =
        wmwatch_model::TrainConfig { max_epochs: 1, checkpoint_dir: Some(dir.clone()), ..tiny_train(model.clone()) };
    train(cfg, &data, &mut |_| {}).unwrap();
    let (m, _) = Ensemble::load(&dir).unwrap();

    // Data with a 3-d state against a model of 2.
    let other = DataShape { state_dim: 3, ..DataShape::of_config(&model) };
    let e = blob_episode(other, 10, 1);
    match score_episode(&m, &e) {
        Err(ModelError::ShapeMismatch { what, expected, found }) => {
            assert_eq!((what.as_str(), expected, found), ("state_dim", vec![2], vec![3]));
        }
        r => panic!("expected a shape mismatch, got {r:?}"),
    }
    // Training data of another latent shape than the config.
    let big = WorldModelConfig { latent_height: 12, latent_width: 12, ..model.clone() };
    let bad = blob_data(&big, 1, 1, 12);
    let err = Trainer::new(tiny_train(model.clone()), &bad, &Device::Cpu).unwrap_err();
    assert!(
        matches!(&err, TrainError::Model(ModelError::ShapeMismatch { what, expected, found })
            if what == "latent [C, h, w]" && expected == &[2, 8, 8] && found == &[2, 12, 12]),
        "{err}"
    );
    println!("{err}");
    // A card whose config does not match the weights file.
    let mut card = ModelCard::read(&dir).unwrap();
    card.config.d_model = 16;
    card.write(&dir).unwrap();
    match WorldModel::load(&dir) {
        Err(ModelError::ShapeMismatch { what, expected, found }) => {
            assert_eq!(what, "tensor embed.patch.weight");
            assert_eq!((expected, found), (vec![16, 32], vec![32, 32]));
        }
        r => panic!("expected a shape mismatch, got {r:?}"),
    }
    // An invalid config is refused before anything else.
    card.config.patch = 3;
    card.write(&dir).unwrap();
    assert!(matches!(WorldModel::load(&dir), Err(ModelError::Config(_))));
    // Resuming with another encoder's data.
    let mut data2 = blob_data(&model, 1, 1, 12);
    data2.encoder.hash = "other".into();
    card.config = model.clone();
    card.write(&dir).unwrap();
    let cfg = wmwatch_model::TrainConfig { checkpoint_dir: Some(dir.clone()), resume: true, ..tiny_train(model) };
    assert!(matches!(
        Trainer::new(cfg, &data2, &Device::Cpu),
        Err(TrainError::Model(ModelError::EncoderMismatch { .. }))
    ));
    std::fs::remove_dir_all(dir).unwrap();
}

#[test]
fn the_card_records_what_was_scaled_and_the_curriculum() {
    let model = tiny_config();
    let data = blob_data(&model, 3, 1, 20);
    let cfg = wmwatch_model::TrainConfig {
        max_epochs: 2,
        samples_per_epoch: Some(10),
        curriculum: Curriculum { start_horizon: 1, double_every: 1, max_horizon: 32 },
        ..tiny_train(model)
    };
    let out = train(cfg, &data, &mut |_| {}).unwrap();
    let c = &out.card;
    assert_eq!(c.epochs.iter().map(|e| (e.horizon, e.samples)).collect::<Vec<_>>(), vec![(1, 10), (2, 10)]);
    assert!(c.scaled.iter().any(|s| s.contains("capped at 10 of 57")), "{:?}", c.scaled);
    assert!(c.scaled.iter().any(|s| s.starts_with("pixel")));
    assert_eq!(c.param_count, c.param_breakdown.values().sum::<usize>());
    assert_eq!(c.encoder.name, "synthetic-blob");
    let json = serde_json::to_string(c).unwrap();
    assert_eq!(&serde_json::from_str::<ModelCard>(&json).unwrap(), c);
    let _: &dyn EpisodeSource = data.train[0].as_ref();
}

#[test]
fn trains_from_a_latent_cache_folder() {
    use wmwatch_latents::{CacheIndex, LatentCache};
    let model = tiny_config();
    let scratch_dir = scratch("cache");
    let dir = scratch_dir.path().to_path_buf();
    let ids: Vec<String> = (0..3).map(|i| format!("ep{i}")).collect();
    for (i, id) in ids.iter().enumerate() {
        common::cached_episode(&model, &dir, id, 20, i as u64);
    }
    let index = CacheIndex {
        format_version: 1,
        dataset: "blobs".into(),
        manifest_hash: "abc".into(),
        encoder: common::encoder(&model),
        episodes: ids.clone(),
    };
    LatentCache::write_index(&dir, &index).unwrap();
    let cache = LatentCache::open(&dir, Some(&common::encoder(&model))).unwrap();
    let data = wmwatch_model::TrainData::from_cache(&cache, &ids[..2], &ids[2..]).unwrap();
    let out = train(wmwatch_model::TrainConfig { max_epochs: 1, ..tiny_train(model) }, &data, &mut |_| {}).unwrap();
    assert_eq!(out.card.dataset, "blobs (manifest abc)");
    assert_eq!(out.card.epochs[0].windows, 2 * 19);
    std::fs::remove_dir_all(dir).unwrap();
}
