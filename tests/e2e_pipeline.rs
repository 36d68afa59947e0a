//! The whole pipeline as separate processes, on a tiny simulator data set:
//! record -> encode -> train -> score offline -> calibrate; then replay the evaluation split
//! through ingest -> tokenizer -> scorer -> alerter and check that
//! - the live scores equal the offline `wmwatch score` for every episode, step and score of a
//!   two-member ensemble with nominal statistics and of three baselines scored beside it, logpZO
//!   and SPARC on the latents, the AE reconstruction error on the frames (1e-6),
//! - alarms are raised on exactly the episodes whose trajectory statistic exceeds the
//!   calibrated threshold (what `wmwatch eval` flags with that threshold), and, for the
//!   deployment detector calibrated beside them, on exactly the episodes whose offline detector
//!   statistic goes above its thresholds: the live rule is the offline rule,
//! - a technician's client started after the alarms gets all of them from history and then
//!   the live ones of a second replay, none twice and none missing,
//! - killing the alerter with SIGKILL and restarting it loses no journalled alarm.

#![allow(clippy::unwrap_used)] // a test: a failed unwrap is a failed test

use std::collections::{BTreeMap, BTreeSet};
use std::io::{BufRead, BufReader};
use std::path::Path;
use std::process::{Command, Stdio};
use std::time::Duration;

use wmwatch_eval::{SCORES_FILE, ScoreFile};
use wmwatch_proto::FleetId;
use wmwatch_proto::keys::{self, Leaf, ServiceKind};
use wmwatch_proto::messages::{Alarm, AlarmKind, ScoreSample};
use wmwatch_runtime::zenoh_session;
use wmwatch_tests::{ChildGuard, bin, free_port, unique_fleet, wait_for, wm};

/// A `wmwatch` service process of `stage` (`args[0]` its subcommand) on `session`'s Zenoh, once
/// its readiness token is up.
async fn ready_service(session: &zenoh::Session, fleet: &FleetId, stage: ServiceKind, args: &[String]) -> ChildGuard {
    let mut cmd = Command::new(bin("wmwatch"));
    cmd.args(args);
    wmwatch_tests::ready_service(cmd, session, fleet, stage, Duration::from_secs(120)).await
}

/// The sum of a counter over all its label sets in a Prometheus text page.
fn counter_total(text: &str, name: &str) -> f64 {
    text.lines()
        .filter(|l| l.strip_prefix(name).is_some_and(|rest| rest.starts_with('{') || rest.starts_with(' ')))
        .filter_map(|l| l.rsplit(' ').next()?.parse::<f64>().ok())
        .sum()
}

