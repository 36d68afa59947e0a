//! `scores.json`: every episode's non-conformity score series, as `wmwatch score` and
//! `wmwatch eval` write it.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};
use wmwatch_conformal::FilterSpec;
use wmwatch_dataset::{Label, Split};

/// The file name `wmwatch score` and `wmwatch eval` write into their output folder.
pub const SCORES_FILE: &str = "scores.json";

/// One episode's score series.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct EpisodeScores {
    /// Episode id.
    pub id: String,
    /// Its split.
    pub split: Option<Split>,
    /// Nominal or failure.
    pub label: Label,
    /// Fault mode.
    pub fault_mode: String,
    /// Fault onset step.
    pub fault_onset_step: Option<u64>,
    /// The first step at which the fault can be seen, if the data set records it.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub first_evidence_step: Option<u64>,
    /// Steps per second.
    pub fps: f64,
    /// Per score name, one value per step (`null` where the score does not exist, e.g. the
    /// prediction error at step 0).
    pub scores: BTreeMap<String, Vec<Option<f64>>>,
}

impl EpisodeScores {
    /// The trajectory statistic of score `score` (the maximum of its filtered series, over the
    /// steps where it exists); `None` if the episode lacks the score.
    pub fn statistic(&self, score: &str, filter: FilterSpec) -> Option<f64> {
        self.scores.get(score).map(|s| wmwatch_conformal::trajectory_statistic(filter, &present(s)))
    }
}

/// `scores.json`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ScoreFile {
    /// The model folder.
    pub model: String,
    /// Hash of the model's weights (hex).
    pub model_hash: String,
    /// The data set folder.
    pub dataset: String,
    /// The episodes.
    pub episodes: Vec<EpisodeScores>,
}

/// Why a scores file cannot be read or written.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum ScoreFileError {
    /// The file cannot be read or written.
    #[error("{}", path.display())]
    Io {
        /// The file.
        path: PathBuf,
        /// What failed.
        #[source]
        source: std::io::Error,
    },
    /// The file is not a scores file.
    #[error("{}: not a scores file", path.display())]
    Parse {
        /// The file.
        path: PathBuf,
        /// What failed.
        #[source]
        source: serde_json::Error,
    },
}

impl ScoreFile {
    /// Reads a scores file.
    pub fn load(path: &Path) -> Result<Self, ScoreFileError> {
        let bytes = std::fs::read(path).map_err(|source| ScoreFileError::Io { path: path.into(), source })?;
        serde_json::from_slice(&bytes).map_err(|source| ScoreFileError::Parse { path: path.into(), source })
    }

    /// The nominal episodes of one split (e.g. the train split of a `--reference-scores` file).
    pub fn nominal_in(self, split: Split) -> Vec<EpisodeScores> {
        self.episodes.into_iter().filter(|e| e.split == Some(split) && e.label == Label::Nominal).collect()
    }

    /// Writes the file as compact JSON.
    pub fn save(&self, path: &Path) -> Result<(), ScoreFileError> {
        let bytes = serde_json::to_vec(self).expect("a score file serializes: its map keys are strings");
        std::fs::write(path, bytes).map_err(|source| ScoreFileError::Io { path: path.into(), source })
    }
}

/// A score series without its missing steps.
pub fn present(series: &[Option<f64>]) -> Vec<f64> {
    series.iter().flatten().copied().collect()
}

/// Missing steps at the start of a series: the episode step of `present(series)[t]` is
/// `t + leading_missing(series)` (scores are missing only at an episode's start).
pub fn leading_missing(series: &[Option<f64>]) -> usize {
    series.iter().take_while(|v| v.is_none()).count()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn episode() -> EpisodeScores {
        EpisodeScores {
            id: "ep-0".into(),
            split: Some(Split::Evaluation),
            label: Label::Failure,
            fault_mode: "friction-zero".into(),
            fault_onset_step: Some(5),
            first_evidence_step: None,
            fps: 10.0,
            scores: BTreeMap::from([("wm_uncertainty".to_string(), vec![None, Some(1.0), Some(0.5)])]),
        }
    }

    #[test]
    fn the_json_fields_are_the_files() {
        let file =
            ScoreFile { model: "m".into(), model_hash: "00ff".into(), dataset: "d".into(), episodes: vec![episode()] };
        let json = String::from_utf8(serde_json::to_vec(&file).unwrap()).unwrap();
        assert_eq!(
            json,
            r#"{"model":"m","model_hash":"00ff","dataset":"d","episodes":[{"id":"ep-0","split":"evaluation","label":"failure","fault_mode":"friction-zero","fault_onset_step":5,"fps":10.0,"scores":{"wm_uncertainty":[null,1.0,0.5]}}]}"#
        );
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join(SCORES_FILE);
        file.save(&path).unwrap();
        assert_eq!(std::fs::read_to_string(&path).unwrap(), json);
        assert_eq!(ScoreFile::load(&path).unwrap(), file);
        let e = ScoreFile::load(&dir.path().join("missing.json")).unwrap_err();
        assert!(matches!(e, ScoreFileError::Io { .. }), "{e}");
        std::fs::write(&path, "{}").unwrap();
        assert!(matches!(ScoreFile::load(&path), Err(ScoreFileError::Parse { .. })));
    }

    #[test]
    fn statistic_skips_missing_steps() {
        let e = episode();
        assert_eq!(present(&e.scores["wm_uncertainty"]), [1.0, 0.5]);
        assert_eq!(leading_missing(&e.scores["wm_uncertainty"]), 1);
        // Window 2, zero-padded (weights 2, 1 over 3): 2 * 1 / 3, then (2 * 0.5 + 1) / 3.
        let filter = FilterSpec::window(2);
        let s = e.statistic("wm_uncertainty", filter).unwrap();
        assert!((s - 2.0 / 3.0).abs() < 1e-12, "{s}");
        assert_eq!(e.statistic("random", filter), None);
    }
}
