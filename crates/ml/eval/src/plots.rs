//! The report's figures, as PNG bytes for the caller to write: accuracy per method
//! (`accuracy.png`), time per score step (`runtime.png`), each score's trajectory statistic by
//! fault mode (`hist-<score>.png`) and one failure episode's score against its threshold
//! (`episode.png`). Each figure's data is its own function, so that what it shows is tested
//! apart from the drawing.

use wmwatch_conformal::{FilterSpec, TriangularFilter, first_crossing};
use wmwatch_plot::{Axes, Bar, BarGroup, Marker, PALETTE, Rgb, Series, bar_chart, histograms, line_chart};

use crate::{DEFAULT_SCORES, EpisodeScores, Report, leading_missing, present};

/// The alarm's and the threshold's colour.
const RED: Rgb = [200, 0, 0];

/// One bar per method that costs its own step, in milliseconds: the world model's scores share
/// one forward pass, so they are one bar (`world model (all wm scores)`, at the first's time).
pub fn runtime_groups(r: &Report) -> Vec<BarGroup> {
    let mut groups: Vec<BarGroup> = Vec::new();
    let mut wm_done = false;
    for m in &r.methods {
        let Some(secs) = m.seconds_per_step else { continue };
        let is_wm = m.score.starts_with("wm_");
        if is_wm && wm_done {
            continue;
        }
        wm_done |= is_wm;
        let label = if is_wm { "world model (all wm scores)".to_string() } else { m.score.replace('_', " ") };
        let color = PALETTE[if is_wm { 2 } else { 0 }];
        groups.push(BarGroup { label, bars: vec![Bar { label: String::new(), value: 1e3 * secs, err: 0.0, color }] });
    }
    groups
}

/// `runtime.png`: time per score step, one core.
pub fn runtime(r: &Report) -> Vec<u8> {
    let axes = Axes::new("time per score step, one core", "method", "milliseconds per step");
    bar_chart(&axes, &runtime_groups(r), &[], None)
}

/// Per method its nominal, failure and weighted accuracy over the folds (mean, std).
pub fn accuracy_groups(r: &Report) -> Vec<BarGroup> {
    r.methods
        .iter()
        .map(|m| BarGroup {
            label: m.score.replace('_', " "),
            bars: [(&m.nominal, PALETTE[0]), (&m.failure, PALETTE[1]), (&m.weighted, PALETTE[2])]
                .iter()
                .map(|(v, c)| Bar { label: String::new(), value: v.mean, err: v.std, color: *c })
                .collect(),
        })
        .collect()
}

/// `accuracy.png`: accuracy at alpha per method.
pub fn accuracy(r: &Report) -> Vec<u8> {
    let legend = vec![("nominal".into(), PALETTE[0]), ("failure".into(), PALETTE[1]), ("weighted".into(), PALETTE[2])];
    let title = format!("accuracy at alpha {} ({} folds)", r.alpha, r.folds);
    bar_chart(&Axes::new(&title, "method", "accuracy"), &accuracy_groups(r), &legend, Some((0.0, 1.0)))
}

/// The trajectory statistics of score `name`: the nominal episodes', then each fault mode's
/// (in the order of `modes`), each group with its colour.
pub fn statistic_groups(
    name: &str,
    nominal: &[&EpisodeScores],
    failures: &[&EpisodeScores],
    modes: &[String],
    filter: FilterSpec,
) -> Vec<(String, Rgb, Vec<f64>)> {
    let mut groups =
        vec![("nominal".to_string(), PALETTE[0], nominal.iter().filter_map(|e| e.statistic(name, filter)).collect())];
    for (k, m) in modes.iter().enumerate() {
        let vals = failures.iter().filter(|e| &e.fault_mode == m).filter_map(|e| e.statistic(name, filter)).collect();
        groups.push((m.clone(), PALETTE[(k + 1) % PALETTE.len()], vals));
    }
    groups
}

