//! Offline, streaming and batched scores of the same episodes agree, on episodes read back from
//! latent-cache files.

#![allow(clippy::unwrap_used)] // a test: a failed unwrap is a failed test

mod common;

use candle_core::{Device, Tensor};
use common::{cached_episode, scratch, tiny_config};
use wmwatch_model::{
    Ensemble, EpisodeSource, ScoreState, StepInput, StepScores, WorldModel, WorldModelConfig, score_batch,
    score_episode,
};

fn input<'a>(id: &'a str, e: &'a dyn EpisodeSource, t: usize) -> StepInput<'a> {
    StepInput { episode_id: id, step: t as u64, latents: e.latents(t), state: e.state(t), action: e.action(t) }
}

/// Every step of `steps` of each episode, one robot per episode, all robots in one
/// `score_batch` call a step.
fn robots_in_batches(model: &Ensemble, eps: &[impl EpisodeSource], steps: usize) -> Vec<StepScores> {
    let mut states: Vec<ScoreState> = (0..eps.len()).map(|_| ScoreState::new()).collect();
    let ids: Vec<String> = (0..eps.len()).map(|i| format!("r{i}")).collect();
    let mut out = Vec::new();
    for t in 0..steps {
        let inputs: Vec<StepInput<'_>> = eps.iter().zip(&ids).map(|(e, id)| input(id, e, t)).collect();
        let mut refs: Vec<&mut ScoreState> = states.iter_mut().collect();
        out.extend(score_batch(model, &mut refs, &inputs).unwrap());
    }
    out
}

fn assert_agree(a: &[StepScores], b: &[StepScores]) {
    assert_eq!(a.len(), b.len());
    for (x, y) in a.iter().zip(b) {
        assert_eq!(x.step, y.step);
        assert!((x.uncertainty - y.uncertainty).abs() <= 1e-6, "step {}: {x:?} vs {y:?}", x.step);
        match (x.prediction_error, y.prediction_error) {
            (Some(p), Some(q)) => assert!((p - q).abs() <= 1e-6, "step {}: {x:?} vs {y:?}", x.step),
            (p, q) => assert_eq!(p, q),
        }
    }
}

#[test]
fn offline_streaming_and_batched_scores_agree() {
    let cfg = tiny_config();
    let scratch_dir = scratch("scores");
    let dir = scratch_dir.path().to_path_buf();
    // 12 robots: more than one forward pass holds (FORWARD_ROWS).
    const ROBOTS: usize = 12;
    const { assert!(ROBOTS > wmwatch_model::FORWARD_ROWS) };
    let eps: Vec<_> =
        (0..ROBOTS).map(|i| cached_episode(&cfg, &dir, &format!("ep{i}"), 15 + 3 * (i % 5), i as u64)).collect();
    let model = Ensemble::single(WorldModel::new(cfg, 11, &Device::Cpu).unwrap()).unwrap();
    let offline: Vec<Vec<StepScores>> = eps.iter().map(|e| score_episode(&model, e).unwrap()).collect();

    // Every step has scores; the first has no prediction error, the rest do.
    for (e, s) in eps.iter().zip(&offline) {
        assert_eq!(s.len(), e.steps());
        assert!(s[0].prediction_error.is_none());
        assert!(s[1..].iter().all(|x| x.prediction_error.is_some_and(|p| p.is_finite() && p >= 0.0)));
        assert!(s.iter().all(|x| x.uncertainty > 0.0));
    }

    // Streaming, one robot that plays episodes 0 then 1: the window resets at the new episode.
    let mut st = ScoreState::new();
    let mut stream = Vec::new();
    for (i, e) in eps[..2].iter().enumerate() {
        let id = format!("ep{i}");
        stream.push((0..e.steps()).map(|t| st.push(&model, input(&id, e, t)).unwrap()).collect::<Vec<_>>());
    }
    assert_agree(&stream[0], &offline[0]);
    assert_agree(&stream[1], &offline[1]);

    // Batched: every robot at once, each on its own episode, starting at different times and
    // finishing at different times; the batch size changes as robots join and leave.
    let ids: Vec<String> = (0..ROBOTS).map(|i| format!("ep{i}")).collect();
    let mut states: Vec<ScoreState> = (0..ROBOTS).map(|_| ScoreState::new()).collect();
    let mut batched: Vec<Vec<StepScores>> = vec![Vec::new(); ROBOTS];
    for clock in 0..50usize {
        let active: Vec<usize> = (0..ROBOTS).filter(|&r| clock >= r && clock - r < eps[r].steps()).collect();
        if active.is_empty() {
            continue;
        }
        let inputs: Vec<StepInput<'_>> = active.iter().map(|&r| input(&ids[r], &eps[r], clock - r)).collect();
        let mut refs: Vec<&mut ScoreState> =
            states.iter_mut().enumerate().filter(|(r, _)| active.contains(r)).map(|(_, s)| s).collect();
        let out = score_batch(&model, &mut refs, &inputs).unwrap();
        for (&r, s) in active.iter().zip(out) {
            batched[r].push(s);
        }
    }
    let mut max_diff = 0.0f32;
    for r in 0..ROBOTS {
        assert_eq!(batched[r].len(), eps[r].steps());
        assert_agree(&batched[r], &offline[r]);
        for (a, b) in batched[r].iter().zip(&offline[r]) {
            max_diff = max_diff.max((a.uncertainty - b.uncertainty).abs());
        }
    }
    println!("largest batched vs offline uncertainty difference: {max_diff:e}");
    std::fs::remove_dir_all(dir).unwrap();
}

