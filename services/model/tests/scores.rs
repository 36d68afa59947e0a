//! Offline, streaming and batched scores of the same episodes agree, on episodes read back from
//! latent-cache files.

mod common;

use candle_core::{Device, Tensor};
use common::{cached_episode, scratch, tiny_config};
use wmwatch_model::{
    Ensemble, EpisodeSource, ScoreState, StepInput, StepScores, WorldModel, WorldModelConfig, score_batch, score_episode,
};

fn input<'a>(id: &'a str, e: &'a dyn EpisodeSource, t: usize) -> StepInput<'a> {
    StepInput { episode_id: id, step: t as u64, latents: e.latents(t), state: e.state(t), action: e.action(t) }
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
    let dir = scratch("scores");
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
    let dir = scratch("forward");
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
    let dir = scratch("gap");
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
        let dir = scratch("shapes");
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
