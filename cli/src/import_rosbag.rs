//! `wmwatch dataset import-rosbag`: rosbag2 recordings (MCAP storage, CDR messages) as
//! episodes of a data set, one episode per bag, every topic resampled onto one step clock.
//! The mappings, the clock rule and the errors are in `docs/rosbag.md`; the work is
//! `wmwatch_ros::import`.

use std::collections::BTreeSet;
use std::path::PathBuf;
use std::time::{Duration, Instant};

use anyhow::Context;
use wmwatch_dataset::Dataset;
use wmwatch_dataset::manifest::{EPISODES_DIR, entry};
use wmwatch_proto::RobotId;
use wmwatch_ros::batch::{self, episode_label, parse_labels};
use wmwatch_ros::import::{CameraSpec, ImportOptions, StampSource, import_bag};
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
        .context("--label/--fault-mode")?;
    let csv = match &args.labels {
        Some(p) => Some(parse_labels(p, &fs_err::read_to_string(p)?)?),
        None => None,
    };
    // Every bag, its id and label, checked before anything is written.
    let jobs = batch::plan(&args.bags, &flag_label, csv.as_ref())?;
    let mut ds = Dataset::open_or_new(&args.out)?;
    batch::check_new(&jobs, &ds)?;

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
                bar.suspend(|| println!("{}", batch::summary(&r, &args.out)));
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