#[test]
fn streamed_scores_equal_the_training_forward_pass() {
    // The stream embeds each step once and keeps the embedding for the H windows the step is
    // in; the training path (`WorldModel::forward`) embeds whole windows. Same scores.
    let cfg = tiny_config();
    let scratch_dir = scratch("forward");
    let dir = scratch_dir.path().to_path_buf();
    let e = cached_episode(&cfg, &dir, "ep", 9, 5);
    let model = WorldModel::new(cfg.clone(), 7, &Device::Cpu).unwrap();
    let streamed = score_episode(&Ensemble::single(model.clone()).unwrap(), &e).unwrap();
    let (hist, n, f, sa_dim) =
        (cfg.history, cfg.tokens_per_step(), cfg.token_features(), cfg.state_dim + cfg.action_dim);
    let mut predicted: Option<Vec<f32>> = None;
    assert_eq!(streamed.len(), e.steps());
    for (t, scores) in streamed.iter().enumerate() {
        let (mut tokens, mut sa) = (Vec::new(), Vec::new());
        // The window ending at t, padded at the episode's start with step 0.
        for k in 0..hist {
            let step = (t + k).saturating_sub(hist - 1);
            model.patchify_into(e.latents(step), &mut tokens);
            model.state_action_into(e.state(step), e.action(step), &mut sa);
        }
        let p = model
            .forward(
                &Tensor::from_vec(tokens, (1, hist, n, f), &Device::Cpu).unwrap(),
                &Tensor::from_vec(sa, (1, hist, sa_dim), &Device::Cpu).unwrap(),
            )
            .unwrap();
        let sigma = p.sigma.flatten_all().unwrap().to_vec1::<f32>().unwrap();
        let uncertainty = sigma.iter().map(|&s| f64::from(s)).sum::<f64>() / sigma.len() as f64;
        assert!((scores.uncertainty as f64 - uncertainty).abs() <= 1e-6, "step {t}");
        let mut now = Vec::new();
        model.patchify_into(e.latents(t), &mut now);
        let error = predicted
            .map(|mu| mu.iter().zip(&now).map(|(m, z)| f64::from(m - z).powi(2)).sum::<f64>() / now.len() as f64);
        match (scores.prediction_error, error) {
            (Some(a), Some(b)) => assert!((a as f64 - b).abs() <= 1e-6, "step {t}: {a} vs {b}"),
            (a, b) => assert_eq!(a.is_none(), b.is_none(), "step {t}"),
        }
        predicted = Some(p.mu.flatten_all().unwrap().to_vec1::<f32>().unwrap());
    }
    std::fs::remove_dir_all(dir).unwrap();
}

