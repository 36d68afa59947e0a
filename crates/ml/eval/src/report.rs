//! `report.json` and `report.md`: the paper's Table I and the per-mode figures of every method.

use std::collections::BTreeMap;

use serde::{Deserialize, Serialize};
use wmwatch_conformal::detector::Detector;
use wmwatch_conformal::{FilterStart, MeanStd};

use crate::EventReport;

/// The scores the default thresholds (and so the alerter) use: the first the model provides.
/// The phase-normalised WM uncertainty where the model has a step profile (it detects on the
/// Push-T data sets, docs/pusht/ablation.md), else the paper's WM uncertainty.
pub const DEFAULT_SCORES: [&str; 2] = ["wm_uncertainty_phase", "wm_uncertainty"];

/// One method's row of Table I.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct MethodReport {
    /// Score name.
    pub score: String,
    /// Nominal accuracy over folds.
    pub nominal: MeanStd,
    /// Failure accuracy over folds.
    pub failure: MeanStd,
    /// Count-weighted accuracy over folds.
    pub weighted: MeanStd,
    /// Threshold over folds.
    pub fold_threshold: MeanStd,
    /// Threshold fitted on the whole calibration split (used for delays and plots).
    pub calibration_threshold: f64,
    /// Per fault mode: fraction of the mode's episodes flagged, averaged over folds.
    pub detection_rate: BTreeMap<String, f64>,
    /// Per fault mode: AUROC of the trajectory statistic against all held-out nominals.
    pub auroc: BTreeMap<String, f64>,
    /// Per fault mode: median steps from onset to the first alarm raised at or after it (the
    /// filtered score above the calibration threshold, through the alerter's alarm logic), over
    /// the episodes with one; an alarm before the onset is a false alarm, not a detection.
    pub median_delay_steps: BTreeMap<String, Option<f64>>,
    /// The same in seconds.
    pub median_delay_seconds: BTreeMap<String, Option<f64>>,
    /// Trainable (fitted) parameters of the method, where the caller knows them.
    #[serde(default)]
    pub param_count: Option<usize>,
    /// Mean wall-clock seconds to compute one score value per step (streaming, one core), where
    /// the caller measured it.
    #[serde(default)]
    pub seconds_per_step: Option<f64>,
}

/// The whole report.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct Report {
    /// The command that made it.
    pub command: String,
    /// Inputs.
    pub dataset: String,
    /// Model folder.
    pub model: String,
    /// Model hash.
    pub model_hash: String,
    /// alpha.
    pub alpha: f64,
    /// Jackknife folds.
    pub folds: usize,
    /// Filter window.
    pub window: usize,
    /// How the filter starts an episode.
    pub filter_start: FilterStart,
    /// Held-out nominal trajectories (calibration + evaluation splits).
    pub n_nominal: usize,
    /// Failure trajectories, per mode.
    pub n_failure: BTreeMap<String, usize>,
    /// One row per method.
    pub methods: Vec<MethodReport>,
    /// Event-level tables beside Table I: every method at its calibration threshold, then the
    /// deployment detectors.
    #[serde(default)]
    pub events: Vec<EventReport>,
    /// The deployment detectors evaluated, as fitted (reference and calibration splits).
    #[serde(default)]
    pub detectors: Vec<Detector>,
    /// What is not in this report.
    pub notes: Vec<String>,
}

fn pct(m: &MeanStd) -> String {
    format!("{:.1} ± {:.1}", 100.0 * m.mean, 100.0 * m.std)
}

/// `1234567` as `1,234,567`.
fn group_thousands(n: usize) -> String {
    let digits = n.to_string();
    let mut out = String::new();
    for (i, c) in digits.chars().enumerate() {
        if i > 0 && (digits.len() - i).is_multiple_of(3) {
            out.push(',');
        }
        out.push(c);
    }
    out
}

