//! `wmwatch dataset import-rosbag`: rosbag2 recordings (MCAP storage, CDR messages) as
//! episodes of a data set, one episode per bag, every topic resampled onto one step clock.
//! The mappings, the clock rule and the errors are in `docs/rosbag.md`; the work is
//! `wmwatch_ros::import`.

use std::collections::{BTreeMap, BTreeSet};
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use anyhow::Context;
use wmwatch_dataset::manifest::{EPISODES_DIR, entry};
use wmwatch_dataset::{Dataset, Label};
use wmwatch_proto::{EpisodeId, RobotId};
use wmwatch_ros::bag::Bag;
use wmwatch_ros::import::{CameraSpec, EpisodeLabel, ImportOptions, ImportReport, StampSource, import_bag};
use wmwatch_ros::{AlignPolicy, ImageSize, VectorSpec};

/// `wmwatch dataset import-rosbag`.
#[derive(Debug, clap::Args)]
#[command(after_help = "\
VECTOR SPECS (--state, --action): TOPIC[:FIELD[ITEMS],...], fields concatenated in the order given
  sensor_msgs/msg/JointState           position | velocity | effort, ITEMS = joint names
                                       e.g. /joint_states:position[j1,j2],velocity[j1,j2]
  std_msgs/msg/Float64MultiArray,
  std_msgs/msg/Float32MultiArray       data, ITEMS = indices I or half-open ranges I..J
                                       e.g. /cmd:data[0..6]
  trajectory_msgs/msg/JointTrajectory  positions | velocities | accelerations | effort of the
                                       first point, ITEMS = joint names
  Without FIELDS: JointState position, *MultiArray data, JointTrajectory positions, every element
  of the first message (joints then always looked up by those names).

LABELS CSV (--labels): a header line, then one line per bag:
  bag,label,fault_mode,fault_onset_step,success
  run-07,nominal,none,,true
  run-08,failure,gripper-slip,120,false
Columns other than bag and label may be left out or empty. Every bag must have a line.

See docs/rosbag.md for the step clock rule and the errors.")]
pub struct ImportRosbagArgs {
    /// rosbag2 bags: folders with metadata.yaml and *.mcap, or single .mcap files. Each becomes
    /// one episode, its id the bag's name (folder name or file stem).
    #[arg(required = true, value_name = "BAG")]
    pub bags: Vec<PathBuf>,
    /// Data set folder; episodes are added to its manifest (created if missing).
    #[arg(long)]
    pub out: PathBuf,
    /// Camera topic (sensor_msgs/msg/Image or CompressedImage) and its camera id; repeat for
    /// each camera, in the episode's camera order. The id defaults to the topic with / as _.
    #[arg(long = "camera", value_name = "TOPIC[=ID]", required = true)]
    pub cameras: Vec<CameraSpec>,
    /// Proprioceptive state: TOPIC[:FIELDS] (see below), e.g. /joint_states:position[j1,j2].
    #[arg(long, value_name = "TOPIC[:FIELDS]")]
    pub state: VectorSpec,
    /// Action: TOPIC[:FIELDS], a JointState, Float64MultiArray, Float32MultiArray or
    /// JointTrajectory topic.
    #[arg(long, value_name = "TOPIC[:FIELDS]")]
    pub action: VectorSpec,
    /// Steps per second of the episode's step clock.
    #[arg(long)]
    pub fps: f64,
    /// Size of every camera image in the episode (area-averaged from the topic's size).
    #[arg(long, value_name = "WxH", default_value = "64x64")]
    pub size: ImageSize,
    /// Which message each step takes from each topic: the nearest in time, or the last at
    /// or before the step time.
    #[arg(long = "align", value_name = "nearest|last", default_value = "nearest")]
    pub policy: AlignPolicy,
    /// Seconds: a step whose chosen message on some topic is farther than this is skipped
    /// (counted as a gap, never filled in).
    #[arg(long, value_name = "SECONDS", default_value_t = 0.25)]
    pub max_gap: f64,
    /// Where a message sits in time: its header stamp (types without a header use the log
    /// time), or the bag's log (receive) time.
    #[arg(long, value_name = "header|log", default_value = "header")]
    pub stamp: StampSource,
    /// Label of every bag (unless --labels gives it).
    #[arg(long, value_name = "nominal|failure", default_value = "nominal")]
    pub label: String,
    /// Fault mode of failure bags (default: `failure`).
    #[arg(long, value_name = "NAME")]
    pub fault_mode: Option<String>,
    /// Step at which the fault begins.
    #[arg(long, value_name = "STEP")]
    pub fault_onset_step: Option<u64>,
    /// Whether the task succeeded.
    #[arg(long, value_name = "true|false")]
    pub success: Option<bool>,
    /// CSV of per-bag labels: bag,label,fault_mode,fault_onset_step,success (see below).
    #[arg(long, value_name = "CSV")]
    pub labels: Option<PathBuf>,
    /// Robot id written into every episode's metadata.
    #[arg(long, value_name = "ID")]
    pub robot: Option<RobotId>,
    /// A bag fails when more than this fraction of some topic's messages are unusable
    /// (malformed CDR, bad image, bad vector, bad stamp, out of order).
    #[arg(long, value_name = "FRACTION", default_value_t = 0.1)]
    pub max_bad_fraction: f64,
}

