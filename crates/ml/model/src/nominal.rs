//! Nominal statistics of a trained model, fitted once on the nominal training split, for two
//! scores that read the model's reaction to an input rather than its prediction:
//!
//! - **WM feature distance** (after DDU, Mukhoti et al., CVPR 2023): a Gaussian fitted on each
//!   member's last hidden features (the normalised last-step tokens, mean-pooled, `[d]`) over
//!   the training windows; the score is the squared Mahalanobis distance of a step's features,
//!   divided by `d` (about 1 on nominal data), averaged over members. Almost free at scoring time:
//!   one triangular solve of size `d` per member.
//! - **WM sigma deviation** (two-sided): for every latent element, the mean and standard
//!   deviation over the training windows of the predictive log standard deviation
//!   `0.5 ln(mean_k sigma_k^2 + var_k mu_k)`; the score is the mean over elements of
//!   `|log_std - mean| / std`. It reads a reaction of sigma in either direction, so it is not the
//!   paper's WM uncertainty and is reported beside it, never in its place.
//! - **WM uncertainty, phase-normalised**: the paper's WM uncertainty standardised against its
//!   nominal value at the same step of an episode. For every step `t` the mean `m_t` and
//!   standard deviation `s_t` of the WM uncertainty over the nominal training episodes (scored
//!   whole, as the scorer streams them); the score is `(u_t - m_t) / sqrt(s_t^2 + f^2)`, with the
//!   floor `f` = [`PHASE_STD_FLOOR`] times the median of `s_t` (so a step where every nominal
//!   episode agrees does not divide by almost nothing), and steps past the longest training
//!   episode read its last step. It asks "is the model as sure as it always is at this point of
//!   the task", which takes away what the raw score mostly measures on Push-T: how far through
//!   the task the robot is. It assumes episodes of one task that start alike; it is not the
//!   paper's score and is reported beside it.

use std::collections::HashMap;
use std::path::Path;

use crate::config::WorldModelConfig;
use crate::error::ModelError;
use crate::params;

/// File name of the nominal statistics in a model directory.
pub const NOMINAL_FILE: &str = "nominal.safetensors";

/// Ridge added to the feature covariance's diagonal, relative to its mean variance, so that a
/// direction the training features never moved in does not make the inverse explode.
pub const COVARIANCE_RIDGE: f64 = 1e-3;

/// A standard deviation of the log-std below this is raised to it (an element whose sigma never
/// moves on nominal data).
pub const MIN_LOG_STD_STD: f64 = 1e-3;

/// The floor of the phase-normalised WM uncertainty's standard deviation, relative to the
/// median over steps of the nominal standard deviation.
pub const PHASE_STD_FLOOR: f64 = 0.1;

/// The nominal WM uncertainty per episode step (see the module docs).
#[derive(Debug, Clone, PartialEq)]
pub struct StepProfile {
    mean: Vec<f64>,
    std: Vec<f64>,
    episodes: usize,
    /// [`PHASE_STD_FLOOR`] times the median of `std`, fixed when the profile is made (the
    /// scorer reads it at every step).
    floor: f64,
}

impl StepProfile {
    /// A profile of per-step `mean` and `std` (the same length, at least 1) fitted on `episodes`.
    fn new(mean: Vec<f64>, std: Vec<f64>, episodes: usize) -> Self {
        let mut sorted = std.clone();
        sorted.sort_by(f64::total_cmp);
        let floor = (PHASE_STD_FLOOR * sorted[sorted.len() / 2]).max(1e-9);
        Self { mean, std, episodes, floor }
    }

    /// Per step, the mean over nominal training episodes.
    pub fn mean(&self) -> &[f64] {
        &self.mean
    }

    /// Per step, the standard deviation.
    pub fn std(&self) -> &[f64] {
        &self.std
    }

    /// Episodes it was fitted on.
    pub fn episodes(&self) -> usize {
        self.episodes
    }

    /// Fits the profile on per-episode series of the WM uncertainty (step `t` of each at index `t`).
    pub fn fit(series: &[Vec<f64>]) -> Option<Self> {
        let len = series.iter().map(Vec::len).max()?;
        if len == 0 {
            return None;
        }
        let (mut mean, mut std) = (Vec::with_capacity(len), Vec::with_capacity(len));
        for t in 0..len {
            let v: Vec<f64> = series.iter().filter_map(|s| s.get(t).copied()).collect();
            let m = v.iter().sum::<f64>() / v.len() as f64;
            mean.push(m);
            std.push((v.iter().map(|x| (x - m).powi(2)).sum::<f64>() / v.len() as f64).sqrt());
        }
        Some(Self::new(mean, std, series.len()))
    }