/// `hist-<name>.png`: the trajectory statistic of score `name` by fault mode, and the threshold.
pub fn statistic_histograms(
    name: &str,
    nominal: &[&EpisodeScores],
    failures: &[&EpisodeScores],
    modes: &[String],
    filter: FilterSpec,
    threshold: f64,
) -> Vec<u8> {
    let marks = [Marker { at: threshold, label: "threshold".into(), color: RED }];
    let axes = Axes::new(&format!("{name}: trajectory statistic"), "max of the filtered score", "fraction of episodes");
    histograms(&axes, &statistic_groups(name, nominal, failures, modes, filter), 30, &marks)
}

/// `episode.png`: the default thresholds' score (else the report's first) over the first
/// failure with a mid-episode onset (else the first failure), raw and filtered, with its onset,
/// its first alarm and the threshold. `None` without a method or a failure.
pub fn episode(r: &Report, failures: &[&EpisodeScores], filter: FilterSpec) -> Option<Vec<u8>> {
    let default = DEFAULT_SCORES.iter().find_map(|n| r.methods.iter().find(|m| m.score == *n));
    let m = default.or(r.methods.first())?;
    let e = failures.iter().find(|e| e.fault_onset_step.unwrap_or(0) > 0).or(failures.first())?;
    let raw = &e.scores[&m.score];
    let offset = leading_missing(raw);
    let series = present(raw);
    let filtered = TriangularFilter::apply(filter, &series);
    let xs = |v: &[f64]| v.iter().enumerate().map(|(t, y)| ((t + offset) as f64, *y)).collect::<Vec<_>>();
    let mut vmarks = vec![];
    if let Some(onset) = e.fault_onset_step {
        vmarks.push(Marker { at: onset as f64, label: format!("{} onset", e.fault_mode), color: PALETTE[4] });
    }
    if let Some(t) = first_crossing(filter, &series, m.calibration_threshold) {
        vmarks.push(Marker { at: (t + offset) as f64, label: "alarm".into(), color: RED });
    }
    let lines = [
        Series { name: m.score.replace('_', " "), color: PALETTE[5], points: xs(&series) },
        Series { name: "filtered".into(), color: PALETTE[0], points: xs(&filtered) },
    ];
    let hmarks = [Marker { at: m.calibration_threshold, label: "threshold".into(), color: RED }];
    let axes = Axes::new(&format!("episode {} ({})", e.id, e.fault_mode), "step", &m.score);
    Some(line_chart(&axes, &lines, &vmarks, &hmarks))
}

#[cfg(test)]
mod tests {
    use std::collections::BTreeMap;

    use wmwatch_conformal::{FilterStart, MeanStd};
    use wmwatch_dataset::{Label, Split};

    use super::*;
    use crate::MethodReport;

    fn method(score: &str, seconds_per_step: Option<f64>, nominal: f64) -> MethodReport {
        let ms = |mean: f64| MeanStd { mean, std: 0.01 };
        MethodReport {
            score: score.into(),
            nominal: ms(nominal),
            failure: ms(0.5),
            weighted: ms(0.25),
            fold_threshold: ms(1.0),
            calibration_threshold: 0.45,
            detection_rate: BTreeMap::new(),
            auroc: BTreeMap::new(),
            median_delay_steps: BTreeMap::new(),
            median_delay_seconds: BTreeMap::new(),
            param_count: None,
            seconds_per_step,
        }
    }

    fn report(methods: Vec<MethodReport>) -> Report {
        Report {
            command: "wmwatch eval".into(),
            dataset: "d".into(),
            model: "m".into(),
            model_hash: "0".into(),
            alpha: 0.15,
            folds: 2,
            window: 1,
            filter_start: FilterStart::ZeroPadded,
            n_nominal: 1,
            n_failure: BTreeMap::new(),
            methods,
            events: vec![],
            detectors: vec![],
            notes: vec![],
        }
    }

