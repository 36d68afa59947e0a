//! `wmwatch-lerobot`: LeRobot data sets (`meta/info.json`, parquet tables, mp4 videos) as
//! wmwatch data sets, for `wmwatch dataset import-lerobot`.
//!
//! Reads the layouts of LeRobot's `codebase_version` v2.0, v2.1 (one parquet file and one
//! mp4 per episode and camera) and v3.0 (lerobot >= 0.4: many episodes per parquet file and
//! per mp4, located through `meta/episodes/*.parquet`); others are refused naming info.json
//! and the version. `docs/lerobot.md` is the user's page.
//!
//! - [`info`]: `meta/info.json` (version, fps, path templates, features).
//! - [`episodes`]: the episode index (lengths, files, video offsets).
//! - [`table`]: parquet through the `parquet` crate's record API (no arrow).
//! - [`video`]: matching rows to decoded frames by time.
//! - [`image`]: PNG images stored in the table.
//! - [`labels`]: nominal/failure labels from flags and a CSV.
//! - [`plan`]: the features chosen as cameras, state and action, checked.
//! - [`import`]: one LeRobot episode -> one wmwatch episode, appended to a data set.

pub mod episodes;
pub mod image;
pub mod import;
pub mod info;
pub mod labels;
pub mod plan;
pub mod table;
pub mod video;

pub use import::{EpisodeError, EpisodeReport, ImportError, ImportSummary, Importer, SkipReason, gst_opener, import};
pub use info::{Info, InfoError, Version};
pub use labels::{EpisodeLabel, Labels, LabelsError};
pub use plan::{ImportOptions, LerobotDataset, OpenError, Plan, PlanError};
