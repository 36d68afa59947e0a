//! Black-box tests of the fault's first evidence (the fault-free twin) and of the nominal
//! variation in time (idle start, pace).

#![allow(clippy::unwrap_used)] // a test: a failed unwrap is a failed test

use wmwatch_sim::{
    Episode, FaultMode, FaultSpec, SimConfig, TimeVariation, Twin, first_evidence, first_success, run_episode,
};

fn config(seed: u64, size: u32, fault: Option<FaultSpec>) -> SimConfig {
    SimConfig { seed, image_size: size, fault, ..SimConfig::default() }
}

fn fault(mode: FaultMode, onset: u32) -> Option<FaultSpec> {
    Some(FaultSpec::new(mode, onset))
}

#[test]
fn visible_faults_show_at_their_onset() {
    for mode in [FaultMode::RecolorOrange, FaultMode::RecolorGreen, FaultMode::CameraBlackout] {
        assert_eq!(first_evidence(&config(5, 64, fault(mode, 30))).unwrap(), Some(30), "{mode}");
    }
    // No fault, no evidence.
    assert_eq!(first_evidence(&config(5, 64, None)).unwrap(), None);
}

/// The first evidence read independently of [`Twin`]: both runs stepped side by side, their
/// true agent, T corners and reported states compared in pixels from the onset.
fn evidence_by_hand(cfg: &SimConfig) -> Option<u32> {
    let onset = cfg.fault.unwrap().onset_step;
    let size = cfg.image_size;
    let (mut a, mut b) =
        (Episode::new(cfg.clone()).unwrap(), Episode::new(SimConfig { fault: None, ..cfg.clone() }).unwrap());
    let mut frame = vec![0; a.frame_len()];
    for _ in 0..cfg.steps {
        let (ra, rb) = (a.step(&mut frame), b.step(&mut frame));
        let px = |u: f32| u * size as f32 / 512.0;
        let scene = departure_units(a.true_agent(), ra.t_pose, b.true_agent(), rb.t_pose);
        let state = distance(ra.state, rb.state);
        if ra.step >= onset && px(scene.max(state)) >= 1.0 {
            return Some(ra.step);
        }
    }
    None
}

#[test]
fn proprio_drift_shows_once_it_is_a_pixel() {
    // The report drifts 1 unit per step from the onset (a pixel is 4 units at 128 px), and the
    // expert, steering by the drifted report, moves the true agent off its twin's path.
    for size in [96, 128] {
        let cfg = config(2, size, fault(FaultMode::ProprioDrift, 20));
        let got = first_evidence(&cfg).unwrap();
        assert_eq!(got, evidence_by_hand(&cfg), "{size} px");
        assert!(got.is_some_and(|k| (21..=30).contains(&k)), "{size} px: {got:?}");
    }
}

#[test]
fn action_faults_show_when_the_agent_is_a_pixel_off_its_twin() {
    for mode in [FaultMode::ActionNoise, FaultMode::ActuatorLag] {
        for seed in 0..3 {
            let cfg = config(seed, 96, fault(mode, 30));
            let got = first_evidence(&cfg).unwrap();
            assert_eq!(got, evidence_by_hand(&cfg), "{mode} seed {seed}");
        }
    }
}

fn distance(u: [f32; 2], v: [f32; 2]) -> f32 {
    ((u[0] - v[0]).powi(2) + (u[1] - v[1]).powi(2)).sqrt()
}

/// Largest distance of the agent or a corner of the T between two scenes, in workspace units.
fn departure_units(agent_a: [f32; 2], t_a: [f32; 3], agent_b: [f32; 2], t_b: [f32; 3]) -> f32 {
    let (ca, cb) = (wmwatch_sim::t_corners(t_a), wmwatch_sim::t_corners(t_b));
    (0..8).map(|i| distance(ca[i], cb[i])).fold(distance(agent_a, agent_b), f32::max)
}

