//! Calibration from score series: the paper's per-score thresholds on the filtered score, and
//! the deployment detectors ([`wmwatch_conformal::detector`]), as `wmwatch calibrate` and
//! `wmwatch eval` fit them.

use wmwatch_conformal::detector::{
    AGENT_MOTION, ChannelSpec, Detector, DetectorSpec, EpisodeSeries, FitDetectorError, LATENT_MOTION, fit_detector,
};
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

/// Why a detector cannot be made from the scores a model provides.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum DetectorSpecError {
    /// A channel that does not parse.
    #[error("channel {channel}: {reason}")]
    Parse {
        /// The channel as given.
        channel: String,
        /// Why it does not parse.
        reason: String,
    },
    /// A channel over a score the model does not provide.
    #[error("channel {channel}: the model provides no such score (it has {provided})")]
    Missing {
        /// The channel as given.
        channel: String,
        /// The scores there are, comma-separated.
        provided: String,
    },
    /// No motion measurements (the scores of an older scorer) or no channel left.
    #[error("the model's scores have no motion measurements or no detector channel: a model of an older scorer?")]
    NoMotion,
}

/// The deployment detector to fit at `alpha` over the scores `provided`: the default channels
/// whose scores are there, or the `channels` given (`SCORE:spike`, `SCORE:cusumDRIFT`,
/// `stillness`), each checked against `provided`.
pub fn detector_spec(alpha: f64, provided: &[String], channels: &[String]) -> Result<DetectorSpec, DetectorSpecError> {
    let has = |c: &ChannelSpec| match c {
        ChannelSpec::Spike { score } | ChannelSpec::Cusum { score, .. } => provided.contains(score),
        ChannelSpec::Stillness => provided.iter().any(|p| p == LATENT_MOTION),
    };
    let mut spec = DetectorSpec::default_at(alpha);
    if channels.is_empty() {
        spec.channels.retain(has);
    } else {
        spec.channels = Vec::new();
        for c in channels {
            let ch = ChannelSpec::parse(c).map_err(|reason| DetectorSpecError::Parse { channel: c.clone(), reason })?;
            if !has(&ch) {
                return Err(DetectorSpecError::Missing { channel: c.clone(), provided: provided.join(", ") });
            }
            spec.channels.push(ch);
        }
    }
    if !provided.iter().any(|p| p == AGENT_MOTION) || spec.channels.is_empty() {
        return Err(DetectorSpecError::NoMotion);
    }
    Ok(spec)
}

/// A score asked for that nobody provides.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("{name}: neither the model nor a baseline provides it (they have {provided})")]
pub struct UnknownScoreError {
    /// The score asked for.
    pub name: String,
    /// The scores there are, comma-separated.
    pub provided: String,
}

/// The scores to calibrate with the paper's rule: those `requested` (`all`: every one) among
/// those `provided`, the motion measurements (not scores) left out.
pub fn rule_scores(provided: &[String], requested: &[String]) -> Result<Vec<String>, UnknownScoreError> {
    let scores: Vec<String> =
        provided.iter().filter(|p| ![AGENT_MOTION, LATENT_MOTION].contains(&p.as_str())).cloned().collect();
    if requested.iter().any(|n| n == "all") {
        return Ok(scores);
    }
    match requested.iter().find(|n| !scores.contains(n)) {
        Some(n) => Err(UnknownScoreError { name: n.clone(), provided: scores.join(", ") }),
        None => Ok(requested.to_vec()),
    }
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

    fn names(v: &[&str]) -> Vec<String> {
        v.iter().map(|s| s.to_string()).collect()
    }

    #[test]
    fn the_detector_keeps_the_default_channels_the_model_provides() {
        let provided = names(&["wm_surprise", AGENT_MOTION, LATENT_MOTION]);
        let spec = detector_spec(0.01, &provided, &[]).unwrap();
        // stillness, the three wm_surprise channels and the scene's jump; wm_disagreement is
        // not provided.
        assert_eq!(spec.channels.len(), 5, "{:?}", spec.channels);
        assert!(spec.channels.contains(&ChannelSpec::Stillness));
        assert!(spec.channels.contains(&ChannelSpec::Spike { score: LATENT_MOTION.into() }));
        let one = detector_spec(0.01, &provided, &names(&["wm_surprise:spike"])).unwrap();
        assert_eq!(one.channels, [ChannelSpec::Spike { score: "wm_surprise".into() }]);
        let e = detector_spec(0.01, &provided, &names(&["wm_disagreement:spike"])).unwrap_err();
        assert!(matches!(e, DetectorSpecError::Missing { .. }), "{e}");
        assert!(matches!(detector_spec(0.01, &provided, &names(&["x:y"])), Err(DetectorSpecError::Parse { .. })));
        // Without motion measurements, no detector.
        let old = names(&["wm_surprise", "wm_disagreement"]);
        assert_eq!(detector_spec(0.01, &old, &[]), Err(DetectorSpecError::NoMotion));
    }

    #[test]
    fn rule_scores_leave_the_measurements_out_and_name_an_unknown_score() {
        let provided = names(&["wm_uncertainty", AGENT_MOTION, "logpzo", LATENT_MOTION]);
        assert_eq!(rule_scores(&provided, &names(&["all"])).unwrap(), names(&["wm_uncertainty", "logpzo"]));
        assert_eq!(rule_scores(&provided, &names(&["logpzo"])).unwrap(), names(&["logpzo"]));
        let e = rule_scores(&provided, &names(&[AGENT_MOTION])).unwrap_err();
        assert_eq!(e.name, AGENT_MOTION);
        assert_eq!(e.provided, "wm_uncertainty, logpzo");
    }
}