/// A labels CSV row.
#[derive(Debug, Clone, PartialEq, Eq)]
struct LabelRow {
    line: usize,
    label: EpisodeLabel,
}

/// An episode label from its parts, checked as the episode metadata checks it.
fn episode_label(
    label: &str,
    fault_mode: Option<&str>,
    fault_onset_step: Option<u64>,
    success: Option<bool>,
) -> Result<EpisodeLabel, String> {
    let label = Label::parse(label).ok_or_else(|| format!("label {label:?}: expected nominal or failure"))?;
    let fault_mode = match (label, fault_mode) {
        (Label::Nominal, None | Some("none")) => "none".to_string(),
        (Label::Nominal, Some(m)) => return Err(format!("a nominal bag has fault_mode none, not {m:?}")),
        (Label::Failure, None | Some("none")) => "failure".to_string(),
        (Label::Failure, Some(m)) => {
            EpisodeId::new(m).map_err(|e| format!("fault_mode {m:?}: {e}"))?;
            m.to_string()
        }
    };
    Ok(EpisodeLabel { label, fault_mode, fault_onset_step, success })
}

/// Parses the labels CSV (`bag,label,fault_mode,fault_onset_step,success`, header first; no
/// quoting: the values are ids, numbers and booleans).
fn parse_labels(path: &Path, text: &str) -> anyhow::Result<BTreeMap<String, LabelRow>> {
    let mut lines = text.lines().enumerate().filter(|(_, l)| !l.trim().is_empty() && !l.trim_start().starts_with('#'));
    let (_, header) = lines.next().with_context(|| format!("{}: empty labels CSV", path.display()))?;
    let cols: Vec<&str> = header.split(',').map(str::trim).collect();
    const KNOWN: [&str; 5] = ["bag", "label", "fault_mode", "fault_onset_step", "success"];
    for c in &cols {
        anyhow::ensure!(
            KNOWN.contains(c),
            "{}: line 1: unknown column {c:?} (columns: {})",
            path.display(),
            KNOWN.join(",")
        );
    }
    anyhow::ensure!(
        cols.contains(&"bag") && cols.contains(&"label"),
        "{}: line 1: the header must name at least the columns bag and label",
        path.display()
    );
    let mut out = BTreeMap::new();
    for (i, line) in lines {
        let n = i + 1;
        let cells: Vec<&str> = line.split(',').map(str::trim).collect();
        anyhow::ensure!(
            cells.len() == cols.len(),
            "{}: line {n}: {} cells, the header has {}",
            path.display(),
            cells.len(),
            cols.len()
        );
        let get = |c: &str| cols.iter().position(|x| *x == c).map(|i| cells[i]).filter(|v| !v.is_empty());
        let bag = get("bag").with_context(|| format!("{}: line {n}: empty bag", path.display()))?;
        let label = get("label").with_context(|| format!("{}: line {n}: empty label", path.display()))?;
        let onset = get("fault_onset_step")
            .map(|v| v.parse::<u64>().with_context(|| format!("{}: line {n}: fault_onset_step {v:?}", path.display())))
            .transpose()?;
        let success = get("success")
            .map(|v| match v {
                "true" => Ok(true),
                "false" => Ok(false),
                _ => Err(anyhow::anyhow!("{}: line {n}: success {v:?}: expected true or false", path.display())),
            })
            .transpose()?;
        let label = episode_label(label, get("fault_mode"), onset, success)
            .map_err(anyhow::Error::msg)
            .with_context(|| format!("{}: line {n}", path.display()))?;
        anyhow::ensure!(
            out.insert(bag.to_string(), LabelRow { line: n, label }).is_none(),
            "{}: line {n}: bag {bag:?} is listed twice",
            path.display()
        );
    }
    Ok(out)
}

