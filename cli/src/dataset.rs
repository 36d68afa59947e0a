//! `wmwatch dataset`: summarise, index and split data sets.

use std::path::PathBuf;

use anyhow::Context;
use wmwatch_dataset::Dataset;
use wmwatch_dataset::manifest::PAPER_PROPORTIONS;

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
            print!("{}", ds.summary());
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
                Some(s) => wmwatch_dataset::summary::parse_weights(&s).with_context(|| format!("--weights {s:?}"))?,
                None => PAPER_PROPORTIONS,
            };
            let mut ds = Dataset::open(&dir)?;
            ds.assign_splits(w, seed);
            ds.save()?;
            print!("{}", ds.summary());
        }
        DatasetCmd::ImportRosbag(args) => crate::import_rosbag::run(*args)?,
        DatasetCmd::ImportLerobot(args) => crate::import_lerobot::run(*args)?,
    }
    Ok(())
}
