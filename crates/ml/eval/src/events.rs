//! Event-level evaluation: what an operator meets, beside the paper's Table I.
//!
//! Table I classifies whole trajectories: the maximum of the filtered score against a threshold,
//! wherever in the episode it falls. A monitor is judged by its alarms instead: an alarm raised
//! before a fault's onset is a false alarm on that robot, not a catch, and a catch is worth
//! what its delay is. This module replays each episode's detection statistic through the
//! alerter's own alarm state machine ([`wmwatch_conformal::AlarmState`]) and reports, per fault
//! mode (and `mode@onset`):
//!
//! - the fraction of episodes with an alarm raised before the onset;
//! - the fraction with an alarm raised at or after the onset (detected), over all episodes and
//!   over those whose fault showed at all (a first evidence step, where the data set records it);
//! - the delay of that first alarm from the onset and from the first evidence (median and p90,
//!   seconds); an alarm after the onset but before the evidence is counted apart, and its
//!   negative delay from the evidence is kept in the quantiles;
//!
//! and, on the held-out nominal episodes the threshold was not fitted on, the fraction that raise
//! any alarm and the false alarms per robot-hour.

use serde::{Deserialize, Serialize};
use wmwatch_conformal::detector::{Detector, DetectorSpec, FitDetectorError};
use wmwatch_conformal::thresholds::ThresholdsFile;
use wmwatch_conformal::{CalibrateError, raised_at};

use crate::{EpisodeScores, EvalSet, ScoreFile};

/// The alerter's default hold before an alarm clears, in seconds.
pub const DEFAULT_CLEAR_AFTER_S: f64 = 2.0;

/// The median and 90th percentile of a set of delays, in seconds.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Delays {
    /// Median (mean of the middle two of an even count).
    pub median: f64,
    /// 90th percentile, nearest rank (`ceil(0.9 n)`-th smallest).
    pub p90: f64,
}

impl Delays {
    /// The quantiles of `v`; `None` when empty.
    pub fn of(v: &[f64]) -> Option<Self> {
        let median = crate::median(v.to_vec())?;
        let mut s = v.to_vec();
        s.sort_by(f64::total_cmp);
        let rank = ((0.9 * s.len() as f64).ceil() as usize).clamp(1, s.len());
        Some(Self { median, p90: s[rank - 1] })
    }
}

/// One row of the event table: a fault mode, or `mode@onset`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct EventRow {
    /// The mode or `mode@onset`.
    pub group: String,
    /// Episodes in the row.
    pub episodes: usize,
    /// Episodes whose fault showed (with a first evidence step); `None` where the data set
    /// records no evidence for any of them.
    pub with_evidence: Option<usize>,
    /// Fraction of episodes with an alarm raised before the onset.
    pub alarm_before_onset: f64,
    /// Fraction of episodes with an alarm raised at or after the onset.
    pub detected: f64,
    /// Of the episodes whose fault showed, the fraction with an alarm raised at or after the onset.
    pub detected_with_evidence: Option<f64>,
    /// Episodes whose first alarm at or after the onset came before the first evidence.
    pub before_evidence: usize,
    /// Delay of the first alarm at or after the onset, from the onset.
    pub delay_from_onset: Option<Delays>,
    /// The same from the first evidence (episodes with evidence).
    pub delay_from_evidence: Option<Delays>,
}

/// False alarms on held-out nominal episodes.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct NominalAlarms {
    /// Nominal episodes of the evaluation split.
    pub episodes: usize,
    /// Fraction of them that raise at least one alarm.
    pub with_alarm: f64,
    /// Alarms raised on them in all.
    pub alarms: usize,
    /// Their length in hours.
    pub hours: f64,
    /// Alarms per robot-hour.
    pub per_robot_hour: f64,
}

/// The event table of one detection statistic at one threshold.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct EventReport {
    /// The statistic's name (a score or a detector rule).
    pub statistic: String,
    /// The threshold the alarms were raised against.
    pub threshold: f64,
    /// The alpha it was calibrated at.
    pub alpha: f64,
    /// Seconds below the threshold before an alarm clears.
    pub clear_after_s: f64,
    /// False alarms on held-out nominal episodes.
    pub nominal: NominalAlarms,
    /// Per fault mode, then per `mode@onset` where a mode has several onsets.
    pub rows: Vec<EventRow>,
}

/// What a faulty episode's alarms say about its fault: how many were raised before the onset
/// (false alarms on that robot) and the first raised at or after it (the detection).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Outcome {
    /// Alarms raised before the onset.
    pub before_onset: usize,
    /// The first alarm raised at or after the onset, if any.
    pub first_after: Option<u64>,
}