/// The episode id of a bag: its name, with characters an id cannot hold turned into `_`.
fn episode_id(bag: &Bag) -> anyhow::Result<EpisodeId> {
    let id: String = bag
        .name
        .trim_start_matches(['.', '-'])
        .chars()
        .map(|c| if c.is_ascii_alphanumeric() || matches!(c, '-' | '.' | '_') { c } else { '_' })
        .collect();
    EpisodeId::new(id.as_str())
        .with_context(|| format!("{}: bag name {:?} as an episode id", bag.path.display(), bag.name))
}

/// The summary of one bag, several lines.
fn summary(r: &ImportReport, dir: &Path) -> String {
    let rel = r.file.strip_prefix(dir).unwrap_or(&r.file);
    let mut s = format!(
        "{}: {} steps ({:.2} s from t0) -> {}; {} steps skipped in gaps",
        r.bag,
        r.steps,
        r.duration_s,
        rel.display(),
        r.gap_steps
    );
    for t in &r.topics {
        s.push_str(&format!("\n  {:<32} {:>7} messages {:>7} used", t.topic, t.messages, t.used));
        if t.bad() > 0 {
            let reasons: Vec<String> = t.skipped.iter().map(|(k, v)| format!("{k} {v}")).collect();
            s.push_str(&format!(", {} skipped ({})", t.bad(), reasons.join(", ")));
            for e in &t.first_errors {
                s.push_str(&format!("\n    {e}"));
            }
        }
    }
    if r.other_messages > 0 {
        s.push_str(&format!("\n  {:<32} {:>7} messages (other topics, ignored)", "", r.other_messages));
    }
    for g in &r.gaps {
        s.push_str(&format!(
            "\n  gap: {} has no message within the max gap at {:.3}..{:.3} s after t0 (steps {}..={}, {} skipped)",
            g.topic,
            g.from_s,
            g.to_s,
            g.first_step,
            g.last_step,
            g.last_step - g.first_step + 1
        ));
    }
    for e in &r.read_errors {
        s.push_str(&format!("\n  read error (steps before it kept): {e}"));
    }
    s
}

