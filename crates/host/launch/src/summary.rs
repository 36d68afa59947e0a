//! The closing summaries of `wmwatch run`: the tokenizer's latencies from its metrics, and the
//! detection summary: per robot, its fault, whether and when the alerter caught it (from the
//! onset and from the fault's first evidence), and the alarms raised where no fault was on.
//!
//! On the simulator the first evidence is known exactly: the run's streams are deterministic
//! (robot `i` plays episodes of seed `1000 i + e`, the ingest's rule), so the episode the fault
//! falls in is replayed here beside its fault-free twin ([`wmwatch_sim::first_evidence`]).

use std::collections::BTreeMap;

use wmwatch_alerter::journal::{Journal, JournalError, JournalOptions};
use wmwatch_eval::Outcome;
use wmwatch_proto::messages::{Alarm, AlarmKind};
use wmwatch_sim::{FaultMode, FaultSpec, SimConfig, TimeVariation};

use crate::fault_plan::PlannedFault;

/// Steps of a live simulator episode (the ingest default).
const SIM_EPISODE_STEPS: u64 = 300;

/// What the summary needs of the run.
#[derive(Debug, Clone, Copy)]
pub struct LiveRun<'a> {
    /// The robots' name prefix (robot `i` is `<prefix>-<i>`).
    pub prefix: &'a str,
    /// The simulator's frame side.
    pub image_size: u32,
    /// Frames per second of the streams.
    pub fps: f64,
    /// How long the run lasted.
    pub seconds: f64,
    /// Whether the streams are the built-in simulator's (so the evidence can be replayed).
    pub simulated: bool,
    /// The simulator's nominal variation in time.
    pub timing: TimeVariation,
}

/// The episode index in a simulator episode id (`<robot>-s<seed>-e<index>`).
fn episode_index(episode: &str) -> Option<u64> {
    episode.rsplit_once("-e")?.1.parse().ok()
}

/// An alarm's stream frame: its episode's start plus its step.
fn frame(a: &Alarm) -> Option<u64> {
    episode_index(a.episode.as_str()).map(|e| e * SIM_EPISODE_STEPS + a.step)
}

/// The stream frame of the first evidence of `robot`'s fault from stream frame `onset`: its
/// episode replayed beside the fault-free twin.
fn first_evidence(robot: &str, mode: &str, onset: u64, run: &LiveRun<'_>) -> Option<u64> {
    let index: u64 = robot.strip_prefix(run.prefix)?.strip_prefix('-')?.parse().ok()?;
    let mode: FaultMode = mode.parse().ok()?;
    let episode = onset / SIM_EPISODE_STEPS;
    let cfg = run.timing.apply(SimConfig {
        seed: 1000 * index + episode,
        image_size: run.image_size,
        steps: SIM_EPISODE_STEPS as u32,
        fault: Some(FaultSpec::new(mode, (onset % SIM_EPISODE_STEPS) as u32)),
        ..SimConfig::default()
    });
    let step = wmwatch_sim::first_evidence(&cfg).ok()??;
    Some(episode * SIM_EPISODE_STEPS + u64::from(step))
}

