//! Episode labels. LeRobot data sets have no failure labels, so they come from flags (one label
//! for every imported episode) and a CSV file (per episode, overriding the flags):
//!
//! ```text
//! episode_index,label,fault_mode,fault_onset_step,success
//! 0,nominal,,,true
//! 7,failure,gripper-slip,40,false
//! ```
//!
//! A header line is required; columns may come in any order and only `episode_index` is
//! required. Empty cells take the flags' value (`fault_mode`: `none` for nominal episodes,
//! `unknown` for failures). `fault_onset_step` is a LeRobot `frame_index`. Lines starting with
//! `#` and blank lines are skipped; cells are not quoted.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use wmwatch_dataset::Label;

/// One episode's labels.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct EpisodeLabel {
    /// Nominal or failure.
    pub label: Label,
    /// Fault mode (`none` for nominal episodes).
    pub fault_mode: String,
    /// `frame_index` at which the fault starts, if known.
    pub fault_onset_frame: Option<u64>,
    /// Whether the task succeeded, if known.
    pub success: Option<bool>,
}

/// Fault mode of a failure given no name.
pub const UNKNOWN_FAULT: &str = "unknown";

/// Why labels could not be read.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum LabelsError {
    /// The file could not be read.
    #[error("{}: {source}", file.display())]
    Io {
        /// The file.
        file: PathBuf,
        /// The cause.
        source: std::io::Error,
    },
    /// A line or the header is malformed.
    #[error("{}: line {line}: {reason}", file.display())]
    Line {
        /// The file.
        file: PathBuf,
        /// Line number (1-based).
        line: usize,
        /// What is wrong.
        reason: String,
    },
    /// The flags contradict each other.
    #[error("{0}")]
    Flags(&'static str),
}

/// The labels of an import: defaults from the flags, overrides per episode from a CSV.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Labels {
    /// Label of episodes the CSV does not list.
    pub default: EpisodeLabel,
    /// `episode_index` -> label, from the CSV.
    pub per_episode: BTreeMap<u64, EpisodeLabel>,
    /// The CSV, if any (for error messages).
    pub csv: Option<PathBuf>,
}

impl Labels {
    /// Labels from the flags: `label` (default nominal) and `fault_mode` (only for failures).
    pub fn from_flags(label: Option<Label>, fault_mode: Option<&str>) -> Result<Self, LabelsError> {
        let label = label.unwrap_or(Label::Nominal);
        let fault_mode = match (label, fault_mode) {
            (Label::Nominal, Some(m)) if m != "none" => {
                return Err(LabelsError::Flags(
                    "--fault-mode names a fault, but --label is nominal; give --label failure",
                ));
            }
            (Label::Nominal, _) => "none".to_string(),
            (Label::Failure, Some(m)) => m.to_string(),
            (Label::Failure, None) => UNKNOWN_FAULT.to_string(),
        };
        Ok(Self {
            default: EpisodeLabel { label, fault_mode, fault_onset_frame: None, success: None },
            per_episode: BTreeMap::new(),
            csv: None,
        })
    }

    /// Adds the per-episode labels of the CSV `file`.
    pub fn with_csv(mut self, file: &Path) -> Result<Self, LabelsError> {
        let text = std::fs::read_to_string(file).map_err(|source| LabelsError::Io { file: file.into(), source })?;
        self.per_episode = parse_csv(file, &text, &self.default)?;
        self.csv = Some(file.to_path_buf());
        Ok(self)
    }

    /// The label of episode `index`.
    pub fn of(&self, index: u64) -> &EpisodeLabel {
        self.per_episode.get(&index).unwrap_or(&self.default)
    }
}

const COLUMNS: [&str; 5] = ["episode_index", "label", "fault_mode", "fault_onset_step", "success"];

