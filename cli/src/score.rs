//! `wmwatch score`: every episode's score series, offline, through the scorer's own code
//! (`wmwatch_pipeline::score_dataset`), with the baselines' beside them.

use std::path::PathBuf;

use anyhow::Context;
use wmwatch_dataset::Split;
use wmwatch_eval::SCORES_FILE;

use crate::Bars;

/// Flags of `wmwatch score`.
#[derive(Debug, clap::Args)]
pub struct ScoreArgs {
    /// Data set folder.
    pub dataset: PathBuf,
    /// Model folder (`wmwatch train`).
    #[arg(long)]
    pub model: PathBuf,
    /// Latent cache of the data set.
    #[arg(long)]
    pub cache: PathBuf,
    /// Output folder: scores.json.
    #[arg(long)]
    pub out: PathBuf,
    /// Only these splits (default: calibration and evaluation).
    #[arg(long, value_delimiter = ',', default_value = "calibration,evaluation")]
    pub splits: Vec<Split>,
    /// A baseline's method directory (`wmwatch baseline train`), repeatable: its series is
    /// written next to the world model's, under its score name (e.g. `logpzo`).
    #[arg(long = "baseline", value_name = "DIR")]
    pub baselines: Vec<PathBuf>,
}

/// Runs `wmwatch score`.
pub fn run(a: ScoreArgs) -> anyhow::Result<()> {
    let start = std::time::Instant::now();
    let baselines = wmwatch_pipeline::baselines::load_all(&a.baselines).context("--baseline")?;
    let mut file = wmwatch_pipeline::score_dataset(&a.dataset, &a.model, &a.cache, &a.splits, &Bars::default())?;
    wmwatch_pipeline::baselines::add_scores(&mut file, &baselines, &a.dataset, &a.cache, &Bars::default())?;
    let steps: usize = file.episodes.iter().map(|e| e.scores[wmwatch_model::SCORE_NAMES[0]].len()).sum();
    fs_err::create_dir_all(&a.out)?;
    let path = a.out.join(SCORES_FILE);
    file.save(&path)?;
    let secs = start.elapsed().as_secs_f64();
    println!(
        "scored {} episodes ({steps} steps) in {secs:.1} s ({:.0} steps/s) -> {}",
        file.episodes.len(),
        steps as f64 / secs.max(1e-9),
        path.display()
    );
    Ok(())
}