/// The report as Markdown.
pub fn markdown(r: &Report) -> String {
    let mut s = format!("# wmwatch evaluation\n\n`{}`\n\n", r.command);
    s.push_str(&format!(
        "Data set `{}`, model `{}` (weights {}), alpha = {}, {} jackknife folds, filter window {} ({:?} start); {} held-out nominal trajectories, failures: {}.\n\n",
        r.dataset,
        r.model,
        r.model_hash,
        r.alpha,
        r.folds,
        r.window,
        r.filter_start,
        r.n_nominal,
        r.n_failure.iter().map(|(m, n)| format!("{m} {n}")).collect::<Vec<_>>().join(", ")
    ));
    s.push_str(&format!(
        "The default thresholds (`wmwatch calibrate` without `--scores`, so the alerter of a default set-up) use the first of {} that the model provides.\n\n",
        DEFAULT_SCORES.iter().map(|n| format!("`{n}`")).collect::<Vec<_>>().join(", ")
    ));
    s.push_str("## Classification accuracy (%), mean ± std over folds\n\n| method | nominal | failure | weighted total |\n|---|---:|---:|---:|\n");
    for m in &r.methods {
        s.push_str(&format!("| {} | {} | {} | {} |\n", m.score, pct(&m.nominal), pct(&m.failure), pct(&m.weighted)));
    }
    if r.methods.iter().any(|m| m.param_count.is_some() || m.seconds_per_step.is_some()) {
        s.push_str("\n## Cost\n\n| method | trainable parameters | ms per score step | scores per second |\n|---|---:|---:|---:|\n");
        for m in &r.methods {
            let params = m.param_count.map_or("-".into(), group_thousands);
            let (ms, hz) = match m.seconds_per_step {
                // Below a microsecond (Random's one draw) the three decimals would read 0.000.
                Some(t) if t > 0.0 && t < 1e-6 => ("< 0.001".into(), "> 1,000,000".into()),
                Some(t) if t > 0.0 => (format!("{:.3}", 1e3 * t), format!("{:.0}", 1.0 / t)),
                _ => ("-".into(), "-".into()),
            };
            s.push_str(&format!("| {} | {params} | {ms} | {hz} |\n", m.score));
        }
        s.push_str("\n![time per score step](runtime.png)\n");
    }
    let modes: Vec<&String> = r.n_failure.keys().collect();
    s.push_str("\n## Per fault mode\n\n| method | mode | AUROC | detected (%) | median delay (steps / s) |\n|---|---|---:|---:|---:|\n");
    for m in &r.methods {
        for mode in &modes {
            let delay = match (m.median_delay_steps[*mode], m.median_delay_seconds[*mode]) {
                (Some(a), Some(b)) => format!("{a:.0} / {b:.1}"),
                _ => "-".into(),
            };
            s.push_str(&format!(
                "| {} | {mode} | {:.3} | {:.1} | {delay} |\n",
                m.score,
                m.auroc[*mode],
                100.0 * m.detection_rate[*mode]
            ));
        }
    }
    if !r.events.is_empty() {
        s.push_str(&events_markdown(&r.events));
    }
    s.push_str("\n![accuracy](accuracy.png)\n\n");
    for m in &r.methods {
        s.push_str(&format!("![{0} histograms](hist-{0}.png)\n", m.score));
    }
    s.push_str("\n![one episode](episode.png)\n\n## Notes\n\n");
    for n in &r.notes {
        s.push_str(&format!("- {n}\n"));
    }
    s
}

fn delays(d: &Option<crate::Delays>) -> String {
    d.map_or("-".into(), |d| format!("{:.1} / {:.1}", d.median, d.p90))
}

