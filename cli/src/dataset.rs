//! `wmwatch dataset`: summarise, index and split data sets.

use std::collections::BTreeMap;
use std::path::PathBuf;

use wmwatch_dataset::manifest::PAPER_PROPORTIONS;
use wmwatch_dataset::{Dataset, Label, Split};

/// `wmwatch dataset ...`
#[derive(Debug, clap::Subcommand)]
pub enum DatasetCmd {
    /// Summarise a data set: episodes per split, label and fault mode; steps; success rates.
    Info {
        /// Data set folder.
        dir: PathBuf,
    },
    /// Write a manifest for a folder of episodes (e.g. written by another tool), keeping the
    /// splits of episodes an existing manifest already lists.
    Index {
        /// Data set folder (episodes in DIR/episodes/*.mcap).
        dir: PathBuf,
    },
    /// Assign splits: nominal episodes by weights, failures to evaluation.
    Split {
        /// Data set folder.
        dir: PathBuf,
        /// Weights train:val:calibration:evaluation for nominal episodes (default: the paper's
        /// Push-T proportions 1028:128:256:256).
        #[arg(long, value_name = "T:V:C:E")]
        weights: Option<String>,
        /// Shuffle seed.
        #[arg(long, default_value_t = 0)]
        seed: u64,
    },
    /// Import a rosbag2 recording (MCAP storage, CDR messages: camera images, a JointState
    /// topic, an action topic) as a data set, resampled onto one step clock.
    ImportRosbag(Box<crate::import_rosbag::ImportRosbagArgs>),
    /// Import a LeRobot data set (meta/info.json, parquet tables, mp4 videos) as a data set.
    ImportLerobot(Box<crate::import_lerobot::ImportLerobotArgs>),
}

/// Runs a dataset subcommand.
pub fn run(cmd: DatasetCmd) -> anyhow::Result<()> {
    match cmd {
        DatasetCmd::Info { dir } => {
            let ds = Dataset::open(&dir)?;
            print!("{}", info(&ds));
        }
        DatasetCmd::Index { dir } => {
            let (mut ds, errors) = Dataset::index(&dir)?;
            for e in &errors {
                eprintln!("skipped: {e}");
            }
            ds.save()?;
            println!(
                "indexed {} episodes into {} ({} skipped)",
                ds.manifest.episodes.len(),
                dir.join("manifest.json").display(),
                errors.len()
            );
        }
        DatasetCmd::Split { dir, weights, seed } => {
            let w = match weights {
                Some(s) => parse_weights(&s)?,
                None => PAPER_PROPORTIONS,
            };
            let mut ds = Dataset::open(&dir)?;
            ds.assign_splits(w, seed);
            ds.save()?;
            print!("{}", info(&ds));
        }
        DatasetCmd::ImportRosbag(args) => crate::import_rosbag::run(*args)?,
        DatasetCmd::ImportLerobot(args) => crate::import_lerobot::run(*args)?,
    }
    Ok(())
}

fn parse_weights(s: &str) -> anyhow::Result<[f64; 4]> {
    let parts: Vec<f64> = s
        .split(':')
        .map(|p| p.trim().parse::<f64>().map_err(|_| anyhow::anyhow!("--weights {s:?}: {p:?} is not a number")))
        .collect::<anyhow::Result<_>>()?;
    anyhow::ensure!(parts.len() == 4, "--weights {s:?}: give four weights, train:val:calibration:evaluation");
    anyhow::ensure!(
        parts.iter().all(|w| w.is_finite() && *w >= 0.0) && parts.iter().sum::<f64>() > 0.0,
        "--weights {s:?}: weights must be >= 0 and not all 0"
    );
    Ok([parts[0], parts[1], parts[2], parts[3]])
}

/// One line of the summary: a split and a mode.
#[derive(Debug, Default)]
struct Row {
    episodes: u64,
    successes: u64,
    known: u64,
    min_steps: u64,
    max_steps: u64,
    sum_steps: u64,
}

/// The summary table of a data set.
pub fn info(ds: &Dataset) -> String {
    let mut out = format!("data set {} ({} episodes)\n", ds.dir().display(), ds.manifest.episodes.len());
    let mut rows: BTreeMap<(String, String), Row> = BTreeMap::new();
    for e in &ds.manifest.episodes {
        let split = e.split.map(Split::as_str).unwrap_or("unassigned").to_string();
        let mode = if e.label == Label::Nominal { "nominal".to_string() } else { e.fault_mode.clone() };
        let r = rows.entry((split, mode)).or_insert(Row { min_steps: u64::MAX, ..Row::default() });
        r.episodes += 1;
        if let Some(s) = e.success {
            r.known += 1;
            r.successes += s as u64;
        }
        r.min_steps = r.min_steps.min(e.steps);
        r.max_steps = r.max_steps.max(e.steps);
        r.sum_steps += e.steps;
    }
    out.push_str(&format!(
        "{:<12} {:<16} {:>8} {:>9} {:>16}\n",
        "split", "mode", "episodes", "success", "steps min/mean/max"
    ));
    for ((split, mode), r) in rows {
        let success =
            if r.known > 0 { format!("{:.1}%", 100.0 * r.successes as f64 / r.known as f64) } else { "-".into() };
        let mean = r.sum_steps as f64 / r.episodes as f64;
        out.push_str(&format!(
            "{split:<12} {mode:<16} {:>8} {success:>9} {:>6}/{mean:.0}/{}\n",
            r.episodes, r.min_steps, r.max_steps
        ));
    }
    out
}

#[cfg(test)]
mod tests {
    #[test]
    fn weights_parse_or_say_why() {
        assert_eq!(super::parse_weights("1:1:2:2").unwrap(), [1.0, 1.0, 2.0, 2.0]);
        assert!(super::parse_weights("1:1:2").unwrap_err().to_string().contains("four weights"));
        assert!(super::parse_weights("1:x:2:2").unwrap_err().to_string().contains("\"x\""));
    }
}