impl Outcome {
    /// The outcome of alarms raised at `alarms` (steps or frames, any order) for a fault from
    /// `onset` on.
    pub fn of(alarms: &[u64], onset: u64) -> Self {
        Self {
            before_onset: alarms.iter().filter(|&&t| t < onset).count(),
            first_after: alarms.iter().copied().filter(|&t| t >= onset).min(),
        }
    }
}

/// The alarms one episode raises, as episode steps.
fn alarms(e: &EpisodeScores, statistic: &[f64], threshold: f64, clear_after_s: f64) -> Vec<usize> {
    raised_at(statistic, threshold, e.fps, clear_after_s)
}

/// Replays every episode of `set` through the alerter's alarm logic: `statistic(e)` is the
/// episode's detection statistic, one value per episode step (`NaN` where it does not exist),
/// compared with `threshold`. Episodes for which `statistic` gives `None` are left out.
pub fn evaluate_events(
    set: &EvalSet<'_>,
    name: &str,
    statistic: &dyn Fn(&EpisodeScores) -> Option<Vec<f64>>,
    threshold: f64,
    alpha: f64,
    clear_after_s: f64,
) -> EventReport {
    let held_out: Vec<&EpisodeScores> = set.evaluation_nominal();
    let (mut with_alarm, mut n_alarms, mut seconds, mut n_nominal) = (0usize, 0usize, 0.0f64, 0usize);
    for e in held_out {
        let Some(s) = statistic(e) else { continue };
        let a = alarms(e, &s, threshold, clear_after_s);
        n_nominal += 1;
        with_alarm += usize::from(!a.is_empty());
        n_alarms += a.len();
        seconds += s.len() as f64 / e.fps;
    }
    let hours = seconds / 3600.0;
    let nominal = NominalAlarms {
        episodes: n_nominal,
        with_alarm: with_alarm as f64 / n_nominal.max(1) as f64,
        alarms: n_alarms,
        hours,
        per_robot_hour: if hours > 0.0 { n_alarms as f64 / hours } else { f64::NAN },
    };
    // Per failure: (group membership is checked per row) the alarms relative to onset and evidence.
    struct Episode<'a> {
        e: &'a EpisodeScores,
        before_onset: bool,
        first_after: Option<u64>,
    }
    let outcomes: Vec<Episode<'_>> = set
        .failures
        .iter()
        .filter_map(|&e| {
            let s = statistic(e)?;
            let a: Vec<u64> = alarms(e, &s, threshold, clear_after_s).into_iter().map(|t| t as u64).collect();
            let o = Outcome::of(&a, e.fault_onset_step.unwrap_or(0));
            Some(Episode { e, before_onset: o.before_onset > 0, first_after: o.first_after })
        })
        .collect();
    let rows = set
        .groups
        .iter()
        .map(|g| {
            let os: Vec<&Episode<'_>> = outcomes.iter().filter(|o| EvalSet::in_group(o.e, g)).collect();
            let n = os.len().max(1) as f64;
            let evidenced: Vec<&&Episode<'_>> = os.iter().filter(|o| o.e.first_evidence_step.is_some()).collect();
            let any_evidence = os.iter().any(|o| o.e.first_evidence_step.is_some());
            let (mut from_onset, mut from_evidence, mut before_evidence) = (vec![], vec![], 0);
            for o in &os {
                let Some(t) = o.first_after else { continue };
                let onset = o.e.fault_onset_step.unwrap_or(0) as f64;
                from_onset.push((t as f64 - onset) / o.e.fps);
                if let Some(ev) = o.e.first_evidence_step {
                    from_evidence.push((t as f64 - ev as f64) / o.e.fps);
                    before_evidence += usize::from(t < ev);
                }
            }
            EventRow {
                group: g.clone(),
                episodes: os.len(),
                with_evidence: any_evidence.then_some(evidenced.len()),
                alarm_before_onset: os.iter().filter(|o| o.before_onset).count() as f64 / n,
                detected: os.iter().filter(|o| o.first_after.is_some()).count() as f64 / n,
                detected_with_evidence: any_evidence.then(|| {
                    evidenced.iter().filter(|o| o.first_after.is_some()).count() as f64 / evidenced.len().max(1) as f64
                }),
                before_evidence,
                delay_from_onset: Delays::of(&from_onset),
                delay_from_evidence: Delays::of(&from_evidence),
            }
        })
        .collect();
    EventReport { statistic: name.to_string(), threshold, alpha, clear_after_s, nominal, rows }
}

