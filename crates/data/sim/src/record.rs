//! Recording simulator episodes into a data set (`wmwatch sim record`): MCAP episodes with
//! their metadata (success and each fault's first evidence, learnt from a first run beside the
//! fault-free [`Twin`]) and a manifest with the paper's splits. The one part of this crate that
//! writes files and runs threads (one worker per core, whole episodes each).

use std::collections::HashMap;
use std::path::{Path, PathBuf};
use std::str::FromStr;
use std::sync::Mutex;
use std::sync::atomic::{AtomicUsize, Ordering};

use wmwatch_dataset::manifest::{EPISODES_DIR, MANIFEST_FILE, PAPER_PROPORTIONS, entry};
use wmwatch_dataset::writer::WriteError;
use wmwatch_dataset::{Dataset, DatasetError, EpisodeMeta, EpisodeWriter, ImageEncoding, Label};
use wmwatch_proto::IdError;

use crate::{Episode, FaultMode, FaultSpec, ParseFaultModeError, SUCCESS_COVERAGE, SimConfig, SimConfigError};
use crate::{TimeVariation, Twin};

/// `COUNT` episodes of one fault mode from step `onset`: `MODE:COUNT[@ONSET]`, e.g.
/// `friction-zero:64@100` (the onset defaults to 0).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FaultBatch {
    /// The fault.
    pub mode: FaultMode,
    /// Episodes.
    pub count: usize,
    /// The fault's first step.
    pub onset: u32,
}

/// Why a `MODE:COUNT[@ONSET]` does not parse.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum ParseFaultBatchError {
    /// No `:`.
    #[error("expected MODE:COUNT[@ONSET]")]
    Form,
    /// The mode is unknown.
    #[error(transparent)]
    Mode(#[from] ParseFaultModeError),
    /// The count is not a number.
    #[error("count {count:?} is not a number")]
    Count {
        /// The text given.
        count: String,
    },
    /// The onset is not a step number.
    #[error("onset {onset:?} is not a step number")]
    Onset {
        /// The text given.
        onset: String,
    },
}

impl FromStr for FaultBatch {
    type Err = ParseFaultBatchError;

    fn from_str(s: &str) -> Result<Self, Self::Err> {
        let (mode, rest) = s.split_once(':').ok_or(ParseFaultBatchError::Form)?;
        let mode: FaultMode = mode.parse()?;
        let (count, onset) = rest.split_once('@').unwrap_or((rest, "0"));
        let count = count.parse().map_err(|_| ParseFaultBatchError::Count { count: count.into() })?;
        let onset = onset.parse().map_err(|_| ParseFaultBatchError::Onset { onset: onset.into() })?;
        Ok(Self { mode, count, onset })
    }
}

/// What to record.
#[derive(Debug, Clone)]
pub struct RecordPlan {
    /// Nominal episodes.
    pub nominal: usize,
    /// Failure episodes, by mode.
    pub faults: Vec<FaultBatch>,
    /// Base seed: nominal episode `i` uses `seed + i`, episode `j` of fault mode `m` (its index
    /// in [`FaultMode::ALL`]) `seed + 1000000 (m + 1) + j`.
    pub seed: u64,
    /// Every episode's settings but its seed and fault (image size, fps, steps, ...).
    pub base: SimConfig,
    /// Nominal variation in time, drawn per episode from its seed.
    pub timing: TimeVariation,
}

/// One episode to record.
#[derive(Debug, Clone)]
pub struct Job {
    /// Its id: `nominal-00003`, `friction-zero-00012`.
    pub id: String,
    /// Its simulator settings.
    pub cfg: SimConfig,
}