fn s(p: &Path) -> String {
    p.display().to_string()
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn replay_through_scorer_and_alerter_matches_the_offline_evaluation() {
    // Removed when the test ends, passed or failed.
    let scratch = tempfile::Builder::new().prefix("wmwatch-e2e-").tempdir().unwrap();
    let dir = scratch.path().to_path_buf();
    let (data, cache, model, out) = (dir.join("data"), dir.join("cache"), dir.join("model"), dir.join("out"));
    std::fs::create_dir_all(&out).unwrap();
    // Short episodes (60 steps at 96 px) keep the test fast.
    wm(&[
        "sim",
        "record",
        "--out",
        &s(&data),
        // 11 calibration episodes: enough for the detector's three channels at alpha 0.3.
        "--nominal",
        "16",
        "--fault",
        "friction-zero:3@5",
        "--fault",
        "recolor-orange:3",
        "--steps",
        "60",
        "--seed",
        "3",
    ]);
    wm(&["dataset", "split", &s(&data), "--weights", "2:1:11:2"]);
    // The bundled encoder: the live stages below run it (not `wmwatch encode`'s default).
    wm(&["encode", &s(&data), "--out", &s(&cache), "--encoder", "bundled", "--threads", "1"]);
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
        "64",
        "--val-samples",
        "16",
        "--batch",
        "16",
        "--d-model",
        "32",
        // Two members: every score, the ensemble's included, crosses the processes.
        "--members",
        "2",
        "--nominal-windows",
        "256",
    ]);
    // Two baselines scored beside the world model, live and offline: logpZO (a small velocity
    // net, a few epochs) and SPARC (a stream with a window of its own).
    let (logpzo, sparc) = (dir.join("logpzo"), dir.join("sparc"));
    wm(&[
        "baseline",
        "train",
        &s(&data),
        "--cache",
        &s(&cache),
        "--method",
        "logpzo",
        "--set",
        "hidden=32",
        "--set",
        "epochs=2",
        "--set",
        "samples_per_epoch=128",
        "--out",
        &s(&logpzo),
    ]);
    wm(&["baseline", "train", &s(&data), "--cache", &s(&cache), "--method", "sparc", "--out", &s(&sparc)]);
    // And one in pixel space, which the scorer feeds with the frames of shared memory: a tiny
    // autoencoder's reconstruction error.
    let ae = dir.join("ae-recon");
    wm(&[
        "baseline",
        "train",
        &s(&data),
        "--cache",
        &s(&cache),
        "--method",
        "ae-recon",
        "--set",
        "epochs=1",
        "--set",
        "samples_per_epoch=64",
        "--set",
        "val_samples=16",
        "--set",
        "size=16",
        "--set",
        "channels=[4,4,4]",
        "--set",
        "latent_dim=4",
        "--out",
        &s(&ae),
    ]);
    let with_baselines = |args: &[&str]| -> Vec<String> {
        let mut v: Vec<String> = args.iter().map(|a| a.to_string()).collect();
        for b in [&logpzo, &sparc, &ae] {
            v.extend(["--baseline".into(), s(b)]);
        }
        v
    };
    let score_args = with_baselines(&[
        "score",
        &s(&data),
        "--model",
        &s(&model),
        "--cache",
        &s(&cache),
        "--out",
        &s(&out),
        "--splits",
        "evaluation",
    ]);
    wm(&score_args.iter().map(String::as_str).collect::<Vec<_>>());
    let thresholds = out.join("thresholds.json");
    let calibrate_args = with_baselines(&[
        "calibrate",
        &s(&data),
        "--model",
        &s(&model),
        "--cache",
        &s(&cache),
        "--alpha",
        "0.3",
        "--scores",
        "all",
        "--detector",
        "--channels",
        "wm_surprise:spike,wm_surprise:cusum1,stillness",
        "--out",
        &s(&thresholds),
    ]);
    wm(&calibrate_args.iter().map(String::as_str).collect::<Vec<_>>());
    let offline = ScoreFile::load(&out.join(SCORES_FILE)).unwrap();
    for name in wmwatch_model::SCORE_NAMES.into_iter().chain(["logpzo", "sparc", "ae_recon"]) {
        assert!(offline.episodes.iter().all(|e| e.scores.contains_key(name)), "offline scores lack {name}");
    }
    let th = wmwatch_conformal::thresholds::ThresholdsFile::load(&thresholds).unwrap();
    // Episodes the offline evaluation flags with the calibrated thresholds.
    let mut flagged: BTreeMap<String, BTreeSet<String>> = BTreeMap::new();
    for t in &th.thresholds {
        for e in &offline.episodes {
            if wmwatch_conformal::flagged(e.statistic(&t.score, t.filter()).unwrap(), t.threshold) {
                flagged.entry(t.score.clone()).or_default().insert(e.id.clone());
            }
        }
    }
    assert_eq!(th.detectors.len(), 1, "calibrate --detector writes the deployment detector");
    for d in &th.detectors {
        for e in &offline.episodes {
            let stat = wmwatch_eval::detector_statistic(d, e);
            if stat.iter().any(|&v| wmwatch_conformal::flagged(v, wmwatch_conformal::detector::Detector::THRESHOLD)) {
                flagged.entry(d.name.clone()).or_default().insert(e.id.clone());
            }
        }
    }

    // The live pipeline: every process connects to this test's Zenoh session.
    let fleet = unique_fleet("pipe");
    let port = free_port();
    let session = zenoh_session::loopback(Some(port), &[]).open().await.unwrap();
    let scores_sub = session.declare_subscriber(keys::fleet_key(&fleet, Leaf::Score)).await.unwrap();
    let alarms_sub = session.declare_subscriber(keys::fleet_key(&fleet, Leaf::Alarm)).await.unwrap();
    let common = |name: &str| -> Vec<String> {
        vec![
            name.into(),
            "--fleet".into(),
            fleet.to_string(),
            "--zenoh-connect".into(),
            format!("tcp/127.0.0.1:{port}"),
            "--zenoh-listen".into(),
            "tcp/127.0.0.1:0".into(),
        ]
    };
    let journal = dir.join("alarms.journal");
    let alerter_metrics = free_port();
    let alerter_args = [
        common("alerter"),
        vec![
            "--thresholds".into(),
            s(&thresholds),
            "--journal".into(),
            s(&journal),
            "--metrics-listen".into(),
            format!("127.0.0.1:{alerter_metrics}"),
        ],
    ]
    .concat();
    // The replay is real time (40 fps): the tokenizer's frame queue holds 1.6 s of it instead
    // of the default 100 ms, so a tokenizer descheduled for a while on a loaded machine loses no
    // frame (the scorer's latent queue, `fan_in_buffer`, is 64 already). The tokenizer creates
    // the frame service; the replay asks for the same.
    let shm = "[shm]\nsubscriber_buffer = 64\n";
    let tokenizer_cfg = dir.join("tokenizer.toml");
    std::fs::write(&tokenizer_cfg, shm).unwrap();
    let _tokenizer = ready_service(
        &session,
        &fleet,
        ServiceKind::Tokenizer,
        &[
            common("tokenizer"),
            vec![
                "--config".into(),
                s(&tokenizer_cfg),
                "--input-size".into(),
                "96".into(),
                "--threads".into(),
                "1".into(),
                "--metrics-listen".into(),
                format!("127.0.0.1:{}", free_port()),
            ],
        ]
        .concat(),
    )
    .await;
    let _scorer = ready_service(
        &session,
        &fleet,
        ServiceKind::Scorer,
        &[
            common("scorer"),
            vec![
                "--model".into(),
                s(&model),
                "--baseline".into(),
                s(&logpzo),
                "--baseline".into(),
                s(&sparc),
                "--baseline".into(),
                s(&ae),
                // The frame service's limits, as the tokenizer's (the scorer subscribes to it
                // for the autoencoder).
                "--config".into(),
                s(&tokenizer_cfg),
                "--encoder".into(),
                "bundled".into(),
                "--input-size".into(),
                "96".into(),
                "--metrics-listen".into(),
                format!("127.0.0.1:{}", free_port()),
            ],
        ]
        .concat(),
    )
    .await;
    let mut alerter = ready_service(&session, &fleet, ServiceKind::Alerter, &alerter_args).await;

    let replay_cfg = dir.join("replay.toml");
    std::fs::write(
        &replay_cfg,
        format!("{shm}[[streams]]\nrobot = \"replay-0\"\nfps = 40\npacing = \"paced\"\nsource = {{ kind = \"replay\", path = \"{}\", split = \"evaluation\" }}\n", s(&data)),
    )
    .unwrap();
    // The replay is paced, not real time: on a busy machine a late frame is sent late instead of
    // skipped (a real-time replay's `source_behind` drop would leave the live scores without its
    // step). Should a frame be skipped all the same, say so at once instead of waiting for a
    // score that will never come.
    let replay = || {
        let out = Command::new(bin("wmwatch"))
            .args(["ingest", "--config", &s(&replay_cfg)])
            .args(&common("")[1..])
            .args(["--metrics-listen", &format!("127.0.0.1:{}", free_port())])
            .stderr(Stdio::piped())
            .output()
            .unwrap();
        let log = String::from_utf8_lossy(&out.stderr);
        eprint!("{log}");
        assert!(out.status.success());
        let behind: Vec<&str> = log.lines().filter(|l| l.contains("fell behind its schedule")).collect();
        assert!(behind.is_empty(), "the 40 fps replay skipped frames (the machine was too busy): {behind:?}");
    };
    replay();
    let n_eval = offline.episodes.len();
    let expected_scores: usize = offline.episodes.iter().map(|e| e.scores["wm_uncertainty"].len()).sum();

    // Live scores, until every step has arrived.
    let mut live: BTreeMap<(String, u64), ScoreSample> = BTreeMap::new();
    tokio::time::timeout(Duration::from_secs(60), async {
        while live.len() < expected_scores {
            let s = scores_sub.recv_async().await.unwrap();
            let sample: ScoreSample = wmwatch_proto::decode(&s.payload().to_bytes()).unwrap();
            live.insert((sample.episode.to_string(), sample.step), sample);
        }
    })
    .await
    .unwrap_or_else(|_| panic!("only {} of {expected_scores} live scores arrived", live.len()));
    let mut max_diff = 0.0f64;
    for e in &offline.episodes {
        for (name, series) in &e.scores {
            for (step, v) in series.iter().enumerate() {
                let l = live[&(e.id.clone(), step as u64)].get(name);
                match (v, l) {
                    (Some(a), Some(b)) => max_diff = max_diff.max((a - b).abs()),
                    (None, None) => {}
                    other => panic!("{} step {step} {name}: offline/live presence differs: {other:?}", e.id),
                }
            }
        }
    }
    assert!(max_diff <= 1e-6, "live and offline scores differ by up to {max_diff}");

    // Alarms: exactly the flagged episodes, per score. Every alarm the alerter published, once
    // it has taken in every score (its metrics say how many it raised and cleared).
    let published = wait_for("the alerter to take in every score", Duration::from_secs(60), || {
        let text = wmwatch_tests::scrape(alerter_metrics)?;
        (counter_total(&text, "wmwatch_alerter_scores_received_total") >= expected_scores as f64).then(|| {
            counter_total(&text, "wmwatch_alerter_alarms_raised_total")
                + counter_total(&text, "wmwatch_alerter_alarms_cleared_total")
        })
    }) as usize;
    let mut alarms: Vec<Alarm> = vec![];
    tokio::time::timeout(Duration::from_secs(60), async {
        while alarms.len() < published {
            let s = alarms_sub.recv_async().await.unwrap();
            alarms.push(wmwatch_proto::decode(&s.payload().to_bytes()).unwrap());
        }
    })
    .await
    .unwrap_or_else(|_| panic!("{} of the {published} alarms the alerter published arrived", alarms.len()));
    let mut raised: BTreeMap<String, BTreeSet<String>> = BTreeMap::new();
    for a in alarms.iter().filter(|a| a.kind == AlarmKind::Raised) {
        raised.entry(a.score.clone()).or_default().insert(a.episode.to_string());
    }
    assert_eq!(raised, flagged, "alarmed episodes (live) vs flagged (offline)");
    let first_round = alarms.len();
    assert!(first_round > 0, "the test needs at least one alarm; {n_eval} episodes, flagged {flagged:?}");

    // SIGKILL the alerter and restart it on the same journal: nothing is lost. The restarted
    // one is ready once the killed one's token has gone and its own is up.
    let alerter_token = wmwatch_tests::ReadyWatch::new(&session, &fleet, ServiceKind::Alerter).await;
    assert!(alerter_token.wait(Duration::from_secs(30)).await, "the alerter's token is not up");
    // SAFETY: kill(2) on our own child.
    unsafe { libc::kill(alerter.0.id() as i32, libc::SIGKILL) };
    alerter.0.wait().unwrap();
    assert!(alerter_token.wait_gone(Duration::from_secs(30)).await, "the killed alerter's token stayed");
    let _alerter2 = ready_service(&session, &fleet, ServiceKind::Alerter, &alerter_args).await;

    // A technician's client started now: history first, then the live alarms of a second replay.
    let mut client = ChildGuard(
        Command::new(bin("wmwatch"))
            .args(["alarms", "--follow", "--json", "--seconds", "40"])
            .args(&common("")[1..])
            .stdout(Stdio::piped())
            .spawn()
            .unwrap(),
    );
    let stdout = client.0.stdout.take().unwrap();
    let (tx, rx) = std::sync::mpsc::channel::<String>();
    std::thread::spawn(move || {
        for l in BufReader::new(stdout).lines().map_while(Result::ok) {
            let _ = tx.send(l);
        }
    });
    let mut lines: Vec<String> = vec![];
    let take_until = |n: usize, what: &str, lines: &mut Vec<String>| {
        wait_for(what, Duration::from_secs(60), || {
            while let Ok(l) = rx.try_recv() {
                lines.push(l);
            }
            (lines.len() >= n).then_some(())
        });
    };
    take_until(first_round, "the alarm history", &mut lines);
    replay();
    take_until(2 * first_round, "the second replay's alarms", &mut lines);
    let seqs: Vec<u64> =
        lines.iter().map(|l| serde_json::from_str::<serde_json::Value>(l).unwrap()["seq"].as_u64().unwrap()).collect();
    assert_eq!(seqs, (1..=2 * first_round as u64).collect::<Vec<_>>(), "every alarm once, in order: {lines:?}");
}
