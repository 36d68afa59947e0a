//! One method's evaluation on a score file: the delete-d jackknife accuracy of the paper's
//! Table I, and per fault mode the AUROC, detection rate and median detection delay.

use std::collections::BTreeMap;

use wmwatch_conformal::{self as conformal, CalibrateError, FilterSpec, JackknifeConfig};
use wmwatch_dataset::{Label, Split};

use crate::{EpisodeScores, MethodReport, ScoreFile};

/// How to evaluate.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct EvalSettings {
    /// Miscoverage level alpha.
    pub alpha: f64,
    /// Jackknife permutations.
    pub folds: usize,
    /// Seed of the permutations.
    pub seed: u64,
    /// The triangular filter of the trajectory statistic and of the alarms.
    pub filter: FilterSpec,
}

/// Why a method cannot be evaluated.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[non_exhaustive]
pub enum EvalError {
    /// The evaluation split has no failure episode.
    #[error("no failure episodes in the evaluation split")]
    NoFailures,
    /// An episode lacks the method's score.
    #[error("score {score}: episode {episode} does not have it")]
    MissingScore {
        /// The method.
        score: String,
        /// The episode.
        episode: String,
    },
    /// The jackknife's thresholds cannot be fitted on the held-out nominal trajectories.
    #[error("score {score}")]
    Jackknife {
        /// The method.
        score: String,
        /// Why.
        #[source]
        source: CalibrateError,
    },
    /// The threshold cannot be fitted on the calibration split.
    #[error("score {score}, calibration split")]
    Calibration {
        /// The method.
        score: String,
        /// Why.
        #[source]
        source: CalibrateError,
    },
}

/// The episodes of a score file that an evaluation uses, and the rows of its per-mode tables.
#[derive(Debug, Clone)]
pub struct EvalSet<'a> {
    /// Every nominal episode (the held-out ones: a score file of the calibration and
    /// evaluation splits).
    pub nominal: Vec<&'a EpisodeScores>,
    /// The nominal episodes of the calibration split.
    pub calibration: Vec<&'a EpisodeScores>,
    /// The failure episodes of the evaluation split.
    pub failures: Vec<&'a EpisodeScores>,
    /// The failures' fault modes, sorted.
    pub modes: Vec<String>,
    /// Rows of the per-mode tables: each fault mode, and where a mode starts at more than one
    /// onset, each `mode@onset` too (by onset).
    pub groups: Vec<String>,
}

/// `mode@onset` of a failure episode.
fn mode_at_onset(e: &EpisodeScores) -> String {
    format!("{}@{}", e.fault_mode, e.fault_onset_step.unwrap_or(0))
}

/// The fault modes of `failures`, sorted, and the report's rows: every mode, then `mode@onset`
/// for each mode with several onsets.
fn modes_and_groups(failures: &[&EpisodeScores]) -> (Vec<String>, Vec<String>) {
    let mut modes: Vec<String> = failures.iter().map(|e| e.fault_mode.clone()).collect();
    modes.sort();
    modes.dedup();
    let mut groups = modes.clone();
    for m in &modes {
        let mut onsets: Vec<String> =
            failures.iter().filter(|e| &e.fault_mode == m).map(|e| mode_at_onset(e)).collect();
        onsets.sort_by_key(|g| g.rsplit('@').next().and_then(|n| n.parse::<u64>().ok()));
        onsets.dedup();
        if onsets.len() > 1 {
            groups.extend(onsets);
        }
    }
    (modes, groups)
}

impl<'a> EvalSet<'a> {
    /// Sorts the episodes of `file`; an error if there is no failure to evaluate on.
    pub fn new(file: &'a ScoreFile) -> Result<Self, EvalError> {
        let nominal: Vec<&EpisodeScores> = file.episodes.iter().filter(|e| e.label == Label::Nominal).collect();
        let failures: Vec<&EpisodeScores> =
            file.episodes.iter().filter(|e| e.label == Label::Failure && e.split == Some(Split::Evaluation)).collect();
        let calibration = nominal.iter().copied().filter(|e| e.split == Some(Split::Calibration)).collect();
        if failures.is_empty() {
            return Err(EvalError::NoFailures);
        }
        let (modes, groups) = modes_and_groups(&failures);
        Ok(Self { nominal, calibration, failures, modes, groups })
    }

