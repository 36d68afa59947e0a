//! Conformal calibration of non-conformity scores (the paper's "Conformal prediction"), as
//! one small pure library that both the offline evaluation and the live alerter use, so the
//! two can never disagree.
//!
//! - [`TriangularFilter`]: the causal triangular filter (window 50 by default) over a score
//!   series, heaviest on the most recent sample: a plain (zero-padded) causal convolution by
//!   default, or with renormalised weights at an episode's start ([`FilterStart`]).
//! - [`trajectory_statistic`]: the maximum of the filtered series.
//! - [`conformal_threshold`]: the split-conformal (1 - alpha) quantile of calibration
//!   statistics with the finite-sample correction; [`threshold_with`] and [`Guarantee`] for a
//!   training-conditional threshold (false-alarm rate at most alpha with a stated confidence
//!   over the calibration draw).
//! - [`jackknife`]: the delete-d jackknife over K random half splits of the held-out nominal
//!   set, reporting nominal, failure and count-weighted accuracy as mean ± std.
//! - [`AlarmState`]: when an alarm is raised and cleared, for the alerter and the evaluation.
//! - [`detector`]: deployment detectors, channels standardised in the robot's motion context,
//!   spikes and CUSUMs, with a conformal threshold per channel.
//! - [`auroc`] and [`first_crossing`] for reports.

mod alarm;
pub mod detector;
mod jackknife;
pub mod thresholds;

pub use alarm::{AlarmChange, AlarmState, raised_at};
pub use jackknife::{FoldResult, Jackknife, JackknifeConfig, MeanStd, jackknife};
pub use thresholds::Threshold;

/// The paper's filter window.
pub const DEFAULT_WINDOW: usize = 50;

/// How the filter treats an episode's first `W - 1` steps, before a full window exists.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum FilterStart {
    /// A plain causal convolution (the paper's "the score sequence is convolved with a
    /// triangular filter"): steps before the episode's first count as 0 and the sum is divided
    /// by the full window's weight, so a score at the very start weighs `W / sum(w)` (2/51 for
    /// W = 50) and the filter "smooths out high frequency aberrations" there too.
    #[default]
    ZeroPadded,
    /// The weights of the samples that exist are renormalised, so the first filtered value is
    /// the first score (this project's filter before the detection issue; a thresholds file
    /// without a `start` field was fitted with it).
    Renormalised,
}

/// A triangular filter's settings: its window and its start.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct FilterSpec {
    /// Window W (at least 1).
    pub window: usize,
    /// The episode's start.
    pub start: FilterStart,
}

impl Default for FilterSpec {
    fn default() -> Self {
        Self { window: DEFAULT_WINDOW, start: FilterStart::default() }
    }
}

impl FilterSpec {
    /// Window `window`, zero-padded start.
    pub fn window(window: usize) -> Self {
        Self { window, start: FilterStart::ZeroPadded }
    }
}

/// The causal triangular filter.
///
/// With window W, the filtered value at step t is
/// `sum_{k=0}^{m-1} (W - k) * s[t-k] / D` with `m = min(W, t + 1)`: the newest sample weighs W,
/// the oldest in the window 1. `D` is the full window's weight `W (W + 1) / 2` for a
/// [`FilterStart::ZeroPadded`] filter, and `sum_{k<m} (W - k)` for a
/// [`FilterStart::Renormalised`] one; once W samples exist the two are the same. Sums run in
/// f64 in a fixed order, so the streaming and offline forms give bit-identical results.
#[derive(Debug, Clone)]
pub struct TriangularFilter {
    spec: FilterSpec,
    recent: std::collections::VecDeque<f64>,
}

impl TriangularFilter {
    /// A filter (the window at least 1).
    pub fn new(spec: FilterSpec) -> Self {
        let spec = FilterSpec { window: spec.window.max(1), ..spec };
        Self { spec, recent: std::collections::VecDeque::with_capacity(spec.window) }
    }

    /// The settings.
    pub fn spec(&self) -> FilterSpec {
        self.spec
    }

    /// Forgets every sample (a new episode).
    pub fn reset(&mut self) {
        self.recent.clear();
    }