/// Why episodes cannot be recorded.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum RecordError {
    /// The plan holds no episode.
    #[error("nothing to record")]
    Nothing,
    /// An episode's settings are invalid.
    #[error("episode {id}")]
    Config {
        /// The episode.
        id: String,
        /// Why.
        source: SimConfigError,
    },
    /// An episode's id is not a valid id.
    #[error("episode {id}")]
    Id {
        /// The episode.
        id: String,
        /// Why.
        source: IdError,
    },
    /// The folder already holds a data set.
    #[error("{} already holds a data set; choose another folder", dir.display())]
    Exists {
        /// The folder.
        dir: PathBuf,
    },
    /// The episodes folder cannot be made.
    #[error("{}", dir.display())]
    Io {
        /// The folder.
        dir: PathBuf,
        /// Why.
        source: std::io::Error,
    },
    /// An episode file cannot be written.
    #[error("episode {id}")]
    Write {
        /// The episode.
        id: String,
        /// Why.
        source: WriteError,
    },
    /// The manifest cannot be written.
    #[error(transparent)]
    Dataset(#[from] DatasetError),
}

/// Every episode of `plan`, nominal first, each fault mode's numbered on from where the same
/// mode's previous batch left off (so that ids and seeds stay distinct); every config checked.
pub fn jobs(plan: &RecordPlan) -> Result<Vec<Job>, RecordError> {
    let cfg = |seed: u64, fault| plan.timing.apply(SimConfig { seed, fault, ..plan.base.clone() });
    let mut jobs: Vec<Job> = (0..plan.nominal)
        .map(|i| Job { id: format!("nominal-{i:05}"), cfg: cfg(plan.seed + i as u64, None) })
        .collect();
    let mut next: HashMap<FaultMode, usize> = HashMap::new();
    for f in &plan.faults {
        let m = FaultMode::ALL.iter().position(|x| *x == f.mode).expect("ALL lists every mode") as u64;
        let first = next.get(&f.mode).copied().unwrap_or(0);
        next.insert(f.mode, first + f.count);
        for j in first..first + f.count {
            let seed = plan.seed + 1_000_000 * (m + 1) + j as u64;
            jobs.push(Job {
                id: format!("{}-{j:05}", f.mode.name()),
                cfg: cfg(seed, Some(FaultSpec::new(f.mode, f.onset))),
            });
        }
    }
    if jobs.is_empty() {
        return Err(RecordError::Nothing);
    }
    for j in &jobs {
        Episode::new(j.cfg.clone()).map_err(|source| RecordError::Config { id: j.id.clone(), source })?;
    }
    Ok(jobs)
}

/// What recording one episode gave.
#[derive(Debug, Clone)]
pub struct Recorded {
    /// Its metadata, as written.
    pub meta: EpisodeMeta,
    /// Its fault mode's name, `none` for a nominal episode.
    pub fault: String,
    /// The first step at which the block covered the goal (above [`SUCCESS_COVERAGE`]).
    pub first_success: Option<u32>,
    /// Bytes of its file.
    pub bytes: u64,
}

impl Recorded {
    /// Steps from the onset to the first evidence, where both exist.
    pub fn evidence_lag(&self) -> Option<u64> {
        Some(self.meta.first_evidence_step? - self.meta.fault_onset_step?)
    }
}

