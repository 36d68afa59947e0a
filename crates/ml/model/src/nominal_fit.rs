//! Fitting the [nominal statistics](crate::nominal) of a trained ensemble on its nominal training
//! episodes: the feature Gaussians and log-std moments over horizon-1 windows, and the step
//! profile of the WM uncertainty over whole episodes scored as the scorer streams them. Apart
//! from [`crate::nominal`] (the statistics and the scores read from them), which the ensemble
//! loads, so that the types do not depend on the ensemble that fits them.

use std::path::Path;

use crate::data::{self, EpisodeSource};
use crate::ensemble::Ensemble;
use crate::error::ModelError;
use crate::nominal::{
    COVARIANCE_RIDGE, MIN_LOG_STD_STD, NOMINAL_FILE, NominalStats, StepProfile, cholesky, mixture_variance,
};

/// Running sums for [`NominalStats::fit`].
#[derive(Debug)]
struct Accumulator {
    width: usize,
    n: usize,
    sum: Vec<Vec<f64>>,
    /// Per member, the upper triangle and diagonal of `sum x x^T`, row-major `[d, d]`.
    outer: Vec<Vec<f64>>,
    ls_sum: Vec<f64>,
    ls_sq: Vec<f64>,
}

impl Accumulator {
    fn new(members: usize, width: usize, elements: usize) -> Self {
        Self {
            width,
            n: 0,
            sum: vec![vec![0.0; width]; members],
            outer: vec![vec![0.0; width * width]; members],
            ls_sum: vec![0.0; elements],
            ls_sq: vec![0.0; elements],
        }
    }

    /// One window: each member's features `[d]` and the predictive log-std per element.
    fn add(&mut self, features: &[&[f32]], log_std: &[f64]) {
        let d = self.width;
        for (k, x) in features.iter().enumerate() {
            for i in 0..d {
                let xi = f64::from(x[i]);
                self.sum[k][i] += xi;
                let row = &mut self.outer[k][i * d..(i + 1) * d];
                for j in i..d {
                    row[j] += xi * f64::from(x[j]);
                }
            }
        }
        for ((s, q), &v) in self.ls_sum.iter_mut().zip(&mut self.ls_sq).zip(log_std) {
            *s += v;
            *q += v * v;
        }
        self.n += 1;
    }

    fn finish(self) -> NominalStats {
        let (d, n) = (self.width, self.n.max(1) as f64);
        let mut feature_mean = Vec::new();
        let mut feature_chol = Vec::new();
        for (sum, outer) in self.sum.iter().zip(&self.outer) {
            let mean: Vec<f64> = sum.iter().map(|s| s / n).collect();
            let mut cov = vec![0.0; d * d];
            for i in 0..d {
                for j in i..d {
                    let c = outer[i * d + j] / n - mean[i] * mean[j];
                    cov[i * d + j] = c;
                    cov[j * d + i] = c;
                }
            }
            let mean_var = (0..d).map(|i| cov[i * d + i]).sum::<f64>() / d as f64;
            let ridge = COVARIANCE_RIDGE * mean_var.max(1e-12);
            for i in 0..d {
                cov[i * d + i] += ridge;
            }
            feature_chol.push(cholesky(&cov, d).expect("a ridged covariance is positive definite"));
            feature_mean.push(mean);
        }
        let log_std_mean: Vec<f64> = self.ls_sum.iter().map(|s| s / n).collect();
        let log_std_std = self
            .ls_sq
            .iter()
            .zip(&log_std_mean)
            .map(|(q, m)| (q / n - m * m).max(0.0).sqrt().max(MIN_LOG_STD_STD))
            .collect();
        NominalStats {
            members: self.sum.len(),
            width: d,
            feature_mean,
            feature_chol,
            log_std_mean,
            log_std_std,
            windows: self.n,
            step_profile: None,
        }
    }
}