    /// Takes the next score and returns the filtered value.
    pub fn push(&mut self, score: f64) -> f64 {
        let w_max = self.spec.window;
        if self.recent.len() == w_max {
            self.recent.pop_back();
        }
        self.recent.push_front(score);
        let (mut num, mut den) = (0.0, 0.0);
        for (k, s) in self.recent.iter().enumerate() {
            let w = (w_max - k) as f64;
            num += w * s;
            den += w;
        }
        if self.spec.start == FilterStart::ZeroPadded {
            den = (w_max * (w_max + 1) / 2) as f64;
        }
        num / den
    }

    /// The filtered series of a whole episode.
    pub fn apply(spec: FilterSpec, scores: &[f64]) -> Vec<f64> {
        let mut f = Self::new(spec);
        scores.iter().map(|&s| f.push(s)).collect()
    }
}

/// The trajectory-level statistic: the maximum of the filtered series (`-inf` when empty).
pub fn trajectory_statistic(spec: FilterSpec, scores: &[f64]) -> f64 {
    TriangularFilter::apply(spec, scores).into_iter().fold(f64::NEG_INFINITY, f64::max)
}

/// Why a threshold cannot be fitted.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[non_exhaustive]
pub enum CalibrateError {
    /// alpha is not in (0, 1).
    #[error("alpha = {alpha} must be in (0, 1)")]
    Alpha {
        /// The alpha given.
        alpha: f64,
    },
    /// Too few calibration trajectories for this alpha: the corrected quantile would be the
    /// (n+1)-th smallest of n values, an infinite threshold that never alarms.
    #[error(
        "{n} calibration trajectories are too few for alpha = {alpha}: ceil((n+1)(1-alpha)) exceeds n; at least {needed} are needed"
    )]
    TooFew {
        /// Trajectories given.
        n: usize,
        /// The alpha asked for.
        alpha: f64,
        /// The smallest n that works.
        needed: usize,
    },
    /// The confidence of a training-conditional threshold is not in (0, 1).
    #[error("confidence = {confidence} must be in (0, 1)")]
    Confidence {
        /// The confidence given.
        confidence: f64,
    },
    /// Too few calibration trajectories for a training-conditional threshold: even the
    /// largest of them exceeds a fraction alpha of the nominal law with probability over
    /// 1 - confidence.
    #[error(
        "{n} calibration trajectories are too few for alpha = {alpha} at confidence {confidence}: (1 - alpha)^n exceeds 1 - confidence; at least {needed} are needed"
    )]
    TooFewForConfidence {
        /// Trajectories given.
        n: usize,
        /// The alpha asked for.
        alpha: f64,
        /// The confidence asked for.
        confidence: f64,
        /// The smallest n that works.
        needed: usize,
    },
    /// A calibration statistic is NaN.
    #[error("calibration statistic {index} is NaN")]
    NaN {
        /// Its index.
        index: usize,
    },
}

/// The rank `k = ceil((n + 1)(1 - alpha))` (1-based) of the corrected quantile.
pub fn conformal_rank(n: usize, alpha: f64) -> usize {
    // Guard against 0.85 * 21 = 17.849999... style rounding just above an integer.
    let x = (n as f64 + 1.0) * (1.0 - alpha);
    let r = x.round();
    if (x - r).abs() < 1e-9 { r as usize } else { x.ceil() as usize }
}

/// The smallest calibration set that allows `alpha`.
pub fn min_calibration_size(alpha: f64) -> usize {
    (1..100_000).find(|&n| conformal_rank(n, alpha) <= n).unwrap_or(usize::MAX)
}

/// The split-conformal threshold: the `ceil((n+1)(1-alpha))`-th smallest calibration
/// statistic. A trajectory whose statistic exceeds it is flagged; for exchangeable
/// trajectories the false-alarm probability is at most alpha.
pub fn conformal_threshold(statistics: &[f64], alpha: f64) -> Result<f64, CalibrateError> {
    check(statistics, alpha)?;
    let n = statistics.len();
    let k = conformal_rank(n, alpha);
    if k > n || n == 0 {
        return Err(CalibrateError::TooFew { n, alpha, needed: min_calibration_size(alpha) });
    }
    Ok(order_statistic(statistics, k))
}

/// Alpha in (0, 1) and no NaN among the statistics.
fn check(statistics: &[f64], alpha: f64) -> Result<(), CalibrateError> {
    if !(alpha > 0.0 && alpha < 1.0) {
        return Err(CalibrateError::Alpha { alpha });
    }
    if let Some(index) = statistics.iter().position(|s| s.is_nan()) {
        return Err(CalibrateError::NaN { index });
    }
    Ok(())
}

