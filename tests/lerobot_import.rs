//! LeRobot data sets made here (parquet tables by pyarrow, mp4 videos by GStreamer's x264 and
//! AV1 encoders, `tests/fixtures/write_lerobot.py`) imported with the real `wmwatch dataset
//! import-lerobot`:
//! - v2.1 (one file per episode, H.264 with B-frames, a PNG camera stored in the table): every
//!   episode has the parquet rows' steps, states and actions exactly, each frame is the video's
//!   frame of that row's time, each table image is its PNG; a NaN state is a counted skip and a
//!   video shorter than its episode refuses that episode only;
//! - v3.0 (several episodes per parquet file and per mp4, AV1): the same per-episode checks
//!   across the shared files, labels from a CSV, then split, encode, train (tiny), score and
//!   eval like a simulator data set, every held-out episode scored;
//! - bad inputs give one-line errors naming the file and field.

#![allow(clippy::unwrap_used)] // a test: a failed unwrap is a failed test

use std::path::{Path, PathBuf};
use std::process::Command;

use serde_json::Value;
use wmwatch_dataset::{Dataset, EpisodeReader, Label, Split};
use wmwatch_eval::{SCORES_FILE, ScoreFile};
use wmwatch_tests::{succeeded, wmwatch};

fn root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("..")
}

fn s(p: &Path) -> String {
    p.display().to_string()
}

/// Runs the fixture writer; returns what it wrote (its --expect file).
fn write_lerobot(dir: &Path, args: &[&str]) -> Value {
    let py = root().join(".local/venv/bin/python");
    assert!(py.exists(), "{} is missing: run scripts/setup (scripts/test does)", py.display());
    let expect = dir.with_extension("expect.json");
    let out = Command::new(py)
        .arg(root().join("tests/fixtures/write_lerobot.py"))
        .arg(dir)
        .args(args)
        .arg("--expect")
        .arg(&expect)
        .output()
        .unwrap();
    assert!(out.status.success(), "write_lerobot.py failed: {}", String::from_utf8_lossy(&out.stderr));
    serde_json::from_str(&std::fs::read_to_string(expect).unwrap()).unwrap()
}

/// Runs wmwatch, which must succeed; returns stdout and stderr.
fn wm(args: &[&str]) -> (String, String) {
    succeeded(args, &wmwatch(args))
}

/// Runs wmwatch, which must fail; returns stderr.
fn wm_fails(args: &[&str]) -> String {
    let out = wmwatch(args);
    assert!(!out.status.success(), "wmwatch {args:?} should have failed:\n{}", String::from_utf8_lossy(&out.stdout));
    String::from_utf8_lossy(&out.stderr).into_owned()
}

/// Where source pixel (x, y) of the fixture's 64x48 frames lands in a `w x h` import.
fn scaled(x: usize, y: usize, (w, h): (usize, usize)) -> usize {
    let (dx, dy) = ((2 * x + 1) * w / 128, (2 * y + 1) * h / 96);
    (dy * w + dx) * 3
}

/// The frame index a `top` frame shows: its barcode of 5 black/white 8x8 blocks on rows 0..8.
fn barcode(rgb: &[u8], size: (usize, usize)) -> usize {
    (0..5).filter(|b| rgb[scaled(8 * b + 4, 4, size)] > 128).map(|b| 1 << b).sum()
}