    fn episode_scores(id: &str, mode: &str, onset: Option<u64>, series: &[Option<f64>]) -> EpisodeScores {
        EpisodeScores {
            id: id.into(),
            split: Some(Split::Evaluation),
            label: if onset.is_some() { Label::Failure } else { Label::Nominal },
            fault_mode: mode.into(),
            fault_onset_step: onset,
            first_evidence_step: None,
            fps: 10.0,
            scores: BTreeMap::from([("wm_uncertainty".to_string(), series.to_vec())]),
        }
    }

    fn is_png(bytes: &[u8]) -> bool {
        bytes.starts_with(b"\x89PNG\r\n\x1a\n")
    }

    #[test]
    fn runtime_has_one_bar_for_the_world_model_and_one_per_timed_method() {
        let r = report(vec![
            method("wm_uncertainty", Some(0.002), 0.9),
            method("wm_surprise", Some(0.003), 0.9),
            method("sparc", Some(0.0001), 0.9),
            method("random", None, 0.9),
        ]);
        let groups = runtime_groups(&r);
        let got: Vec<(&str, f64)> = groups.iter().map(|g| (g.label.as_str(), g.bars[0].value)).collect();
        // 2 ms and 0.1 ms; the second wm score and the untimed method have no bar.
        assert_eq!(got, [("world model (all wm scores)", 2.0), ("sparc", 0.1)]);
        assert!(is_png(&runtime(&r)));
    }

    #[test]
    fn accuracy_has_nominal_failure_and_weighted_per_method() {
        let r = report(vec![method("wm_uncertainty", None, 0.9), method("pca_kmeans", None, 0.7)]);
        let groups = accuracy_groups(&r);
        assert_eq!(groups.iter().map(|g| g.label.as_str()).collect::<Vec<_>>(), ["wm uncertainty", "pca kmeans"]);
        let bars: Vec<(f64, f64)> = groups[1].bars.iter().map(|b| (b.value, b.err)).collect();
        assert_eq!(bars, [(0.7, 0.01), (0.5, 0.01), (0.25, 0.01)]);
        assert!(is_png(&accuracy(&r)));
    }

    #[test]
    fn statistics_are_the_maximum_of_the_series_by_mode() {
        // A window of 1 filters nothing: the statistic is the series' maximum.
        let filter = FilterSpec { window: 1, start: FilterStart::ZeroPadded };
        let a = episode_scores("a", "none", None, &[None, Some(0.25), Some(0.5), Some(0.125)]);
        let b = episode_scores("b", "slip", Some(2), &[Some(1.0), Some(3.0)]);
        let c = episode_scores("c", "freeze", Some(1), &[Some(2.0)]);
        let modes = ["slip".to_string(), "freeze".to_string()];
        let groups = statistic_groups("wm_uncertainty", &[&a], &[&b, &c], &modes, filter);
        let got: Vec<(&str, &[f64])> = groups.iter().map(|(n, _, v)| (n.as_str(), v.as_slice())).collect();
        assert_eq!(got, [("nominal", &[0.5][..]), ("slip", &[3.0][..]), ("freeze", &[2.0][..])]);
        // A score the episodes lack gives empty groups.
        assert!(statistic_groups("sparc", &[&a], &[&b], &modes, filter).iter().all(|g| g.2.is_empty()));
        assert!(is_png(&statistic_histograms("wm_uncertainty", &[&a], &[&b, &c], &modes, filter, 0.45)));
    }

    #[test]
    fn episode_needs_a_method_and_a_failure() {
        let filter = FilterSpec { window: 1, start: FilterStart::ZeroPadded };
        let b = episode_scores("b", "slip", Some(2), &[Some(0.1), Some(0.2), Some(0.9)]);
        let r = report(vec![method("wm_uncertainty", None, 0.9)]);
        assert!(episode(&r, &[], filter).is_none());
        assert!(episode(&report(vec![]), &[&b], filter).is_none());
        assert!(episode(&r, &[&b], filter).is_some_and(|png| is_png(&png)));
    }
}
