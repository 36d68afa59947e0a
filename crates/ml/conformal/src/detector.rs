//! Deployment detectors: alarms within a step or two of the evidence at a false-alarm budget a
//! fleet can live with, with split-conformal coverage of whole episodes.
//!
//! The paper's rule (one score, a triangular filter of 50 steps, one threshold on its maximum)
//! classifies trajectories well but speaks late: a 50-step filter needs seconds to move, and
//! the nominal spread of a raw score during pushing hides what is plain at rest. A
//! [`Detector`] runs several *channels* side by side and raises an alarm when any of them
//! exceeds its own conformal threshold:
//!
//! - each channel reads one non-conformity score, **standardised in the robot's motion
//!   context**: the scorer's `agent_motion` measurement (how far the proprioceptive state moved
//!   since the previous step) picks a bin ([`MotionContext`]), and the score is centred and
//!   scaled by the nominal score's median and upper spread in that bin. A still robot is
//!   compared with still robots, a moving one with moving ones; no step index is involved, so
//!   a task that starts late or runs slower is not mistaken for a fault (Mondrian conformal
//!   prediction, with the taxonomy read from proprioception). The steps before the robot first
//!   moves in an episode have a bin of their own ([`MotionContext::waiting`]): a robot waiting
//!   to start shows the scene of an episode's first frame, which the world model meets once per
//!   training episode, and is compared with that, not with a robot pausing mid-task;
//! - a channel either takes the standardised value as it is ([`Accumulate::None`], a spike: a
//!   recoloured block is one wildly improbable frame) or accumulates it in a one-sided CUSUM
//!   (`C_t = max(0, C_{t-1} + u_t - drift)`, Page 1954), which adds up small persistent excesses
//!   (a block that keeps sliding) and forgets nominal wobble;
//! - the **stillness** channel ([`ChannelInput::Stillness`]) reads how much the scene changed
//!   (`latent_motion`) against the least change nominal steps of the same motion bin show:
//!   `ln((floor_b + eps) / (latent_motion + eps))`. A frozen camera delivers the same frame
//!   while the robot moves, something no nominal step does;
//! - the **scene's jump** is the other side of the same measurement: `latent_motion` read as a
//!   score and standardised in its motion bin (`latent_motion:spike`). A block recoloured
//!   between two frames changes the latent far more than the robot's motion does, whether or
//!   not the world model's prediction of the next latent is surprised by it.
//!
//! Calibration ([`fit_detector`]): the context bins, centres, scales and stillness floors come
//! from *reference* nominal episodes (the world model's training split), and each channel's
//! threshold is the split-conformal `(1 - alpha / J)` quantile of its per-episode maximum over
//! the *calibration* nominal episodes, for `J` channels. By the union bound a nominal episode
//! exchangeable with the calibration ones raises an alarm with probability at most alpha.
//! With a confidence ([`DetectorSpec::confidence`]), each channel's threshold is instead the
//! training-conditional one at `1 - (1 - confidence) / J` ([`crate::Guarantee`]): with
//! probability at least `confidence` over the calibration draw, the fitted detector's own
//! false-alarm rate is at most alpha (union bound over the channels, both for alpha and for
//! the miss).
//!
//! The statistic a detector reports per step ([`DetectorState::push`]) is the largest excess of
//! a channel's value over its threshold (in the channel's standardised units): above 0 is an
//! alarm, by the same [`crate::AlarmState`] the alerter and the evaluation share.

use serde::{Deserialize, Serialize};

use crate::{CalibrateError, Guarantee, threshold_with};

/// The measurement the motion context reads (published by the scorer with every score).
pub const AGENT_MOTION: &str = "agent_motion";
/// The measurement the stillness channel reads.
pub const LATENT_MOTION: &str = "latent_motion";

/// Bins of the robot's motion: bin `b` holds the values above `b` of the edges; with
/// [`waiting`](Self::waiting), one more bin, the last, for the steps before the robot first
/// moves in the episode.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct MotionContext {
    /// The measurement binned.
    pub measurement: String,
    /// Increasing bin edges (the first, 0, parts the still steps from the moving ones).
    pub edges: Vec<f64>,
    /// The steps of an episode before its first moving step are a bin of their own (files of
    /// before have none: `false`).
    #[serde(default)]
    pub waiting: bool,
}

impl MotionContext {
    /// The bin of a value; a missing one (an episode's first step) is bin 0.
    pub fn bin(&self, x: Option<f64>) -> usize {
        x.map_or(0, |x| self.edges.iter().filter(|&&e| x > e).count())
    }

    /// The bin of a step with value `x` in an episode whose robot has (`moved`) or has not yet
    /// moved, this step included.
    pub fn bin_at(&self, x: Option<f64>, moved: bool) -> usize {
        if self.waiting && !moved { self.edges.len() + 1 } else { self.bin(x) }
    }