/// The event-level tables as Markdown.
pub fn events_markdown(events: &[EventReport]) -> String {
    let mut s = String::from(
        "\n## Alarms, event level\n\nEach episode replayed through the alerter's alarm logic (raised when the \
         statistic exceeds its threshold, cleared after the hold below it). An alarm before the onset is a false \
         alarm on a failure episode; detected means an alarm raised at or after the onset; the first evidence is \
         the first step at which the episode departs from its fault-free twin by a pixel (recorded by the \
         simulator). Delays are median / p90 in seconds.\n",
    );
    for e in events {
        let n = &e.nominal;
        s.push_str(&format!(
            "\n### {} (alpha {}, threshold {:.4}, hold {} s)\n\nHeld-out nominal episodes: {:.1} % raise an alarm ({} of {}; {} alarms in {:.2} robot-hours, {:.1} per robot-hour).\n\n",
            e.statistic,
            e.alpha,
            e.threshold,
            e.clear_after_s,
            100.0 * n.with_alarm,
            (n.with_alarm * n.episodes as f64).round(),
            n.episodes,
            n.alarms,
            n.hours,
            n.per_robot_hour
        ));
        s.push_str("| mode | episodes | with evidence | alarm before onset (%) | detected after onset (%) | of those with evidence (%) | from onset (s) | from evidence (s) |\n|---|---:|---:|---:|---:|---:|---:|---:|\n");
        for r in &e.rows {
            s.push_str(&format!(
                "| {} | {} | {} | {:.1} | {:.1} | {} | {} | {}{} |\n",
                r.group,
                r.episodes,
                r.with_evidence.map_or("-".into(), |v| v.to_string()),
                100.0 * r.alarm_before_onset,
                100.0 * r.detected,
                r.detected_with_evidence.map_or("-".into(), |v| format!("{:.1}", 100.0 * v)),
                delays(&r.delay_from_onset),
                delays(&r.delay_from_evidence),
                if r.before_evidence > 0 { format!(" ({} before it)", r.before_evidence) } else { String::new() }
            ));
        }
    }
    s
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn markdown_rows() {
        let ms = |mean, std| MeanStd { mean, std };
        let method = MethodReport {
            score: "wm_uncertainty".into(),
            nominal: ms(0.85, 0.05),
            failure: ms(0.5, 0.0),
            weighted: ms(0.7, 0.012),
            fold_threshold: ms(1.0, 0.0),
            calibration_threshold: 1.0,
            detection_rate: BTreeMap::from([("a".into(), 0.25), ("b".into(), 0.0)]),
            auroc: BTreeMap::from([("a".into(), 0.75), ("b".into(), 0.5)]),
            median_delay_steps: BTreeMap::from([("a".into(), Some(12.0)), ("b".into(), None)]),
            median_delay_seconds: BTreeMap::from([("a".into(), Some(1.2)), ("b".into(), None)]),
            param_count: Some(1_068_490),
            seconds_per_step: Some(0.0025),
        };
        let report = Report {
            command: "wmwatch eval d".into(),
            dataset: "d".into(),
            model: "m".into(),
            model_hash: "00ff".into(),
            alpha: 0.15,
            folds: 32,
            window: 50,
            filter_start: FilterStart::ZeroPadded,
            n_nominal: 10,
            n_failure: BTreeMap::from([("a".into(), 4), ("b".into(), 2)]),
            methods: vec![method],
            events: vec![],
            detectors: vec![],
            notes: vec!["a note".into()],
        };
        let md = markdown(&report);
        assert!(md.contains("; 10 held-out nominal trajectories"), "{md}");
        assert!(md.contains("failures: a 4, b 2.\n"), "{md}");
        assert!(md.contains("| wm_uncertainty | 85.0 ± 5.0 | 50.0 ± 0.0 | 70.0 ± 1.2 |\n"), "{md}");
        assert!(md.contains("| wm_uncertainty | a | 0.750 | 25.0 | 12 / 1.2 |\n"), "{md}");
        assert!(md.contains("| wm_uncertainty | b | 0.500 | 0.0 | - |\n"), "{md}");
        assert!(md.contains("![wm_uncertainty histograms](hist-wm_uncertainty.png)\n"), "{md}");
        assert!(md.contains("| wm_uncertainty | 1,068,490 | 2.500 | 400 |\n"), "{md}");
        assert!(md.ends_with("## Notes\n\n- a note\n"), "{md}");
        assert_eq!(group_thousands(0), "0");
        assert_eq!(group_thousands(999), "999");
        assert_eq!(group_thousands(1000), "1,000");
    }
}
