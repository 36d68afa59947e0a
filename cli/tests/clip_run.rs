//! `wmwatch run` writes a clip for each alarm, and the clip holds what the pipeline had: this
//! test watches the run's frames in shared memory and its scores on Zenoh itself, then opens
//! each clip with the Rust reader and with an outside one (Python `mcap`,
//! tests/fixtures/read_clip.py) and checks every channel against what it saw: every frame
//! (the one at the alarm's step among them) is the frame ingest published for that step, the
//! score series is the scorer's, the rule's statistic at the alarm is the journal's, and the
//! times agree (log time = capture time, inside the clip's window).

#![allow(clippy::unwrap_used)] // a test: a failed unwrap is a failed test

mod support;

use std::collections::HashMap;
use std::path::{Path, PathBuf};
use std::process::Command;
use std::sync::{Arc, Mutex};
use std::time::Duration;

use support::{Running, ShmRoot, free_ports};
use wmwatch_proto::FleetId;
use wmwatch_proto::keys;
use wmwatch_proto::messages::{AlarmKind, ScoreSample};

fn repo() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).parent().unwrap().to_path_buf()
}

/// A frame as ingest published it.
#[derive(Debug, Clone)]
struct Seen {
    capture_time_ns: u64,
    image: Vec<u8>,
    state: Vec<f32>,
}