/// The `r`-th smallest (1-based) of `statistics`.
fn order_statistic(statistics: &[f64], r: usize) -> f64 {
    let mut sorted = statistics.to_vec();
    sorted.sort_by(f64::total_cmp);
    sorted[r - 1]
}

/// What a calibrated threshold promises about its false-alarm rate on nominal trajectories.
///
/// The split-conformal threshold ([`conformal_threshold`], the paper's) holds alpha *on
/// average over the draw of the calibration set*: one calibration set may give a threshold
/// whose false-alarm rate is above alpha, another one below. For n calibration trajectories
/// and the threshold at rank `r` (the `n - r` largest statistics above it), the false-alarm
/// rate the fitted threshold has is a random variable, `Beta(n - r + 1, r)` for continuous
/// statistics, whose mean is `1 - r / (n + 1)`. A fleet that keeps one set of thresholds for
/// months lives with that one draw, so deployment can ask instead for a *training-conditional*
/// guarantee (Vovk 2012, "Conditional validity of inductive conformal predictors"; the PAC
/// prediction sets of Park et al. 2020 and Bates et al. 2021): with probability at least
/// `confidence` over the calibration draw, the fitted threshold's false-alarm rate is at most
/// alpha.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub enum Guarantee {
    /// `P(alarm) <= alpha` over both the calibration draw and the new trajectory.
    #[default]
    Marginal,
    /// `P(false-alarm rate of the threshold <= alpha) >= confidence` over the calibration draw.
    Conditional {
        /// `1 - delta`, e.g. 0.9.
        confidence: f64,
    },
}

/// The rank (1-based) of the training-conditional threshold among n sorted statistics: the
/// smallest `r` whose threshold exceeds a fraction alpha of the nominal law with probability at
/// most `1 - confidence`. The `k = n - r` statistics above the threshold are the largest `k`
/// with `P(Binomial(n, alpha) <= k) <= 1 - confidence` (the fitted threshold's false-alarm
/// rate is above alpha exactly when at most `k` of the n calibration statistics fall in the
/// top alpha of the law). `None` when even `k = 0` fails: `(1 - alpha)^n > 1 - confidence`.
pub fn conditional_rank(n: usize, alpha: f64, confidence: f64) -> Option<usize> {
    let ln_delta = (1.0 - confidence).ln();
    let (lp, lq) = (alpha.ln(), (-alpha).ln_1p());
    // ln P(Bin <= k), accumulated term by term in log space (n up to millions, alpha small).
    let mut ln_pmf = n as f64 * lq;
    let mut ln_cdf = ln_pmf;
    if n == 0 || ln_cdf > ln_delta {
        return None;
    }
    let mut k = 0;
    while k + 1 < n {
        // pmf(k + 1) = pmf(k) * (n - k) / (k + 1) * alpha / (1 - alpha)
        ln_pmf += ((n - k) as f64).ln() - ((k + 1) as f64).ln() + lp - lq;
        let (hi, lo) = if ln_cdf > ln_pmf { (ln_cdf, ln_pmf) } else { (ln_pmf, ln_cdf) };
        let next = hi + (lo - hi).exp().ln_1p();
        if next > ln_delta {
            break;
        }
        (ln_cdf, k) = (next, k + 1);
    }
    Some(n - k)
}

/// The smallest calibration set that allows `alpha` at `confidence`:
/// `ceil(ln(1 - confidence) / ln(1 - alpha))`.
pub fn min_conditional_calibration_size(alpha: f64, confidence: f64) -> usize {
    let n = ((1.0 - confidence).ln() / (-alpha).ln_1p()).ceil().max(1.0) as usize;
    // Rounding of the logs: step to the first n that the rank accepts.
    (n.saturating_sub(1).max(1)..).find(|&m| conditional_rank(m, alpha, confidence).is_some()).unwrap_or(n)
}

/// The threshold of `statistics` at `alpha` under `guarantee`: [`conformal_threshold`] for
/// [`Guarantee::Marginal`], the [`conditional_rank`]-th smallest for [`Guarantee::Conditional`].
pub fn threshold_with(statistics: &[f64], alpha: f64, guarantee: Guarantee) -> Result<f64, CalibrateError> {
    let Guarantee::Conditional { confidence } = guarantee else {
        return conformal_threshold(statistics, alpha);
    };
    check(statistics, alpha)?;
    if !(confidence > 0.0 && confidence < 1.0) {
        return Err(CalibrateError::Confidence { confidence });
    }
    let n = statistics.len();
    let r = conditional_rank(n, alpha, confidence).ok_or(CalibrateError::TooFewForConfidence {
        n,
        alpha,
        confidence,
        needed: min_conditional_calibration_size(alpha, confidence),
    })?;
    Ok(order_statistic(statistics, r))
}