/// Checks every imported episode of `data` against what the fixture wrote: steps, states,
/// actions exactly; the `top` camera's frames by their background; `side` (PNG in the table)
/// exactly. `skipped` names (episode, frame_index) rows the import must have dropped.
fn check_episodes(data: &Path, expect: &Value, size: (usize, usize), skipped: &[(u64, u64)], refused: &[u64]) {
    let ds = Dataset::open(data).unwrap();
    let expected: Vec<&Value> = expect["episodes"]
        .as_array()
        .unwrap()
        .iter()
        .filter(|e| !refused.contains(&e["episode_index"].as_u64().unwrap()))
        .collect();
    assert_eq!(ds.manifest.episodes.len(), expected.len());
    for e in expected {
        let index = e["episode_index"].as_u64().unwrap();
        let id = format!("episode_{index:06}");
        let entry = ds.manifest.episodes.iter().find(|x| x.id == id).unwrap_or_else(|| panic!("{id} missing"));
        let reader = EpisodeReader::open(&ds.path_of(entry)).unwrap();
        let (steps, errors) = reader.read_all();
        assert!(errors.is_empty(), "{id}: {errors:?}");
        let length = e["length"].as_u64().unwrap();
        let frames: Vec<u64> = (0..length).filter(|k| !skipped.contains(&(index, *k))).collect();
        assert_eq!(steps.len(), frames.len(), "{id}: one step per parquet row");
        assert_eq!(entry.steps, frames.len() as u64);
        let m = reader.meta();
        let cam = |name: &str| m.cameras.iter().position(|c| c.as_str() == name);
        let top = cam("top").unwrap();
        for (step, &k) in steps.iter().zip(&frames) {
            let k_us = k as usize;
            // Row k at t = k / fps, stamped to the microsecond.
            assert_eq!(step.time_ns, k * 100_000_000, "{id} frame {k}");
            let want: Vec<f32> =
                e["states"][k_us].as_array().unwrap().iter().map(|v| v.as_f64().unwrap() as f32).collect();
            assert_eq!(step.state, want, "{id} frame {k}: state equals the parquet row");
            let want: Vec<f32> =
                e["actions"][k_us].as_array().unwrap().iter().map(|v| v.as_f64().unwrap() as f32).collect();
            assert_eq!(step.action, want, "{id} frame {k}: action equals the parquet row");
            // The frame shown is row k's (its barcode), and a background pixel has its
            // colour within codec error (GStreamer's RGB <-> I420 round trip alone moves it
            // by up to 5).
            let img = &step.images[top];
            assert_eq!(barcode(img, size), k_us, "{id} frame {k}: the top frame shows frame {}", barcode(img, size));
            let at = scaled(1, 12, size);
            let (px, bg) = (&img[at..at + 3], &e["top_bg"][k_us]);
            for c in 0..3 {
                let d = (i64::from(px[c]) - bg[c].as_i64().unwrap()).abs();
                assert!(d <= 8, "{id} frame {k}: top background pixel {px:?}, written {bg}");
            }
            if let Some(side) = cam("side") {
                assert_eq!(&step.images[side][0..3], &[30, 30 + 5 * k as u8, 200], "{id} frame {k}: side PNG");
            }
        }
        let failure = e["failure"].as_bool().unwrap();
        // next.success is true on a nominal episode's last row.
        assert_eq!(entry.success, Some(!failure), "{id}");
    }
}

#[test]
fn v21_import_has_the_parquet_rows_the_video_frames_and_the_table_images() {
    let scratch = tempfile::Builder::new().prefix("wmwatch-lerobot21-").tempdir().unwrap();
    let (src, data) = (scratch.path().join("lerobot"), scratch.path().join("data"));
    // A NaN in episode 2's state at frame 5; episode 4's top video 3 frames short.
    let expect = write_lerobot(&src, &["--version", "v2.1", "--nan-state", "2:5", "--short-video", "4"]);
    let (stdout, stderr) = wm(&["dataset", "import-lerobot", &s(&src), "--out", &s(&data)]);
    assert!(stdout.contains("LeRobot v2.1 data set"), "{stdout}");
    assert!(
        stdout.contains(
            "cameras observation.images.side=side, observation.images.top=top, observation.images.wrist=wrist at 64x48"
        ),
        "{stdout}"
    );
    assert!(
        stdout.contains("episode      2 -> episode_000002: 22 rows, 21 steps, nominal; skipped 1 non_finite"),
        "{stdout}"
    );
    assert!(stdout.contains("row 5 (frame_index 5, t = 0.500 s): observation.state has NaN or infinity"), "{stdout}");
    assert!(stdout.contains("imported 7 of 8 episodes"), "{stdout}");
    assert!(
        stderr.contains("refused (video_too_short): episode 4: video \"observation.images.top\": ")
            && stderr.contains("observation.images.top/episode_000004.mp4 is shorter than the episode: its last frame is at 1.700 s, row 18 (frame_index 18) needs 1.800 s"),
        "{stderr}"
    );
    check_episodes(&data, &expect, (64, 48), &[(2, 5)], &[4]);
    let ds = Dataset::open(&data).unwrap();
    assert!(ds.manifest.episodes.iter().all(|e| e.split.is_none() && e.fps == 10.0));

    // Importing again into the same data set refuses every episode (the ids exist) and says
    // how to import a second copy.
    let stderr = wm_fails(&["dataset", "import-lerobot", &s(&src), "--out", &s(&data), "--episodes", "0"]);
    assert!(stderr.contains("already lists an episode episode_000000; import with another --id-prefix"), "{stderr}");
}