    /// Whether a step with value `x` moves the robot (is above the first edge).
    pub fn moves(&self, x: Option<f64>) -> bool {
        x.is_some_and(|x| x > self.edges.first().copied().unwrap_or(0.0))
    }

    /// Number of bins.
    pub fn bins(&self) -> usize {
        self.edges.len() + 1 + usize::from(self.waiting)
    }
}

/// What a channel reads each step.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case", deny_unknown_fields)]
pub enum ChannelInput {
    /// A score, standardised per motion bin: `(x - center[b]) / scale[b]`.
    Score {
        /// The score's name.
        score: String,
        /// Nominal median per bin.
        center: Vec<f64>,
        /// Nominal upper spread per bin (`(q99 - median) / 2.326`, floored).
        scale: Vec<f64>,
    },
    /// The scene standing still while the robot moves: `ln((floor[b] + eps) / (m + eps))` for
    /// the latent motion `m`.
    Stillness {
        /// The latent-motion measurement.
        measurement: String,
        /// The least latent motion of nominal steps per bin (1st percentile).
        floor: Vec<f64>,
        /// Keeps the ratio finite for a frame identical to the last.
        eps: f64,
    },
}

/// How a channel turns its per-step values into the value compared with its threshold.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case", deny_unknown_fields)]
pub enum Accumulate {
    /// The value itself.
    None,
    /// A one-sided CUSUM with the given drift (in standardised units).
    Cusum {
        /// Subtracted every step before accumulating.
        drift: f64,
    },
}

/// One channel of a detector.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Channel {
    /// A name for reports and alarms, e.g. `wm_surprise:spike`.
    pub name: String,
    /// What it reads.
    pub input: ChannelInput,
    /// How it accumulates.
    pub accumulate: Accumulate,
    /// Its share of the detector's alpha.
    pub alpha: f64,
    /// Its conformal threshold.
    pub threshold: f64,
}

/// A calibrated detector: an alarm when any channel exceeds its threshold.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Detector {
    /// The name alarms carry as their score, e.g. `wm_event`.
    pub name: String,
    /// The false-alarm budget per nominal episode.
    pub alpha: f64,
    /// Calibration trajectories the thresholds were fitted on.
    pub n: usize,
    /// With a training-conditional guarantee: the confidence, over the calibration draw, that
    /// the thresholds' false-alarm rate is at most alpha ([`Guarantee::Conditional`]; none:
    /// the marginal guarantee of split conformal).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub confidence: Option<f64>,
    /// Reference episodes the standardisation was fitted on.
    pub reference: usize,
    /// The motion bins.
    pub context: MotionContext,
    /// The channels.
    pub channels: Vec<Channel>,
}

/// One robot's running state of a detector over an episode.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct DetectorState {
    cusum: Vec<f64>,
    /// Whether the robot has moved yet in this episode.
    moved: bool,
}

impl DetectorState {
    /// A fresh episode.
    pub fn new() -> Self {
        Self::default()
    }

    /// Takes one step (`get` gives a score or measurement of the step by name) and returns the
    /// detector statistic: the largest excess of a channel's value over its threshold (`NaN`
    /// when no channel has its input this step); above [`Detector::THRESHOLD`] is an alarm.
    pub fn push(&mut self, d: &Detector, get: &dyn Fn(&str) -> Option<f64>) -> f64 {
        self.push_channels(d, get).into_iter().flatten().fold(f64::NAN, f64::max)
    }

    /// As [`DetectorState::push`], each channel's excess over its threshold.
    pub fn push_channels(&mut self, d: &Detector, get: &dyn Fn(&str) -> Option<f64>) -> Vec<Option<f64>> {
        self.cusum.resize(d.channels.len(), 0.0);
        let motion = get(&d.context.measurement);
        self.moved |= d.context.moves(motion);
        let bin = d.context.bin_at(motion, self.moved);
        d.channels
            .iter()
            .zip(self.cusum.iter_mut())
            .map(|(c, acc)| {
                let u = c.input.value(bin, get)?;
                let v = match c.accumulate {
                    Accumulate::None => u,
                    Accumulate::Cusum { drift } => {
                        *acc = (*acc + u - drift).max(0.0);
                        *acc
                    }
                };
                Some(v - c.threshold)
            })
            .collect()
    }
}