    /// The episodes of a file judged by thresholds fitted elsewhere (`wmwatch eval
    /// --thresholds`): every nominal episode outside a calibration split is held out, every
    /// failure evaluated whatever its split; a file of nominal episodes only is allowed.
    pub fn held_out(file: &'a ScoreFile) -> Self {
        let nominal: Vec<&EpisodeScores> = file.episodes.iter().filter(|e| e.label == Label::Nominal).collect();
        let failures: Vec<&EpisodeScores> = file.episodes.iter().filter(|e| e.label == Label::Failure).collect();
        let (modes, groups) = modes_and_groups(&failures);
        Self { nominal, calibration: Vec::new(), failures, modes, groups }
    }

    /// The held-out nominal episodes no threshold is fitted on: those of `nominal` outside the
    /// calibration split.
    pub fn evaluation_nominal(&self) -> Vec<&'a EpisodeScores> {
        self.nominal.iter().copied().filter(|e| e.split != Some(Split::Calibration)).collect()
    }

    /// Whether a failure episode belongs to the row `group` (its mode, or its `mode@onset`).
    pub fn in_group(e: &EpisodeScores, group: &str) -> bool {
        e.fault_mode == group || mode_at_onset(e) == group
    }

    /// Failure episodes per row of the per-mode tables.
    pub fn n_failure(&self) -> BTreeMap<String, usize> {
        self.groups.iter().map(|g| (g.clone(), self.failures.iter().filter(|e| Self::in_group(e, g)).count())).collect()
    }
}

/// The median (the mean of the middle two of an even count); `None` when empty.
pub fn median(mut v: Vec<f64>) -> Option<f64> {
    if v.is_empty() {
        return None;
    }
    v.sort_by(f64::total_cmp);
    let n = v.len();
    Some(if n % 2 == 1 { v[n / 2] } else { (v[n / 2 - 1] + v[n / 2]) / 2.0 })
}

/// Evaluates the method `score` (a score every episode of `set` has):
/// - accuracy: the jackknife over `settings.folds` half splits of the nominal episodes, with
///   every failure;
/// - per row of `set.groups`: the fraction of its episodes flagged (averaged over folds), the
///   AUROC of their trajectory statistics against every nominal one, and the median delay
///   from onset to the first alarm raised at or after it against the threshold fitted on the
///   calibration split (an alarm before the onset is a false alarm, not a detection).
pub fn evaluate_method(set: &EvalSet<'_>, score: &str, settings: &EvalSettings) -> Result<MethodReport, EvalError> {
    let filter = settings.filter;
    let stats = |episodes: &[&EpisodeScores]| -> Result<Vec<f64>, EvalError> {
        episodes
            .iter()
            .map(|e| {
                e.statistic(score, filter)
                    .ok_or_else(|| EvalError::MissingScore { score: score.into(), episode: e.id.clone() })
            })
            .collect()
    };
    let nom = stats(&set.nominal)?;
    let fail = stats(&set.failures)?;
    let jk_config = JackknifeConfig { folds: settings.folds, alpha: settings.alpha, seed: settings.seed };
    let jk = conformal::jackknife(&nom, &fail, jk_config)
        .map_err(|source| EvalError::Jackknife { score: score.into(), source })?;
    let cal = stats(&set.calibration)?;
    let cal_threshold = conformal::conformal_threshold(&cal, settings.alpha)
        .map_err(|source| EvalError::Calibration { score: score.into(), source })?;
    let mut detection_rate = BTreeMap::new();
    let mut auroc = BTreeMap::new();
    let (mut delay_steps, mut delay_seconds) = (BTreeMap::new(), BTreeMap::new());
    for g in &set.groups {
        let idx: Vec<usize> = (0..set.failures.len()).filter(|&k| EvalSet::in_group(set.failures[k], g)).collect();
        detection_rate.insert(g.clone(), idx.iter().map(|&k| jk.failure_flag_rate[k]).sum::<f64>() / idx.len() as f64);
        auroc.insert(g.clone(), conformal::auroc(&nom, &idx.iter().map(|&k| fail[k]).collect::<Vec<_>>()));
        let (mut steps, mut secs) = (vec![], vec![]);
        for &k in &idx {
            let e = set.failures[k];
            let onset = e.fault_onset_step.unwrap_or(0) as usize;
            let Some(series) = crate::filtered_series(e, score, filter) else { continue };
            let raised = conformal::raised_at(&series, cal_threshold, e.fps, crate::DEFAULT_CLEAR_AFTER_S);
            if let Some(t) = raised.into_iter().find(|&t| t >= onset) {
                let d = (t - onset) as f64;
                steps.push(d);
                secs.push(d / e.fps);
            }
        }
        delay_steps.insert(g.clone(), median(steps));
        delay_seconds.insert(g.clone(), median(secs));
    }
    Ok(MethodReport {
        score: score.into(),
        nominal: jk.nominal,
        failure: jk.failure,
        weighted: jk.weighted,
        fold_threshold: jk.threshold,
        calibration_threshold: cal_threshold,
        detection_rate,
        auroc,
        median_delay_steps: delay_steps,
        median_delay_seconds: delay_seconds,
        param_count: None,
        seconds_per_step: None,
    })
}

