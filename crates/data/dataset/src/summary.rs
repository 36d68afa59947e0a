//! What a data set holds, as text (`wmwatch dataset info`, and after `sim record` and the
//! importers), and the split weights `wmwatch dataset split --weights` takes.

use std::collections::BTreeMap;

use crate::{Dataset, Label, Split};

/// One line of the summary: a split and a mode.
#[derive(Debug, Default)]
struct Row {
    episodes: u64,
    successes: u64,
    known: u64,
    min_steps: u64,
    max_steps: u64,
    sum_steps: u64,
}

impl Dataset {
    /// The summary table: per split and mode (`nominal` or the fault mode), episodes, success
    /// rate (where known) and steps min/mean/max.
    pub fn summary(&self) -> String {
        let mut out = format!("data set {} ({} episodes)\n", self.dir().display(), self.manifest.episodes.len());
        let mut rows: BTreeMap<(String, String), Row> = BTreeMap::new();
        for e in &self.manifest.episodes {
            let split = e.split.map(Split::as_str).unwrap_or("unassigned").to_string();
            let mode = if e.label == Label::Nominal { "nominal".to_string() } else { e.fault_mode.clone() };
            let r = rows.entry((split, mode)).or_insert(Row { min_steps: u64::MAX, ..Row::default() });
            r.episodes += 1;
            if let Some(s) = e.success {
                r.known += 1;
                r.successes += u64::from(s);
            }
            r.min_steps = r.min_steps.min(e.steps);
            r.max_steps = r.max_steps.max(e.steps);
            r.sum_steps += e.steps;
        }
        out.push_str(&format!(
            "{:<12} {:<16} {:>8} {:>9} {:>16}\n",
            "split", "mode", "episodes", "success", "steps min/mean/max"
        ));
        for ((split, mode), r) in rows {
            let success =
                if r.known > 0 { format!("{:.1}%", 100.0 * r.successes as f64 / r.known as f64) } else { "-".into() };
            let mean = r.sum_steps as f64 / r.episodes as f64;
            out.push_str(&format!(
                "{split:<12} {mode:<16} {:>8} {success:>9} {:>6}/{mean:.0}/{}\n",
                r.episodes, r.min_steps, r.max_steps
            ));
        }
        out
    }
}

/// Why split weights do not parse.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[non_exhaustive]
pub enum WeightsError {
    /// A part is not a number.
    #[error("{part:?} is not a number")]
    NotANumber {
        /// The part.
        part: String,
    },
    /// Not four parts.
    #[error("give four weights, train:val:calibration:evaluation")]
    Count,
    /// A negative or non-finite weight, or all zero.
    #[error("weights must be >= 0 and not all 0")]
    Range,
}

/// Parses `T:V:C:E`, the weights of train, val, calibration and evaluation for
/// [`Dataset::assign_splits`].
pub fn parse_weights(s: &str) -> Result<[f64; 4], WeightsError> {
    let parts: Vec<f64> = s
        .split(':')
        .map(|p| p.trim().parse::<f64>().map_err(|_| WeightsError::NotANumber { part: p.into() }))
        .collect::<Result<_, _>>()?;
    let [t, v, c, e] = parts[..] else { return Err(WeightsError::Count) };
    if !(parts.iter().all(|w| w.is_finite() && *w >= 0.0) && parts.iter().sum::<f64>() > 0.0) {
        return Err(WeightsError::Range);
    }
    Ok([t, v, c, e])
}

#[cfg(test)]
mod tests {
    use std::path::Path;

    use super::*;
    use crate::EpisodeEntry;

    #[test]
    fn weights_parse_or_say_why() {
        assert_eq!(parse_weights("1:1:2:2"), Ok([1.0, 1.0, 2.0, 2.0]));
        assert_eq!(parse_weights(" 0.5 :0:0:0"), Ok([0.5, 0.0, 0.0, 0.0]));
        assert_eq!(parse_weights("1:1:2"), Err(WeightsError::Count));
        assert_eq!(parse_weights("1:x:2:2").unwrap_err().to_string(), "\"x\" is not a number");
        assert_eq!(parse_weights("0:0:0:0"), Err(WeightsError::Range));
        assert_eq!(parse_weights("1:-1:0:0"), Err(WeightsError::Range));
    }

    #[test]
    fn summary_counts_by_split_and_mode() {
        let mut ds = Dataset::new(Path::new("/data"));
        let mut add = |split, label, mode: &str, steps, success| {
            ds.manifest.episodes.push(EpisodeEntry {
                id: format!("e{}", ds.manifest.episodes.len()),
                file: String::new(),
                label,
                fault_mode: mode.into(),
                fault_onset_step: None,
                first_evidence_step: None,
                split,
                steps,
                fps: 10.0,
                seed: None,
                success,
            })
        };
        add(Some(Split::Train), Label::Nominal, "none", 10, Some(true));
        add(Some(Split::Train), Label::Nominal, "none", 20, Some(false));
        add(Some(Split::Train), Label::Nominal, "none", 40, None);
        add(Some(Split::Evaluation), Label::Failure, "slip", 5, None);
        add(None, Label::Nominal, "none", 7, Some(true));
        let text = ds.summary();
        let lines: Vec<Vec<&str>> = text.lines().map(|l| l.split_whitespace().collect()).collect();
        assert_eq!(lines[0], ["data", "set", "/data", "(5", "episodes)"]);
        // BTreeMap order: evaluation, train, unassigned. Train: 1 of the 2 known succeeded;
        // steps 10, 20, 40: mean 23 (23.3 rounded).
        assert_eq!(lines[2], ["evaluation", "slip", "1", "-", "5/5/5"]);
        assert_eq!(lines[3], ["train", "nominal", "3", "50.0%", "10/23/40"]);
        assert_eq!(lines[4], ["unassigned", "nominal", "1", "100.0%", "7/7/7"]);
    }
}