impl ChannelInput {
    /// The standardised value in motion bin `bin`, if the step has the input.
    fn value(&self, bin: usize, get: &dyn Fn(&str) -> Option<f64>) -> Option<f64> {
        match self {
            ChannelInput::Score { score, center, scale } => {
                let x = get(score).filter(|x| x.is_finite())?;
                Some((x - center[bin]) / scale[bin])
            }
            ChannelInput::Stillness { measurement, floor, eps } => {
                let m = get(measurement).filter(|x| x.is_finite())?.max(0.0);
                Some(((floor[bin] + eps) / (m + eps)).ln())
            }
        }
    }

    /// The name of what it reads.
    pub fn reads(&self) -> &str {
        match self {
            ChannelInput::Score { score, .. } => score,
            ChannelInput::Stillness { measurement, .. } => measurement,
        }
    }
}

impl Detector {
    /// The detector statistic is compared with this: an alarm when some channel is above its
    /// own threshold.
    pub const THRESHOLD: f64 = 0.0;

    /// The detector statistic of a whole episode, step by step (`series(name)` gives a score or
    /// measurement's series, `None` per missing step).
    pub fn statistic<'a>(&self, steps: usize, series: &dyn Fn(&str) -> Option<&'a [Option<f64>]>) -> Vec<f64> {
        let mut st = DetectorState::new();
        (0..steps).map(|t| st.push(self, &|name| series(name).and_then(|s| s.get(t).copied().flatten()))).collect()
    }

    /// The scores and measurements it reads.
    pub fn inputs(&self) -> Vec<&str> {
        let mut v: Vec<&str> = std::iter::once(self.context.measurement.as_str())
            .chain(self.channels.iter().map(|c| c.input.reads()))
            .collect();
        v.dedup();
        v
    }
}

/// What a channel is to be, before calibration.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case", deny_unknown_fields)]
pub enum ChannelSpec {
    /// A score's standardised value, step by step.
    Spike {
        /// The score.
        score: String,
    },
    /// A score's standardised value accumulated in a CUSUM.
    Cusum {
        /// The score.
        score: String,
        /// The CUSUM's drift.
        drift: f64,
    },
    /// The scene standing still while the robot moves.
    Stillness,
}

impl ChannelSpec {
    /// Its channel name (`score:spike`, `score:cusum2`, `stillness`).
    pub fn name(&self) -> String {
        match self {
            ChannelSpec::Spike { score } => format!("{score}:spike"),
            ChannelSpec::Cusum { score, drift } => format!("{score}:cusum{drift}"),
            ChannelSpec::Stillness => "stillness".into(),
        }
    }

    /// Parses `SCORE:spike`, `SCORE:cusumDRIFT` or `stillness`.
    pub fn parse(s: &str) -> Result<Self, String> {
        if s == "stillness" {
            return Ok(ChannelSpec::Stillness);
        }
        let (score, how) =
            s.rsplit_once(':').ok_or_else(|| format!("{s:?}: expected SCORE:spike, SCORE:cusumDRIFT or stillness"))?;
        if how == "spike" {
            return Ok(ChannelSpec::Spike { score: score.into() });
        }
        let drift = how
            .strip_prefix("cusum")
            .and_then(|d| d.parse::<f64>().ok())
            .filter(|d| d.is_finite() && *d >= 0.0)
            .ok_or_else(|| format!("{s:?}: expected SCORE:spike, SCORE:cusumDRIFT (a drift >= 0) or stillness"))?;
        Ok(ChannelSpec::Cusum { score: score.into(), drift })
    }
}

/// A detector to calibrate.
#[derive(Debug, Clone, PartialEq)]
pub struct DetectorSpec {
    /// Its name.
    pub name: String,
    /// The false-alarm budget per nominal episode.
    pub alpha: f64,
    /// Its channels.
    pub channels: Vec<ChannelSpec>,
    /// A bin of its own for the steps before the robot first moves ([`MotionContext::waiting`]).
    pub waiting_bin: bool,
    /// A training-conditional guarantee at this confidence instead of the marginal one; each
    /// channel gets `(1 - confidence) / channels` of the miss, as it gets its share of alpha.
    pub confidence: Option<f64>,
}

/// The deployment detector's name.
pub const EVENT_DETECTOR: &str = "wm_event";