/// The scores of `order` (e.g. the scorer's score names) that every episode of `file` has, in
/// that order.
pub fn common_scores<'a>(file: &ScoreFile, order: &[&'a str]) -> Vec<&'a str> {
    order.iter().copied().filter(|n| file.episodes.iter().all(|e| e.scores.contains_key(*n))).collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn episode(id: &str, split: Split, mode: &str, onset: Option<u64>, series: &[Option<f64>]) -> EpisodeScores {
        let label = if mode == "nominal" { Label::Nominal } else { Label::Failure };
        EpisodeScores {
            id: id.into(),
            split: Some(split),
            label,
            fault_mode: mode.into(),
            fault_onset_step: onset,
            first_evidence_step: onset,
            fps: 10.0,
            scores: BTreeMap::from([("s".to_string(), series.to_vec())]),
        }
    }

    /// Window 1: the filtered series is the score itself and the statistic its maximum.
    fn file() -> ScoreFile {
        let nominal = |id: &str, split: Split, max: f64| episode(id, split, "nominal", None, &[Some(0.0), Some(max)]);
        ScoreFile {
            model: String::new(),
            model_hash: String::new(),
            dataset: String::new(),
            episodes: vec![
                nominal("c1", Split::Calibration, 0.1),
                nominal("c2", Split::Calibration, 0.2),
                nominal("c3", Split::Calibration, 0.3),
                nominal("c4", Split::Calibration, 0.4),
                nominal("e1", Split::Evaluation, 0.15),
                nominal("e2", Split::Evaluation, 0.35),
                episode("a2", Split::Evaluation, "a", Some(2), &[None, Some(0.0), Some(0.0), Some(0.5), Some(0.9)]),
                episode("a4", Split::Evaluation, "a", Some(4), &[Some(0.2), Some(0.6), Some(0.1), Some(0.1)]),
                episode("b", Split::Evaluation, "b", None, &[Some(0.05), Some(0.05)]),
                // A failure of the calibration split is not evaluated on.
                episode("x", Split::Calibration, "a", Some(1), &[Some(9.0)]),
            ],
        }
    }

    #[test]
    fn rows_are_modes_then_onsets_of_modes_with_several() {
        let f = file();
        let set = EvalSet::new(&f).unwrap();
        assert_eq!((set.nominal.len(), set.calibration.len(), set.failures.len()), (6, 4, 3));
        assert_eq!(set.modes, ["a", "b"]);
        assert_eq!(set.groups, ["a", "b", "a@2", "a@4"]);
        let n = set.n_failure();
        let n: Vec<(&str, usize)> = n.iter().map(|(g, n)| (g.as_str(), *n)).collect();
        assert_eq!(n, [("a", 2), ("a@2", 1), ("a@4", 1), ("b", 1)]);
    }

    #[test]
    fn one_method_by_hand() {
        let f = file();
        let set = EvalSet::new(&f).unwrap();
        let settings = EvalSettings { alpha: 0.5, folds: 8, seed: 1, filter: FilterSpec::window(1) };
        let m = evaluate_method(&set, "s", &settings).unwrap();
        // Calibration statistics 0.1..0.4, alpha 0.5: the ceil(5 * 0.5) = 3rd smallest.
        assert_eq!(m.calibration_threshold, 0.3);
        // A fold fits on 3 of the 6 nominals, threshold the ceil(4 * 0.5) = 2nd smallest: between
        // 0.15 and 0.35, so a's 0.9 and 0.6 are always flagged and b's 0.05 never.
        assert_eq!((m.detection_rate["a"], m.detection_rate["b"], m.detection_rate["a@4"]), (1.0, 0.0, 1.0));
        assert!((m.failure.mean - 2.0 / 3.0).abs() < 1e-12 && m.failure.std == 0.0, "{:?}", m.failure);
        // Every nominal statistic is below a's and above b's.
        assert_eq!((m.auroc["a"], m.auroc["b"], m.auroc["a@2"]), (1.0, 0.0, 1.0));
        // a2 crosses 0.3 at present step 2 = episode step 3, one after its onset (0.1 s at 10 fps);
        // a4 raises its alarm at step 1, before its onset at 4, and it stays open: a false alarm,
        // not a detection with delay 0. b never crosses.
        assert_eq!((m.median_delay_steps["a@2"], m.median_delay_seconds["a@2"]), (Some(1.0), Some(0.1)));
        assert_eq!((m.median_delay_steps["a@4"], m.median_delay_seconds["a@4"]), (None, None));
        assert_eq!((m.median_delay_steps["a"], m.median_delay_seconds["a"]), (Some(1.0), Some(0.1)));
        assert_eq!((m.median_delay_steps["b"], m.median_delay_seconds["b"]), (None, None));
    }

    #[test]
    fn what_cannot_be_evaluated() {
        let mut f = file();
        let set = EvalSet::new(&f).unwrap();
        let settings = EvalSettings { alpha: 0.5, folds: 8, seed: 1, filter: FilterSpec::window(1) };
        assert_eq!(
            evaluate_method(&set, "t", &settings).unwrap_err(),
            EvalError::MissingScore { score: "t".into(), episode: "c1".into() }
        );
        // 4 calibration trajectories are too few for alpha 0.1 (the 5th smallest of 4).
        let strict = EvalSettings { alpha: 0.1, ..settings };
        assert!(matches!(evaluate_method(&set, "s", &strict), Err(EvalError::Jackknife { .. })));
        f.episodes.retain(|e| e.label == Label::Nominal);
        assert_eq!(EvalSet::new(&f).unwrap_err(), EvalError::NoFailures);
    }

    #[test]
    fn median_of_odd_and_even_counts() {
        assert_eq!(median(vec![]), None);
        assert_eq!(median(vec![3.0, 1.0, 2.0]), Some(2.0));
        assert_eq!(median(vec![4.0, 1.0, 3.0, 2.0]), Some(2.5));
    }

    #[test]
    fn common_scores_are_those_every_episode_has_in_the_given_order() {
        let mut f = file();
        for e in &mut f.episodes {
            e.scores.insert("wm_disagreement".into(), vec![]);
            e.scores.insert("wm_uncertainty".into(), vec![]);
        }
        f.episodes[0].scores.insert("wm_prediction_error".into(), vec![]);
        let order = ["wm_uncertainty", "wm_prediction_error", "wm_disagreement", "wm_surprise"];
        assert_eq!(common_scores(&f, &order), ["wm_uncertainty", "wm_disagreement"]);
    }
}