    /// The floor of the standard deviation: [`PHASE_STD_FLOOR`] times its median over steps
    /// (at least 1e-9).
    pub fn floor(&self) -> f64 {
        self.floor
    }

    /// The phase-normalised score of WM uncertainty `u` at episode step `step`.
    pub fn normalise(&self, step: u64, u: f64) -> f64 {
        let t = (step as usize).min(self.mean.len() - 1);
        let f = self.floor;
        (u - self.mean[t]) / (self.std[t] * self.std[t] + f * f).sqrt()
    }
}

/// The fitted statistics (see the module docs).
#[derive(Debug, Clone, PartialEq)]
pub struct NominalStats {
    /// Members K.
    pub(crate) members: usize,
    /// Feature width d.
    pub(crate) width: usize,
    /// Per member, the feature mean `[d]`.
    pub(crate) feature_mean: Vec<Vec<f64>>,
    /// Per member, the lower Cholesky factor of the (ridged) feature covariance, row-major `[d, d]`.
    pub(crate) feature_chol: Vec<Vec<f64>>,
    /// Per latent element (token layout), the mean of the predictive log-std.
    pub(crate) log_std_mean: Vec<f64>,
    /// Per latent element, its standard deviation (at least [`MIN_LOG_STD_STD`]).
    pub(crate) log_std_std: Vec<f64>,
    /// Training windows the statistics were fitted on.
    pub windows: usize,
    /// The nominal WM uncertainty per episode step (absent in files written before it existed).
    pub step_profile: Option<StepProfile>,
}

impl NominalStats {
    /// Checks the statistics fit an ensemble of `members` of `config`.
    pub fn check(&self, members: usize, config: &WorldModelConfig) -> Result<(), ModelError> {
        let elements = config.tokens_per_step() * config.token_features();
        for (what, expected, found) in [
            ("members", members, self.members),
            ("feature width", config.d_model, self.width),
            ("latent elements", elements, self.log_std_mean.len()),
        ] {
            if expected != found {
                return Err(ModelError::NominalShape { what, expected, found });
            }
        }
        Ok(())
    }

    /// The squared Mahalanobis distance of member `k`'s features `[d]`, divided by `d`.
    pub fn feature_distance(&self, k: usize, features: &[f32]) -> f64 {
        let d = self.width;
        let diff: Vec<f64> = features.iter().zip(&self.feature_mean[k]).map(|(&x, m)| f64::from(x) - m).collect();
        let y = forward_substitute(&self.feature_chol[k], d, &diff);
        y.iter().map(|v| v * v).sum::<f64>() / d as f64
    }

    /// Mean over elements of `|log_std - nominal mean| / nominal std`, summed in f64 lanes (so
    /// that it vectorises).
    pub fn sigma_deviation(&self, log_std: &[f32]) -> f64 {
        let n = log_std.len().min(self.log_std_mean.len());
        let (v, m, sd) = (&log_std[..n], &self.log_std_mean[..n], &self.log_std_std[..n]);
        let s = crate::fastmath::simd(
            #[inline(always)]
            || {
                let mut acc = [0.0f64; 8];
                for ((v, m), sd) in v.chunks_exact(8).zip(m.chunks_exact(8)).zip(sd.chunks_exact(8)) {
                    for i in 0..8 {
                        acc[i] += (f64::from(v[i]) - m[i]).abs() / sd[i];
                    }
                }
                let rest = n / 8 * 8;
                acc.iter().sum::<f64>() + (rest..n).map(|i| (f64::from(v[i]) - m[i]).abs() / sd[i]).sum::<f64>()
            },
        );
        s / n.max(1) as f64
    }

    /// Writes the statistics to a safetensors file.
    pub fn save(&self, path: &Path) -> Result<(), ModelError> {
        let (k, d, l) = (self.members, self.width, self.log_std_mean.len());
        let f32s = |v: &[f64]| v.iter().map(|&x| x as f32).collect::<Vec<f32>>();
        let flat = |vs: &[Vec<f64>]| vs.iter().flat_map(|v| f32s(v)).collect::<Vec<f32>>();
        let mut tensors = vec![
            ("feature_mean".to_string(), vec![k, d], flat(&self.feature_mean)),
            ("feature_chol".to_string(), vec![k, d, d], flat(&self.feature_chol)),
            ("log_std_mean".to_string(), vec![l], f32s(&self.log_std_mean)),
            ("log_std_std".to_string(), vec![l], f32s(&self.log_std_std)),
        ];
        let mut meta = HashMap::from([
            ("format".to_string(), "wmwatch-nominal-statistics-1".to_string()),
            ("windows".to_string(), self.windows.to_string()),
        ]);
        if let Some(p) = &self.step_profile {
            tensors.push(("uncertainty_step_mean".to_string(), vec![p.mean.len()], f32s(&p.mean)));
            tensors.push(("uncertainty_step_std".to_string(), vec![p.std.len()], f32s(&p.std)));
            meta.insert("profile_episodes".to_string(), p.episodes.to_string());
        }
        params::write_f32(path, &tensors, meta)
    }