#[test]
fn v30_import_is_encoded_trained_scored_and_evaluated() {
    let scratch = tempfile::Builder::new().prefix("wmwatch-lerobot30-").tempdir().unwrap();
    let dir = scratch.path();
    let src = dir.join("lerobot");
    let (data, cache, model, scores, report) =
        (dir.join("data"), dir.join("cache"), dir.join("model"), dir.join("scores"), dir.join("report"));
    // 12 nominal and 3 failure episodes in two parquet files and two AV1 mp4s per camera.
    let expect = write_lerobot(&src, &["--version", "v3.0", "--codec", "av1", "--nominal", "12", "--failure", "3"]);
    let labels = dir.join("labels.csv");
    std::fs::write(
        &labels,
        "episode_index,label,fault_mode,fault_onset_step\n12,failure,reverse,4\n13,failure,reverse,0\n14,failure,,\n",
    )
    .unwrap();
    // At the encoder's own size (96), one camera renamed.
    let (stdout, _) = wm(&[
        "dataset",
        "import-lerobot",
        &s(&src),
        "--out",
        &s(&data),
        "--cameras",
        "observation.images.top,observation.images.wrist=wrist_cam",
        "--size",
        "96x96",
        "--labels",
        &s(&labels),
    ]);
    assert!(stdout.contains("LeRobot v3.0 data set") && stdout.contains("imported 15 of 15 episodes"), "{stdout}");
    check_episodes(&data, &expect, (96, 96), &[], &[]);
    let ds = Dataset::open(&data).unwrap();
    let by_id = |id: &str| ds.manifest.episodes.iter().find(|e| e.id == id).unwrap();
    let e12 = by_id("episode_000012");
    assert_eq!((e12.label, e12.fault_mode.as_str(), e12.fault_onset_step), (Label::Failure, "reverse", Some(4)));
    assert_eq!(by_id("episode_000014").fault_mode, "unknown");
    assert_eq!(by_id("episode_000003").label, Label::Nominal);
    let m = EpisodeReader::open(&ds.path_of(by_id("episode_000003"))).unwrap().meta().clone();
    assert_eq!(m.cameras.iter().map(|c| c.as_str()).collect::<Vec<_>>(), vec!["top", "wrist_cam"]);
    assert_eq!((m.image_width, m.image_height, m.state_dim, m.action_dim, m.fps), (96, 96, 4, 2, 10.0));

    // The rest of the pipeline, as for a simulator data set.
    wm(&["dataset", "split", &s(&data), "--weights", "4:1:4:3", "--seed", "1"]);
    wm(&["encode", &s(&data), "--out", &s(&cache), "--threads", "1"]);
    wm(&[
        "train",
        &s(&data),
        "--cache",
        &s(&cache),
        "--out",
        &s(&model),
        "--epochs",
        "2",
        "--samples-per-epoch",
        "32",
        "--val-samples",
        "8",
        "--batch",
        "8",
        "--d-model",
        "32",
        "--members",
        "1",
        "--nominal-windows",
        "64",
    ]);
    wm(&["score", &s(&data), "--model", &s(&model), "--cache", &s(&cache), "--out", &s(&scores)]);
    wm(&[
        "eval",
        &s(&data),
        "--model",
        &s(&model),
        "--cache",
        &s(&cache),
        "--alpha",
        "0.3",
        "--folds",
        "4",
        "--out",
        &s(&report),
    ]);
    let ds = Dataset::open(&data).unwrap();
    let held_out: Vec<_> = ds
        .manifest
        .episodes
        .iter()
        .filter(|e| matches!(e.split, Some(Split::Calibration | Split::Evaluation)))
        .collect();
    assert_eq!(held_out.len(), 4 + 3 + 3, "calibration, evaluation nominal, and every failure");
    for file in [scores.join(SCORES_FILE), report.join(SCORES_FILE)] {
        let sf = ScoreFile::load(&file).unwrap();
        assert_eq!(sf.episodes.len(), held_out.len(), "{}", file.display());
        for e in &held_out {
            let scored = sf.episodes.iter().find(|x| x.id == e.id).unwrap_or_else(|| panic!("{} not scored", e.id));
            assert!(!scored.scores.is_empty(), "{}", e.id);
            for (name, series) in &scored.scores {
                assert_eq!(series.len() as u64, e.steps, "{}: {name} has one value per step", e.id);
                assert!(series.iter().flatten().all(|v| v.is_finite()), "{}: {name}", e.id);
            }
        }
    }
    let r: Value = serde_json::from_str(&std::fs::read_to_string(report.join("report.json")).unwrap()).unwrap();
    assert_eq!(r["n_nominal"], 7);
    assert_eq!(r["n_failure"]["reverse"], 2);
    assert_eq!(r["n_failure"]["unknown"], 1);
    assert!(report.join("report.md").exists());
}