/// Records one episode into `ds`'s episodes folder.
pub fn record_episode(ds: &Dataset, job: &Job, encoding: ImageEncoding) -> Result<Recorded, RecordError> {
    let cfg = &job.cfg;
    let config = |source| RecordError::Config { id: job.id.clone(), source };
    let write = |source| RecordError::Write { id: job.id.clone(), source };
    let fault = cfg.fault.map(|f| f.mode.name().to_string()).unwrap_or_else(|| "none".into());
    let mut meta = EpisodeMeta {
        episode_id: job.id.parse().map_err(|source| RecordError::Id { id: job.id.clone(), source })?,
        label: if cfg.fault.is_some() { Label::Failure } else { Label::Nominal },
        fault_mode: fault.clone(),
        fault_onset_step: cfg.fault.map(|f| u64::from(f.onset_step)),
        fault_strength: cfg.fault.map(|f| f64::from(f.strength)),
        first_evidence_step: None,
        start_delay_steps: (cfg.start_delay_steps > 0).then_some(u64::from(cfg.start_delay_steps)),
        pace: (cfg.pace != 1.0).then_some(f64::from(cfg.pace)),
        seed: Some(cfg.seed),
        fps: cfg.fps,
        cameras: vec!["top".parse().expect("a valid camera id")],
        image_width: cfg.image_size,
        image_height: cfg.image_size,
        state_dim: 2,
        action_dim: 2,
        success: None,
        robot: None,
        source: Some(format!("wmwatch-sim {}", env!("CARGO_PKG_VERSION"))),
    };
    // Success and the fault's first evidence are only known at the end, but the metadata goes
    // first: run the episode once beside its fault-free twin to learn them (physics is cheap
    // next to encoding), then record it for real.
    let mut probe = Episode::new(cfg.clone()).map_err(config)?;
    let mut twin = cfg.fault.is_some().then(|| Twin::new(cfg)).transpose().map_err(config)?;
    let mut scratch = vec![0u8; probe.frame_len()];
    let mut first_success = None;
    while !probe.is_done() {
        let r = probe.step(&mut scratch);
        if first_success.is_none() && r.coverage > SUCCESS_COVERAGE {
            first_success = Some(r.step);
        }
        if let Some(t) = &mut twin {
            t.observe(&probe, &r);
        }
    }
    meta.success = Some(first_success.is_some());
    meta.first_evidence_step = twin.and_then(|t| t.first_evidence()).map(u64::from);

    let mut w = EpisodeWriter::create(&ds.episode_path(&job.id), &meta, encoding).map_err(write)?;
    let mut ep = Episode::new(cfg.clone()).map_err(config)?;
    let mut obs = vec![0u8; ep.frame_len()];
    ep.render_into(&mut obs);
    let mut next = vec![0u8; ep.frame_len()];
    let dt_ns = (1e9 / cfg.fps).round() as u64;
    while !ep.is_done() {
        // Step k: the observation and state before the step, the action commanded at them.
        let k = u64::from(ep.steps_taken());
        let state = ep.state();
        let r = ep.step(&mut next);
        w.write_step(k * dt_ns, &[&obs], &state, &r.action).map_err(write)?;
        std::mem::swap(&mut obs, &mut next);
    }
    let path = w.finish().map_err(write)?;
    let bytes = std::fs::metadata(&path).map(|m| m.len()).unwrap_or(0);
    Ok(Recorded { meta, fault, first_success, bytes })
}

/// Records `jobs` into a new data set in `out` on `threads` workers, splits it (the paper's
/// proportions, shuffled by `split_seed`) and writes its manifest. `done` is called after each
/// episode, from its worker. Returns the data set and what each job gave, in job order.
pub fn record(
    out: &Path,
    jobs: &[Job],
    encoding: ImageEncoding,
    threads: usize,
    split_seed: u64,
    done: &(dyn Fn() + Sync),
) -> Result<(Dataset, Vec<Recorded>), RecordError> {
    if out.join(MANIFEST_FILE).exists() {
        return Err(RecordError::Exists { dir: out.to_path_buf() });
    }
    let episodes = out.join(EPISODES_DIR);
    std::fs::create_dir_all(&episodes).map_err(|source| RecordError::Io { dir: episodes, source })?;
    let mut ds = Dataset::new(out);
    let next = AtomicUsize::new(0);
    let results = Mutex::new(Vec::new());
    std::thread::scope(|s| {
        for _ in 0..threads.max(1) {
            s.spawn(|| {
                loop {
                    let i = next.fetch_add(1, Ordering::Relaxed);
                    let Some(job) = jobs.get(i) else { break };
                    let r = record_episode(&ds, job, encoding);
                    done();
                    results.lock().unwrap_or_else(|p| p.into_inner()).push((i, r));
                }
            });
        }
    });
    let mut results = results.into_inner().unwrap_or_else(|p| p.into_inner());
    results.sort_by_key(|(i, _)| *i);
    let recorded = results.into_iter().map(|(_, r)| r).collect::<Result<Vec<_>, _>>()?;
    for (job, r) in jobs.iter().zip(&recorded) {
        let file = format!("{EPISODES_DIR}/{}.mcap", job.id);
        ds.manifest.episodes.push(entry(&r.meta, file, u64::from(job.cfg.steps)));
    }
    ds.assign_splits(PAPER_PROPORTIONS, split_seed);
    ds.save()?;
    Ok((ds, recorded))
}

