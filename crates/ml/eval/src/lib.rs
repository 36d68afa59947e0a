//! Offline evaluation of non-conformity scores, as plain library code that `wmwatch score`,
//! `wmwatch calibrate`, `wmwatch eval`, the end-to-end tests and the baselines share:
//!
//! - [`ScoreFile`] / [`EpisodeScores`]: `scores.json`, every episode's score series per method;
//! - [`EvalSet`] and [`evaluate_method`]: the paper's Table I for one method (jackknife
//!   accuracy) and per fault mode its AUROC, detection rate and median detection delay;
//! - [`Report`] / [`MethodReport`]: `report.json`, and [`markdown`] for `report.md`;
//! - [`evaluate_events`]: the event-level table (alarms before the onset, detections after it,
//!   delays from the onset and the first evidence, false alarms per robot-hour);
//! - [`random::add_random`]: the Random baseline;
//! - [`plots`]: the report's figures (accuracy, runtime, the statistics' histograms, an episode).
//!
//! A method is a score name in the score file: a baseline adds its series to each episode's
//! `scores` and is evaluated like the world model's scores.

mod calibrate;
mod evaluate;
mod events;
pub mod plots;
pub mod random;
mod report;
mod scores;

pub use calibrate::{
    DetectorSpecError, ScoreThresholdError, UnknownScoreError, detector, detector_spec, detector_statistic,
    filtered_series, rule_scores, score_thresholds,
};
pub use evaluate::{EvalError, EvalSet, EvalSettings, common_scores, evaluate_method, median};
pub use events::{
    DEFAULT_CLEAR_AFTER_S, Delays, EventReport, EventRow, JudgeError, NominalAlarms, Outcome, apply_thresholds,
    detector_events, evaluate_events, judge,
};
pub use report::{DEFAULT_SCORES, MethodReport, Report, events_markdown, markdown};
pub use scores::{EpisodeScores, SCORES_FILE, ScoreFile, ScoreFileError, leading_missing, present};
