//! The world models that ship in `models/pusht-wm-fast` (what `wmwatch run` and the README's
//! main command detect with: a step-local first block, on the int8 MobileNetV2's latents) and
//! `models/pusht-wm` (the default before it, on the float encoder's), each:
//! - its files agree with each other: every member loads with the parameter counts its card
//!   states, the thresholds belong to these exact weights (model hash), and the encoder the
//!   members were trained on is a file of `models/` with the content hash the cards record;
//!   `thresholds.json` is the deployment detector at alpha 0.01 on at least 99 calibration
//!   episodes, `thresholds-paper.json` the paper's rule on the phase-normalised WM uncertainty;
//! - it detects: on fresh simulator episodes (a seed the model never saw), every episode of the
//!   subtlest paper fault, friction-half, has a trajectory statistic of the paper's rule's score
//!   above every nominal episode's and above its threshold; the deployment detector raises an
//!   alarm on every recolored T within two frames of the onset and none on the nominal episodes.

#![allow(clippy::unwrap_used)] // a test: a failed unwrap is a failed test

use std::path::{Path, PathBuf};
use std::process::Command;

use wmwatch_conformal::thresholds::ThresholdsFile;
use wmwatch_eval::{SCORES_FILE, ScoreFile};
use wmwatch_model::Ensemble;
use wmwatch_tests::{bin, succeeded};

fn root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).parent().unwrap().to_path_buf()
}

/// The default detector: `wmwatch run`'s and `wmwatch load`'s (`wmwatch_launch::run::DEFAULT_MODEL`;
/// `cli/tests/load.rs` checks that `wmwatch load` runs it).
fn shipped() -> PathBuf {
    root().join("models/pusht-wm-fast")
}

/// The default before it, on the float encoder's latents (the README's detection tables before
/// issue 25's int8 encoder were made with it).
fn float_default() -> PathBuf {
    root().join("models/pusht-wm")
}

fn wm(args: &[&str]) -> String {
    let out = Command::new(bin("wmwatch")).current_dir(root()).args(args).output().expect("run wmwatch");
    succeeded(args, &out).0
}

#[test]
fn shipped_model_files_agree() {
    files_agree(&shipped(), 1, "mobilenetv2-s8-128-int8.onnx");
    files_agree(&float_default(), 0, "mobilenetv2-s8-128.onnx");
}

fn files_agree(dir: &Path, step_local_blocks: usize, encoder_file: &str) {
    let (model, cards) = Ensemble::load(dir).unwrap();
    assert_eq!(model.members(), 5, "the default detector has 5 members");
    assert!(dir.join(wmwatch_model::nominal::NOMINAL_FILE).is_file(), "nominal statistics ship with the model");
    for card in &cards {
        assert_eq!(card.param_count, card.config.param_count());
        assert_eq!(card.fixed_param_count, card.config.fixed_param_count());
        assert!(card.config.prior_scale > 0.0, "members carry a randomized prior");
        assert_eq!(card.config.step_local_blocks, step_local_blocks, "{}", dir.display());
        assert_eq!(card.encoder.name, encoder_file, "{}", dir.display());
        let encoder = root().join("models").join(&card.encoder.name);
        let bytes = std::fs::read(&encoder).unwrap_or_else(|e| panic!("{}: {e}", encoder.display()));
        assert_eq!(format!("{:016x}", wmwatch_dataset::latent_cache::fnv1a(&bytes)), card.encoder.hash);
        assert_eq!(card.encoder.latent[0] as usize, card.config.channels);
    }
    let hash = Some(wmwatch_model::ensemble::model_hash(dir).unwrap());
    let deployment = ThresholdsFile::load(&dir.join("thresholds.json")).unwrap();
    assert_eq!(deployment.model_hash(), hash);
    assert!(deployment.thresholds.is_empty(), "the deployment thresholds hold the detector only");
    let [d] = deployment.detectors.as_slice() else { panic!("one detector, not {}", deployment.detectors.len()) };
    assert_eq!((d.name.as_str(), d.alpha), (wmwatch_conformal::detector::EVENT_DETECTOR, 0.01));
    assert!(d.n >= 99, "alpha 0.01 on {} calibration episodes", d.n);
    assert!(d.context.waiting, "a robot waiting to start has a motion bin of its own");
    let thresholds = ThresholdsFile::load(&dir.join("thresholds-paper.json")).unwrap();
    assert_eq!(thresholds.model_hash(), hash);
    let names: Vec<&str> = thresholds.thresholds.iter().map(|t| t.score.as_str()).collect();
    assert_eq!(names, ["wm_uncertainty_phase"], "the paper's rule on the default score");
    let stats = wmwatch_model::NominalStats::load(&dir.join(wmwatch_model::nominal::NOMINAL_FILE)).unwrap();
    assert!(stats.step_profile.is_some_and(|p| p.mean().len() == 300), "a step profile of 300-step episodes");
    for n in names {
        assert!(wmwatch_model::SCORE_NAMES.contains(&n), "{n}");
    }
}

