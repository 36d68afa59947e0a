//! The alerter's config: thresholds, journal and its bounds, stale alarms, robot limit;
//! validated before anything is opened.

use std::path::PathBuf;

use serde::{Deserialize, Serialize};
use wmwatch_conformal::thresholds::ThresholdsFile;
use wmwatch_runtime::config::{HasCommon, ServiceCommon};

use crate::journal::JournalOptions;

/// The alerter service.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct AlerterConfig {
    /// Fleet, metrics endpoint, Zenoh.
    pub service: ServiceCommon,
    /// Thresholds file (`wmwatch calibrate`).
    pub thresholds: PathBuf,
    /// Scores to alarm on (default: every score in the thresholds file).
    pub scores: Vec<String>,
    /// Seconds the filtered score must stay at or below the threshold before a clear.
    pub clear_after_s: f64,
    /// The durable alarm journal: a directory of segment files (a file here, the single-file
    /// journal of before, is moved into it as its first segment).
    pub journal: PathBuf,
    /// A new journal segment starts once the current one has this many bytes (at least 4096).
    pub journal_segment_bytes: u64,
    /// The oldest journal segments are deleted once all of them together pass this many bytes
    /// (at least twice `journal_segment_bytes`).
    pub journal_max_bytes: u64,
    /// The newest alarms kept in memory for history queries (older ones are read from the
    /// journal's segments).
    pub history_memory_alarms: usize,
    /// Silence is an alarm: a robot whose scores stop for this many seconds gets a `stale`
    /// alarm (score name [`STALE_SCORE`]), cleared by its next score. So does a robot whose
    /// scorer's liveliness token (`wmwatch/<fleet>/<robot>/alive/scorer`) goes, at once
    /// (its scorer died, or the link to it). Absent: off.
    pub stale_after_s: Option<f64>,
    /// Most robots the alerter keeps detector state and metric series for; scores of further
    /// robots are dropped and counted under robot `_overflow` (reason `too_many_robots`), so a
    /// flood of robot ids grows neither.
    pub max_robots: usize,
}

/// The score name of a robot's alarm that its scores stopped.
pub const STALE_SCORE: &str = "stale";

impl Default for AlerterConfig {
    fn default() -> Self {
        Self {
            service: ServiceCommon::with_metrics_port(9104),
            thresholds: PathBuf::from("thresholds.json"),
            scores: Vec::new(),
            clear_after_s: 2.0,
            journal: PathBuf::from("alarms.journal"),
            journal_segment_bytes: JournalOptions::new("").segment_bytes,
            journal_max_bytes: JournalOptions::new("").max_bytes,
            history_memory_alarms: JournalOptions::new("").memory_alarms,
            stale_after_s: None,
            max_robots: 1024,
        }
    }
}

impl AlerterConfig {
    /// The journal's directory and bounds.
    pub fn journal_options(&self) -> JournalOptions {
        JournalOptions {
            dir: self.journal.clone(),
            segment_bytes: self.journal_segment_bytes,
            max_bytes: self.journal_max_bytes,
            memory_alarms: self.history_memory_alarms,
        }
    }
}

impl HasCommon for AlerterConfig {
    fn common_mut(&mut self) -> &mut ServiceCommon {
        &mut self.service
    }
}

impl AlerterConfig {
    /// Checks the config and reads the thresholds, before anything is opened.
    pub fn validate(&self) -> anyhow::Result<ThresholdsFile> {
        self.service.zenoh.validate()?;
        anyhow::ensure!(
            (1..=1 << 20).contains(&self.max_robots),
            "max_robots = {} is out of range 1..=1048576",
            self.max_robots
        );
        anyhow::ensure!(
            self.clear_after_s.is_finite() && (0.0..=86_400.0).contains(&self.clear_after_s),
            "clear_after_s = {} is out of range 0..=86400",
            self.clear_after_s
        );
        if let Some(s) = self.stale_after_s {
            anyhow::ensure!(
                s.is_finite() && (0.1..=86_400.0).contains(&s),
                "stale_after_s = {s} is out of range 0.1..=86400"
            );
        }
        anyhow::ensure!(
            (4096..=1 << 30).contains(&self.journal_segment_bytes),
            "journal_segment_bytes = {} is out of range 4096..=1073741824",
            self.journal_segment_bytes
        );
        anyhow::ensure!(
            self.journal_max_bytes >= 2 * self.journal_segment_bytes,
            "journal_max_bytes = {} is less than twice journal_segment_bytes = {}",
            self.journal_max_bytes,
            self.journal_segment_bytes
        );
        anyhow::ensure!(
            (1..=10_000_000).contains(&self.history_memory_alarms),
            "history_memory_alarms = {} is out of range 1..=10000000",
            self.history_memory_alarms
        );
        let t = ThresholdsFile::load(&self.thresholds)?;
        for s in &self.scores {
            anyhow::ensure!(
                t.thresholds.iter().any(|th| &th.score == s),
                "scores: {s:?} has no threshold in {}",
                self.thresholds.display()
            );
        }
        Ok(t)
    }
}