#[test]
fn friction_shows_when_the_block_is_a_pixel_off_its_twin() {
    let mut seen = 0;
    for seed in 0..6 {
        let cfg = config(seed, 96, fault(FaultMode::FrictionHalf, 30));
        let want = evidence_by_hand(&cfg);
        assert_eq!(first_evidence(&cfg).unwrap(), want, "seed {seed}");
        // Nothing moves the T differently before the agent touches it: evidence never comes
        // before a contact from the onset on.
        if let Some(k) = want {
            let faulty = run_episode(&cfg).unwrap();
            assert!(faulty[30..=k as usize].iter().any(|r| r.contact), "seed {seed}");
            seen += 1;
        }
    }
    assert!(seen >= 4, "friction-half from step 30 showed in only {seen} of 6 episodes");
}

#[test]
fn a_frozen_camera_shows_once_the_scene_moves_on() {
    // From step 0 the camera shows the reset frame; the agent starts moving at once.
    let at0 = first_evidence(&config(1, 64, fault(FaultMode::CameraFreeze, 0))).unwrap().unwrap();
    assert!(at0 <= 3, "{at0}");
    // The twin is stepped beside the episode it was made for, one observation per step.
    let cfg = config(1, 64, fault(FaultMode::CameraFreeze, 200));
    let mut ep = Episode::new(cfg.clone()).unwrap();
    let mut twin = Twin::new(&cfg).unwrap();
    let mut frame = vec![0; ep.frame_len()];
    let mut found = Vec::new();
    while !ep.is_done() {
        let r = ep.step(&mut frame);
        found.push(twin.observe(&ep, &r));
    }
    assert!(found[..200].iter().all(Option::is_none));
    assert_eq!(found.last().copied().flatten(), first_evidence(&cfg).unwrap());
}

#[test]
fn time_variation_is_drawn_from_the_seed_and_none_changes_nothing() {
    let base = config(11, 64, None);
    assert_eq!(TimeVariation::NONE.apply(base.clone()), base);
    let tv = TimeVariation { max_start_delay_s: 5.0, pace: [0.8, 1.2] };
    let a = tv.apply(base.clone());
    assert_eq!(a, tv.apply(base.clone()), "the same seed draws the same");
    let draws: Vec<SimConfig> = (0..200).map(|s| tv.apply(config(s, 64, None))).collect();
    assert!(draws.iter().all(|c| c.start_delay_steps <= 50 && (0.8..=1.2).contains(&c.pace)));
    assert!(draws.iter().any(|c| c.start_delay_steps == 0) && draws.iter().any(|c| c.start_delay_steps >= 45));
    assert!(draws.iter().any(|c| c.pace < 0.85) && draws.iter().any(|c| c.pace > 1.15));
    // The start and the fault come from other streams: the T starts where it would anyway.
    assert_eq!(run_episode(&a).unwrap()[0].t_pose, run_episode(&base).unwrap()[0].t_pose);
}

#[test]
fn an_idle_start_holds_the_agent_then_runs_the_episode_late() {
    let base = config(4, 64, None);
    let late = SimConfig { start_delay_steps: 20, ..base.clone() };
    let (r0, r1) = (run_episode(&base).unwrap(), run_episode(&late).unwrap());
    let start = Episode::new(base).unwrap().state();
    for r in &r1[..20] {
        assert_eq!((r.state, r.action), (start, start), "step {}", r.step);
    }
    // After the idle start the same expert plays the same episode, 20 steps late.
    for k in 0..100 {
        assert_eq!(r1[k + 20].action, r0[k].action, "step {k}");
        assert_eq!(r1[k + 20].t_pose, r0[k].t_pose, "step {k}");
    }
}

#[test]
fn a_slower_expert_takes_longer() {
    let mean_steps = |pace: f32| {
        let steps: Vec<u32> = (0..8)
            .map(|s| first_success(&run_episode(&SimConfig { pace, ..config(s, 32, None) }).unwrap()).unwrap_or(300))
            .collect();
        steps.iter().sum::<u32>() as f64 / steps.len() as f64
    };
    let (slow, nominal, fast) = (mean_steps(0.8), mean_steps(1.0), mean_steps(1.2));
    assert!(slow > nominal && nominal > fast, "{slow} {nominal} {fast}");
    assert!(Episode::new(SimConfig { pace: 0.1, ..SimConfig::default() }).is_err());
}
