//! `wmwatch baseline train` and `wmwatch eval --baseline`: a SPARC method directory trained on a
//! tiny simulator data set loads, and its score gets a row in the report like the world model's.

#![allow(clippy::unwrap_used)] // a test: a failed unwrap is a failed test

use std::path::Path;
use std::process::Command;

use wmwatch_baselines::{Baseline, Method, NonConformity};

fn wm(args: &[&str]) -> String {
    let out = Command::new(env!("CARGO_BIN_EXE_wmwatch")).args(args).output().unwrap();
    assert!(
        out.status.success(),
        "wmwatch {args:?}:\n{}\n{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    String::from_utf8_lossy(&out.stdout).into_owned()
}

fn s(p: &Path) -> String {
    p.display().to_string()
}

#[test]
fn sparc_trains_loads_and_gets_a_row_in_eval() {
    // Removed when the test ends.
    let scratch = tempfile::Builder::new().prefix("wmwatch-cli-baseline-").tempdir().unwrap();
    let dir = scratch.path();
    let (data, cache, sparc, model) = (dir.join("ds"), dir.join("cache"), dir.join("sparc"), dir.join("wm"));
    // 10 nominal episodes split 6 train / 1 val / 2 calibration / 1 evaluation, 2 failures.
    wm(&["sim", "record", "--nominal", "10", "--fault", "friction-zero:2@10", "--steps", "30", "--out", &s(&data)]);
    wm(&["encode", &s(&data), "--out", &s(&cache), "--threads", "1"]);

    let text = wm(&["baseline", "train", &s(&data), "--cache", &s(&cache), "--method", "sparc", "--out", &s(&sparc)]);
    assert!(text.contains("sparc: 6 train / 1 val episodes"), "{text}");
    let loaded = Baseline::load(&sparc).unwrap();
    assert_eq!(loaded.method(), Method::Sparc);
    assert_eq!((loaded.card().train_steps, loaded.card().val_steps), (180, 30));
    // A second training into the same directory is refused.
    let out = Command::new(env!("CARGO_BIN_EXE_wmwatch"))
        .args(["baseline", "train", &s(&data), "--cache", &s(&cache), "--method", "sparc", "--out", &s(&sparc)])
        .output()
        .unwrap();
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("already holds a method directory"));

    // The smallest world model eval accepts, then eval with and without the baseline.
    let (data, cache, model) = (s(&data), s(&cache), s(&model));
    let tiny = ["--members", "1", "--epochs", "1", "--batch", "8", "--d-model", "16", "--nominal-windows", "0"];
    wm(&[["train", &data, "--cache", &cache, "--out", &model].as_slice(), &tiny].concat());
    let eval = |out: &Path, extra: &[&str]| {
        let out_s = s(out);
        let mut args = vec!["eval", &data, "--model", &model, "--cache", &cache, "--out", &out_s];
        args.extend(["--window", "5", "--folds", "2", "--alpha", "0.5"]);
        args.extend(extra);
        wm(&args);
        std::fs::read_to_string(out.join("report.md")).unwrap()
    };
    let without = eval(&dir.join("rep-wm"), &[]);
    let with = eval(&dir.join("rep-sparc"), &["--baseline", &s(&sparc)]);
    let row = |md: &str, name: &str| md.lines().any(|l| l.starts_with(&format!("| {name} |")));
    assert!(!row(&without, "sparc") && row(&without, "random"), "{without}");
    assert!(row(&with, "sparc") && row(&with, "random") && row(&with, "wm_uncertainty"), "{with}");
    assert!(dir.join("rep-sparc").join("hist-sparc.png").is_file());
    // Its series in scores.json is the method's own, scored from the cache.
    let scores = wmwatch_eval::ScoreFile::load(&dir.join("rep-sparc").join(wmwatch_eval::SCORES_FILE)).unwrap();
    let lat = wmwatch_dataset::latent_cache::LatentCache::open(Path::new(&cache), None).unwrap();
    for e in &scores.episodes {
        let expected = loaded.score_episode(&lat.episode(&e.id).unwrap()).unwrap();
        assert_eq!(e.scores["sparc"], expected, "episode {}", e.id);
        assert!(expected.iter().any(Option::is_some), "episode {}", e.id);
    }
}
