//! Black-box tests of whole episodes: determinism, frames, every fault's effect, the expert.

#![allow(clippy::unwrap_used)] // a test: a failed unwrap is a failed test

use wmwatch_sim::{
    BLOCK_BLUE, Episode, FAULT_GREEN, FAULT_ORANGE, FaultMode, FaultSpec, SimConfig, StepRecord, first_success,
    post_contact_travel, run_episode,
};

fn config(seed: u64, fault: Option<FaultSpec>) -> SimConfig {
    SimConfig { seed, image_size: 64, fault, ..SimConfig::default() }
}

/// Run `steps` steps, keeping every frame.
fn run(cfg: SimConfig, steps: u32) -> (Vec<StepRecord>, Vec<Vec<u8>>) {
    let mut ep = Episode::new(cfg).unwrap();
    let mut records = Vec::new();
    let mut frames = Vec::new();
    for _ in 0..steps {
        let mut f = vec![0; ep.frame_len()];
        records.push(ep.step(&mut f));
        frames.push(f);
    }
    (records, frames)
}

/// Records compared bit for bit (`==` on floats would let -0.0 equal 0.0).
fn bits(r: &StepRecord) -> Vec<u32> {
    let mut v = vec![r.step, u32::from(r.contact), u32::from(r.fault_active), r.coverage.to_bits()];
    v.extend(r.state.iter().chain(&r.action).chain(&r.t_pose).map(|x| x.to_bits()));
    v
}

fn count_colour(frame: &[u8], c: [u8; 3]) -> usize {
    frame.chunks_exact(3).filter(|p| *p == c).count()
}

#[test]
fn the_same_config_replays_byte_for_byte() {
    // Action noise draws from the fault's PRNG every step, so this covers it too.
    let cfg = config(3, Some(FaultSpec::new(FaultMode::ActionNoise, 10)));
    let (ra, fa) = run(cfg.clone(), 80);
    let (rb, fb) = run(cfg, 80);
    assert_eq!(fa, fb);
    assert_eq!(ra.iter().map(bits).collect::<Vec<_>>(), rb.iter().map(bits).collect::<Vec<_>>());
    let (rc, _) = run(config(4, None), 80);
    assert_ne!(ra[0].t_pose, rc[0].t_pose, "another seed is another start");
}

#[test]
fn step_and_render_into_write_every_byte() {
    let mut a = Episode::new(config(1, None)).unwrap();
    let mut b = Episode::new(config(1, None)).unwrap();
    for _ in 0..5 {
        let (mut fa, mut fb) = (vec![0xAA; a.frame_len()], vec![0x55; b.frame_len()]);
        a.step(&mut fa);
        b.step(&mut fb);
        assert_eq!(fa, fb);
        let (mut ga, mut gb) = (vec![0xAA; a.frame_len()], vec![0x55; a.frame_len()]);
        a.render_into(&mut ga);
        a.render_into(&mut gb);
        assert_eq!(ga, gb);
        assert_eq!(ga, fa, "render_into shows the frame the last step recorded");
    }
}

#[test]
fn recolor_faults_change_the_block_colour_from_onset_only() {
    let (_, nominal) = run(config(2, None), 12);
    let (_, orange) = run(config(2, Some(FaultSpec::new(FaultMode::RecolorOrange, 6))), 12);
    let (_, green) = run(config(2, Some(FaultSpec::new(FaultMode::RecolorGreen, 6))), 12);
    for k in 0..6 {
        assert_eq!(orange[k], nominal[k]);
        assert_eq!(green[k], nominal[k]);
    }
    for k in 6..12 {
        assert!(count_colour(&nominal[k], BLOCK_BLUE) > 20);
        assert_eq!(count_colour(&nominal[k], FAULT_ORANGE), 0);
        assert!(count_colour(&orange[k], FAULT_ORANGE) > 20);
        assert_eq!(count_colour(&orange[k], BLOCK_BLUE), 0);
        assert!(count_colour(&green[k], FAULT_GREEN) > 20);
        assert_eq!(count_colour(&green[k], BLOCK_BLUE), 0);
    }
}

#[test]
fn camera_faults_leave_the_dynamics_alone() {
    // The expert never sees frames, so a camera fault changes frames and nothing else.
    let (nominal, _) = run(config(5, None), 60);
    for mode in [FaultMode::CameraBlackout, FaultMode::CameraFreeze, FaultMode::RecolorGreen] {
        let (faulty, _) = run(config(5, Some(FaultSpec::new(mode, 0))), 60);
        for (a, b) in nominal.iter().zip(&faulty) {
            assert!(b.fault_active);
            assert_eq!(StepRecord { fault_active: true, ..*a }, *b, "{mode}");
        }
    }
}