#[test]
fn a_gap_in_steps_restarts_the_window() {
    let cfg = tiny_config();
    let scratch_dir = scratch("gap");
    let dir = scratch_dir.path().to_path_buf();
    let e = cached_episode(&cfg, &dir, "ep", 10, 3);
    let model = Ensemble::single(WorldModel::new(cfg, 2, &Device::Cpu).unwrap()).unwrap();
    let mut st = ScoreState::new();
    for t in 0..4 {
        st.push(&model, input("ep", &e, t)).unwrap();
    }
    let after_gap = st.push(&model, input("ep", &e, 6)).unwrap();
    assert_eq!(after_gap.prediction_error, None);
    let mut fresh = ScoreState::new();
    assert_eq!(fresh.push(&model, input("ep", &e, 6)).unwrap(), after_gap);
    assert_eq!(st.predicted_latents(&model).unwrap().len(), model.config().latent_len());
    std::fs::remove_dir_all(dir).unwrap();
}

#[test]
fn the_push_t_and_96_px_shapes_score() {
    // Default Push-T model (16x16x16 latents) and the 96 px input (12x12 latents, patch 4).
    for cfg in
        [WorldModelConfig::default(), WorldModelConfig { latent_height: 12, latent_width: 12, ..Default::default() }]
    {
        let scratch_dir = scratch("shapes");
        let dir = scratch_dir.path().to_path_buf();
        let e = cached_episode(&cfg, &dir, "ep", 6, 1);
        let model = Ensemble::single(WorldModel::new(cfg.clone(), 0, &Device::Cpu).unwrap()).unwrap();
        let s = score_episode(&model, &e).unwrap();
        assert_eq!(s.len(), 6);
        // Sigma starts near 1 (the sigma head's bias puts log-sigma at 0).
        assert!((s[0].uncertainty - 1.0).abs() < 0.3, "{:?}", s[0]);
        std::fs::remove_dir_all(dir).unwrap();
    }
    let bi = WorldModelConfig::bimanual(2);
    let model = Ensemble::single(WorldModel::new(bi.clone(), 0, &Device::Cpu).unwrap()).unwrap();
    let mut st = ScoreState::new();
    let (lat, state, action) = (vec![0.1; bi.latent_len()], vec![0.0; 52], vec![0.0; 41]);
    let s = st.push(&model, StepInput { episode_id: "wr1", step: 0, latents: &lat, state: &state, action: &action });
    assert!(s.unwrap().uncertainty > 0.0);
}