/// The summary's text.
pub fn detection(
    robots: &[String],
    faults: &BTreeMap<String, PlannedFault>,
    raised: &[Alarm],
    run: &LiveRun<'_>,
) -> String {
    let fps = run.fps;
    let mut out = String::from(
        "\ndetection (alarms raised by the alerter; time from the fault's onset, and from its first evidence, to the first alarm):\n",
    );
    out.push_str(&format!("{:<10} {:<26} {:<44} {}\n", "robot", "fault", "caught", "false alarms (no fault on)"));
    let (mut caught, mut faulty, mut false_alarms) = (0, 0, 0);
    let (mut from_onset, mut from_evidence) = (Vec::new(), Vec::new());
    for robot in robots {
        let mine: Vec<&Alarm> = raised.iter().filter(|a| a.robot.as_str() == robot).collect();
        let frames: Vec<u64> = mine.iter().filter_map(|a| frame(a)).collect();
        let fault = faults.get(robot);
        let onset = fault.map(|f| (f.at_seconds * fps).round() as u64);
        let outcome = Outcome::of(&frames, onset.unwrap_or(u64::MAX));
        let before: Vec<&&Alarm> =
            mine.iter().filter(|a| onset.is_none_or(|o| frame(a).is_some_and(|f| f < o))).collect();
        false_alarms += before.len();
        let caught_text = match (fault, onset) {
            (Some(f), Some(o)) => {
                faulty += 1;
                let evidence = if run.simulated { first_evidence(robot, &f.mode, o, run) } else { None };
                if (o as f64) / fps > run.seconds {
                    "not reached (run ended first)".to_string()
                } else if let Some(first) = outcome.first_after {
                    caught += 1;
                    let d = (first - o) as f64 / fps;
                    from_onset.push(d);
                    match evidence {
                        Some(ev) => {
                            let e = (first as f64 - ev as f64) / fps;
                            from_evidence.push(e);
                            format!("yes, {d:.1} s after onset, {e:.1} s after evidence")
                        }
                        None if run.simulated => format!("yes, {d:.1} s after onset (no evidence)"),
                        None => format!("yes, {d:.1} s after onset"),
                    }
                } else if run.simulated && evidence.is_none() {
                    "no (the fault never showed)".to_string()
                } else {
                    "no".to_string()
                }
            }
            _ => "-".to_string(),
        };
        let what = fault.map_or("none".to_string(), |f| format!("{} at {:.0} s", f.mode, f.at_seconds));
        let scores: Vec<String> = before
            .iter()
            .map(|a| format!("{} ep{} step {}", a.score, episode_index(a.episode.as_str()).unwrap_or(0), a.step))
            .collect();
        out.push_str(&format!(
            "{robot:<10} {what:<26} {caught_text:<44} {}\n",
            if scores.is_empty() { "0".to_string() } else { format!("{} ({})", scores.len(), scores.join(", ")) }
        ));
    }
    out.push_str(&format!(
        "faults caught: {caught} of {faulty}; false alarms: {false_alarms} over {} robots in {:.0} s",
        robots.len(),
        run.seconds
    ));
    let hours = robots.len() as f64 * run.seconds / 3600.0;
    if hours > 0.0 {
        out.push_str(&format!(" ({:.1} per robot-hour)", false_alarms as f64 / hours));
    }
    out.push('\n');
    if let Some(d) = wmwatch_eval::Delays::of(&from_onset) {
        out.push_str(&format!("delay from the onset: median {:.1} s, p90 {:.1} s", d.median, d.p90));
        if let Some(e) = wmwatch_eval::Delays::of(&from_evidence) {
            out.push_str(&format!("; from the first evidence: median {:.1} s, p90 {:.1} s", e.median, e.p90));
        }
        out.push('\n');
    }
    out
}

/// The alarms raised from `since_ns` on, from the alerter's journal at `dir` (read after the
/// alerter stopped: the journal is locked while it runs). The journal is what the alerter raised
/// whoever may hear it: under mutual TLS this command's own Zenoh identity (a robot host's) may
/// not receive alarms at all.
pub fn journal_alarms(dir: &std::path::Path, since_ns: u64) -> Result<Vec<Alarm>, JournalError> {
    let journal = Journal::open(&JournalOptions::new(dir))?;
    let alarms = journal.since(0, since_ns, None).read()?;
    Ok(alarms.into_iter().filter(|a| a.kind == AlarmKind::Raised).collect())
}

/// The tokenizer's closing lines from its Prometheus text: each stage's latency p50/p99, and its
/// encoder runs, views per run and frames dropped.
pub fn tokenizer(text: &str) -> String {
    use wmwatch_runtime::exposition::histogram_quantile;
    use wmwatch_runtime::metrics::sample;
    let mut parts = vec![];
    for stage in ["frame_hop", "preprocess", "batch_wait", "encode", "publish", "capture_to_latent"] {
        let labels = format!("stage=\"{stage}\"");
        let q = |p| histogram_quantile(text, "wmwatch_tokenizer_stage_seconds", &labels, p).map(|v| v * 1e3);
        if let (Some(a), Some(b)) = (q(0.5), q(0.99)) {
            parts.push(format!("{stage} {a:.2}/{b:.2}"));
        }
    }
    let dropped: f64 = ["wmwatch_tokenizer_frames_dropped_total", "wmwatch_tokenizer_in_frames_dropped_total"]
        .iter()
        .flat_map(|name| text.lines().filter(move |l| l.starts_with(name)))
        .filter_map(|l| l.rsplit(' ').next()?.parse::<f64>().ok())
        .sum();
    let runs = sample(text, "wmwatch_tokenizer_encode_seconds_count").unwrap_or(0.0);
    let views = sample(text, "wmwatch_tokenizer_batch_size_views_sum").unwrap_or(0.0);
    format!(
        "tokenizer stage latency p50/p99, ms (from its /metrics): {}\ntokenizer: {runs:.0} encoder runs, {:.1} views per run, {dropped:.0} frames dropped\n",
        parts.join(", "),
        views / runs.max(1.0)
    )
}