#[test]
fn camera_freeze_repeats_the_last_frame_before_onset() {
    let (_, nominal) = run(config(6, None), 40);
    let (_, frozen) = run(config(6, Some(FaultSpec::new(FaultMode::CameraFreeze, 10))), 40);
    assert_eq!(frozen[..10], nominal[..10]);
    for f in &frozen[10..] {
        assert_eq!(f, &nominal[9]);
    }
    assert!(nominal[10..].iter().any(|f| f != &nominal[9]), "the scene itself moves on");

    // Onset 0 freezes the reset frame.
    let mut ep = Episode::new(config(6, Some(FaultSpec::new(FaultMode::CameraFreeze, 0)))).unwrap();
    let mut reset = vec![0; ep.frame_len()];
    ep.render_into(&mut reset);
    let mut f = vec![0; ep.frame_len()];
    for _ in 0..5 {
        ep.step(&mut f);
        assert_eq!(f, reset);
    }
}

#[test]
fn camera_blackout_is_black_from_onset() {
    let (_, frames) = run(config(7, Some(FaultSpec::new(FaultMode::CameraBlackout, 3))), 8);
    assert!(frames[..3].iter().all(|f| f.iter().any(|&b| b != 0)));
    assert!(frames[3..].iter().all(|f| f.iter().all(|&b| b == 0)));
}

#[test]
fn proprio_drift_moves_the_report_not_the_agent() {
    let strength = 2.0;
    let (nominal, _) = run(config(8, None), 30);
    let mut ep =
        Episode::new(config(8, Some(FaultSpec::new(FaultMode::ProprioDrift, 10).with_strength(strength)))).unwrap();
    let mut f = vec![0; ep.frame_len()];
    for k in 0..30u32 {
        let r = ep.step(&mut f);
        let truth = ep.true_agent();
        let off = ((r.state[0] - truth[0]).powi(2) + (r.state[1] - truth[1]).powi(2)).sqrt();
        if k < 10 {
            assert_eq!(r, nominal[k as usize]);
        } else {
            assert!((off - strength * (k - 9) as f32).abs() < 1e-3, "step {k}: {off}");
        }
    }
}

#[test]
fn action_faults_change_execution_but_record_the_command() {
    let (nominal, _) = run(config(9, None), 60);
    for mode in [FaultMode::ActionNoise, FaultMode::ActuatorLag] {
        let (faulty, _) = run(config(9, Some(FaultSpec::new(mode, 20))), 60);
        assert_eq!(faulty[..20], nominal[..20], "{mode}");
        // The expert's command at the onset step saw the same observation, so it is the same;
        // what the actuator did with it is not.
        assert_eq!(faulty[20].action, nominal[20].action, "{mode}");
        assert_ne!(faulty[20].state, nominal[20].state, "{mode}");
    }
}

#[test]
fn no_friction_lets_the_t_slide_further_after_contact_ends() {
    let mean = |fault: Option<FaultSpec>| {
        let mut travel = Vec::new();
        for seed in 0..3 {
            let records = run_episode(&SimConfig { steps: 150, ..config(seed, fault) }).unwrap();
            travel.extend(post_contact_travel(&records, 10));
        }
        assert!(travel.len() >= 5, "{fault:?}: {} releases", travel.len());
        travel.iter().sum::<f32>() / travel.len() as f32
    };
    let nominal = mean(None);
    let half = mean(Some(FaultSpec::new(FaultMode::FrictionHalf, 0)));
    let zero = mean(Some(FaultSpec::new(FaultMode::FrictionZero, 0)));
    assert!(half > 1.3 * nominal, "nominal {nominal}, half {half}");
    assert!(zero > 3.0 * nominal, "nominal {nominal}, zero {zero}");
}

/// The paper's setting: 300 steps at 10 fps, success on at least 90 of 100 seeds.
#[test]
fn the_expert_succeeds_on_at_least_90_of_100_seeds() {
    let ok = (0..100)
        .filter(|&seed| {
            first_success(&run_episode(&SimConfig { image_size: 16, ..config(seed, None) }).unwrap()).is_some()
        })
        .count();
    assert!(ok >= 90, "{ok}/100");
}

/// The expert works in time, not steps: at 25 fps it gets the same 30 s (750 steps).
#[test]
fn the_expert_succeeds_at_25_fps_too() {
    let ok = (100..120)
        .filter(|&seed| {
            let cfg = SimConfig { image_size: 16, fps: 25.0, steps: 750, ..config(seed, None) };
            first_success(&run_episode(&cfg).unwrap()).is_some()
        })
        .count();
    assert!(ok >= 17, "{ok}/20");
}

#[test]
fn configs_round_trip_through_toml() {
    let cfg = SimConfig { seed: 11, fault: Some(FaultSpec::new(FaultMode::ActuatorLag, 40)), ..SimConfig::default() };
    let text = toml::to_string(&cfg).unwrap();
    assert_eq!(toml::from_str::<SimConfig>(&text).unwrap(), cfg);
    // Left-out fields take their defaults; a fault's strength takes its mode's default.
    let cfg: SimConfig = toml::from_str("seed = 2\n[fault]\nmode = \"friction-half\"\n").unwrap();
    assert_eq!(
        cfg,
        SimConfig { seed: 2, fault: Some(FaultSpec::new(FaultMode::FrictionHalf, 0)), ..SimConfig::default() }
    );
    assert!(toml::from_str::<SimConfig>("seeds = 2").is_err());
    assert!(toml::from_str::<SimConfig>("[fault]\nmode = \"friction-zero\"\nonset = 3\n").is_err());
}