#[test]
fn bad_inputs_are_named_in_one_line() {
    let scratch = tempfile::Builder::new().prefix("wmwatch-lerobot-bad-").tempdir().unwrap();
    let dir = scratch.path();
    let src = dir.join("lerobot");
    write_lerobot(&src, &["--version", "v2.1", "--nominal", "2", "--failure", "0"]);
    let info_path = src.join("meta/info.json");
    let info_text = std::fs::read_to_string(&info_path).unwrap();
    let edit_info = |f: &dyn Fn(&mut Value)| {
        let mut v: Value = serde_json::from_str(&info_text).unwrap();
        f(&mut v);
        std::fs::write(&info_path, serde_json::to_string(&v).unwrap()).unwrap();
    };
    let import = |out: &str, extra: &[&str]| {
        let mut args = vec!["dataset", "import-lerobot"];
        let (src, out) = (s(&src), s(&dir.join(out)));
        args.extend([src.as_str(), "--out", out.as_str()]);
        args.extend(extra);
        args.iter().map(|a| a.to_string()).collect::<Vec<_>>()
    };
    let fails = |args: Vec<String>| wm_fails(&args.iter().map(String::as_str).collect::<Vec<_>>());
    let one_line = |err: &str| assert_eq!(err.trim().lines().count(), 1, "one line: {err}");

    // No info.json at all.
    let empty = dir.join("empty");
    std::fs::create_dir_all(&empty).unwrap();
    let err = wm_fails(&["dataset", "import-lerobot", &s(&empty), "--out", &s(&dir.join("o0"))]);
    assert!(err.contains(&format!("{}: not found", empty.join("meta/info.json").display())), "{err}");
    one_line(&err);

    // A version this build does not read.
    edit_info(&|v| v["codebase_version"] = "v1.6".into());
    let err = fails(import("o1", &[]));
    assert!(
        err.contains(&format!(
            "{}: codebase_version \"v1.6\" is not supported; this build reads v2.0, v2.1, v3.0",
            info_path.display()
        )),
        "{err}"
    );
    one_line(&err);
    edit_info(&|_| {});

    // A state key that is not a feature.
    let err = fails(import("o2", &["--state", "observation.joints"]));
    assert!(
        err.contains(&format!(
            "{}: --state \"observation.joints\" is not a feature of this data set",
            info_path.display()
        )) && err.contains("observation.state"),
        "{err}"
    );
    one_line(&err);

    // info.json's shape disagrees with the parquet column: every episode is refused, naming
    // the file and column, and with nothing imported the command fails.
    edit_info(&|v| v["features"]["observation.state"]["shape"] = serde_json::json!([5]));
    let err = fails(import("o3", &[]));
    assert!(
        err.contains("refused (shape): episode 0: ")
            && err.contains("episode_000000.parquet: column \"observation.state\", row 0: 4 values, but meta/info.json declares shape [5]")
            && err.trim().lines().last().unwrap().contains("nothing imported"),
        "{err}"
    );
    edit_info(&|_| {});

    // A missing video refuses that episode only.
    let video = src.join("videos/chunk-000/observation.images.wrist/episode_000001.mp4");
    std::fs::remove_file(&video).unwrap();
    let out = wmwatch(&import("o4", &[]).iter().map(String::as_str).collect::<Vec<_>>());
    let (stdout, stderr) = (String::from_utf8_lossy(&out.stdout), String::from_utf8_lossy(&out.stderr));
    assert!(out.status.success(), "{stdout}\n{stderr}");
    assert!(
        stderr.contains(&format!(
            "refused (missing_video): episode 1: video \"observation.images.wrist\": {} does not exist",
            video.display()
        )),
        "{stderr}"
    );
    assert!(stdout.contains("imported 1 of 2 episodes") && stdout.contains("1 refused (1 missing_video)"), "{stdout}");
    assert_eq!(Dataset::open(&dir.join("o4")).unwrap().manifest.episodes.len(), 1);
}
