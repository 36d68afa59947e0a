//! Episodes written by an outside tool (Python's `mcap` package, following
//! docs/episode-format.md) are indexed, read and replayed through shared memory like the
//! simulator's own, and their one bad step (a NaN state) is dropped with its reason.

#![allow(clippy::unwrap_used)] // a test: a failed unwrap is a failed test

use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::Duration;

use wmwatch_dataset::{Dataset, Label, Split};
use wmwatch_ingest::{IngestConfig, Pacing, SourceSpec, StreamConfig};
use wmwatch_runtime::metrics::new_registry;
use wmwatch_runtime::{Shutdown, zenoh_session};
use wmwatch_shm::frames::{FrameSubscriber, ShmConfig};
use wmwatch_tests::unique_fleet;

fn root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("..")
}

fn python_episodes(dir: &Path) {
    let py = root().join(".local/venv/bin/python");
    assert!(py.exists(), "{} is missing: run scripts/setup (scripts/test does)", py.display());
    let out = Command::new(py).arg(root().join("tests/fixtures/write_episode.py")).arg(dir).arg("3").output().unwrap();
    assert!(out.status.success(), "write_episode.py failed: {}", String::from_utf8_lossy(&out.stderr));
}

#[test]
fn python_written_episodes_are_indexed_read_and_replayed() {
    // Removed when the test ends, passed or failed.
    let scratch = tempfile::Builder::new().prefix("wmwatch-py-").tempdir().unwrap();
    let dir = scratch.path().to_path_buf();
    python_episodes(&dir);

    let (mut ds, errors) = Dataset::index(&dir).unwrap();
    assert!(errors.is_empty(), "{errors:?}");
    assert_eq!(ds.manifest.episodes.len(), 3);
    assert_eq!(ds.manifest.episodes[1].label, Label::Failure);
    assert_eq!(ds.manifest.episodes[1].fault_mode, "recolor-green");
    // Episode 2's NaN step does not count as a step.
    assert_eq!(ds.manifest.episodes.iter().map(|e| e.steps).collect::<Vec<_>>(), vec![20, 20, 19]);
    ds.assign_splits(wmwatch_dataset::manifest::PAPER_PROPORTIONS, 1);
    ds.save().unwrap();
    let ds = Dataset::open(&dir).unwrap();
    assert_eq!(ds.split(Split::Evaluation).filter(|e| e.label == Label::Failure).count(), 1);

    // Replay the whole folder through the ingest service into shared memory.
    let fleet = unique_fleet("py");
    let sub_fleet = fleet.clone();
    let reader = std::thread::spawn(move || {
        let mut sub = FrameSubscriber::open(&sub_fleet, &ShmConfig::default(), None).unwrap();
        let mut frames = vec![];
        let deadline = std::time::Instant::now() + Duration::from_secs(60);
        while frames.len() < 59 && std::time::Instant::now() < deadline {
            if let Some(r) = sub.receive_timeout(Duration::from_millis(50), Duration::from_micros(200)).unwrap() {
                let v = r.view();
                // The red square moves right one pixel per step: find its left edge on row 45.
                let row = &v.image(0)[45 * 96 * 3..46 * 96 * 3];
                let left = row.chunks(3).position(|p| p == [220, 30, 30]).unwrap();
                frames.push((
                    r.header().episode().unwrap().to_string(),
                    r.header().step,
                    left,
                    v.state().next().unwrap(),
                ));
            }
        }
        frames
    });
    std::thread::sleep(Duration::from_millis(200));
    let mut cfg = IngestConfig {
        streams: vec![StreamConfig {
            robot: "py-robot".parse().unwrap(),
            source: SourceSpec::Replay { path: dir.clone(), split: None, repeat: false },
            fps: Some(200.0),
            pacing: Pacing::Realtime,
            max_frames: None,
            episode_steps: 0,
            phase: 0.0,
        }],
        ..IngestConfig::default()
    };
    cfg.service.fleet = fleet;
    cfg.service.metrics_listen = None;
    cfg.service.zenoh = zenoh_session::loopback(None, &[wmwatch_tests::free_port()]);
    let rt = tokio::runtime::Builder::new_multi_thread().worker_threads(2).enable_all().build().unwrap();
    let report = rt.block_on(async {
        tokio::time::timeout(Duration::from_secs(60), wmwatch_ingest::run(cfg, new_registry(), Shutdown::new())).await
    });
    let report = report.unwrap().unwrap();
    let frames = reader.join().unwrap();
    let s = &report.streams[0];
    assert_eq!(s.ended, "source_ended");
    assert_eq!(s.published, 59);
    assert_eq!(s.dropped.get("non_finite"), Some(&1), "{s:?}");
    assert_eq!(frames.len(), 59);
    for (episode, step, left, x) in &frames {
        assert_eq!(*left as u64, 10 + step, "{episode} step {step}: the image is that step's");
        assert_eq!(*x, 10.0 + *step as f32);
    }
    assert!(!frames.iter().any(|f| f.0 == "py-ep-2" && f.1 == 5), "the NaN step is not replayed");
}
