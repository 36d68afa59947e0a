//! The Random baseline: a uniform [0, 1) score per step, which no failure moves.

use wmwatch_conformal::SplitMix64;

use crate::{MethodReport, ScoreFile};

/// The Random baseline's score name.
pub const RANDOM: &str = "random";

/// Adds the Random baseline to every episode of `file`: as many steps as its longest series,
/// seeded per episode from `seed` and the episode's position in the file.
pub fn add_random(file: &mut ScoreFile, seed: u64) {
    for (k, e) in file.episodes.iter_mut().enumerate() {
        let n = e.scores.values().map(Vec::len).max().unwrap_or(0);
        // Streams 2^32 draws apart: splitmix64 seeds that differ by a multiple of its increment
        // would give shifted copies of one sequence.
        let mut rng = SplitMix64::new(seed.wrapping_add((k as u64) << 32));
        e.scores.insert(RANDOM.into(), (0..n).map(|_| Some(rng.next_f64())).collect());
    }
}

/// What a score that no failure moves scores in expectation under the delete-d jackknife
/// ([`wmwatch_conformal::jackknife`]) with `n_nominal` held-out nominal trajectories (half fit
/// each fold's threshold, the rest are evaluated) and `n_failure` failures at level `alpha`.
///
/// With exchangeable trajectory statistics a new one exceeds the `k`-th smallest of `n` fitted
/// ones (`k` the conformal rank) with probability `(n + 1 - k) / (n + 1)`: the flag rate of every
/// trajectory, nominal or not. So nominal accuracy is `1 - p`, failure accuracy `p`, and the
/// weighted total their count-weighted mean: the class balance alone decides where Random lands.
pub fn chance_accuracy(n_nominal: usize, n_failure: usize, alpha: f64) -> Chance {
    let n_fit = n_nominal / 2;
    let n_eval = n_nominal - n_fit;
    let k = wmwatch_conformal::conformal_rank(n_fit, alpha).min(n_fit + 1);
    let p = (n_fit + 1 - k) as f64 / (n_fit + 1) as f64;
    let total = (n_eval + n_failure).max(1) as f64;
    Chance { nominal: 1.0 - p, failure: p, weighted: (n_eval as f64 * (1.0 - p) + n_failure as f64 * p) / total }
}

/// Expected accuracies of a score that no failure moves ([`chance_accuracy`]).
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Chance {
    /// Nominal accuracy, `1 - p`.
    pub nominal: f64,
    /// Failure accuracy, the flag rate `p`.
    pub failure: f64,
    /// Count-weighted total.
    pub weighted: f64,
}

/// The report's note comparing the Random row of `methods` with [`chance_accuracy`] for this
/// class balance (a check of the harness); empty without a Random row.
pub fn chance_note(methods: &[MethodReport], n_nominal: usize, n_failure: usize, alpha: f64) -> String {
    let c = chance_accuracy(n_nominal, n_failure, alpha);
    let Some(r) = methods.iter().find(|m| m.score == RANDOM) else { return String::new() };
    format!(
        "Random against chance for this class balance ({n_nominal} held-out nominal, {n_failure} failure trajectories, \
         alpha {alpha}): nominal {:.1} % (chance {:.1} %), failure {:.1} % ({:.1} %), weighted {:.1} % ({:.1} %).",
        100.0 * r.nominal.mean,
        100.0 * c.nominal,
        100.0 * r.failure.mean,
        100.0 * c.failure,
        100.0 * r.weighted.mean,
        100.0 * c.weighted
    )
}

#[cfg(test)]
mod tests {
    use std::collections::BTreeMap;

    use wmwatch_dataset::Label;

    use super::*;
    use crate::EpisodeScores;

    #[test]
    fn one_draw_per_step_of_the_longest_series() {
        let episode = |steps: usize| EpisodeScores {
            id: format!("e{steps}"),
            split: None,
            label: Label::Nominal,
            fault_mode: "nominal".into(),
            fault_onset_step: None,
            first_evidence_step: None,
            fps: 10.0,
            scores: BTreeMap::from([("a".to_string(), vec![None; steps]), ("b".to_string(), vec![Some(1.0); 2])]),
        };
        let mut file = ScoreFile {
            model: String::new(),
            model_hash: String::new(),
            dataset: String::new(),
            episodes: vec![episode(3), episode(1)],
        };
        add_random(&mut file, 7);
        let r0 = &file.episodes[0].scores[RANDOM];
        let r1 = &file.episodes[1].scores[RANDOM];
        assert_eq!((r0.len(), r1.len()), (3, 2));
        // Episode 0 draws from seed 7 itself, episode 1 from 7 + 2^32.
        let mut rng = SplitMix64::new(7);
        assert_eq!(r0[0], Some(rng.next_f64()));
        let mut rng = SplitMix64::new(7 + (1 << 32));
        assert_eq!(r1[0], Some(rng.next_f64()));
        assert!(r0.iter().chain(r1).all(|v| v.is_some_and(|x| (0.0..1.0).contains(&x))));
    }