/// The recording's summary per mode (in the order the modes were recorded): episodes, success
/// rate, mean steps to success, episodes with evidence and the median onset-to-evidence lag.
pub fn mode_table(recorded: &[Recorded]) -> String {
    let mut s = format!(
        "{:<16} {:>8} {:>9} {:>22} {:>14} {:>22}\n",
        "mode", "episodes", "success", "steps to success (mean)", "with evidence", "onset->evidence median"
    );
    let mut modes: Vec<String> = recorded.iter().map(|r| r.fault.clone()).collect();
    modes.dedup();
    for m in modes {
        let rs: Vec<&Recorded> = recorded.iter().filter(|r| r.fault == m).collect();
        let ok: Vec<u32> = rs.iter().filter_map(|r| r.first_success).collect();
        let mean = if ok.is_empty() {
            "-".into()
        } else {
            format!("{:.1}", ok.iter().map(|&s| f64::from(s) + 1.0).sum::<f64>() / ok.len() as f64)
        };
        let name = if m == "none" { "nominal" } else { &m };
        let mut lags: Vec<u64> = rs.iter().filter_map(|r| r.evidence_lag()).collect();
        lags.sort_unstable();
        let (with, lag) = if m == "none" {
            ("-".to_string(), "-".to_string())
        } else if lags.is_empty() {
            ("0".to_string(), "-".to_string())
        } else {
            (lags.len().to_string(), format!("{} steps", lags[lags.len() / 2]))
        };
        s.push_str(&format!(
            "{name:<16} {:>8} {:>8.1}% {mean:>22} {with:>14} {lag:>22}\n",
            rs.len(),
            100.0 * ok.len() as f64 / rs.len() as f64
        ));
    }
    s
}

#[cfg(test)]
mod tests {
    use wmwatch_dataset::{EpisodeReader, Split};

    use super::*;

    #[test]
    fn fault_batches_parse_or_say_why() {
        let b: FaultBatch = "friction-zero:64@100".parse().unwrap();
        assert_eq!((b.mode.name(), b.count, b.onset), ("friction-zero", 64, 100));
        assert_eq!("recolor-green:3".parse::<FaultBatch>().unwrap().onset, 0);
        assert!("nope:3".parse::<FaultBatch>().unwrap_err().to_string().contains("nope"));
        assert!("friction-zero".parse::<FaultBatch>().unwrap_err().to_string().contains("MODE:COUNT"));
        assert!(matches!("friction-zero:x".parse::<FaultBatch>(), Err(ParseFaultBatchError::Count { .. })));
        assert!(matches!("friction-zero:1@y".parse::<FaultBatch>(), Err(ParseFaultBatchError::Onset { .. })));
    }

    fn plan(nominal: usize, faults: &[&str]) -> RecordPlan {
        RecordPlan {
            nominal,
            faults: faults.iter().map(|f| f.parse().unwrap()).collect(),
            seed: 10,
            base: SimConfig { image_size: 32, steps: 12, ..SimConfig::default() },
            timing: TimeVariation::NONE,
        }
    }

    #[test]
    fn jobs_number_each_mode_on_across_batches_with_distinct_seeds() {
        let jobs = jobs(&plan(2, &["friction-zero:2@5", "friction-zero:1@8"])).unwrap();
        let got: Vec<(&str, u64, Option<u32>)> =
            jobs.iter().map(|j| (j.id.as_str(), j.cfg.seed, j.cfg.fault.map(|f| f.onset_step))).collect();
        let m = FaultMode::ALL.iter().position(|m| *m == FaultMode::FrictionZero).unwrap() as u64;
        let s = 10 + 1_000_000 * (m + 1);
        assert_eq!(
            got,
            [
                ("nominal-00000", 10, None),
                ("nominal-00001", 11, None),
                ("friction-zero-00000", s, Some(5)),
                ("friction-zero-00001", s + 1, Some(5)),
                ("friction-zero-00002", s + 2, Some(8)),
            ]
        );
        assert!(matches!(super::jobs(&plan(0, &[])), Err(RecordError::Nothing)));
    }