/// The clip of each raised alarm in the recorder's folder: its file, frames, window and
/// whether it holds the frame at the alarm's step.
pub fn clips(dir: &std::path::Path, raised: &[Alarm]) -> String {
    let mut out = String::new();
    let mut found = 0;
    for a in raised.iter().filter(|a| a.kind == AlarmKind::Raised) {
        let path = dir.join(a.robot.as_str()).join(format!("{}.mcap", a.seq));
        let line = match wmwatch_clip::Clip::read(&path) {
            // A file of the same name from another run (its journal started over).
            Ok(c) if c.meta.alarm_capture_ns != a.capture_time_ns || c.meta.robot != a.robot.as_str() => {
                format!("alarm #{} of {}: no clip ({} is another alarm's)", a.seq, a.robot, path.display())
            }
            Ok(c) => {
                found += 1;
                let rel = |t: u64| (t as f64 - a.capture_time_ns as f64) / 1e9;
                let (from, to) = match (c.frames.first(), c.frames.last()) {
                    (Some(f), Some(l)) => (rel(f.capture_time_ns), rel(l.capture_time_ns)),
                    _ => (0.0, 0.0),
                };
                format!(
                    "{}: {} frames, {from:+.1} s to {to:+.1} s around the alarm, {} score samples{}{}",
                    path.display(),
                    c.frames.len(),
                    c.scores.len(),
                    if c.alarm_frame().is_some() { ", the alarm's frame in it" } else { ", WITHOUT the alarm's frame" },
                    if c.meta.complete { "" } else { " (incomplete)" },
                )
            }
            Err(e) => format!("alarm #{} of {}: no clip ({e})", a.seq, a.robot),
        };
        out.push_str(&format!("  {line}\n"));
    }
    let raised = raised.iter().filter(|a| a.kind == AlarmKind::Raised).count();
    format!("alarm clips: {found} of {raised} alarms (wmwatch clip show FILE draws one)\n{out}")
}

#[cfg(test)]
mod tests {
    use super::*;

    fn alarm(robot: &str, episode: u64, step: u64) -> Alarm {
        Alarm {
            seq: 1,
            kind: wmwatch_proto::messages::AlarmKind::Raised,
            robot: robot.parse().unwrap(),
            episode: format!("{robot}-s0-e{episode:05}").parse().unwrap(),
            score: "wm_event".into(),
            filtered: 1.0,
            threshold: 0.0,
            alpha: 0.01,
            step,
            capture_time_ns: 0,
            time_ns: 0,
            journaled: true,
        }
    }

    #[test]
    fn delays_count_from_the_onset_and_the_replayed_evidence() {
        let run = LiveRun {
            prefix: "pusht",
            image_size: 64,
            fps: 10.0,
            seconds: 60.0,
            simulated: true,
            timing: TimeVariation::NONE,
        };
        let faults = BTreeMap::from([
            ("pusht-1".to_string(), PlannedFault { mode: "recolor-orange".into(), at_seconds: 10.0 }),
            ("pusht-2".to_string(), PlannedFault { mode: "friction-zero".into(), at_seconds: 10.0 }),
        ]);
        // A recolour shows at its onset (frame 100): an alarm at frame 101 is 0.1 s after both.
        // pusht-2's alarm comes at frame 140; its evidence is replayed from seed 2000.
        let raised = [alarm("pusht-0", 0, 50), alarm("pusht-1", 0, 101), alarm("pusht-2", 0, 140)];
        let robots: Vec<String> = (0..3).map(|i| format!("pusht-{i}")).collect();
        let text = detection(&robots, &faults, &raised, &run);
        assert!(text.contains("yes, 0.1 s after onset, 0.1 s after evidence"), "{text}");
        let ev = first_evidence("pusht-2", "friction-zero", 100, &run).unwrap();
        let want = wmwatch_sim::first_evidence(&SimConfig {
            seed: 2000,
            image_size: 64,
            fault: Some(FaultSpec::new(FaultMode::FrictionZero, 100)),
            ..SimConfig::default()
        })
        .unwrap()
        .unwrap();
        assert_eq!(ev, u64::from(want));
        let after_ev = (140.0 - ev as f64) / 10.0;
        assert!(text.contains(&format!("yes, 4.0 s after onset, {after_ev:.1} s after evidence")), "{text}");
        assert!(text.contains("false alarms: 1 over 3 robots in 60 s (20.0 per robot-hour)"), "{text}");
        assert!(text.contains("delay from the onset: median 2.0 s, p90 4.0 s"), "{text}");
    }