impl NominalStats {
    /// Fits the statistics on up to `max_windows` horizon-1 windows of `episodes` (evenly spaced
    /// over all of them), scored by `model` in batches of `batch`.
    pub fn fit(
        model: &Ensemble,
        episodes: &[Box<dyn EpisodeSource>],
        max_windows: usize,
        batch: usize,
        progress: &mut dyn FnMut(usize, usize),
    ) -> Result<Self, ModelError> {
        let c = model.config();
        let all = data::windows(episodes, 1);
        let cap = max_windows.clamp(1, all.len().max(1));
        let ws: Vec<_> = (0..cap.min(all.len())).map(|i| all[i * all.len() / cap]).collect();
        let elements = c.tokens_per_step() * c.token_features();
        let mut acc = Accumulator::new(model.members(), c.d_model, elements);
        let k = model.members();
        for (i, chunk) in ws.chunks(batch.max(1)).enumerate() {
            let b = data::assemble(model.layout(), episodes, chunk, 1, model.device())?;
            let p = model.forward(&b.tokens, &b.state_action)?;
            let rows = chunk.len();
            let mu = p.mu.flatten_all()?.to_vec1::<f32>()?;
            let sigma = p.sigma.flatten_all()?.to_vec1::<f32>()?;
            let feats = p.features.flatten_all()?.to_vec1::<f32>()?;
            let d = c.d_model;
            let mut log_std = vec![0.0; elements];
            for r in 0..rows {
                let at = |m: usize| (m * rows + r) * elements;
                let mus: Vec<&[f32]> = (0..k).map(|m| &mu[at(m)..at(m) + elements]).collect();
                let sigmas: Vec<&[f32]> = (0..k).map(|m| &sigma[at(m)..at(m) + elements]).collect();
                for (e, out) in log_std.iter_mut().enumerate() {
                    *out = 0.5 * mixture_variance(&mus, &sigmas, e).ln();
                }
                let f: Vec<&[f32]> = (0..k).map(|m| &feats[(m * rows + r) * d..(m * rows + r + 1) * d]).collect();
                acc.add(&f, &log_std);
            }
            progress((i + 1) * batch.max(1), ws.len());
        }
        Ok(acc.finish())
    }
}

/// Fits and writes a model directory's nominal statistics from its training episodes.
pub fn fit_and_save(
    dir: &Path,
    model: &Ensemble,
    episodes: &[Box<dyn EpisodeSource>],
    max_windows: usize,
    progress: &mut dyn FnMut(usize, usize),
) -> Result<NominalStats, ModelError> {
    let mut stats = NominalStats::fit(model, episodes, max_windows, 64, progress)?;
    stats.step_profile = fit_step_profile(model, episodes)?;
    stats.save(&dir.join(NOMINAL_FILE))?;
    Ok(stats)
}

/// Scores every episode whole (as the scorer streams it) and fits the nominal WM uncertainty
/// per step.
pub fn fit_step_profile(
    model: &Ensemble,
    episodes: &[Box<dyn EpisodeSource>],
) -> Result<Option<StepProfile>, ModelError> {
    let series = episodes
        .iter()
        .map(|e| Ok(crate::score::score_episode(model, e.as_ref())?.iter().map(|x| f64::from(x.uncertainty)).collect()))
        .collect::<Result<Vec<Vec<f64>>, ModelError>>()?;
    Ok(StepProfile::fit(&series))
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)] // a test: a failed unwrap is a failed test

    use super::*;

    #[test]
    fn feature_distance_and_sigma_deviation_by_hand() {
        // Windows with features (0, 0), (2, 0), (0, 2), (2, 2): mean (1, 1), covariance I, ridged
        // by 1e-3 -> 1.001 I. A point at (3, 1): squared distance 4 / 1.001, over d = 2.
        let mut acc = Accumulator::new(1, 2, 2);
        for (f, ls) in
            [([0.0f32, 0.0], [0.0, 1.0]), ([2.0, 0.0], [2.0, 1.0]), ([0.0, 2.0], [0.0, 1.0]), ([2.0, 2.0], [2.0, 1.0])]
        {
            acc.add(&[&f], &ls);
        }
        let s = acc.finish();
        assert_eq!(s.windows, 4);
        let d = s.feature_distance(0, &[3.0, 1.0]);
        assert!((d - 4.0 / 1.001 / 2.0).abs() < 1e-9, "{d}");
        // log-std element 0: mean 1, std 1; element 1: constant 1, std floored at 1e-3.
        // (3, 1 + 2^-10): |3 - 1| / 1 = 2 and 2^-10 / 1e-3 = 0.9765625; mean 1.48828125.
        let dev = s.sigma_deviation(&[3.0, 1.0 + 1.0 / 1024.0]);
        assert!((dev - 1.488_281_25).abs() < 1e-6, "{dev}");
        // Save and load keep them (as f32).
        // Removed when the test ends.
        let scratch_dir = tempfile::Builder::new().prefix("wmwatch-nominal-").tempdir().unwrap();
        let dir = scratch_dir.path().to_path_buf();
        let p = dir.join(NOMINAL_FILE);
        s.save(&p).unwrap();
        let back = NominalStats::load(&p).unwrap();
        assert!((back.feature_distance(0, &[3.0, 1.0]) - d).abs() < 1e-5);
        assert_eq!(back.windows, 4);
        assert!(back.step_profile.is_none(), "no profile was fitted");
    }
}