/// Whether a trajectory statistic is flagged against a threshold (strictly above).
pub fn flagged(statistic: f64, threshold: f64) -> bool {
    statistic > threshold
}

/// The first step whose filtered score exceeds `threshold`, if any.
pub fn first_crossing(spec: FilterSpec, scores: &[f64], threshold: f64) -> Option<usize> {
    let mut f = TriangularFilter::new(spec);
    scores.iter().position(|&s| f.push(s) > threshold)
}

/// Area under the ROC curve of `positive` scores against `negative` ones: the probability
/// that a random positive scores above a random negative, ties counting one half
/// (the Mann-Whitney U statistic over n_pos * n_neg). NaN if either set is empty.
pub fn auroc(negative: &[f64], positive: &[f64]) -> f64 {
    if negative.is_empty() || positive.is_empty() {
        return f64::NAN;
    }
    let mut neg = negative.to_vec();
    neg.sort_by(f64::total_cmp);
    let mut u = 0.0;
    for &p in positive {
        let below = neg.partition_point(|&n| n < p);
        let not_above = neg.partition_point(|&n| n <= p);
        u += below as f64 + 0.5 * (not_above - below) as f64;
    }
    u / (negative.len() as f64 * positive.len() as f64)
}

/// The seeded generator for permutations and simulations (the workspace's one, re-exported).
pub use wmwatch_rng::SplitMix64;

#[cfg(test)]
mod tests {
    use super::*;

    const RENORM3: FilterSpec = FilterSpec { window: 3, start: FilterStart::Renormalised };

    #[test]
    fn zero_padded_filter_by_hand() {
        // Window 3: weights 3, 2, 1, always over the full weight 6.
        let f = TriangularFilter::apply(FilterSpec::window(3), &[1.0, 2.0, 3.0, 4.0, 10.0]);
        let want = [
            3.0 / 6.0,                           // 3 * 1 (and two zeros)
            (3.0 * 2.0 + 2.0 * 1.0) / 6.0,       // 8/6
            (3.0 * 3.0 + 2.0 * 2.0 + 1.0) / 6.0, // 14/6, a full window from here on
            (3.0 * 4.0 + 2.0 * 3.0 + 2.0) / 6.0, // 20/6
            (30.0 + 8.0 + 3.0) / 6.0,            // 41/6
        ];
        for (a, b) in f.iter().zip(want) {
            assert!((a - b).abs() < 1e-12, "{f:?}");
        }
        // The paper's window: a score of 1 at the start weighs 50 / 1275; a constant series
        // reaches its value once 50 samples exist and stays there.
        let c = TriangularFilter::apply(FilterSpec::default(), &[0.25; 120]);
        assert!((c[0] - 0.25 * 50.0 / 1275.0).abs() < 1e-15);
        assert!(c[49..].iter().all(|v| (v - 0.25).abs() < 1e-15), "{:?}", &c[45..52]);
        assert!(c.windows(2).all(|p| p[1] >= p[0]));
    }

    #[test]
    fn filter_by_hand() {
        // Window 3, renormalised: weights 3, 2, 1 on the newest, previous, oldest.
        let f = TriangularFilter::apply(RENORM3, &[1.0, 2.0, 3.0, 4.0, 10.0]);
        let want = [
            1.0,                                 // only one sample: itself
            (3.0 * 2.0 + 2.0 * 1.0) / 5.0,       // 8/5 = 1.6
            (3.0 * 3.0 + 2.0 * 2.0 + 1.0) / 6.0, // 14/6
            (3.0 * 4.0 + 2.0 * 3.0 + 2.0) / 6.0, // 20/6
            (30.0 + 8.0 + 3.0) / 6.0,            // 41/6
        ];
        for (a, b) in f.iter().zip(want) {
            assert!((a - b).abs() < 1e-12, "{f:?}");
        }
        assert!((trajectory_statistic(RENORM3, &[1.0, 2.0, 3.0, 4.0, 10.0]) - 41.0 / 6.0).abs() < 1e-12);
        // A constant series stays constant, at every length, for the paper's window.
        let renorm = FilterSpec { start: FilterStart::Renormalised, ..FilterSpec::default() };
        assert!(TriangularFilter::apply(renorm, &[0.25; 120]).iter().all(|v| (v - 0.25).abs() < 1e-15));
        // Streaming after a reset equals a fresh filter.
        let mut s = TriangularFilter::new(RENORM3);
        s.push(100.0);
        s.reset();
        assert_eq!(s.push(1.0), 1.0);
    }