    #[test]
    fn the_clip_lines_name_each_alarms_clip_or_why_there_is_none() {
        let dir = tempfile::tempdir().unwrap();
        let a = Alarm { seq: 4, capture_time_ns: 2_000_000_000, step: 20, ..alarm("pusht-1", 0, 20) };
        let frames: Vec<wmwatch_clip::ClipFrame> = (0..5u64)
            .map(|i| wmwatch_clip::ClipFrame {
                step: 18 + i,
                capture_time_ns: 1_800_000_000 + i * 100_000_000,
                images: vec![vec![0; 12]],
                state: vec![],
                action: vec![],
            })
            .collect();
        let meta = wmwatch_clip::ClipMeta {
            format_version: wmwatch_clip::FORMAT_VERSION,
            fleet: "f".into(),
            robot: "pusht-1".into(),
            episode: a.episode.to_string(),
            alarm_seq: 4,
            rule: a.score.clone(),
            alarm_step: 20,
            alarm_capture_ns: 2_000_000_000,
            filtered: 1.0,
            threshold: 0.5,
            pre_s: 0.2,
            post_s: 0.2,
            cameras: vec!["view0".into()],
            width: 2,
            height: 2,
            state_dim: 0,
            action_dim: 0,
            frames: 5,
            scores: 0,
            complete: true,
            model: 0,
        };
        std::fs::create_dir_all(dir.path().join("pusht-1")).unwrap();
        let clip = wmwatch_clip::Clip { meta, frames, scores: vec![], alarms: vec![a.clone()] };
        wmwatch_clip::write(&dir.path().join("pusht-1/4.mcap"), &clip).unwrap();
        let other = Alarm { seq: 5, ..alarm("pusht-2", 0, 30) };
        let text = clips(dir.path(), &[a, other]);
        assert!(text.starts_with("alarm clips: 1 of 2 alarms"), "{text}");
        assert!(
            text.contains(
                "4.mcap: 5 frames, -0.2 s to +0.2 s around the alarm, 0 score samples, the alarm's frame in it"
            ),
            "{text}"
        );
        assert!(text.contains("alarm #5 of pusht-2: no clip ("), "{text}");
    }

    #[test]
    fn the_journal_gives_the_alarms_raised_since_the_start() {
        let dir = tempfile::tempdir().unwrap();
        {
            let mut j = Journal::open(&JournalOptions::new(dir.path())).unwrap();
            for (time_ns, kind) in [(5, AlarmKind::Raised), (15, AlarmKind::Raised), (16, AlarmKind::Cleared)] {
                j.append(Alarm { time_ns, kind, ..alarm("pusht-1", 0, time_ns) }).unwrap();
            }
        }
        let got = journal_alarms(dir.path(), 10).unwrap();
        assert_eq!(got.len(), 1, "{got:?}");
        assert_eq!((got[0].time_ns, got[0].kind), (15, AlarmKind::Raised));
    }

    #[test]
    fn the_tokenizer_lines_read_its_histograms_and_counters() {
        let text = "\
wmwatch_tokenizer_stage_seconds_bucket{stage=\"encode\",le=\"0.001\"} 0
wmwatch_tokenizer_stage_seconds_bucket{stage=\"encode\",le=\"0.002\"} 10
wmwatch_tokenizer_stage_seconds_bucket{stage=\"encode\",le=\"+Inf\"} 10
wmwatch_tokenizer_stage_seconds_count{stage=\"encode\"} 10
wmwatch_tokenizer_frames_dropped_total{reason=\"full\"} 2
wmwatch_tokenizer_in_frames_dropped_total 1
wmwatch_tokenizer_encode_seconds_count 4
wmwatch_tokenizer_batch_size_views_sum 10
";
        let lines = tokenizer(text);
        assert!(lines.contains("encode 1."), "{lines}");
        assert!(lines.contains("tokenizer: 4 encoder runs, 2.5 views per run, 3 frames dropped"), "{lines}");
        assert!(!lines.contains("preprocess"), "{lines}");
    }
}
