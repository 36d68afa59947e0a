//! The delete-d jackknife of the paper's Table I: K random permutations of the held-out
//! nominal set; in each, the threshold is fitted on one half and the other half plus every
//! failure is classified.

use serde::{Deserialize, Serialize};

use crate::{CalibrateError, SplitMix64, conformal_threshold, flagged};

/// Settings of the jackknife.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct JackknifeConfig {
    /// Permutations (folds); the paper uses 32.
    pub folds: usize,
    /// Miscoverage level; the paper uses 0.15 on its bimanual data.
    pub alpha: f64,
    /// Seed of the permutations.
    pub seed: u64,
}

impl Default for JackknifeConfig {
    fn default() -> Self {
        Self { folds: 32, alpha: 0.15, seed: 0 }
    }
}

/// Mean and sample standard deviation (n - 1 in the denominator; 0 for one value).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct MeanStd {
    /// Mean.
    pub mean: f64,
    /// Sample standard deviation.
    pub std: f64,
}

impl MeanStd {
    /// Of a set of values.
    pub fn of(values: &[f64]) -> Self {
        let n = values.len() as f64;
        if values.is_empty() {
            return Self { mean: f64::NAN, std: f64::NAN };
        }
        let mean = values.iter().sum::<f64>() / n;
        let var =
            if values.len() > 1 { values.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / (n - 1.0) } else { 0.0 };
        Self { mean, std: var.sqrt() }
    }
}

/// One fold.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct FoldResult {
    /// The threshold fitted on this fold's half.
    pub threshold: f64,
    /// Indices (into the nominal input) of the fitting half.
    pub fit: Vec<usize>,
    /// Fraction of the evaluated nominals not flagged.
    pub nominal_accuracy: f64,
    /// Fraction of failures flagged.
    pub failure_accuracy: f64,
    /// Correct decisions over all evaluated trajectories (count-weighted).
    pub weighted_accuracy: f64,
    /// Evaluated nominal trajectories.
    pub n_nominal: usize,
    /// Failure trajectories.
    pub n_failure: usize,
}

/// The jackknife's result.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Jackknife {
    /// The settings.
    pub config: JackknifeConfig,
    /// Every fold.
    pub folds: Vec<FoldResult>,
    /// Nominal accuracy over folds.
    pub nominal: MeanStd,
    /// Failure accuracy over folds.
    pub failure: MeanStd,
    /// Count-weighted accuracy over folds.
    pub weighted: MeanStd,
    /// Threshold over folds.
    pub threshold: MeanStd,
    /// Per failure trajectory: the fraction of folds that flag it.
    pub failure_flag_rate: Vec<f64>,
}

/// Runs the jackknife on trajectory statistics of held-out nominal and failure trajectories.
pub fn jackknife(nominal: &[f64], failure: &[f64], config: JackknifeConfig) -> Result<Jackknife, CalibrateError> {
    let n_fit = nominal.len() / 2;
    let mut rng = SplitMix64::new(config.seed);
    let mut folds = Vec::with_capacity(config.folds);
    let mut flag_counts = vec![0usize; failure.len()];
    for _ in 0..config.folds.max(1) {
        let mut order: Vec<usize> = (0..nominal.len()).collect();
        rng.shuffle(&mut order);
        let (fit, eval) = order.split_at(n_fit);
        let fit_stats: Vec<f64> = fit.iter().map(|&i| nominal[i]).collect();
        let threshold = conformal_threshold(&fit_stats, config.alpha)?;
        let nominal_ok = eval.iter().filter(|&&i| !flagged(nominal[i], threshold)).count();
        let mut failure_ok = 0;
        for (j, &s) in failure.iter().enumerate() {
            if flagged(s, threshold) {
                failure_ok += 1;
                flag_counts[j] += 1;
            }
        }
        let ratio = |a: usize, b: usize| if b == 0 { f64::NAN } else { a as f64 / b as f64 };
        let mut fit_sorted = fit.to_vec();
        fit_sorted.sort_unstable();
        folds.push(FoldResult {
            threshold,
            fit: fit_sorted,
            nominal_accuracy: ratio(nominal_ok, eval.len()),
            failure_accuracy: ratio(failure_ok, failure.len()),
            weighted_accuracy: ratio(nominal_ok + failure_ok, eval.len() + failure.len()),
            n_nominal: eval.len(),
            n_failure: failure.len(),
        });
    }
    let col = |f: fn(&FoldResult) -> f64| MeanStd::of(&folds.iter().map(f).collect::<Vec<_>>());
    let k = folds.len() as f64;
    Ok(Jackknife {
        config,
        nominal: col(|f| f.nominal_accuracy),
        failure: col(|f| f.failure_accuracy),
        weighted: col(|f| f.weighted_accuracy),
        threshold: col(|f| f.threshold),
        failure_flag_rate: flag_counts.iter().map(|&c| c as f64 / k).collect(),
        folds,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn mean_std_by_hand() {
        let m = MeanStd::of(&[1.0, 2.0, 3.0, 4.0]);
        assert_eq!(m.mean, 2.5);
        // Sample variance: (2.25 + 0.25 + 0.25 + 2.25) / 3 = 5/3.
        assert!((m.std - (5.0f64 / 3.0).sqrt()).abs() < 1e-12);
        assert_eq!(MeanStd::of(&[7.0]).std, 0.0);
    }

    #[test]
    fn separable_data_is_classified_perfectly_and_folds_are_reproducible() {
        // 14 nominal statistics in [0, 1), 9 failures far above: every fold gets all right.
        let nominal: Vec<f64> = (0..14).map(|i| i as f64 / 14.0).collect();
        let failure = vec![5.0; 9];
        let cfg = JackknifeConfig { folds: 32, alpha: 0.15, seed: 3 };
        let j = jackknife(&nominal, &failure, cfg).unwrap();
        assert_eq!(j.folds.len(), 32);
        assert_eq!((j.failure.mean, j.failure.std), (1.0, 0.0));
        assert!(j.failure_flag_rate.iter().all(|&r| r == 1.0));
        // 7 fit, 7 evaluated; a threshold at the max of the fitting half flags the evaluated
        // nominals above it: each fold's nominal accuracy is a multiple of 1/7.
        for f in &j.folds {
            assert_eq!((f.fit.len(), f.n_nominal, f.n_failure), (7, 7, 9));
            let k = (f.nominal_accuracy * 7.0).round();
            assert!((f.nominal_accuracy - k / 7.0).abs() < 1e-12);
            assert!((f.weighted_accuracy - (k + 9.0) / 16.0).abs() < 1e-12);
        }
        assert_eq!(jackknife(&nominal, &failure, cfg).unwrap(), j, "same seed, same folds");
        // Too few nominals for the half: an error, not a silent infinite threshold.
        assert!(matches!(jackknife(&nominal[..10], &failure, cfg), Err(CalibrateError::TooFew { n: 5, .. })));
    }
}
