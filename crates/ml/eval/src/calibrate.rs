//! Calibration from score series: the paper's per-score thresholds on the filtered score, and
//! the deployment detectors ([`wmwatch_conformal::detector`]), as `wmwatch calibrate` and
//! `wmwatch eval` fit them.

use wmwatch_conformal::detector::{Detector, DetectorSpec, EpisodeSeries, FitDetectorError, fit_detector};
use wmwatch_conformal::thresholds::Threshold;
use wmwatch_conformal::{CalibrateError, FilterSpec, TriangularFilter, conformal_threshold};

use crate::{EpisodeScores, leading_missing, present};

impl EpisodeSeries for EpisodeScores {
    fn steps(&self) -> usize {
        self.scores.values().map(Vec::len).max().unwrap_or(0)
    }

    fn series(&self, name: &str) -> Option<&[Option<f64>]> {
        self.scores.get(name).map(Vec::as_slice)
    }
}

/// Why a score's threshold cannot be fitted.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("score {score}")]
pub struct ScoreThresholdError {
    /// The score.
    pub score: String,
    /// Why.
    #[source]
    pub source: CalibrateError,
}

/// The paper's rule for each of `names`: the conformal threshold at `alpha` of the trajectory
/// statistics (maximum of the filtered score) of the `calibration` episodes.
pub fn score_thresholds(
    calibration: &[&EpisodeScores],
    names: &[String],
    alpha: f64,
    filter: FilterSpec,
) -> Result<Vec<Threshold>, ScoreThresholdError> {
    names
        .iter()
        .map(|name| {
            let stats: Vec<f64> = calibration.iter().filter_map(|e| e.statistic(name, filter)).collect();
            let threshold = conformal_threshold(&stats, alpha)
                .map_err(|source| ScoreThresholdError { score: name.clone(), source })?;
            Ok(Threshold {
                score: name.clone(),
                alpha,
                threshold,
                n: stats.len(),
                window: filter.window,
                start: filter.start,
            })
        })
        .collect()
}

/// A deployment detector fitted on `reference` nominal episodes (its standardisation) and
/// `calibration` ones (its thresholds).
pub fn detector(
    spec: &DetectorSpec,
    reference: &[&EpisodeScores],
    calibration: &[&EpisodeScores],
) -> Result<Detector, FitDetectorError> {
    fit_detector(spec, reference, calibration)
}

/// The detector statistic of an episode, one value per episode step (above
/// [`Detector::THRESHOLD`]: an alarm).
pub fn detector_statistic(d: &Detector, e: &EpisodeScores) -> Vec<f64> {
    d.statistic(e.steps(), &|name| e.series(name))
}

/// A score's filtered series, one value per episode step (`NaN` before the score exists): the
/// statistic the alerter compares with a [`Threshold`].
pub fn filtered_series(e: &EpisodeScores, score: &str, filter: FilterSpec) -> Option<Vec<f64>> {
    let raw = e.scores.get(score)?;
    let lead = leading_missing(raw);
    let mut out = vec![f64::NAN; lead];
    out.extend(TriangularFilter::apply(filter, &present(raw)));
    Some(out)
}

#[cfg(test)]
mod tests {
    use std::collections::BTreeMap;

    use wmwatch_dataset::{Label, Split};

    use super::*;

    fn episode(series: &[Option<f64>]) -> EpisodeScores {
        EpisodeScores {
            id: "e".into(),
            split: Some(Split::Calibration),
            label: Label::Nominal,
            fault_mode: "none".into(),
            fault_onset_step: None,
            first_evidence_step: None,
            fps: 10.0,
            scores: BTreeMap::from([("s".to_string(), series.to_vec())]),
        }
    }

    #[test]
    fn score_thresholds_are_the_conformal_quantile_of_the_filtered_maxima() {
        let eps: Vec<EpisodeScores> = (1..=10).map(|i| episode(&[None, Some(f64::from(i))])).collect();
        let cal: Vec<&EpisodeScores> = eps.iter().collect();
        // Window 1: the statistic is the maximum; alpha 0.3 on 10: the 8th smallest.
        let t = score_thresholds(&cal, &["s".into()], 0.3, FilterSpec::window(1)).unwrap();
        assert_eq!((t[0].threshold, t[0].n, t[0].window), (8.0, 10, 1));
        let e = score_thresholds(&cal, &["s".into()], 0.05, FilterSpec::window(1)).unwrap_err();
        assert_eq!(e.score, "s");
        // The filtered series keeps the episode's steps: NaN where the score is missing.
        let f = filtered_series(&eps[0], "s", FilterSpec::window(1)).unwrap();
        assert!(f[0].is_nan() && f[1] == 1.0);
        assert!(filtered_series(&eps[0], "t", FilterSpec::window(1)).is_none());
    }
}