/// The event tables of every rule of a thresholds file (its detectors first, then its
/// per-score thresholds) over the episodes of `set`.
pub fn apply_thresholds(set: &EvalSet<'_>, file: &ThresholdsFile, clear_after_s: f64) -> Vec<EventReport> {
    let detectors = file.detectors.iter().map(|d| {
        let stat = |e: &EpisodeScores| Some(crate::detector_statistic(d, e));
        evaluate_events(set, &d.name, &stat, Detector::THRESHOLD, d.alpha, clear_after_s)
    });
    let scores = file.thresholds.iter().map(|t| {
        let stat = |e: &EpisodeScores| crate::filtered_series(e, &t.score, t.filter());
        evaluate_events(set, &t.score, &stat, t.threshold, t.alpha, clear_after_s)
    });
    detectors.chain(scores).collect()
}

/// Why a data set cannot be judged by a thresholds file.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum JudgeError {
    /// The thresholds were fitted on another model's scores.
    #[error("thresholds of model {thresholds}, scores of model {scores}: the alerter would refuse them")]
    ModelMismatch {
        /// The thresholds file's model hash.
        thresholds: String,
        /// The scores' model hash.
        scores: String,
    },
    /// Neither a held-out nominal episode nor a failure episode.
    #[error("no episodes to judge")]
    Empty,
}

/// `wmwatch eval --thresholds`: the event tables of a thresholds file's rules over the held-out
/// episodes of a scores file ([`EvalSet::held_out`]), after checking that both are of one model.
pub fn judge(
    file: &ScoreFile,
    thresholds: &ThresholdsFile,
    clear_after_s: f64,
) -> Result<Vec<EventReport>, JudgeError> {
    if file.model_hash != thresholds.model_hash {
        return Err(JudgeError::ModelMismatch {
            thresholds: thresholds.model_hash.clone(),
            scores: file.model_hash.clone(),
        });
    }
    let set = EvalSet::held_out(file);
    if set.nominal.is_empty() && set.failures.is_empty() {
        return Err(JudgeError::Empty);
    }
    Ok(apply_thresholds(&set, thresholds, clear_after_s))
}

/// The deployment detector fitted on `reference` (its standardisation) and the calibration
/// split of `set` (its thresholds), with its event table over `set`. A calibration split too
/// small for the detector's alpha per channel is `Ok(Err(why))`: the detector is left out with
/// that note, the rest of an evaluation goes on.
pub fn detector_events(
    set: &EvalSet<'_>,
    spec: &DetectorSpec,
    reference: &[&EpisodeScores],
    clear_after_s: f64,
) -> Result<Result<(Detector, EventReport), String>, FitDetectorError> {
    match crate::detector(spec, reference, &set.calibration) {
        Ok(d) => {
            let stat = |e: &EpisodeScores| Some(crate::detector_statistic(&d, e));
            let events = evaluate_events(set, &d.name, &stat, Detector::THRESHOLD, spec.alpha, clear_after_s);
            Ok(Ok((d, events)))
        }
        Err(e @ FitDetectorError::Calibrate { source: CalibrateError::TooFew { .. }, .. }) => {
            let mut why = e.to_string();
            let mut source = std::error::Error::source(&e);
            while let Some(s) = source {
                why.push_str(&format!(": {s}"));
                source = s.source();
            }
            Ok(Err(format!("The deployment detector was left out: {why}.")))
        }
        Err(e) => Err(e),
    }
}

#[cfg(test)]
mod tests {
    use std::collections::BTreeMap;

    use super::*;
    use crate::ScoreFile;
    use wmwatch_dataset::{Label, Split};

    fn episode(
        id: &str,
        split: Split,
        mode: &str,
        onset: Option<u64>,
        evidence: Option<u64>,
        s: &[f64],
    ) -> EpisodeScores {
        EpisodeScores {
            id: id.into(),
            split: Some(split),
            label: if mode == "nominal" { Label::Nominal } else { Label::Failure },
            fault_mode: mode.into(),
            fault_onset_step: onset,
            first_evidence_step: evidence,
            fps: 10.0,
            scores: BTreeMap::from([("s".to_string(), s.iter().map(|&v| Some(v)).collect())]),
        }
    }