#[test]
fn ensemble_scores_are_the_mixture_of_its_members() {
    // Three members scored in one stacked pass against the mixture computed by hand from each
    // member's own prediction (each member run alone, through the training forward pass).
    let cfg = tiny_config();
    let scratch_dir = scratch("ensemble");
    let dir = scratch_dir.path().to_path_buf();
    let e = cached_episode(&cfg, &dir, "ep", 8, 9);
    let members: Vec<WorldModel> =
        (0..3).map(|s| WorldModel::new(cfg.clone(), 30 + s, &Device::Cpu).unwrap()).collect();
    let ens = Ensemble::new(members.clone()).unwrap();
    assert_eq!(ens.members(), 3);
    let stream = score_episode(&ens, &e).unwrap();
    let (hist, n, f, sa_dim) =
        (cfg.history, cfg.tokens_per_step(), cfg.token_features(), cfg.state_dim + cfg.action_dim);
    // Each member's (mu, sigma) predicted at the previous step.
    type MemberPredictions = (Vec<Vec<f32>>, Vec<Vec<f32>>);
    let mut previous: Option<MemberPredictions> = None;
    for (t, s) in stream.iter().enumerate() {
        let (mut tokens, mut sa) = (Vec::new(), Vec::new());
        for k in 0..hist {
            let step = (t + k).saturating_sub(hist - 1);
            members[0].patchify_into(e.latents(step), &mut tokens);
            members[0].state_action_into(e.state(step), e.action(step), &mut sa);
        }
        let tok = Tensor::from_vec(tokens, (1, hist, n, f), &Device::Cpu).unwrap();
        let sat = Tensor::from_vec(sa, (1, hist, sa_dim), &Device::Cpu).unwrap();
        let preds: Vec<_> = members.iter().map(|m| m.forward(&tok, &sat).unwrap()).collect();
        let mus: Vec<Vec<f32>> = preds.iter().map(|p| p.mu.flatten_all().unwrap().to_vec1().unwrap()).collect();
        let sigmas: Vec<Vec<f32>> = preds.iter().map(|p| p.sigma.flatten_all().unwrap().to_vec1().unwrap()).collect();
        let l = mus[0].len();
        let (mut std_sum, mut spread_sum) = (0.0f64, 0.0f64);
        for i in 0..l {
            let m: Vec<f64> = mus.iter().map(|v| f64::from(v[i])).collect();
            let mean = m.iter().sum::<f64>() / 3.0;
            let var_mu = m.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / 3.0;
            let ale = sigmas.iter().map(|v| f64::from(v[i]).powi(2)).sum::<f64>() / 3.0;
            std_sum += (ale + var_mu).sqrt();
            spread_sum += var_mu.sqrt();
        }
        assert!((f64::from(s.uncertainty) - std_sum / l as f64).abs() < 1e-5, "step {t}");
        assert!((f64::from(s.disagreement.unwrap()) - spread_sum / l as f64).abs() < 1e-5, "step {t}");
        let mut now = Vec::new();
        members[0].patchify_into(e.latents(t), &mut now);
        match (&previous, s.prediction_error, s.surprise) {
            (None, None, None) => {}
            (Some((pm, ps)), Some(err), Some(sur)) => {
                // Prediction error against the mixture mean; surprise the mixture's mean NLL.
                let (mut se, mut nll) = (0.0f64, 0.0f64);
                for i in 0..l {
                    let z = f64::from(now[i]);
                    let mean = pm.iter().map(|v| f64::from(v[i])).sum::<f64>() / 3.0;
                    se += (mean - z).powi(2);
                    let dens: f64 = pm
                        .iter()
                        .zip(ps)
                        .map(|(m, sg)| {
                            let (m, sg) = (f64::from(m[i]), f64::from(sg[i]));
                            (-(z - m).powi(2) / (2.0 * sg * sg)).exp() / (sg * (2.0 * std::f64::consts::PI).sqrt())
                        })
                        .sum::<f64>()
                        / 3.0;
                    nll -= dens.ln();
                }
                assert!((f64::from(err) - se / l as f64).abs() < 1e-5, "step {t}");
                assert!((f64::from(sur) - nll / l as f64).abs() < 1e-4, "step {t}: {sur} vs {}", nll / l as f64);
            }
            other => panic!("step {t}: presence differs {other:?}"),
        }
        previous = Some((mus, sigmas));
    }
    // A single model has no disagreement score.
    let one = score_episode(&Ensemble::single(members[0].clone()).unwrap(), &e).unwrap();
    assert!(one.iter().all(|s| s.disagreement.is_none()));
    std::fs::remove_dir_all(dir).unwrap();
}