    #[test]
    fn chance_follows_the_conformal_rank() {
        // 74 held-out nominals: 37 fit (rank ceil(38 * 0.85) = 33, p = 5 / 38), 37 evaluated.
        let c = chance_accuracy(74, 160, 0.15);
        assert!((c.failure - 5.0 / 38.0).abs() < 1e-12, "{c:?}");
        assert!((c.nominal - 33.0 / 38.0).abs() < 1e-12, "{c:?}");
        let w = (37.0 * 33.0 / 38.0 + 160.0 * 5.0 / 38.0) / 197.0;
        assert!((c.weighted - w).abs() < 1e-12, "{c:?}");
    }

    /// The harness itself: Random through the whole evaluation (jackknife, thresholds, filter)
    /// lands where chance predicts for the class balance, here and with the balance reversed.
    #[test]
    fn random_lands_at_chance_through_the_evaluation() {
        use crate::{EvalSet, EvalSettings, evaluate_method};
        use wmwatch_conformal::{FilterSpec, FilterStart};
        use wmwatch_dataset::Split;
        for (n_nominal, n_failure) in [(400usize, 1000usize), (1000, 200)] {
            let episode = |k: usize, label: Label, split: Split| EpisodeScores {
                id: format!("e{k}"),
                split: Some(split),
                label,
                fault_mode: if label == Label::Nominal { "nominal".into() } else { "fault".into() },
                fault_onset_step: (label != Label::Nominal).then_some(10),
                first_evidence_step: None,
                fps: 10.0,
                scores: BTreeMap::from([("x".to_string(), vec![Some(0.0); 100])]),
            };
            let mut episodes = Vec::new();
            for k in 0..n_nominal {
                let split = if k % 2 == 0 { Split::Calibration } else { Split::Evaluation };
                episodes.push(episode(k, Label::Nominal, split));
            }
            for k in 0..n_failure {
                episodes.push(episode(n_nominal + k, Label::Failure, Split::Evaluation));
            }
            let mut file =
                ScoreFile { model: String::new(), model_hash: String::new(), dataset: String::new(), episodes };
            add_random(&mut file, 11);
            let set = EvalSet::new(&file).unwrap();
            let settings = EvalSettings {
                alpha: 0.15,
                folds: 64,
                seed: 3,
                filter: FilterSpec { window: 10, start: FilterStart::ZeroPadded },
            };
            let m = evaluate_method(&set, RANDOM, &settings).unwrap();
            let c = chance_accuracy(set.nominal.len(), set.failures.len(), 0.15);
            // Across folds the failures (and the held-out nominals) are the same trajectories,
            // so the spread that matters is the binomial one over episodes, and the threshold's:
            // three standard errors, sqrt(p (1 - p) (1 / n_failure + 1 / n_nominal)).
            let se = (c.failure * c.nominal * (1.0 / n_failure as f64 + 1.0 / n_nominal as f64)).sqrt();
            for (what, got, want) in [
                ("nominal", m.nominal, c.nominal),
                ("failure", m.failure, c.failure),
                ("weighted", m.weighted, c.weighted),
            ] {
                assert!(
                    (got.mean - want).abs() < 3.0 * se,
                    "{n_nominal}:{n_failure} {what}: {got:?}, chance {want:.4} +- {se:.4}"
                );
            }
        }
    }

    #[test]
    fn chance_note_sets_random_against_chance_by_hand() {
        // 4 held-out nominal: 2 fit each fold's threshold at rank ceil(3 x 0.5) = 2 of 2, so a
        // trajectory is flagged with p = (2 + 1 - 2) / 3 = 1/3: nominal 2/3, failure 1/3,
        // weighted (2 x 2/3 + 2 x 1/3) / 4 = 1/2.
        let ms = |mean: f64| wmwatch_conformal::MeanStd { mean, std: 0.0 };
        let row = |score: &str| MethodReport {
            score: score.into(),
            nominal: ms(0.5),
            failure: ms(0.25),
            weighted: ms(0.375),
            fold_threshold: ms(0.0),
            calibration_threshold: 0.0,
            detection_rate: BTreeMap::new(),
            auroc: BTreeMap::new(),
            median_delay_steps: BTreeMap::new(),
            median_delay_seconds: BTreeMap::new(),
            param_count: None,
            seconds_per_step: None,
        };
        assert_eq!(
            chance_note(&[row("wm_uncertainty"), row(RANDOM)], 4, 2, 0.5),
            "Random against chance for this class balance (4 held-out nominal, 2 failure trajectories, alpha 0.5): \
             nominal 50.0 % (chance 66.7 %), failure 25.0 % (33.3 %), weighted 37.5 % (50.0 %)."
        );
        assert_eq!(chance_note(&[row("wm_uncertainty")], 4, 2, 0.5), "");
    }
}