impl DetectorSpec {
    /// The default detector (screened in docs/pusht/ablation.md, "Deployment detector" and
    /// "Pooled calibration, a conditional guarantee, the scene's jump"): the stillness
    /// channel, the WM surprise as a spike and in CUSUMs of drift 2 and 1, the WM disagreement
    /// in CUSUMs of drift 2 and 1, and the scene's jump (`latent_motion` as a spike: the latent
    /// changing more than the robot's motion explains, as at a recolour), with the
    /// waiting-to-start bin. Seven channels at alpha / 7 each: alpha 0.01 needs at least 699
    /// calibration episodes.
    pub fn default_at(alpha: f64) -> Self {
        Self {
            name: EVENT_DETECTOR.into(),
            alpha,
            waiting_bin: true,
            confidence: None,
            channels: vec![
                ChannelSpec::Stillness,
                ChannelSpec::Spike { score: "wm_surprise".into() },
                ChannelSpec::Cusum { score: "wm_surprise".into(), drift: 2.0 },
                ChannelSpec::Cusum { score: "wm_disagreement".into(), drift: 2.0 },
                ChannelSpec::Spike { score: LATENT_MOTION.into() },
                ChannelSpec::Cusum { score: "wm_surprise".into(), drift: 1.0 },
                ChannelSpec::Cusum { score: "wm_disagreement".into(), drift: 1.0 },
            ],
        }
    }
}

/// One episode's series, as [`fit_detector`] reads them.
pub trait EpisodeSeries {
    /// Steps in the episode.
    fn steps(&self) -> usize;
    /// A score's or measurement's series (`None` per missing step), if the episode has it.
    fn series(&self, name: &str) -> Option<&[Option<f64>]>;
}

impl<T: EpisodeSeries + ?Sized> EpisodeSeries for &T {
    fn steps(&self) -> usize {
        (**self).steps()
    }
    fn series(&self, name: &str) -> Option<&[Option<f64>]> {
        (**self).series(name)
    }
}

/// Bins with fewer reference values than this use the pooled centre and scale.
const MIN_BIN_VALUES: usize = 100;
/// The floor of a bin's scale, as a fraction of the pooled scale. The reference is the world
/// model's own training data, on which its scores spread less than on fresh episodes; in the
/// still bin (mostly the first steps of an episode) the spread is near zero, and a floor of
/// 0.02 made a still robot mid-episode an outlier of 20 scales, which set the calibrated
/// thresholds so high that the first frame of a recolored T went unnoticed (docs/pusht/
/// ablation.md, "Deployment detector": floors 0.02, 0.1, 0.25, 0.5, 0.75, 1 screened).
pub const SCALE_FLOOR: f64 = 0.5;
/// The stillness channel's `eps`.
const STILLNESS_EPS: f64 = 1e-6;

/// Why a detector cannot be fitted.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[non_exhaustive]
pub enum FitDetectorError {
    /// A reference or calibration episode lacks an input.
    #[error("detector {detector}: episode {index} of the {set} set has no {input:?} series")]
    MissingInput {
        /// The detector.
        detector: String,
        /// `reference` or `calibration`.
        set: &'static str,
        /// The episode's index in its set.
        index: usize,
        /// The input.
        input: String,
    },
    /// No reference values of an input.
    #[error("detector {detector}: no reference values of {input:?}")]
    NoReference {
        /// The detector.
        detector: String,
        /// The input.
        input: String,
    },
    /// A threshold cannot be fitted.
    #[error("detector {detector}, channel {channel}")]
    Calibrate {
        /// The detector.
        detector: String,
        /// The channel.
        channel: String,
        /// Why.
        #[source]
        source: CalibrateError,
    },
}

/// The `q`-quantile (linear interpolation between order statistics) of sorted values.
fn quantile(sorted: &[f64], q: f64) -> f64 {
    let x = q * (sorted.len() - 1) as f64;
    let (i, f) = (x.floor() as usize, x - x.floor());
    if i + 1 < sorted.len() { sorted[i] + f * (sorted[i + 1] - sorted[i]) } else { sorted[i] }
}

