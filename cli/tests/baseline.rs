//! `wmwatch baseline train` and `wmwatch eval --baseline` / `--methods all`: method directories
//! trained on a tiny simulator data set load, and their scores get rows in the report like the
//! world model's, with their cost.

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

    // The autoencoder methods on the frames, small (--set), ae-zsim sharing ae-recon's network.
    let bdir = dir.join("baselines");
    let (recon, zsim) = (bdir.join("ae-recon"), bdir.join("ae-zsim"));
    let small = [
        "--set",
        "epochs=1",
        "--set",
        "samples_per_epoch=32",
        "--set",
        "val_samples=8",
        "--set",
        "size=16",
        "--set",
        "channels=[4,4,4]",
        "--set",
        "latent_dim=4",
    ];
    let ae = |method: &str, out: &Path, extra: &[&str]| {
        let out = s(out);
        let args =
            [&["baseline", "train", &data, "--cache", &cache, "--method", method, "--out", &out], &small[..], extra]
                .concat();
        wm(&args)
    };
    let text = ae("ae-recon", &recon, &[]);
    assert!(text.contains("ae-recon: 6 train / 1 val episodes"), "{text}");
    // ae-zsim takes ae-recon's settings as they are: no --set beside --autoencoder.
    let out = Command::new(env!("CARGO_BIN_EXE_wmwatch"))
        .args(["baseline", "train", &data, "--cache", &cache, "--method", "ae-zsim", "--out", &s(&zsim)])
        .args(["--set", "epochs=2", "--autoencoder", &s(&recon)])
        .output()
        .unwrap();
    assert!(!out.status.success() && String::from_utf8_lossy(&out.stderr).contains("--set with --autoencoder"));
    wm(&[
        "baseline",
        "train",
        &data,
        "--cache",
        &cache,
        "--method",
        "ae-zsim",
        "--out",
        &s(&zsim),
        "--autoencoder",
        &s(&recon),
    ]);
    let (r, z) = (Baseline::load(&recon).unwrap(), Baseline::load(&zsim).unwrap());
    assert_eq!(r.card().param_count, z.card().param_count, "one network");
    assert_eq!(r.card().input.image.map(|i| i[0]), Some(1), "one camera");
    // Bad settings name themselves.
    let refused = |extra: &[&str], needle: &str| {
        let out_dir = s(&dir.join("refused"));
        let args =
            [&["baseline", "train", &data, "--cache", &cache, "--method", "logpzo", "--out", &out_dir][..], extra]
                .concat();
        let out = Command::new(env!("CARGO_BIN_EXE_wmwatch")).args(&args).output().unwrap();
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(!out.status.success() && err.contains(needle), "{args:?}: {err}");
        assert!(!dir.join("refused").join("card.json").exists());
    };
    refused(&["--set", "widht=3"], "--set widht: logpzo has no such setting");
    refused(&["--set", "epochs=many"], "epochs");
    refused(&["--set", "epochs"], "expected KEY=VALUE");
    refused(&["--autoencoder", &s(&recon)], "--autoencoder is for ae-zsim only");

    // --methods all: the two autoencoder rows from their folders, the others trained there.
    let all = eval(&dir.join("rep-all"), &["--methods", "all", "--baseline-dir", &s(&bdir)]);
    for name in ["sparc", "pca_kmeans", "logpzo", "ae_recon", "ae_zsim", "random", "wm_uncertainty"] {
        assert!(row(&all, name), "no {name} row: {all}");
    }
    for m in ["sparc", "pca-kmeans", "logpzo"] {
        assert!(bdir.join(m).join("card.json").is_file(), "{m} was not trained into the baseline dir");
    }
    // The cost table: parameter counts from the cards, a time for every method.
    let cost = all.split("## Cost").nth(1).unwrap().split("\n## ").next().unwrap();
    let params = |name: &str| -> String {
        let line = cost.lines().find(|l| l.starts_with(&format!("| {name} |"))).unwrap();
        line.split('|').nth(2).unwrap().trim().replace(',', "")
    };
    assert_eq!(params("ae_recon"), r.card().param_count.to_string(), "{cost}");
    assert_eq!(params("sparc"), "0");
    assert!(cost.lines().filter(|l| l.starts_with("| ")).skip(1).all(|l| !l.contains("| - |")), "{cost}");
    assert!(dir.join("rep-all").join("runtime.png").is_file());
    assert!(all.contains("Random against chance for this class balance"), "{all}");
    // The autoencoder's series are its streaming scores of the episode's frames.
    let scores = wmwatch_eval::ScoreFile::load(&dir.join("rep-all").join(wmwatch_eval::SCORES_FILE)).unwrap();
    let e = &scores.episodes[0];
    let ds = wmwatch_dataset::Dataset::open(Path::new(&data)).unwrap();
    let reader = wmwatch_dataset::EpisodeReader::open(&ds.episode_path(&e.id)).unwrap();
    let (steps, _) = reader.read_all();
    let mut state = r.new_state();
    for (t, step) in steps.iter().enumerate() {
        let input = wmwatch_baselines::StepInput { latents: &[], state: &[], images: &step.images };
        assert_eq!(e.scores["ae_recon"][t], r.step(&mut state, &input).unwrap(), "step {t}");
    }
}
