//! `wmwatch calibrate` from scores files: calibration episodes pooled over several files (a
//! recording of nominal runs kept for calibration, beside a data set's own calibration split),
//! and the deployment detector's training-conditional guarantee (`--confidence`).
//!
//! The scores are synthetic series of the shipped model's score names, written as `wmwatch
//! score` writes them, with that model's hash: calibrating from a scores file reads nothing else
//! of the model.

#![allow(clippy::unwrap_used)] // a test: a failed unwrap is a failed test

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::{Command, Output};

use wmwatch_conformal::thresholds::ThresholdsFile;
use wmwatch_dataset::{Label, Split};
use wmwatch_eval::{EpisodeScores, ScoreFile};
use wmwatch_rng::SplitMix64;

fn repo() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("..").canonicalize().unwrap()
}

/// One nominal episode of 20 steps: the robot moves on most steps, the scores are noise.
fn episode(rng: &mut SplitMix64, id: String, split: Split) -> EpisodeScores {
    let mut series = |f: &mut dyn FnMut(&mut SplitMix64) -> f64| (0..20).map(|_| Some(f(rng))).collect::<Vec<_>>();
    let mut scores = BTreeMap::new();
    scores.insert("agent_motion".into(), series(&mut |r| if r.next_f64() < 0.2 { 0.0 } else { r.next_f64() }));
    scores.insert("latent_motion".into(), series(&mut |r| 0.1 + 0.05 * r.next_f64()));
    scores.insert("wm_surprise".into(), series(&mut |r| 1.0 + 0.2 * r.normal()));
    scores.insert("wm_disagreement".into(), series(&mut |r| 0.05 + 0.01 * r.normal().abs()));
    EpisodeScores {
        id,
        split: Some(split),
        label: Label::Nominal,
        fault_mode: "none".into(),
        fault_onset_step: None,
        first_evidence_step: None,
        fps: 10.0,
        scores,
    }
}

fn write_scores(dir: &Path, name: &str, seed: u64, reference: usize, calibration: usize) -> PathBuf {
    let model = repo().join("models/pusht-wm");
    let mut rng = SplitMix64::new(seed);
    let mut episodes: Vec<EpisodeScores> =
        (0..reference).map(|i| episode(&mut rng, format!("nominal-{i:05}"), Split::Train)).collect();
    episodes.extend(
        (0..calibration).map(|i| episode(&mut rng, format!("nominal-{:05}", reference + i), Split::Calibration)),
    );
    let file = ScoreFile {
        model: model.display().to_string(),
        model_hash: wmwatch_pipeline::model_hash(&model).unwrap(),
        dataset: name.into(),
        episodes,
    };
    let path = dir.join(format!("{name}-scores.json"));
    file.save(&path).unwrap();
    path
}

fn calibrate(dir: &Path, args: &[&str]) -> Output {
    let model = repo().join("models/pusht-wm");
    let mut cmd = Command::new(env!("CARGO_BIN_EXE_wmwatch"));
    cmd.current_dir(dir).env_remove("RUST_LOG").args(["calibrate", "data", "--cache", "cache", "--alpha", "0.01"]);
    // Four channels, whatever the default: the figures below are theirs (alpha 0.01 / 4).
    cmd.args(["--channels", "stillness,wm_surprise:spike,wm_surprise:cusum2,wm_disagreement:cusum2"]);
    cmd.arg("--model").arg(&model).args(args);
    cmd.output().unwrap()
}

#[test]
fn calibration_episodes_pool_over_files_and_a_confidence_needs_enough_of_them() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let own = write_scores(d, "own", 1, 40, 400);
    let extra = write_scores(d, "extra", 2, 0, 1100);
    let (own, extra) = (own.to_str().unwrap(), extra.to_str().unwrap());

    // The data set's own 400: the marginal guarantee.
    let out = calibrate(d, &["--scores-file", own, "--reference-scores", own, "--out", "own.json"]);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let marginal = ThresholdsFile::load(&d.join("own.json")).unwrap();
    assert_eq!((marginal.detectors[0].n, marginal.detectors[0].confidence), (400, None));

    // At confidence 0.9, 400 are too few: the error says how many are needed.
    let out =
        calibrate(d, &["--scores-file", own, "--reference-scores", own, "--confidence", "0.9", "--out", "x.json"]);
    assert_eq!(out.status.code(), Some(1));
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("at least 1474 are needed"), "{err}");
    assert!(!d.join("x.json").exists());

    // Pooled with the calibration recording: 1,500 episodes, marginal and conditional.
    let pooled = ["--scores-file", own, "--scores-file", extra, "--reference-scores", own];
    let out = calibrate(d, &[&pooled[..], &["--out", "pooled.json"]].concat());
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let out = calibrate(d, &[&pooled[..], &["--confidence", "0.9", "--out", "conditional.json"]].concat());
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(stdout.contains("confidence 0.9 (training-conditional)"), "{stdout}");
    let pooled = ThresholdsFile::load(&d.join("pooled.json")).unwrap();
    let conditional = ThresholdsFile::load(&d.join("conditional.json")).unwrap();
    let (p, c) = (&pooled.detectors[0], &conditional.detectors[0]);
    assert_eq!((p.n, c.n, c.confidence), (1500, 1500, Some(0.9)));
    // Each channel: the marginal threshold is the 1498th of 1500 maxima, the conditional one
    // (1 - 0.1 / 4 = 0.975 per channel) the largest; the same standardisation for both.
    for (pc, cc) in p.channels.iter().zip(&c.channels) {
        assert_eq!(pc.input, cc.input);
        assert!(cc.threshold > pc.threshold, "{}: {} against {}", cc.name, cc.threshold, pc.threshold);
    }

    // One file twice would count its episodes twice: refused.
    let out = calibrate(d, &["--scores-file", own, "--scores-file", own, "--reference-scores", own]);
    assert_eq!(out.status.code(), Some(1));
    assert!(String::from_utf8_lossy(&out.stderr).contains("is given twice"));
}