    #[test]
    fn records_episodes_with_their_metadata_splits_and_a_summary() {
        let dir = tempfile::tempdir().unwrap();
        let out = dir.path().join("ds");
        let jobs = jobs(&plan(3, &["camera-freeze:2@4"])).unwrap();
        let calls = AtomicUsize::new(0);
        let (ds, recorded) = record(&out, &jobs, ImageEncoding::Raw, 2, 0, &|| {
            calls.fetch_add(1, Ordering::Relaxed);
        })
        .unwrap();
        assert_eq!(calls.load(Ordering::Relaxed), 5);
        assert_eq!(recorded.iter().map(|r| r.meta.episode_id.as_str()).collect::<Vec<_>>(), {
            jobs.iter().map(|j| j.id.as_str()).collect::<Vec<_>>()
        });
        // Failures go to evaluation; every nominal has a split.
        for e in &ds.manifest.episodes {
            assert!(e.split.is_some(), "{}", e.id);
            if e.label == Label::Failure {
                assert_eq!((e.split, e.fault_onset_step), (Some(Split::Evaluation), Some(4)));
            }
        }
        let reread = Dataset::open(&out).unwrap();
        assert_eq!(reread.manifest.episodes.len(), 5);
        let r = EpisodeReader::open(&reread.episode_path("camera-freeze-00001")).unwrap();
        assert_eq!((r.meta().fault_mode.as_str(), r.meta().image_width), ("camera-freeze", 32));
        let (steps, errors) = r.read_all();
        assert!(errors.is_empty());
        assert_eq!(steps.len(), 12);
        assert_eq!(recorded[4].meta, *r.meta());
        // Success is known for every episode; evidence, where found, is at or after the onset.
        assert!(recorded.iter().all(|r| r.meta.success.is_some()));
        assert!(recorded[4].meta.first_evidence_step.is_none_or(|e| e >= 4), "{:?}", recorded[4].meta);
        let e = record(&out, &jobs, ImageEncoding::Raw, 1, 0, &|| {}).unwrap_err();
        assert!(e.to_string().contains("already holds a data set"), "{e}");

        let table = mode_table(&recorded);
        let lines: Vec<&str> = table.lines().collect();
        assert_eq!(lines.len(), 3, "{table}");
        assert!(lines[1].starts_with("nominal ") && lines[1].contains(" 3 "), "{table}");
        assert!(lines[2].starts_with("camera-freeze ") && lines[2].contains(" 2 "), "{table}");
    }

    #[test]
    fn the_table_by_hand() {
        let meta = |mode: &str, onset: Option<u64>, evidence: Option<u64>| EpisodeMeta {
            episode_id: "e".parse().unwrap(),
            label: if onset.is_some() { Label::Failure } else { Label::Nominal },
            fault_mode: mode.into(),
            fault_onset_step: onset,
            fault_strength: None,
            first_evidence_step: evidence,
            start_delay_steps: None,
            pace: None,
            seed: None,
            fps: 10.0,
            cameras: vec![],
            image_width: 8,
            image_height: 8,
            state_dim: 2,
            action_dim: 2,
            success: None,
            robot: None,
            source: None,
        };
        let rec = |fault: &str, first_success, onset, evidence| Recorded {
            meta: meta(fault, onset, evidence),
            fault: fault.into(),
            first_success,
            bytes: 0,
        };
        let recorded = [
            rec("none", Some(9), None, None),
            rec("none", None, None, None),
            rec("friction-zero", Some(19), Some(10), Some(13)),
            rec("friction-zero", None, Some(10), Some(11)),
            rec("friction-zero", None, Some(10), None),
        ];
        let table = mode_table(&recorded);
        let rows: Vec<Vec<&str>> = table.lines().skip(1).map(|l| l.split_whitespace().collect()).collect();
        // Nominal: 1 of 2 succeeded, at step 9 (10 steps); friction-zero: 1 of 3 at step 19 (20
        // steps), evidence in 2 (lags 1 and 3: the median of two is the upper, 3).
        assert_eq!(rows[0], ["nominal", "2", "50.0%", "10.0", "-", "-"]);
        assert_eq!(rows[1], ["friction-zero", "3", "33.3%", "20.0", "2", "3", "steps"]);
    }
}