/// Runs the import.
pub fn run(args: ImportRosbagArgs) -> anyhow::Result<()> {
    anyhow::ensure!(args.fps.is_finite() && args.fps > 0.0, "--fps {}: must be a positive number", args.fps);
    anyhow::ensure!(
        args.max_gap.is_finite() && args.max_gap >= 0.0,
        "--max-gap {}: must be a number of seconds >= 0",
        args.max_gap
    );
    anyhow::ensure!(
        (0.0..=1.0).contains(&args.max_bad_fraction),
        "--max-bad-fraction {}: must be between 0 and 1",
        args.max_bad_fraction
    );
    anyhow::ensure!(
        args.cameras.len() <= wmwatch_proto::shm::MAX_VIEWS as usize,
        "{} cameras: an episode holds at most {}",
        args.cameras.len(),
        wmwatch_proto::shm::MAX_VIEWS
    );
    let mut ids = BTreeSet::new();
    for c in &args.cameras {
        anyhow::ensure!(ids.insert(c.id.clone()), "--camera {}: camera id {} is used twice", c.topic, c.id);
    }
    let flag_label = episode_label(&args.label, args.fault_mode.as_deref(), args.fault_onset_step, args.success)
        .map_err(anyhow::Error::msg)
        .context("--label/--fault-mode")?;
    let csv = match &args.labels {
        Some(p) => Some(parse_labels(p, &fs_err::read_to_string(p)?)?),
        None => None,
    };

    // Every bag, its id and label, checked before anything is written.
    let mut jobs = Vec::new();
    let mut seen = BTreeSet::new();
    for path in &args.bags {
        let bag = Bag::open(path)?;
        let id = episode_id(&bag)?;
        anyhow::ensure!(seen.insert(id.clone()), "{}: a second bag named {id}", path.display());
        let label = match &csv {
            Some(rows) => rows
                .get(&bag.name)
                .map(|r| r.label.clone())
                .with_context(|| format!("{}: bag {:?} has no line in the labels CSV", path.display(), bag.name))?,
            None => flag_label.clone(),
        };
        jobs.push((bag, id, label));
    }
    if let Some(rows) = &csv {
        for (name, row) in rows {
            if !jobs.iter().any(|(b, _, _)| &b.name == name) {
                tracing::warn!("labels CSV line {}: bag {name:?} is not among the bags given", row.line);
            }
        }
    }
    let mut ds = Dataset::open_or_new(&args.out)?;
    for (bag, id, _) in &jobs {
        anyhow::ensure!(
            !ds.manifest.episodes.iter().any(|e| e.id == id.as_str()),
            "{}: episode {id} is already in {}; remove it there or rename the bag",
            bag.path.display(),
            args.out.display()
        );
    }

    let opts = ImportOptions {
        cameras: args.cameras.clone(),
        state: args.state.clone(),
        action: args.action.clone(),
        fps: args.fps,
        size: args.size,
        policy: args.policy,
        max_gap: Duration::from_secs_f64(args.max_gap),
        stamp: args.stamp,
        max_bad_fraction: args.max_bad_fraction,
    };
    let total: u64 = jobs.iter().map(|(b, _, _)| b.bytes()).sum();
    let bar = indicatif::ProgressBar::new(total).with_style(
        indicatif::ProgressStyle::with_template(
            "{elapsed_precise} [{bar:40}] {bytes}/{total_bytes} ({bytes_per_sec}, eta {eta}) {msg}",
        )
        .expect("valid template")
        .progress_chars("=> "),
    );
    let start = Instant::now();
    let (mut done_bytes, mut steps, mut gap_steps) = (0u64, 0u64, 0u64);
    let mut failed = Vec::new();
    let mut imported = 0usize;
    for (bag, id, label) in &jobs {
        bar.set_message(bag.name.clone());
        let out = ds.episode_path(id.as_str());
        let mut progress = |b: u64| bar.set_position(done_bytes + b);
        match import_bag(bag, &opts, (id.clone(), args.robot.clone()), label, &out, &mut progress) {
            Ok(r) => {
                bar.suspend(|| println!("{}", summary(&r, &args.out)));
                let file = format!("{EPISODES_DIR}/{id}.mcap");
                ds.manifest.episodes.push(entry(&r.meta, file, r.steps));
                // Saved after every bag: an interrupted import keeps the bags it finished.
                ds.save()?;
                steps += r.steps;
                gap_steps += r.gap_steps;
                imported += 1;
            }
            Err(e) => {
                bar.suspend(|| eprintln!("{}: not imported: {e}", bag.name));
                failed.push(e.to_string());
            }
        }
        done_bytes += bag.bytes();
        bar.set_position(done_bytes);
    }
    bar.finish_and_clear();
    println!(
        "imported {imported} of {} bags into {} in {:.1} s: {steps} steps, {gap_steps} steps skipped in gaps",
        jobs.len(),
        args.out.display(),
        start.elapsed().as_secs_f64()
    );
    if !failed.is_empty() {
        anyhow::bail!("{} of {} bags failed; first: {}", failed.len(), jobs.len(), failed[0]);
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn labels_csv_parses_or_names_the_line() {
        let p = Path::new("labels.csv");
        let rows = parse_labels(
            p,
            "bag,label,fault_mode,fault_onset_step,success\nrun-1,nominal,,,true\nrun-2,failure,slip,12,false\n",
        )
        .unwrap();
        assert_eq!(rows["run-1"].label.fault_mode, "none");
        let r2 = &rows["run-2"].label;
        assert_eq!(
            (r2.label, r2.fault_mode.as_str(), r2.fault_onset_step, r2.success),
            (Label::Failure, "slip", Some(12), Some(false))
        );
        let rows = parse_labels(p, "label,bag\nfailure,run-3\n").unwrap();
        assert_eq!(rows["run-3"].label.fault_mode, "failure");
        for (text, want) in [
            ("bag,label,colour\n", "unknown column \"colour\""),
            ("bag\n", "at least the columns bag and label"),
            ("bag,label\nrun-1,ok\n", "line 2: label \"ok\""),
            ("bag,label\nrun-1\n", "line 2: 1 cells"),
            ("bag,label,fault_mode\nrun-1,nominal,slip\n", "line 2: a nominal bag has fault_mode none"),
            ("bag,label\nrun-1,nominal\nrun-1,failure\n", "line 3: bag \"run-1\" is listed twice"),
            ("bag,label,success\nrun-1,nominal,yes\n", "success \"yes\""),
        ] {
            let e = parse_labels(p, text).unwrap_err().to_string();
            assert!(e.contains(want), "{text:?}: {e}");
        }
    }
}