/// Fits `spec`: the motion bins, centres, scales and stillness floors on `reference`, each
/// channel's threshold on `calibration` at `alpha / channels`.
pub fn fit_detector<E: EpisodeSeries>(
    spec: &DetectorSpec,
    reference: &[E],
    calibration: &[E],
) -> Result<Detector, FitDetectorError> {
    let name = &spec.name;
    // Each reference value with its step's motion and whether the robot had moved yet (a
    // motion above 0, the first edge, at this step or before).
    let values = |input: &str| -> Result<Vec<(Option<f64>, bool, f64)>, FitDetectorError> {
        let mut out = Vec::new();
        for (index, e) in reference.iter().enumerate() {
            let motion = e.series(AGENT_MOTION);
            let s = e.series(input).ok_or_else(|| FitDetectorError::MissingInput {
                detector: name.clone(),
                set: "reference",
                index,
                input: input.into(),
            })?;
            let mut moved = false;
            for (t, v) in s.iter().enumerate() {
                let m = motion.and_then(|m| m.get(t).copied().flatten());
                moved |= m.is_some_and(|m| m > 0.0);
                if let Some(v) = v.filter(|v| v.is_finite()) {
                    out.push((m, moved, v));
                }
            }
        }
        if out.is_empty() {
            return Err(FitDetectorError::NoReference { detector: name.clone(), input: input.into() });
        }
        Ok(out)
    };
    // Motion bins: still (0) apart, then the quartiles of the moving steps.
    let mut moving: Vec<f64> = values(AGENT_MOTION)?.into_iter().map(|(_, _, v)| v).filter(|&v| v > 0.0).collect();
    moving.sort_by(f64::total_cmp);
    let mut edges = vec![0.0];
    if !moving.is_empty() {
        for q in [0.25, 0.5, 0.75] {
            let e = quantile(&moving, q);
            if e > *edges.last().expect("not empty") {
                edges.push(e);
            }
        }
    }
    let context = MotionContext { measurement: AGENT_MOTION.into(), edges, waiting: spec.waiting_bin };
    let binned = |input: &str| -> Result<Vec<Vec<f64>>, FitDetectorError> {
        let mut bins = vec![Vec::new(); context.bins()];
        for (m, moved, v) in values(input)? {
            bins[context.bin_at(m, moved)].push(v);
        }
        for b in &mut bins {
            b.sort_by(f64::total_cmp);
        }
        Ok(bins)
    };
    let mut channels = Vec::new();
    let share = spec.alpha / spec.channels.len().max(1) as f64;
    for c in &spec.channels {
        let (input, accumulate) = match c {
            ChannelSpec::Spike { score } | ChannelSpec::Cusum { score, .. } => {
                let bins = binned(score)?;
                let mut all: Vec<f64> = bins.iter().flatten().copied().collect();
                all.sort_by(f64::total_cmp);
                let spread = |v: &[f64]| ((quantile(v, 0.99) - quantile(v, 0.5)) / 2.326).max(0.0);
                let (c_all, s_all) = (quantile(&all, 0.5), spread(&all).max(f64::MIN_POSITIVE));
                let (mut center, mut scale) = (Vec::new(), Vec::new());
                for b in &bins {
                    if b.len() < MIN_BIN_VALUES {
                        center.push(c_all);
                        scale.push(s_all);
                    } else {
                        center.push(quantile(b, 0.5));
                        scale.push(spread(b).max(SCALE_FLOOR * s_all));
                    }
                }
                let accumulate = match c {
                    ChannelSpec::Cusum { drift, .. } => Accumulate::Cusum { drift: *drift },
                    _ => Accumulate::None,
                };
                (ChannelInput::Score { score: score.clone(), center, scale }, accumulate)
            }
            ChannelSpec::Stillness => {
                let bins = binned(LATENT_MOTION)?;
                let floor = bins.iter().map(|b| if b.is_empty() { 0.0 } else { quantile(b, 0.01) }).collect();
                let input = ChannelInput::Stillness { measurement: LATENT_MOTION.into(), floor, eps: STILLNESS_EPS };
                (input, Accumulate::None)
            }
        };
        channels.push(Channel { name: c.name(), input, accumulate, alpha: share, threshold: 0.0 });
    }
    let mut detector = Detector {
        name: name.clone(),
        alpha: spec.alpha,
        n: calibration.len(),
        confidence: spec.confidence,
        reference: reference.len(),
        context,
        channels,
    };
    // Each channel's per-episode maximum on the calibration set (thresholds 0: raw values).
    let mut maxima = vec![Vec::with_capacity(calibration.len()); detector.channels.len()];
    for (index, e) in calibration.iter().enumerate() {
        for input in detector.inputs() {
            if e.series(input).is_none() {
                return Err(FitDetectorError::MissingInput {
                    detector: name.clone(),
                    set: "calibration",
                    index,
                    input: input.into(),
                });
            }
        }
        let mut st = DetectorState::new();
        let mut top = vec![f64::NEG_INFINITY; detector.channels.len()];
        for t in 0..e.steps() {
            let get = |n: &str| e.series(n).and_then(|s| s.get(t).copied().flatten());
            for (k, v) in st.push_channels(&detector, &get).into_iter().enumerate() {
                if let Some(v) = v {
                    top[k] = top[k].max(v);
                }
            }
        }
        for (k, v) in top.into_iter().enumerate() {
            maxima[k].push(v);
        }
    }
    let guarantee = match spec.confidence {
        None => Guarantee::Marginal,
        Some(confidence) => {
            Guarantee::Conditional { confidence: 1.0 - (1.0 - confidence) / detector.channels.len().max(1) as f64 }
        }
    };
    for (c, m) in detector.channels.iter_mut().zip(&maxima) {
        c.threshold = threshold_with(m, c.alpha, guarantee).map_err(|source| FitDetectorError::Calibrate {
            detector: name.clone(),
            channel: c.name.clone(),
            source,
        })?;
    }
    Ok(detector)
}

