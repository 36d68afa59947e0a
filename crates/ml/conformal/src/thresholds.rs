//! The thresholds file that `wmwatch calibrate` writes and the alerter reads.

use std::path::Path;

use serde::{Deserialize, Serialize};

use crate::{FilterSpec, FilterStart};

/// One score's calibrated threshold.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Threshold {
    /// Score name.
    pub score: String,
    /// Miscoverage level.
    pub alpha: f64,
    /// The threshold on the trajectory statistic (and, live, on the filtered score).
    pub threshold: f64,
    /// Calibration trajectories it was fitted on.
    pub n: usize,
    /// Triangular filter window.
    pub window: usize,
    /// How the filter starts an episode. A file written before this field existed was fitted
    /// with the renormalised start, hence that default when it is absent.
    #[serde(default = "renormalised")]
    pub start: FilterStart,
}

fn renormalised() -> FilterStart {
    FilterStart::Renormalised
}

impl Threshold {
    /// The filter this threshold was fitted with (and the alerter must run).
    pub fn filter(&self) -> FilterSpec {
        FilterSpec { window: self.window, start: self.start }
    }
}

/// The thresholds file.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ThresholdsFile {
    /// Format version, 1.
    pub format_version: u32,
    /// The data set folder.
    pub dataset: String,
    /// The model folder.
    pub model: String,
    /// Hash of the model's weights: an alerter refuses scores of another model.
    pub model_hash: String,
    /// One entry per score.
    pub thresholds: Vec<Threshold>,
}

impl ThresholdsFile {
    /// The model hash as the number score samples carry (`None` if `model_hash` is not hex).
    pub fn model_hash(&self) -> Option<u64> {
        u64::from_str_radix(&self.model_hash, 16).ok()
    }

    /// Reads and checks a thresholds file.
    pub fn load(path: &Path) -> Result<Self, ThresholdsError> {
        let file = path.display().to_string();
        let text =
            std::fs::read(path).map_err(|e| ThresholdsError::Read { file: file.clone(), reason: e.to_string() })?;
        let t: Self = serde_json::from_slice(&text)
            .map_err(|e| ThresholdsError::Read { file: file.clone(), reason: e.to_string() })?;
        if t.format_version != 1 {
            return Err(ThresholdsError::Version { file, found: t.format_version });
        }
        if t.thresholds.is_empty() {
            return Err(ThresholdsError::Empty { file });
        }
        if t.model_hash().is_none() {
            return Err(ThresholdsError::Field {
                file,
                score: String::new(),
                field: "model_hash (must be hex, at most 16 digits)",
            });
        }
        for th in &t.thresholds {
            let bad =
                |field: &'static str| ThresholdsError::Field { file: file.clone(), score: th.score.clone(), field };
            if !(th.alpha > 0.0 && th.alpha < 1.0) {
                return Err(bad("alpha (must be in (0, 1))"));
            }
            if !th.threshold.is_finite() {
                return Err(bad("threshold (must be finite)"));
            }
            if th.window == 0 {
                return Err(bad("window (must be >= 1)"));
            }
        }
        Ok(t)
    }
}

/// Why a thresholds file is refused.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[non_exhaustive]
pub enum ThresholdsError {
    /// Unreadable or not the format.
    #[error("thresholds file {file}: {reason}")]
    Read {
        /// The file.
        file: String,
        /// The reader's or parser's message.
        reason: String,
    },
    /// Another format version.
    #[error("thresholds file {file}: format_version {found}, this build reads 1")]
    Version {
        /// The file.
        file: String,
        /// The version found.
        found: u32,
    },
    /// No thresholds.
    #[error("thresholds file {file}: no thresholds")]
    Empty {
        /// The file.
        file: String,
    },
    /// A field out of range.
    #[error("thresholds file {file}: score {score}: bad {field}")]
    Field {
        /// The file.
        file: String,
        /// The score.
        score: String,
        /// The field and its rule.
        field: &'static str,
    },
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A scratch file holding `text`, removed when the returned guard drops.
    fn write(name: &str, text: &str) -> tempfile::NamedTempFile {
        let mut f = tempfile::Builder::new().prefix("wmwatch-th-").suffix(&format!("-{name}")).tempfile().unwrap();
        std::io::Write::write_all(&mut f, text.as_bytes()).unwrap();
        f
    }

    #[test]
    fn bad_files_are_refused_with_the_field_named() {
        let ok = r#"{"format_version":1,"dataset":"d","model":"m","model_hash":"ab","thresholds":[{"score":"s","alpha":0.15,"threshold":1.0,"n":7,"window":50}]}"#;
        assert_eq!(ThresholdsFile::load(write("ok.json", ok).path()).unwrap().thresholds[0].n, 7);
        let alpha = ok.replace("0.15", "1.5");
        let e = ThresholdsFile::load(write("alpha.json", &alpha).path()).unwrap_err();
        assert!(matches!(&e, ThresholdsError::Field { field, .. } if field.starts_with("alpha")), "{e}");
        let version = ok.replace("\"format_version\":1", "\"format_version\":2");
        assert!(matches!(
            ThresholdsFile::load(write("v.json", &version).path()),
            Err(ThresholdsError::Version { found: 2, .. })
        ));
        let e = ThresholdsFile::load(write("junk.json", "{").path()).unwrap_err().to_string();
        assert!(e.contains("junk.json"), "{e}");
    }
}