    #[test]
    fn quantile_by_hand() {
        let stats: Vec<f64> = (1..=10).map(f64::from).collect();
        // n = 10, alpha = 0.15: ceil(11 * 0.85) = ceil(9.35) = 10 -> the 10th smallest.
        assert_eq!(conformal_rank(10, 0.15), 10);
        assert_eq!(conformal_threshold(&stats, 0.15).unwrap(), 10.0);
        // alpha = 0.3: ceil(11 * 0.7) = ceil(7.7) = 8.
        assert_eq!(conformal_threshold(&stats, 0.3).unwrap(), 8.0);
        // n = 19, alpha = 0.1: (20)(0.9) = 18 exactly -> rank 18, not 19.
        assert_eq!(conformal_rank(19, 0.1), 18);
        // Order of the input does not matter.
        let mut rev = stats.clone();
        rev.reverse();
        assert_eq!(conformal_threshold(&rev, 0.3).unwrap(), 8.0);
    }

    #[test]
    fn too_few_and_bad_alpha_are_errors() {
        // alpha = 0.15 needs n >= 6: at n = 5, ceil(6 * 0.85) = 6 > 5.
        assert_eq!(min_calibration_size(0.15), 6);
        assert_eq!(conformal_threshold(&[1.0; 5], 0.15), Err(CalibrateError::TooFew { n: 5, alpha: 0.15, needed: 6 }));
        assert!(conformal_threshold(&[1.0; 6], 0.15).is_ok());
        assert_eq!(conformal_threshold(&[1.0; 6], 1.0), Err(CalibrateError::Alpha { alpha: 1.0 }));
        assert_eq!(conformal_threshold(&[1.0; 6], 0.0), Err(CalibrateError::Alpha { alpha: 0.0 }));
        assert_eq!(conformal_threshold(&[1.0, f64::NAN], 0.5), Err(CalibrateError::NaN { index: 1 }));
    }

    /// On exchangeable scores the false-alarm rate of the fitted threshold stays at or below
    /// alpha: draw n + 1 iid trajectory statistics, fit on n, test the last, many times.
    #[test]
    fn coverage_holds_by_simulation() {
        let mut rng = SplitMix64::new(42);
        for (n, alpha) in [(7, 0.15), (20, 0.1), (50, 0.15), (13, 0.3)] {
            let draws = 10_000;
            let mut alarms = 0;
            for _ in 0..draws {
                // Each "trajectory": 12 iid scores through the paper's filter, then the max.
                let mut stat = || {
                    trajectory_statistic(FilterSpec::default(), &(0..12).map(|_| rng.next_f64()).collect::<Vec<_>>())
                };
                let cal: Vec<f64> = (0..n).map(|_| stat()).collect();
                let test = stat();
                let t = conformal_threshold(&cal, alpha).unwrap();
                alarms += flagged(test, t) as u32;
            }
            let rate = f64::from(alarms) / f64::from(draws);
            // The guarantee: P(alarm) <= alpha (exactly 1 - k/(n+1)); allow 3 sigma of noise.
            let sigma = (alpha * (1.0 - alpha) / f64::from(draws)).sqrt();
            assert!(rate <= alpha + 3.0 * sigma, "n {n} alpha {alpha}: false-alarm rate {rate}");
            let exact = 1.0 - conformal_rank(n, alpha) as f64 / (n as f64 + 1.0);
            assert!((rate - exact).abs() < 4.0 * sigma + 1e-9, "n {n} alpha {alpha}: rate {rate}, theory {exact}");
        }
    }