#[cfg(test)]
mod tests {
    use std::collections::BTreeMap;

    use super::*;
    use crate::SplitMix64;

    /// An episode as named series.
    #[derive(Debug, Clone)]
    struct Ep(BTreeMap<String, Vec<Option<f64>>>);

    impl EpisodeSeries for Ep {
        fn steps(&self) -> usize {
            self.0.values().map(Vec::len).max().unwrap_or(0)
        }
        fn series(&self, name: &str) -> Option<&[Option<f64>]> {
            self.0.get(name).map(Vec::as_slice)
        }
    }

    fn ep(pairs: &[(&str, Vec<f64>)]) -> Ep {
        Ep(pairs.iter().map(|(n, v)| (n.to_string(), v.iter().map(|&x| Some(x)).collect())).collect())
    }

    fn hand_detector() -> Detector {
        Detector {
            name: "d".into(),
            alpha: 0.1,
            n: 0,
            confidence: None,
            reference: 0,
            context: MotionContext { measurement: AGENT_MOTION.into(), edges: vec![0.0, 1.0], waiting: false },
            channels: vec![
                Channel {
                    name: "s:spike".into(),
                    input: ChannelInput::Score {
                        score: "s".into(),
                        center: vec![1.0, 2.0, 3.0],
                        scale: vec![0.5, 1.0, 2.0],
                    },
                    accumulate: Accumulate::None,
                    alpha: 0.05,
                    threshold: 3.0,
                },
                Channel {
                    name: "s:cusum1".into(),
                    input: ChannelInput::Score {
                        score: "s".into(),
                        center: vec![1.0, 2.0, 3.0],
                        scale: vec![0.5, 1.0, 2.0],
                    },
                    accumulate: Accumulate::Cusum { drift: 1.0 },
                    alpha: 0.05,
                    threshold: 2.5,
                },
            ],
        }
    }

    #[test]
    fn standardised_in_the_motion_bin_and_accumulated_by_hand() {
        let d = hand_detector();
        assert_eq!([None, Some(0.0), Some(0.5), Some(1.0), Some(7.0)].map(|m| d.context.bin(m)), [0, 0, 1, 1, 2]);
        // Still (motion 0): u = (s - 1) / 0.5.
        let e = ep(&[(AGENT_MOTION, vec![0.0, 0.0, 0.0, 3.0]), ("s", vec![2.0, 2.0, 1.0, 9.0])]);
        let stat = d.statistic(e.steps(), &|n| e.series(n));
        // Step 0: u 2; spike 2 - 3 = -1; CUSUM max(0, 0 + 2 - 1) = 1 -> 1 - 2.5 = -1.5; max -1.
        // Step 1: u 2; CUSUM 2 -> -0.5. Step 2: u 0; CUSUM max(0, 2 - 1) = 1 -> -1.5; spike -3.
        // Step 3 (bin 2): u = (9 - 3) / 2 = 3; spike 0; CUSUM 1 + 3 - 1 = 3 -> 0.5.
        let want = [-1.0, -0.5, -1.5, 0.5];
        for (a, b) in stat.iter().zip(want) {
            assert!((a - b).abs() < 1e-12, "{stat:?}");
        }
        // A step without the score: NaN (no channel has its input), CUSUMs unchanged.
        let gap = ep(&[("s", vec![])]);
        assert!(DetectorState::new().push(&d, &|n| gap.series(n).and_then(|s| s.first().copied().flatten())).is_nan());
    }

    #[test]
    fn stillness_is_the_log_ratio_of_the_floor_to_the_scene_change() {
        let input = ChannelInput::Stillness { measurement: LATENT_MOTION.into(), floor: vec![0.0, 0.01], eps: 1e-6 };
        let v = |bin, m: f64| input.value(bin, &|_| Some(m)).unwrap();
        // A frozen frame (m = 0) while moving: ln((0.01 + 1e-6) / 1e-6) = 9.21.
        assert!((v(1, 0.0) - (0.010001f64 / 1e-6).ln()).abs() < 1e-9);
        // Still robot, still scene: ln(1e-6 / 1e-6) = 0; at the moving floor itself: 0.
        assert!(v(0, 0.0).abs() < 1e-12 && v(1, 0.01).abs() < 1e-12);
        assert!(v(1, 0.1) < 0.0);
    }