#[test]
fn time_varied_model_files_agree() {
    // models/pusht-wm-tv: trained on nominal episodes with start delays of 0-5 s and paces of
    // 0.8-1.2, its detector calibrated on such episodes.
    let dir = root().join("models/pusht-wm-tv");
    let (model, cards) = Ensemble::load(&dir).unwrap();
    assert_eq!(model.members(), 3);
    for card in &cards {
        assert_eq!(card.param_count, card.config.param_count());
        assert!(card.dataset.starts_with("out/pusht-tv "), "{}", card.dataset);
    }
    let t = ThresholdsFile::load(&dir.join("thresholds.json")).unwrap();
    assert_eq!(t.model_hash(), Some(wmwatch_model::ensemble::model_hash(&dir).unwrap()));
    let [d] = t.detectors.as_slice() else { panic!("one detector") };
    assert_eq!((d.alpha, d.n >= 99, t.thresholds.is_empty(), d.context.waiting), (0.01, true, true, true));
}

#[test]
fn shipped_model_ranks_friction_half_above_nominal_and_its_detector_sees_a_recolor_at_once() {
    detects(&shipped(), "mobilenet-int8");
}

#[test]
fn float_default_ranks_friction_half_above_nominal_and_its_detector_sees_a_recolor_at_once() {
    detects(&float_default(), "mobilenet");
}

fn detects(model: &Path, encoder: &str) {
    // Removed when the test ends.
    let scratch_dir = tempfile::Builder::new().prefix("wmwatch-shipped-").tempdir().unwrap();
    let dir = scratch_dir.path().to_path_buf();
    let s = |p: &Path| p.display().to_string();
    let (data, cache, out) = (dir.join("data"), dir.join("cache"), dir.join("scores"));
    // Seed 300000: episode seeds (300000.., and 300000 + 10^6 (m + 1) + j for faults) that none
    // of the data sets the model was trained, chosen or calibrated on used (their base seeds
    // were 1, 100000 and 200000, with at most 240 episodes of a kind).
    wm(&[
        "sim",
        "record",
        "--out",
        &s(&data),
        "--seed",
        "300000",
        "--size",
        "128",
        "--nominal",
        "3",
        "--fault",
        "friction-half:3@30",
        "--fault",
        "recolor-orange:3@30",
    ]);
    wm(&["encode", &s(&data), "--out", &s(&cache), "--encoder", encoder, "--threads", "1"]);
    wm(&[
        "score",
        &s(&data),
        "--model",
        &s(model),
        "--cache",
        &s(&cache),
        "--out",
        &s(&out),
        "--splits",
        "train,val,calibration,evaluation",
    ]);
    let scores = ScoreFile::load(&out.join(SCORES_FILE)).unwrap();
    let thresholds = ThresholdsFile::load(&model.join("thresholds-paper.json")).unwrap();
    let rule = &thresholds.thresholds[0];
    let (mut nominal, mut fault) = (vec![], vec![]);
    for e in scores.episodes.iter().filter(|e| e.fault_mode != "recolor-orange") {
        let stat = e.statistic(&rule.score, rule.filter()).unwrap();
        if e.fault_mode == "friction-half" { fault.push(stat) } else { nominal.push(stat) }
    }
    // The deployment detector: its first alarm on each episode.
    let deployment = ThresholdsFile::load(&model.join("thresholds.json")).unwrap();
    let d = &deployment.detectors[0];
    let first_alarm = |e: &wmwatch_eval::EpisodeScores| {
        wmwatch_eval::detector_statistic(d, e)
            .iter()
            .position(|&v| v > wmwatch_conformal::detector::Detector::THRESHOLD)
    };
    for e in &scores.episodes {
        match e.fault_mode.as_str() {
            "recolor-orange" => {
                let onset = e.fault_onset_step.unwrap() as usize;
                let at = first_alarm(e);
                assert!(at.is_some_and(|t| (onset..=onset + 2).contains(&t)), "{}: onset {onset}, alarm {at:?}", e.id);
            }
            "none" => assert_eq!(first_alarm(e), None, "{}: a false alarm", e.id),
            _ => {}
        }
    }
    assert_eq!((nominal.len(), fault.len()), (3, 3));
    let top_nominal = nominal.iter().copied().fold(f64::NEG_INFINITY, f64::max);
    for f in &fault {
        assert!(
            *f > top_nominal && *f > rule.threshold,
            "fault {fault:?} nominal {nominal:?} threshold {}",
            rule.threshold
        );
    }
    let _ = std::fs::remove_dir_all(&dir);
}