#[test]
fn each_alarm_of_a_run_has_a_clip_whose_frames_scores_and_times_are_the_pipelines() {
    let dir = tempfile::tempdir().unwrap();
    let _shm = ShmRoot::create(dir.path(), true);
    // This process's iceoryx2 finds the run's config too (the only test of this binary).
    std::env::set_current_dir(dir.path()).unwrap();
    let fleet: FleetId = format!("clip{}", std::process::id()).parse().unwrap();
    let model = repo().join("models/pusht-wm");
    let (journal, clips) = (dir.path().join("journal"), dir.path().join("clips"));
    let metrics = free_ports(5);

    // The frames of pusht-1, as ingest publishes them.
    let frames: Arc<Mutex<HashMap<(String, u64), Seen>>> = Arc::default();
    let stop = Arc::new(std::sync::atomic::AtomicBool::new(false));
    let (opened, is_open) = std::sync::mpsc::channel();
    let reader = {
        let (frames, stop, fleet) = (frames.clone(), stop.clone(), fleet.clone());
        std::thread::spawn(move || {
            let shm = wmwatch_shm::frames::ShmConfig::default();
            let mut sub = wmwatch_shm::frames::FrameSubscriber::open(&fleet, &shm, None).unwrap();
            opened.send(()).unwrap();
            while !stop.load(std::sync::atomic::Ordering::Relaxed) {
                let Ok(Some(r)) = sub.receive_timeout(Duration::from_millis(100), Duration::from_millis(2)) else {
                    continue;
                };
                let view = r.view();
                let h = view.header();
                if h.robot().unwrap().as_str() != "pusht-1" {
                    continue;
                }
                let seen = Seen {
                    capture_time_ns: h.capture_time_ns,
                    image: view.image(0).to_vec(),
                    state: view.state().collect(),
                };
                frames.lock().unwrap().insert((h.episode().unwrap().to_string(), h.step), seen);
            }
        })
    };

    is_open.recv_timeout(Duration::from_secs(30)).unwrap();

    // The scores of pusht-1, as the scorer publishes them, on this test's rendezvous.
    let (rendezvous, zenoh_file) = support::rendezvous_file(dir.path());
    let rt = tokio::runtime::Runtime::new().unwrap();
    let session =
        rt.block_on(wmwatch_runtime::zenoh_session::loopback(Some(rendezvous), &[]).open()).expect("the rendezvous");
    let scores: Arc<Mutex<HashMap<(String, u64), ScoreSample>>> = Arc::default();
    let sink = scores.clone();
    let robot: wmwatch_proto::RobotId = "pusht-1".parse().unwrap();
    let _scores_sub = rt
        .block_on(async {
            session
                .declare_subscriber(keys::robot_key(&fleet, &robot, keys::Leaf::Score))
                .callback(move |s| {
                    let s: ScoreSample = wmwatch_proto::decode(&s.payload().to_bytes()).unwrap();
                    sink.lock().unwrap().insert((s.episode.to_string(), s.step), s);
                })
                .await
        })
        .unwrap();

    let mut cmd = Command::new(env!("CARGO_BIN_EXE_wmwatch"));
    cmd.current_dir(dir.path()).env_remove("RUST_LOG");
    cmd.args(["run", "--robots", "2", "--fault", "pusht-1=recolor-orange@3", "--seconds", "24"]);
    cmd.args(["--clip-pre", "3", "--clip-post", "2"]);
    cmd.arg("--model").arg(&model).arg("--thresholds").arg(model.join("thresholds.json"));
    cmd.arg("--journal").arg(&journal).arg("--clips").arg(&clips).arg("--zenoh-config").arg(&zenoh_file);
    cmd.args(["--fleet", fleet.as_str(), "--metrics-port", &metrics.to_string()]);
    let mut run = Running::start(cmd);
    let (_, line) = run.until("alarm clips:", Duration::from_secs(240));
    let status = run.wait(Duration::from_secs(60));
    assert!(status.success(), "{}", run.seen.join("\n"));
    stop.store(true, std::sync::atomic::Ordering::Relaxed);
    reader.join().unwrap();

    // One clip per raised alarm, each named in the summary.
    let raised: Vec<_> = wmwatch_launch::summary::journal_alarms(&journal, 0)
        .unwrap()
        .into_iter()
        .filter(|a| a.kind == AlarmKind::Raised)
        .collect();
    assert!(
        raised.iter().any(|a| a.robot.as_str() == "pusht-1"),
        "no alarm of the faulty robot:\n{}",
        run.seen.join("\n")
    );
    assert!(line.starts_with(&format!("alarm clips: {0} of {0} alarms", raised.len())), "{}", run.seen.join("\n"));
    let frames = frames.lock().unwrap();
    let scores = scores.lock().unwrap();
    let mut checked = 0;
    for alarm in raised.iter().filter(|a| a.robot.as_str() == "pusht-1") {
        let path = clips.join("pusht-1").join(format!("{}.mcap", alarm.seq));
        let clip = wmwatch_clip::Clip::read(&path).unwrap();
        let m = &clip.meta;
        assert_eq!((m.alarm_seq, m.alarm_step, m.alarm_capture_ns), (alarm.seq, alarm.step, alarm.capture_time_ns));
        assert_eq!((m.rule.as_str(), m.episode.as_str()), (alarm.score.as_str(), alarm.episode.as_str()));
        let episode = alarm.episode.to_string();
        // Every frame is the one ingest published for its step; the alarm's among them.
        assert!(clip.alarm_frame().is_some(), "{m:?}");
        let (from, to) = (alarm.capture_time_ns - 3_000_000_000, alarm.capture_time_ns + 2_000_000_000);
        for f in &clip.frames {
            let seen =
                frames.get(&(episode.clone(), f.step)).unwrap_or_else(|| panic!("step {} was not published", f.step));
            assert_eq!(f.capture_time_ns, seen.capture_time_ns, "step {}", f.step);
            assert!(f.images[0] == seen.image, "step {}: the clip's frame is not the one ingest published", f.step);
            assert_eq!(f.state, seen.state, "step {}", f.step);
            assert!((from..=to).contains(&f.capture_time_ns), "step {} outside the window", f.step);
        }
        // ... and fill it: from `pre` before the alarm (or the episode's first frame) to `post`
        // after, scores as far as frames.
        let period = 150_000_000;
        let (first, last) = (clip.frames.first().unwrap(), clip.frames.last().unwrap());
        assert!(
            first.capture_time_ns <= from + period || first.step == 0,
            "the window starts late: step {}",
            first.step
        );
        assert!(last.capture_time_ns + period >= to, "the window ends early: step {}", last.step);
        let last_score = clip.scores.iter().map(|s| s.capture_time_ns).max().unwrap();
        assert!(last_score + period >= to, "the scores end before the window does");
        let steps: Vec<u64> = clip.frames.iter().map(|f| f.step).collect();
        assert!(steps.windows(2).all(|w| w[1] == w[0] + 1), "frames missing from the window: {steps:?}");
        assert!(m.complete, "the window was all there: {m:?}");

        // The outside reader: every channel decodes and agrees.
        let py = repo().join(".local/venv/bin/python");
        let out = Command::new(&py).arg(repo().join("tests/fixtures/read_clip.py")).arg(&path).output().unwrap();
        assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
        let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
        let cams = v["cameras"]["view0"].as_array().unwrap();
        assert_eq!(cams.len(), clip.frames.len());
        for (row, f) in cams.iter().zip(&clip.frames) {
            assert_eq!(row[0].as_u64(), Some(f.capture_time_ns));
            assert_eq!((row[2].as_u64(), row[3].as_u64()), (Some(128), Some(128)));
        }
        let proprio: Vec<(u64, u64)> =
            v["proprio"].as_array().unwrap().iter().map(|r| (r[0].as_u64().unwrap(), r[1].as_u64().unwrap())).collect();
        assert_eq!(proprio, clip.frames.iter().map(|f| (f.step, f.capture_time_ns)).collect::<Vec<_>>());
        // The score series: each sample the scorer sent for that step, value for value.
        let series = v["scores"].as_object().unwrap();
        assert!(!series.is_empty());
        for (name, rows) in series {
            for r in rows.as_array().unwrap() {
                let (step, t, value) = (r[0].as_u64().unwrap(), r[1].as_u64().unwrap(), r[2].as_f64().unwrap());
                let sent =
                    scores.get(&(episode.clone(), step)).unwrap_or_else(|| panic!("no score of step {step} was sent"));
                assert_eq!(t, sent.capture_time_ns, "{name} step {step}");
                assert_eq!(Some(value), sent.get(name), "{name} step {step}");
                assert!((from..=to).contains(&t));
            }
        }
        // The rule's statistic against its threshold, as the alerter judged it at the alarm.
        let rows = v["filtered"][alarm.score.as_str()].as_array().unwrap();
        let at = rows.iter().find(|r| r[0].as_u64() == Some(alarm.step)).expect("the statistic at the alarm's step");
        assert_eq!((at[1].as_f64(), at[2].as_f64()), (Some(alarm.filtered), Some(alarm.threshold)));
        let before = rows.iter().filter(|r| r[0].as_u64().unwrap() < alarm.step);
        assert!(before.clone().all(|r| r[1].as_f64() <= r[2].as_f64()), "a crossing before the alarm: {rows:?}");
        assert!(v["alarms"].as_array().unwrap().iter().any(|a| a["seq"].as_u64() == Some(alarm.seq)));
        checked += 1;
    }
    assert!(checked >= 1);
}