    #[test]
    fn fitted_by_hand() {
        // Reference: motion 0 on odd steps, 2 on even; the score 1 when still, 5 + k/100 when moving.
        let reference: Vec<Ep> = (0..4)
            .map(|i| {
                let motion = (0..100).map(|t| if t % 2 == 0 { 2.0 } else { 0.0 }).collect();
                let s = (0..100).map(|t| if t % 2 == 0 { 5.0 + (t + i) as f64 / 100.0 } else { 1.0 }).collect();
                ep(&[(AGENT_MOTION, motion), ("s", s)])
            })
            .collect();
        // Calibration: constant scores; each episode's spike maximum is its still value's.
        let calibration: Vec<Ep> =
            (0..19).map(|i| ep(&[(AGENT_MOTION, vec![0.0; 5]), ("s", vec![1.0 + 0.1 * i as f64; 5])])).collect();
        let spec = DetectorSpec {
            name: "d".into(),
            alpha: 0.2,
            channels: vec![ChannelSpec::Spike { score: "s".into() }],
            waiting_bin: false,
            confidence: None,
        };
        let d = fit_detector(&spec, &reference, &calibration).unwrap();
        // Moving values are all 2: one positive quartile edge, 2 (the quartiles coincide).
        assert_eq!(d.context.edges, vec![0.0, 2.0]);
        assert_eq!((d.n, d.reference), (19, 4));
        let ChannelInput::Score { center, scale, .. } = &d.channels[0].input else { panic!() };
        // Still bin: 200 values of 1: centre 1, no spread: scale floored at SCALE_FLOOR of the
        // pooled spread ((p99 - median) / 2.326 over all 400 values).
        assert_eq!(center[0], 1.0);
        let mut all: Vec<f64> = reference.iter().flat_map(|e| e.0["s"].iter().map(|v| v.unwrap())).collect();
        all.sort_by(f64::total_cmp);
        let pooled = (quantile(&all, 0.99) - quantile(&all, 0.5)) / 2.326;
        assert!((scale[0] - SCALE_FLOOR * pooled).abs() < 1e-12, "{} {pooled}", scale[0]);
        // Moving bin: 200 values of 5.00..5.52; no values above 2: pooled for bin 2.
        assert!(
            (center[1]
                - quantile(
                    &{
                        let mut v: Vec<f64> = (0..4)
                            .flat_map(|i| (0..100).step_by(2).map(move |t| 5.0 + (t + i) as f64 / 100.0))
                            .collect();
                        v.sort_by(f64::total_cmp);
                        v
                    },
                    0.5
                ))
            .abs()
                < 1e-12
        );
        // alpha 0.2 on 19: the ceil(20 * 0.8) = 16th smallest maximum, i = 15: u = 1.5 / scale[0].
        let want = (1.0 + 0.1 * 15.0 - 1.0) / scale[0];
        assert!((d.channels[0].threshold - want).abs() < 1e-9 * want, "{} {want}", d.channels[0].threshold);
        // At a confidence of 0.8 (one channel, so all of the miss is its own): the
        // conditional_rank(19, 0.2, 0.8)-th smallest maximum, recorded in the detector.
        let confident = fit_detector(&DetectorSpec { confidence: Some(0.8), ..spec.clone() }, &reference, &calibration);
        let confident = confident.unwrap();
        let r = crate::conditional_rank(19, 0.2, 0.8).unwrap();
        let want = (0.1 * (r - 1) as f64) / scale[0];
        assert!((confident.channels[0].threshold - want).abs() < 1e-9 * want, "rank {r}");
        assert_eq!(confident.confidence, Some(0.8));
        assert_eq!(d.confidence, None);
        // Too few for a confidence of 0.99: an error naming the channel.
        let e = fit_detector(&DetectorSpec { confidence: Some(0.99), ..spec.clone() }, &reference, &calibration);
        assert!(e.unwrap_err().to_string().contains("channel s:spike"));
        // Too few calibration episodes for the share: an error naming the channel.
        let strict = DetectorSpec { alpha: 0.01, ..spec };
        let e = fit_detector(&strict, &reference, &calibration).unwrap_err().to_string();
        assert!(e.contains("channel s:spike"), "{e}");
    }

    #[test]
    fn a_channel_spec_parses_back_from_its_name() {
        for s in [
            ChannelSpec::Stillness,
            ChannelSpec::Spike { score: "wm_surprise".into() },
            ChannelSpec::Cusum { score: "wm_disagreement".into(), drift: 2.0 },
        ] {
            assert_eq!(ChannelSpec::parse(&s.name()).unwrap(), s);
        }
        assert!(ChannelSpec::parse("wm_surprise:cusum-1").is_err());
        assert!(ChannelSpec::parse("wm_surprise").is_err());
    }