    /// Reads statistics written by [`Self::save`].
    pub fn load(path: &Path) -> Result<Self, ModelError> {
        let (mut t, meta) = params::read_f32(path)?;
        let bad = |what: String| ModelError::Safetensors { file: path.to_path_buf(), what };
        let has_profile = (t.contains_key("uncertainty_step_mean"), t.contains_key("uncertainty_step_std"));
        let mut take = |name: &str, rank: usize| {
            let (shape, v) = t
                .remove(name)
                .ok_or_else(|| ModelError::MissingTensor { file: path.to_path_buf(), name: name.to_string() })?;
            if shape.len() != rank {
                return Err(bad(format!("tensor {name} has shape {shape:?}, expected rank {rank}")));
            }
            Ok((shape, v.into_iter().map(f64::from).collect::<Vec<f64>>()))
        };
        let (ms, mean) = take("feature_mean", 2)?;
        let (cs, chol) = take("feature_chol", 3)?;
        let (ls, ls_mean) = take("log_std_mean", 1)?;
        let (ss, ls_std) = take("log_std_std", 1)?;
        let step_profile = match has_profile {
            (false, false) => None,
            _ => {
                let (pm, mean) = take("uncertainty_step_mean", 1)?;
                let (ps, std) = take("uncertainty_step_std", 1)?;
                if pm != ps
                    || pm[0] == 0
                    || mean.iter().chain(&std).any(|v| !v.is_finite())
                    || std.iter().any(|&v| v < 0.0)
                {
                    return Err(bad(format!(
                        "step profile: shapes {pm:?} and {ps:?}, or non-finite or negative values"
                    )));
                }
                let episodes = meta.get("profile_episodes").and_then(|w| w.parse().ok()).unwrap_or(0);
                Some(StepProfile::new(mean, std, episodes))
            }
        };
        let (k, d) = (ms[0], ms[1]);
        if cs != [k, d, d] || ss != ls || k == 0 || d == 0 {
            return Err(bad(format!("inconsistent shapes {ms:?}, {cs:?}, {ls:?}, {ss:?}")));
        }
        if chol.iter().chain(&mean).chain(&ls_mean).chain(&ls_std).any(|v| !v.is_finite())
            || (0..k).any(|m| (0..d).any(|i| chol[m * d * d + i * d + i] <= 0.0))
            || ls_std.iter().any(|&s| s <= 0.0)
        {
            return Err(bad("non-finite values, or a non-positive diagonal or std".into()));
        }
        Ok(Self {
            members: k,
            width: d,
            feature_mean: mean.chunks(d).map(<[f64]>::to_vec).collect(),
            feature_chol: chol.chunks(d * d).map(<[f64]>::to_vec).collect(),
            log_std_mean: ls_mean,
            log_std_std: ls_std,
            windows: meta.get("windows").and_then(|w| w.parse().ok()).unwrap_or(0),
            step_profile,
        })
    }
}

/// `mean_k sigma_k^2 + var_k mu_k` of element `e` (population variance over the K members):
/// the variance of the members' equal mixture.
pub fn mixture_variance(mu: &[&[f32]], sigma: &[&[f32]], e: usize) -> f64 {
    let k = mu.len() as f64;
    let mean = mu.iter().map(|m| f64::from(m[e])).sum::<f64>() / k;
    let spread = mu.iter().map(|m| (f64::from(m[e]) - mean).powi(2)).sum::<f64>() / k;
    let aleatoric = sigma.iter().map(|s| f64::from(s[e]).powi(2)).sum::<f64>() / k;
    aleatoric + spread
}

/// The lower Cholesky factor `L` (`L L^T = a`) of a symmetric positive definite row-major
/// `[n, n]` matrix; `None` if it is not positive definite.
pub fn cholesky(a: &[f64], n: usize) -> Option<Vec<f64>> {
    let mut l = vec![0.0; n * n];
    for i in 0..n {
        for j in 0..=i {
            let s: f64 = (0..j).map(|k| l[i * n + k] * l[j * n + k]).sum();
            if i == j {
                let v = a[i * n + i] - s;
                if v <= 0.0 || !v.is_finite() {
                    return None;
                }
                l[i * n + i] = v.sqrt();
            } else {
                l[i * n + j] = (a[i * n + j] - s) / l[j * n + j];
            }
        }
    }
    Some(l)
}

