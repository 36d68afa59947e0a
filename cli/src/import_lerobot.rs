//! `wmwatch dataset import-lerobot`: a LeRobot data set (v2.0, v2.1 or v3.0) as wmwatch
//! episodes, appended to a data set. The work is `wmwatch_lerobot::import`; this file parses
//! the flags, draws the progress bar and prints the per-episode summary.

use std::path::PathBuf;
use std::time::Instant;

use anyhow::Context;
use wmwatch_dataset::{Dataset, ImageEncoding, Label};
use wmwatch_lerobot::plan::{DEFAULT_ID_PREFIX, ImportOptions, LerobotDataset, Plan, parse_camera, parse_size};
use wmwatch_lerobot::{EpisodeError, Labels};

/// `wmwatch dataset import-lerobot`.
#[derive(Debug, clap::Args)]
pub struct ImportLerobotArgs {
    /// LeRobot data set folder (holding meta/info.json).
    pub input: PathBuf,
    /// wmwatch data set folder to create or append to.
    #[arg(long)]
    pub out: PathBuf,
    /// Cameras, comma-separated KEY[=ID] (default: every video and image feature, the id
    /// being the key's last part: observation.images.top -> top).
    #[arg(long, value_delimiter = ',', value_name = "KEY[=ID],...")]
    pub cameras: Option<Vec<String>>,
    /// State feature (`none`: no state).
    #[arg(long, value_name = "KEY", default_value = wmwatch_lerobot::plan::DEFAULT_STATE)]
    pub state: String,
    /// Action feature (`none`: no action).
    #[arg(long, value_name = "KEY", default_value = wmwatch_lerobot::plan::DEFAULT_ACTION)]
    pub action: String,
    /// Frame size WxH for every camera (default: the first camera's size in info.json).
    #[arg(long, value_name = "WxH")]
    pub size: Option<String>,
    /// Episodes to import, e.g. 0,3,5-9 (default: all).
    #[arg(long, value_name = "LIST")]
    pub episodes: Option<String>,
    /// Label of every episode the labels CSV does not list.
    #[arg(long, value_parser = ["nominal", "failure"], default_value = "nominal")]
    pub label: String,
    /// Fault mode of those episodes (with --label failure; default `unknown`).
    #[arg(long, value_name = "NAME")]
    pub fault_mode: Option<String>,
    /// Per-episode labels: a CSV with a header naming episode_index and any of label,
    /// fault_mode, fault_onset_step, success (docs/lerobot.md).
    #[arg(long, value_name = "CSV")]
    pub labels: Option<PathBuf>,
    /// Prefix of the episode ids: <prefix><episode_index, 6 digits>.
    #[arg(long, default_value = DEFAULT_ID_PREFIX)]
    pub id_prefix: String,
    /// Store raw rgb8 images instead of PNG.
    #[arg(long)]
    pub raw: bool,
}

fn options(a: &ImportLerobotArgs) -> anyhow::Result<ImportOptions> {
    let label = if a.label == "failure" { Label::Failure } else { Label::Nominal };
    let mut labels = Labels::from_flags(Some(label), a.fault_mode.as_deref())?;
    if let Some(csv) = &a.labels {
        labels = labels.with_csv(csv)?;
    }
    Ok(ImportOptions {
        cameras: a
            .cameras
            .as_ref()
            .map(|list| {
                let cameras = list.iter().filter(|c| !c.trim().is_empty());
                cameras.map(|c| parse_camera(c).with_context(|| format!("--cameras {c:?}"))).collect()
            })
            .transpose()?,
        state: Some(a.state.clone()),
        action: Some(a.action.clone()),
        size: a.size.as_deref().map(|s| parse_size(s).with_context(|| format!("--size {s:?}"))).transpose()?,
        episodes: a
            .episodes
            .as_deref()
            .map(|s| wmwatch_lerobot::episodes::parse_selection(s).map_err(anyhow::Error::msg).context("--episodes"))
            .transpose()?,
        labels,
        id_prefix: a.id_prefix.clone(),
        encoding: if a.raw { ImageEncoding::Raw } else { ImageEncoding::Png },
    })
}

/// Runs the import.
pub fn run(a: ImportLerobotArgs) -> anyhow::Result<()> {
    let opts = options(&a)?;
    let ds = LerobotDataset::open(&a.input)?;
    let plan = Plan::new(&ds, &opts)?;
    let start = Instant::now();
    let cams: Vec<String> = plan.cameras.iter().map(|c| format!("{}={}", c.key, c.id)).collect();
    println!(
        "LeRobot {} data set {}: {} episodes at {} fps; importing {} with cameras {} at {}x{}, state {}, action {}",
        ds.info.version.as_str(),
        a.input.display(),
        ds.episodes.len(),
        ds.info.fps,
        plan.episodes.len(),
        cams.join(", "),
        plan.width,
        plan.height,
        plan.state.as_ref().map_or("none".to_string(), |v| format!("{} ({})", v.key, v.len)),
        plan.action.as_ref().map_or("none".to_string(), |v| format!("{} ({})", v.key, v.len)),
    );
    let bar = indicatif::ProgressBar::new(plan.episodes.len() as u64).with_style(
        indicatif::ProgressStyle::with_template("{elapsed_precise} [{bar:40}] {pos}/{len} episodes (eta {eta}) {msg}")
            .expect("valid template")
            .progress_chars("=> "),
    );
    let mut steps = 0u64;
    let summary = wmwatch_lerobot::import(&ds, &plan, &opts, &a.out, wmwatch_lerobot::gst_opener(), |r| {
        match r {
            Ok(r) => {
                steps += r.steps;
                crate::say(&bar, r.summary_line());
            }
            Err(e) => bar.suspend(|| eprintln!("refused ({}): {e}", e.reason())),
        }
        bar.inc(1);
        bar.set_message(format!("{steps} steps"));
    })?;
    bar.finish_and_clear();
    let mut reasons: std::collections::BTreeMap<&str, usize> = std::collections::BTreeMap::new();
    for e in &summary.refused {
        *reasons.entry(e.reason()).or_default() += 1;
    }
    let refused = if reasons.is_empty() {
        "0 refused".to_string()
    } else {
        let r: Vec<String> = reasons.iter().map(|(k, v)| format!("{v} {k}")).collect();
        format!("{} refused ({})", summary.refused.len(), r.join(", "))
    };
    println!(
        "imported {} of {} episodes ({steps} steps) into {} in {:.1} s; {refused}",
        summary.imported.len(),
        plan.episodes.len(),
        a.out.display(),
        start.elapsed().as_secs_f64()
    );
    if summary.imported.is_empty() {
        let first = summary.refused.first().map(EpisodeError::to_string).unwrap_or_else(|| "no episodes".into());
        anyhow::bail!("{}: nothing imported; first refusal: {first}", a.input.display());
    }
    let out = Dataset::open(&a.out)?;
    print!("{}", out.summary());
    if out.manifest.episodes.iter().any(|e| e.split.is_none()) {
        println!("new episodes have no split yet: run `wmwatch dataset split {}`", a.out.display());
    }
    Ok(())
}