    /// On exchangeable episodes the union of the channels' thresholds keeps the false-alarm rate
    /// at or below alpha: fit on n calibration episodes, test a fresh one, many times.
    /// A robot that waits to start is compared with the first steps of the reference episodes,
    /// not with a robot pausing mid-task: its score, plain at a start, is no outlier there,
    /// while the same value in a pause mid-episode is.
    #[test]
    fn the_steps_before_the_first_move_have_a_bin_of_their_own() {
        // Reference: one still first step (score 10), then moving (score 1) with pauses (score 0).
        let reference: Vec<Ep> = (0..150)
            .map(|i| {
                let f = f64::from(i % 7) * 0.01;
                let motion = vec![0.0, 1.0, 1.0, 0.0, 1.0, 0.0];
                let s = vec![10.0 + f, 1.0 + f, 1.0 - f, f, 1.0 + f, -f];
                ep(&[(AGENT_MOTION, motion), ("s", s)])
            })
            .collect();
        let spec = |waiting_bin| DetectorSpec {
            name: "d".into(),
            alpha: 0.5,
            channels: vec![ChannelSpec::Spike { score: "s".into() }],
            waiting_bin,
            confidence: None,
        };
        let d = fit_detector(&spec(true), &reference, &reference).unwrap();
        assert_eq!((d.context.bins(), d.context.bin_at(Some(0.0), false)), (4, 3));
        // A robot waiting four steps before it moves: its steps are the waiting bin's, as the
        // reference's first steps; after its first move a still step is a pause again.
        let waits = ep(&[(AGENT_MOTION, vec![0.0, 0.0, 0.0, 0.0, 1.0, 0.0]), ("s", vec![10.0; 6])]);
        let mut st = DetectorState::new();
        let values: Vec<f64> = (0..6)
            .map(|t| {
                let get = |n: &str| waits.series(n).and_then(|s| s.get(t).copied().flatten());
                st.push_channels(&d, &get)[0].unwrap() + d.channels[0].threshold
            })
            .collect();
        assert!(values[..4].iter().all(|v| v.abs() < 0.5), "waiting steps are like the reference's first: {values:?}");
        assert!(values[5] > 3.0, "a pause with the start's score is an outlier: {values:?}");
        // Without the bin the first steps and the pauses share one still bin: a pause with a
        // start's score stands out less (the bin mixes both).
        let plain = fit_detector(&spec(false), &reference, &reference).unwrap();
        assert_eq!(plain.context.bins(), 3);
        let mut st = DetectorState::new();
        let pause = (0..6)
            .map(|t| {
                let get = |n: &str| waits.series(n).and_then(|s| s.get(t).copied().flatten());
                st.push_channels(&plain, &get)[0].unwrap() + plain.channels[0].threshold
            })
            .last()
            .unwrap();
        assert!(pause < values[5] / 2.0, "{pause} against {}", values[5]);
        // A thresholds file of before (no `waiting`) reads as without the bin.
        let old: MotionContext = serde_json::from_str(r#"{"measurement":"agent_motion","edges":[0.0]}"#).unwrap();
        assert!(!old.waiting);
    }

    #[test]
    fn the_union_of_channels_holds_alpha_by_simulation() {
        let mut rng = SplitMix64::new(7);
        let episode = |rng: &mut SplitMix64| {
            let motion: Vec<f64> = (0..30).map(|_| if rng.next_f64() < 0.5 { 0.0 } else { rng.next_f64() }).collect();
            let s: Vec<f64> = motion.iter().map(|&m| m * 3.0 + rng.normal()).collect();
            let lat: Vec<f64> = motion.iter().map(|&m| m * 0.1 + 0.01 * rng.next_f64()).collect();
            ep(&[(AGENT_MOTION, motion), ("s", s), (LATENT_MOTION, lat)])
        };
        let reference: Vec<Ep> = (0..20).map(|_| episode(&mut rng)).collect();
        let spec = DetectorSpec {
            name: "d".into(),
            alpha: 0.2,
            channels: vec![
                ChannelSpec::Spike { score: "s".into() },
                ChannelSpec::Cusum { score: "s".into(), drift: 1.0 },
                ChannelSpec::Stillness,
            ],
            waiting_bin: true,
            confidence: None,
        };
        let (draws, n) = (1500, 29);
        let mut alarms = 0;
        for _ in 0..draws {
            let cal: Vec<Ep> = (0..n).map(|_| episode(&mut rng)).collect();
            let d = fit_detector(&spec, &reference, &cal).unwrap();
            let test = episode(&mut rng);
            let stat = d.statistic(test.steps(), &|name| test.series(name));
            alarms += u32::from(stat.iter().any(|&v| crate::flagged(v, Detector::THRESHOLD)));
        }
        let rate = f64::from(alarms) / f64::from(draws);
        let sigma = (0.2f64 * 0.8 / f64::from(draws)).sqrt();
        assert!(rate <= 0.2 + 3.0 * sigma, "false-alarm rate {rate}");
        assert!(rate > 0.02, "the channels should use some of the budget: {rate}");
    }
}