#[test]
fn ensemble_directories_load_hash_and_refuse_mixed_members() {
    use wmwatch_model::{EnsembleCard, MemberEntry, ModelCard, NominalStats};
    let cfg = tiny_config();
    let scratch_dir = scratch("ensemble-dir");
    let dir = scratch_dir.path().to_path_buf();
    let data = common::blob_data(&cfg, 2, 1, 12);
    let mut entries = Vec::new();
    for k in 0..2u64 {
        let out = dir.join(format!("member-{k}"));
        let tc = wmwatch_model::TrainConfig {
            max_epochs: 1,
            checkpoint_dir: Some(out),
            seed: k,
            ..common::tiny_train(cfg.clone())
        };
        wmwatch_model::train(tc, &data, &mut |_| {}).unwrap();
        entries.push(MemberEntry { dir: format!("member-{k}"), seed: k });
    }
    EnsembleCard { format_version: 1, members: entries }.write(&dir).unwrap();
    let (ens, cards) = Ensemble::load(&dir).unwrap();
    assert_eq!((ens.members(), cards.len()), (2, 2));
    assert!(ens.nominal().is_none());
    // The hash covers every member's weights in order, then the nominal statistics.
    let w0 = std::fs::read(dir.join("member-0/model.safetensors")).unwrap();
    let w1 = std::fs::read(dir.join("member-1/model.safetensors")).unwrap();
    let both: Vec<u8> = w0.iter().chain(&w1).copied().collect();
    assert_eq!(wmwatch_model::model_hash(&dir).unwrap(), wmwatch_latents::fnv1a(&both));
    let stats = wmwatch_model::nominal_fit::fit_and_save(&dir, &ens, &data.train, 50, &mut |_, _| {}).unwrap();
    assert_eq!(stats.windows, 22);
    assert_ne!(wmwatch_model::model_hash(&dir).unwrap(), wmwatch_latents::fnv1a(&both));
    let (ens, _) = Ensemble::load(&dir).unwrap();
    let s = score_episode(&ens, data.val[0].as_ref()).unwrap();
    assert!(s.iter().all(|x| x.feature_distance.is_some_and(f32::is_finite) && x.sigma_deviation.is_some()));
    // The phase-normalised uncertainty is the raw one through the step profile, fitted on the
    // training episodes scored whole.
    let profile = ens.nominal().unwrap().step_profile.clone().expect("fit_and_save fits a step profile");
    assert_eq!(profile.episodes(), data.train.len());
    let series: Vec<Vec<f64>> = data
        .train
        .iter()
        .map(|e| score_episode(&ens, e.as_ref()).unwrap().iter().map(|x| f64::from(x.uncertainty)).collect())
        .collect();
    let t0: Vec<f64> = series.iter().map(|v| v[0]).collect();
    let m0 = t0.iter().sum::<f64>() / t0.len() as f64;
    assert!((profile.mean()[0] - m0).abs() < 1e-6, "{} against {m0}", profile.mean()[0]);
    for x in &s {
        let expected = profile.normalise(x.step, f64::from(x.uncertainty));
        assert!((f64::from(x.uncertainty_phase.unwrap()) - expected).abs() < 1e-4 * expected.abs().max(1.0));
    }
    // Statistics of another ensemble size are refused.
    let single = Ensemble::single(ens.member(0).clone()).unwrap();
    let e = single.with_nominal(NominalStats::load(&dir.join("nominal.safetensors")).unwrap()).unwrap_err();
    assert!(e.to_string().contains("members is 2, the model has 1"), "{e}");
    // A member of another config is refused, naming it.
    let mut card = ModelCard::read(&dir.join("member-1")).unwrap();
    card.config.latent_mean[0] += 1.0;
    card.write(&dir.join("member-1")).unwrap();
    let e = Ensemble::load(&dir).unwrap_err();
    assert!(e.to_string().contains("member 1"), "{e}");
    std::fs::remove_dir_all(dir).unwrap();
}