    #[test]
    fn alarms_before_the_onset_are_false_alarms_and_delays_count_from_onset_and_evidence() {
        let f = ScoreFile {
            model: String::new(),
            model_hash: String::new(),
            dataset: String::new(),
            episodes: vec![
                episode("c", Split::Calibration, "nominal", None, None, &[0.0; 20]),
                // One held-out nominal alarm (36000 steps would be an hour; 20 steps are 2 s).
                episode("n1", Split::Evaluation, "nominal", None, None, &[0.0, 2.0, 0.0, 0.0]),
                episode("n2", Split::Evaluation, "nominal", None, None, &[0.0; 4]),
                // Onset 3, evidence 5: raised at 7 -> 0.4 s from onset, 0.2 s from evidence.
                episode("a", Split::Evaluation, "f", Some(3), Some(5), &[0., 0., 0., 0., 0., 0., 0., 2., 2.]),
                // Raised at 1, before the onset, and never cleared (hold 2 s): a false alarm
                // and no detection.
                episode("b", Split::Evaluation, "f", Some(3), Some(3), &[0., 2., 0., 2., 2., 2.]),
                // Raised at 4 after the onset, before the evidence at 6: -0.2 s.
                episode("c2", Split::Evaluation, "f", Some(2), Some(6), &[0., 0., 0., 0., 2.]),
                // A fault that never showed and was not caught.
                episode("d", Split::Evaluation, "f", Some(2), None, &[0.0; 6]),
            ],
        };
        let set = EvalSet::new(&f).unwrap();
        let stat = |e: &EpisodeScores| Some(crate::present(&e.scores["s"]));
        let r = evaluate_events(&set, "s", &stat, 1.0, 0.5, 2.0);
        assert_eq!(r.nominal.episodes, 2);
        assert_eq!((r.nominal.with_alarm, r.nominal.alarms), (0.5, 1));
        assert!((r.nominal.hours - 0.8 / 3600.0).abs() < 1e-12);
        assert!((r.nominal.per_robot_hour - 4500.0).abs() < 1e-6);
        let row = &r.rows[0];
        assert_eq!((row.group.as_str(), row.episodes, row.with_evidence), ("f", 4, Some(3)));
        assert_eq!(row.alarm_before_onset, 0.25);
        assert_eq!(row.detected, 0.5);
        assert_eq!(row.detected_with_evidence, Some(2.0 / 3.0));
        assert_eq!(row.before_evidence, 1);
        // From onset: 0.4 and 0.2 s; from evidence: 0.2 and -0.2 s.
        let d = row.delay_from_onset.unwrap();
        assert!((d.median - 0.3).abs() < 1e-12 && (d.p90 - 0.4).abs() < 1e-12, "{d:?}");
        let d = row.delay_from_evidence.unwrap();
        assert!(d.median.abs() < 1e-12 && (d.p90 - 0.2).abs() < 1e-12, "{d:?}");
    }

    #[test]
    fn thresholds_fitted_elsewhere_judge_a_file_of_nominal_episodes() {
        use wmwatch_conformal::thresholds::Threshold;
        let f = ScoreFile {
            model: String::new(),
            model_hash: String::new(),
            dataset: String::new(),
            episodes: vec![
                episode("n1", Split::Evaluation, "nominal", None, None, &[0.0, 2.0, 0.0]),
                episode("n2", Split::Evaluation, "nominal", None, None, &[0.0; 3]),
                // A calibration episode is never held out.
                episode("c", Split::Calibration, "nominal", None, None, &[5.0; 3]),
            ],
        };
        let set = EvalSet::held_out(&f);
        assert!(set.failures.is_empty() && set.groups.is_empty());
        let th = ThresholdsFile {
            format_version: 1,
            dataset: String::new(),
            model: String::new(),
            model_hash: "0".into(),
            thresholds: vec![Threshold {
                score: "s".into(),
                alpha: 0.01,
                threshold: 1.0,
                n: 400,
                window: 1,
                start: wmwatch_conformal::FilterStart::ZeroPadded,
            }],
            detectors: vec![],
        };
        let r = apply_thresholds(&set, &th, 2.0);
        assert_eq!(r.len(), 1);
        assert_eq!((r[0].statistic.as_str(), r[0].nominal.episodes, r[0].nominal.alarms), ("s", 2, 1));
        assert_eq!(r[0].nominal.with_alarm, 0.5);
    }

    #[test]
    fn an_outcome_splits_false_alarms_from_the_detection() {
        assert_eq!(Outcome::of(&[12, 3, 40, 25], 20), Outcome { before_onset: 2, first_after: Some(25) });
        assert_eq!(Outcome::of(&[3], 20), Outcome { before_onset: 1, first_after: None });
        assert_eq!(Outcome::of(&[20], 20), Outcome { before_onset: 0, first_after: Some(20) });
    }

    #[test]
    fn p90_is_the_nearest_rank() {
        let v: Vec<f64> = (1..=10).map(f64::from).collect();
        assert_eq!(Delays::of(&v), Some(Delays { median: 5.5, p90: 9.0 }));
        assert_eq!(Delays::of(&[3.0]), Some(Delays { median: 3.0, p90: 3.0 }));
        assert_eq!(Delays::of(&[]), None);
    }
}