/// Solves `L y = b` for a lower triangular row-major `[n, n]` `L`.
pub fn forward_substitute(l: &[f64], n: usize, b: &[f64]) -> Vec<f64> {
    let mut y = vec![0.0; n];
    for i in 0..n {
        let s: f64 = (0..i).map(|k| l[i * n + k] * y[k]).sum();
        y[i] = (b[i] - s) / l[i * n + i];
    }
    y
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn cholesky_and_solve_by_hand() {
        // a = [[4, 2], [2, 3]]: L = [[2, 0], [1, sqrt(2)]].
        let l = cholesky(&[4.0, 2.0, 2.0, 3.0], 2).unwrap();
        assert!((l[0] - 2.0).abs() < 1e-12 && l[1] == 0.0);
        assert!((l[2] - 1.0).abs() < 1e-12 && (l[3] - 2f64.sqrt()).abs() < 1e-12);
        // L y = (2, 3): y0 = 1, y1 = (3 - 1) / sqrt 2 = sqrt 2.
        let y = forward_substitute(&l, 2, &[2.0, 3.0]);
        assert!((y[0] - 1.0).abs() < 1e-12 && (y[1] - 2f64.sqrt()).abs() < 1e-12);
        // ||y||^2 = 3 = b^T a^-1 b: a^-1 = [[3, -2], [-2, 4]] / 8; b = (2, 3): (12 - 24 + 36) / 8 = 3.
        assert!((y.iter().map(|v| v * v).sum::<f64>() - 3.0).abs() < 1e-12);
        assert!(cholesky(&[1.0, 2.0, 2.0, 1.0], 2).is_none(), "indefinite");
    }

    #[test]
    fn mixture_variance_by_hand() {
        // Two members: mu 1 and 3 (mean 2, population variance 1), sigma 1 and 2 (mean sigma^2 2.5).
        let (m1, m2, s1, s2) = ([1.0f32], [3.0f32], [1.0f32], [2.0f32]);
        assert!((mixture_variance(&[&m1, &m2], &[&s1, &s2], 0) - 3.5).abs() < 1e-12);
        // One member: its own sigma^2.
        assert!((mixture_variance(&[&m1], &[&s2], 0) - 4.0).abs() < 1e-12);
    }

    #[test]
    fn step_profile_by_hand() {
        // Three episodes; the last is a step shorter. Step 0: 1, 2, 3 (mean 2, population std
        // sqrt(2/3)); step 1: 1, 1, 1 (std 0); step 2: 4, 6 (mean 5, std 1).
        let p = StepProfile::fit(&[vec![1.0, 1.0, 4.0], vec![2.0, 1.0, 6.0], vec![3.0, 1.0]]).unwrap();
        assert_eq!(p.mean, vec![2.0, 1.0, 5.0]);
        assert!((p.std[0] - (2.0f64 / 3.0).sqrt()).abs() < 1e-12 && p.std[1] == 0.0 && (p.std[2] - 1.0).abs() < 1e-12);
        assert_eq!(p.episodes, 3);
        // Floor: 0.1 x the median std (sqrt(2/3)).
        let f = PHASE_STD_FLOOR * (2.0f64 / 3.0).sqrt();
        assert!((p.floor() - f).abs() < 1e-12);
        // Step 1 has std 0: the floor alone. Step 2: (7 - 5) / sqrt(1 + f^2). Past the end: step 2's.
        assert!((p.normalise(1, 1.5) - 0.5 / f).abs() < 1e-9);
        let at2 = 2.0 / (1.0 + f * f).sqrt();
        assert!((p.normalise(2, 7.0) - at2).abs() < 1e-12 && (p.normalise(500, 7.0) - at2).abs() < 1e-12);
        assert!(StepProfile::fit(&[]).is_none() && StepProfile::fit(&[vec![]]).is_none());
        // It travels with the statistics file.
        let s = NominalStats {
            members: 1,
            width: 1,
            feature_mean: vec![vec![0.5]],
            feature_chol: vec![vec![0.5]],
            log_std_mean: vec![0.5],
            log_std_std: vec![0.5],
            windows: 2,
            step_profile: Some(p.clone()),
        };
        // Removed when the test ends.
        let scratch_dir = tempfile::Builder::new().prefix("wmwatch-profile-").tempdir().unwrap();
        let dir = scratch_dir.path().to_path_buf();
        s.save(&dir.join(NOMINAL_FILE)).unwrap();
        let back = NominalStats::load(&dir.join(NOMINAL_FILE)).unwrap().step_profile.unwrap();
        assert_eq!(back.episodes, 3);
        assert!((back.normalise(2, 7.0) - at2).abs() < 1e-6);
    }
}