#[test]
fn the_scoring_engine_gives_the_candle_path_scores_on_the_shipped_model() {
    // The shipped detector (5 members, randomized prior, nominal statistics) scores 3 robots
    // of a synthetic episode each through the scoring engine and through candle's ops: every
    // score and measurement agrees within 1e-4 relative, so the engine changes no decision.
    let dir = std::path::PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../../models/pusht-wm");
    let (engine, _) = Ensemble::load(&dir).unwrap();
    let candle = engine.clone().with_engine(false).unwrap();
    assert!(engine.scores_through_engine() && !candle.scores_through_engine());
    assert!(engine.step_flops() > 10_000_000, "{}", engine.step_flops());
    assert_eq!(engine.step_flops(), candle.step_flops());
    let shape = wmwatch_model::DataShape::of_config(engine.config());
    let eps: Vec<_> = (0..3).map(|s| wmwatch_model::synthetic::blob_episode(shape, 12, s)).collect();
    let run = |model: &Ensemble| robots_in_batches(model, &eps, 12);
    let (a, b) = (run(&engine), run(&candle));
    let close = |x: f64, y: f64| (x - y).abs() <= 1e-4 * x.abs().max(y.abs()).max(1.0);
    let mut compared = 0;
    for (x, y) in a.iter().zip(&b) {
        for (p, q) in x.values().iter().zip(y.values()).chain(x.measurements().iter().zip(y.measurements())) {
            match (p, q) {
                (Some(p), Some(q)) => {
                    assert!(close(*p, q), "step {}: {x:?} vs {y:?}", x.step);
                    compared += 1;
                }
                (p, q) => assert_eq!(*p, q),
            }
        }
    }
    // Every score of the detector was there to compare after the first step.
    assert!(compared >= 3 * 11 * 9, "{compared}");
}

#[test]
fn bf16_scoring_stays_near_the_f32_scores_on_the_shipped_model() {
    // `models/pusht-wm-fast` (the default) scores 3 robots of a synthetic episode in f32 and with
    // the engine's products in bf16: every score and measurement within 1 % (relative; the
    // README's bf16 rows measure what that does to detection), and the bf16 path is really
    // taken. Where the CPU lacks AVX512-BF16 the ensemble refuses it with a clear error.
    let dir = std::path::PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../../models/pusht-wm-fast");
    let (f32_model, _) = Ensemble::load(&dir).unwrap();
    let bf16 = match f32_model.clone().with_bf16(true) {
        Ok(m) => m,
        Err(e) => {
            assert!(e.to_string().contains("no AVX512-BF16"), "{e}");
            eprintln!("skipped: {e}");
            return;
        }
    };
    assert!(bf16.scores_in_bf16() && !f32_model.scores_in_bf16());
    assert!(!bf16.clone().with_bf16(false).unwrap().scores_in_bf16());
    let shape = wmwatch_model::DataShape::of_config(f32_model.config());
    let eps: Vec<_> = (0..3).map(|s| wmwatch_model::synthetic::blob_episode(shape, 12, s)).collect();
    let run = |model: &Ensemble| robots_in_batches(model, &eps, 12);
    let (a, b) = (run(&f32_model), run(&bf16));
    let (mut compared, mut worst, mut differ) = (0, 0.0f64, false);
    for (x, y) in a.iter().zip(&b) {
        for (p, q) in x.values().iter().zip(y.values()).chain(x.measurements().iter().zip(y.measurements())) {
            match (p, q) {
                (Some(p), Some(q)) => {
                    let (p, q) = (*p, q);
                    let rel = (p - q).abs() / p.abs().max(q.abs()).max(1e-3);
                    worst = worst.max(rel);
                    differ |= p != q;
                    compared += 1;
                }
                (p, q) => assert_eq!(*p, q),
            }
        }
    }
    eprintln!("bf16 against f32: largest relative difference {worst:.2e} over {compared} values");
    assert!(worst < 0.01, "bf16 scores {worst} away from f32's");
    assert!(differ, "bf16 gave the f32 scores exactly: the bf16 products did not run");
    assert!(compared >= 3 * 11 * 9, "{compared}");
}
