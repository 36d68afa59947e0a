//! The thresholds file that `wmwatch calibrate` writes and the alerter reads: per-score
//! thresholds on the paper's filtered scores, and deployment detectors ([`crate::detector`]).

use std::path::Path;

use serde::{Deserialize, Serialize};

use crate::detector::{ChannelInput, Detector};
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
    /// One entry per score (the paper's rule: a threshold on the filtered score).
    pub thresholds: Vec<Threshold>,
    /// Deployment detectors: channels in the robot's motion context, a conformal threshold per
    /// channel (a file written before detectors existed has none).
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub detectors: Vec<Detector>,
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
        if t.thresholds.is_empty() && t.detectors.is_empty() {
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
        for d in &t.detectors {
            let bad = |field: &'static str| ThresholdsError::Field { file: file.clone(), score: d.name.clone(), field };
            if !(d.alpha > 0.0 && d.alpha < 1.0) {
                return Err(bad("alpha (must be in (0, 1))"));
            }
            if d.channels.is_empty() {
                return Err(bad("channels (at least one)"));
            }
            if !d.context.edges.windows(2).all(|w| w[0] < w[1]) || d.context.edges.iter().any(|e| !e.is_finite()) {
                return Err(bad("context.edges (finite and increasing)"));
            }
            let bins = d.context.bins();
            for c in &d.channels {
                if !c.threshold.is_finite() {
                    return Err(bad("channels[].threshold (must be finite)"));
                }
                let ok = match &c.input {
                    ChannelInput::Score { center, scale, .. } => {
                        center.len() == bins
                            && scale.len() == bins
                            && center.iter().all(|v| v.is_finite())
                            && scale.iter().all(|v| v.is_finite() && *v > 0.0)
                    }
                    ChannelInput::Stillness { floor, eps, .. } => {
                        floor.len() == bins && floor.iter().all(|v| v.is_finite() && *v >= 0.0) && *eps > 0.0
                    }
                };
                if !ok {
                    return Err(bad("channels[].input (one finite centre, positive scale or floor per context bin)"));
                }
            }
        }
        Ok(t)
    }

    /// Writes the file (pretty JSON, a newline at the end).
    pub fn save(&self, path: &Path) -> Result<(), ThresholdsError> {
        let text = serde_json::to_string_pretty(self).expect("a thresholds file serializes") + "\n";
        std::fs::write(path, text)
            .map_err(|e| ThresholdsError::Read { file: path.display().to_string(), reason: e.to_string() })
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

    #[test]
    fn a_detector_round_trips_and_a_bad_one_is_refused() {
        use crate::detector::{Accumulate, Channel, MotionContext};
        let d = Detector {
            name: "wm_event".into(),
            alpha: 0.01,
            n: 400,
            confidence: Some(0.9),
            reference: 148,
            context: MotionContext { measurement: "agent_motion".into(), edges: vec![0.0, 0.5], waiting: false },
            channels: vec![Channel {
                name: "s:spike".into(),
                input: ChannelInput::Score { score: "s".into(), center: vec![0.0; 3], scale: vec![1.0; 3] },
                accumulate: Accumulate::None,
                alpha: 0.01,
                threshold: 4.0,
            }],
        };
        let file = ThresholdsFile {
            format_version: 1,
            dataset: "d".into(),
            model: "m".into(),
            model_hash: "ab".into(),
            thresholds: vec![],
            detectors: vec![d],
        };
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("t.json");
        file.save(&path).unwrap();
        assert_eq!(ThresholdsFile::load(&path).unwrap(), file);
        let mut bad = file.clone();
        bad.detectors[0].channels[0].input =
            ChannelInput::Score { score: "s".into(), center: vec![0.0; 2], scale: vec![1.0; 3] };
        bad.save(&path).unwrap();
        let e = ThresholdsFile::load(&path).unwrap_err();
        assert!(
            matches!(&e, ThresholdsError::Field { score, field, .. } if score == "wm_event" && field.starts_with("channels[].input")),
            "{e}"
        );
    }
}