fn parse_csv(file: &Path, text: &str, default: &EpisodeLabel) -> Result<BTreeMap<u64, EpisodeLabel>, LabelsError> {
    let bad = |line: usize, reason: String| LabelsError::Line { file: file.to_path_buf(), line, reason };
    let mut lines = text.lines().enumerate().filter(|(_, l)| !l.trim().is_empty() && !l.trim_start().starts_with('#'));
    let (header_line, header) = lines.next().ok_or_else(|| bad(1, "empty file: expected a header line".into()))?;
    let names: Vec<&str> = header.split(',').map(str::trim).collect();
    let mut at = [None; 5];
    for (i, n) in names.iter().enumerate() {
        let k = COLUMNS
            .iter()
            .position(|c| c == n)
            .ok_or_else(|| bad(header_line + 1, format!("unknown column {n:?} (columns: {})", COLUMNS.join(", "))))?;
        if at[k].replace(i).is_some() {
            return Err(bad(header_line + 1, format!("column {n:?} appears twice")));
        }
    }
    if at[0].is_none() {
        return Err(bad(header_line + 1, "no episode_index column".into()));
    }
    let mut out = BTreeMap::new();
    for (i, line) in lines {
        let n = i + 1;
        let cells: Vec<&str> = line.split(',').map(str::trim).collect();
        if cells.len() != names.len() {
            return Err(bad(n, format!("{} cells, the header has {}", cells.len(), names.len())));
        }
        let get = |k: usize| at[k].map(|i| cells[i]).filter(|c| !c.is_empty());
        let index_text = get(0).ok_or_else(|| bad(n, "episode_index is empty".into()))?;
        let index: u64 = index_text
            .parse()
            .map_err(|_| bad(n, format!("episode_index {index_text:?} is not a non-negative integer")))?;
        let label = match get(1) {
            None => default.label,
            Some(l) => Label::parse(l).ok_or_else(|| bad(n, format!("label {l:?}: must be nominal or failure")))?,
        };
        let fault_mode = match (label, get(2)) {
            (Label::Nominal, None | Some("none")) => "none".to_string(),
            (Label::Nominal, Some(m)) => return Err(bad(n, format!("fault_mode {m:?} on a nominal episode"))),
            (Label::Failure, Some(m)) => m.to_string(),
            (Label::Failure, None) if default.label == Label::Failure => default.fault_mode.clone(),
            (Label::Failure, None) => UNKNOWN_FAULT.to_string(),
        };
        let fault_onset_frame = get(3)
            .map(|v| v.parse::<u64>().map_err(|_| bad(n, format!("fault_onset_step {v:?} is not a frame index"))))
            .transpose()?;
        if let (Label::Nominal, Some(f)) = (label, fault_onset_frame) {
            return Err(bad(n, format!("fault_onset_step {f} on a nominal episode")));
        }
        let success = match get(4) {
            None => None,
            Some("true" | "1") => Some(true),
            Some("false" | "0") => Some(false),
            Some(other) => return Err(bad(n, format!("success {other:?}: must be true or false (or 1 or 0)"))),
        };
        let entry = EpisodeLabel { label, fault_mode, fault_onset_frame, success };
        if out.insert(index, entry).is_some() {
            return Err(bad(n, format!("episode_index {index} is listed twice")));
        }
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)] // a test: a failed unwrap is a failed test
    use super::*;

    fn csv(text: &str) -> Result<BTreeMap<u64, EpisodeLabel>, LabelsError> {
        parse_csv(Path::new("labels.csv"), text, &Labels::from_flags(None, None).unwrap().default)
    }

    #[test]
    fn the_csv_overrides_the_flags() {
        let m = csv("# comment\nfault_onset_step,episode_index,label,fault_mode,success\n\n40,7,failure,slip,false\n,2,,,true\n")
            .unwrap();
        assert_eq!(
            m[&7],
            EpisodeLabel {
                label: Label::Failure,
                fault_mode: "slip".into(),
                fault_onset_frame: Some(40),
                success: Some(false)
            }
        );
        assert_eq!(m[&2].label, Label::Nominal);
        assert_eq!(m[&2].success, Some(true));
        assert_eq!(csv("episode_index,label\n3,failure\n").unwrap()[&3].fault_mode, UNKNOWN_FAULT);
    }

    #[test]
    fn bad_lines_are_named() {
        let e = csv("episode_index,label\n1,broken\n").unwrap_err().to_string();
        assert_eq!(e, "labels.csv: line 2: label \"broken\": must be nominal or failure");
        let e = csv("episode,label\n").unwrap_err().to_string();
        assert!(e.contains("line 1: unknown column \"episode\""), "{e}");
        let e = csv("episode_index,label,fault_mode\n1,nominal,slip\n").unwrap_err().to_string();
        assert!(e.contains("line 2: fault_mode \"slip\" on a nominal episode"), "{e}");
        let e = csv("episode_index,label,fault_onset_step\n1,nominal,30\n").unwrap_err().to_string();
        assert!(e.contains("line 2: fault_onset_step 30 on a nominal episode"), "{e}");
        let e = csv("episode_index\n1\n1\n").unwrap_err().to_string();
        assert!(e.contains("line 3: episode_index 1 is listed twice"), "{e}");
        let e = csv("episode_index,label\n1\n").unwrap_err().to_string();
        assert!(e.contains("line 2: 1 cells, the header has 2"), "{e}");
    }

    #[test]
    fn flags_must_agree() {
        assert!(Labels::from_flags(Some(Label::Nominal), Some("slip")).is_err());
        let l = Labels::from_flags(Some(Label::Failure), Some("slip")).unwrap();
        assert_eq!(l.of(3).fault_mode, "slip");
    }
}