    #[test]
    fn conditional_rank_by_hand() {
        // n = 1500, alpha = 0.0025, confidence 0.975: P(Bin <= 0) = 0.9975^1500 = 0.0234 <= 0.025,
        // P(Bin <= 1) = 0.0234 * (1 + 1500 * 0.0025 / 0.9975) = 0.111 > 0.025 -> the largest.
        assert_eq!(conditional_rank(1500, 0.0025, 0.975), Some(1500));
        // The marginal rank of the same set is the third largest.
        assert_eq!(conformal_rank(1500, 0.0025), 1498);
        // n = 400: 0.9975^400 = 0.368 > 0.025: no threshold at all.
        assert_eq!(conditional_rank(400, 0.0025, 0.975), None);
        assert_eq!(min_conditional_calibration_size(0.0025, 0.975), 1474);
        assert_eq!(conditional_rank(1473, 0.0025, 0.975), None);
        assert_eq!(conditional_rank(1474, 0.0025, 0.975), Some(1474));
        // n = 100, alpha = 0.1, confidence 0.9: P(Bin(100, 0.1) <= 5) = 0.0576, <= 6 = 0.1172.
        assert_eq!(conditional_rank(100, 0.1, 0.9), Some(95));
        let stats: Vec<f64> = (1..=100).map(f64::from).collect();
        assert_eq!(threshold_with(&stats, 0.1, Guarantee::Conditional { confidence: 0.9 }).unwrap(), 95.0);
        assert_eq!(
            threshold_with(&stats, 0.1, Guarantee::Marginal).unwrap(),
            conformal_threshold(&stats, 0.1).unwrap()
        );
        let e = threshold_with(&stats[..10], 0.1, Guarantee::Conditional { confidence: 0.9 });
        assert_eq!(e, Err(CalibrateError::TooFewForConfidence { n: 10, alpha: 0.1, confidence: 0.9, needed: 22 }));
        let e = threshold_with(&stats, 0.1, Guarantee::Conditional { confidence: 1.0 });
        assert_eq!(e, Err(CalibrateError::Confidence { confidence: 1.0 }));
    }

    /// The fitted threshold's own false-alarm rate (a property of one calibration draw) is above
    /// alpha in at most 1 - confidence of the draws for the conditional threshold; the marginal
    /// one exceeds alpha far more often, though it holds alpha on average. Uniform statistics,
    /// so the rate of threshold `t` is `1 - t` exactly.
    #[test]
    fn the_conditional_guarantee_holds_by_simulation() {
        let mut rng = SplitMix64::new(7);
        let (n, alpha, confidence, draws) = (200, 0.05, 0.9, 4_000);
        let (mut over_conditional, mut over_marginal, mut mean_marginal) = (0, 0, 0.0);
        for _ in 0..draws {
            let cal: Vec<f64> = (0..n).map(|_| rng.next_f64()).collect();
            let c = threshold_with(&cal, alpha, Guarantee::Conditional { confidence }).unwrap();
            let m = conformal_threshold(&cal, alpha).unwrap();
            over_conditional += (1.0 - c > alpha) as u32;
            over_marginal += (1.0 - m > alpha) as u32;
            mean_marginal += (1.0 - m) / f64::from(draws);
        }
        let (pc, pm) = (f64::from(over_conditional) / f64::from(draws), f64::from(over_marginal) / f64::from(draws));
        let sigma = (0.1f64 * 0.9 / f64::from(draws)).sqrt();
        assert!(pc <= 1.0 - confidence + 3.0 * sigma, "conditional: rate above alpha in {pc} of draws");
        assert!(pm > 0.3, "marginal: rate above alpha in only {pm} of draws");
        assert!(mean_marginal <= alpha + 0.002, "marginal: mean rate {mean_marginal}");
    }

    #[test]
    fn auroc_by_hand() {
        assert_eq!(auroc(&[1.0, 2.0], &[3.0, 4.0]), 1.0);
        assert_eq!(auroc(&[3.0, 4.0], &[1.0, 2.0]), 0.0);
        // One tie of four pairs: (1 + 1 + 0.5 + 0) / 4 with negatives {1, 3}, positives {2, 3}... by hand:
        // pos 2: above neg 1 (1), below neg 3 (0) -> 1; pos 3: above 1 (1), tie with 3 (0.5) -> 1.5.
        assert_eq!(auroc(&[1.0, 3.0], &[2.0, 3.0]), 2.5 / 4.0);
        assert!(auroc(&[], &[1.0]).is_nan());
    }

    #[test]
    fn first_crossing_by_hand() {
        // Window 1 is no smoothing: the first score above 2.5 is at index 2.
        assert_eq!(first_crossing(FilterSpec::window(1), &[1.0, 2.0, 3.0, 1.0], 2.5), Some(2));
        assert_eq!(first_crossing(FilterSpec::window(1), &[1.0, 2.0], 2.5), None);
    }
}
