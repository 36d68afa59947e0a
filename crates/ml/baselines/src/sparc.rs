//! SPARC (Balasubramanian, Melendez-Calderon, Roby-Brami, Burdet 2015, "On the analysis of
//! movement smoothness"; and "A robust and sensitive metric for quantifying movement
//! smoothness", 2012): the negative arc length of the normalised Fourier magnitude spectrum of
//! the speed profile, over `[0, wc]` where `wc` is where the spectrum last reaches the amplitude
//! threshold below the cut-off. A smooth movement has a compact spectrum (SPARC near -1.4 for a
//! bell), a jerky one a longer, wigglier one (more negative).
//!
//! **Score = -SPARC** (the arc length itself, positive): higher = less smooth = more anomalous,
//! the orientation of every other non-conformity score.
//!
//! The speed at step `t` is `fps * ||p_t - p_{t-1}||` over the position components of the state
//! vector named by [`SparcConfig::position`] (Push-T's state is the agent's `(x, y)`: components
//! 0 and 1). The score at step `t` is SPARC of the speeds of the last [`SparcConfig::window`]
//! steps (fewer at an episode's start); step 0 has no speed and no score.
//!
//! Two departures from the authors' reference code (`sparc`, pinned by
//! `tests/sparc_reference.py`): the cut-off is capped at the Nyquist frequency `fps / 2`
//! (the reference would read the spectrum's mirrored half when `fps < 2 fc`, as at Push-T's 10
//! fps), and a window in which the robot does not move at all (an all-zero spectrum, where the
//! reference divides by zero) scores as a constant speed does: SPARC does not depend on the
//! speed's scale, and standing still is the limit of ever slower constant speeds.
//!
//! Nothing is fitted: training only records the data's identity and shape.

use std::collections::VecDeque;
use std::path::Path;
use std::sync::Arc;
use std::time::Instant;

use rustfft::num_complex::Complex;
use rustfft::{Fft, FftPlanner};
use serde::{Deserialize, Serialize};
use wmwatch_model::TrainData;

use crate::card::{BaselineCard, CARD_FORMAT_VERSION, CardConfig, input_shape, steps_in};
use crate::error::{DirError, ScoreError, TrainError};
use crate::method::Method;
use crate::nonconformity::{NonConformity, StepInput, Stored};

/// The settings of the spectral arc length itself (the reference function's parameters).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct SpectrumParams {
    /// Zero padding: the FFT has `2^(ceil(log2 n) + pad_level)` points for `n` speeds.
    pub pad_level: u32,
    /// Cut-off frequency in Hz (capped at the Nyquist frequency).
    pub cutoff_hz: f64,
    /// Amplitude threshold of the normalised spectrum, in `(0, 1]`.
    pub amplitude_threshold: f64,
}

impl Default for SpectrumParams {
    /// The reference's defaults: pad level 4, 10 Hz, 0.05.
    fn default() -> Self {
        Self { pad_level: 4, cutoff_hz: 10.0, amplitude_threshold: 0.05 }
    }
}

/// SPARC's settings.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct SparcConfig {
    /// Speeds per window (steps).
    pub window: usize,
    /// Which state components are the position whose speed is measured.
    pub position: Vec<usize>,
    /// Steps per second of the data (the spectrum's sampling rate): the cache header's `fps`.
    pub fps: f64,
    /// The spectrum's settings.
    pub spectrum: SpectrumParams,
}

impl Default for SparcConfig {
    /// A 20-step window (2 s at 10 fps) over state components 0 and 1 (Push-T's agent `(x, y)`).
    fn default() -> Self {
        Self { window: 20, position: vec![0, 1], fps: 10.0, spectrum: SpectrumParams::default() }
    }
}

impl SparcConfig {
    fn validate(&self, state_dim: usize) -> Result<(), TrainError> {
        let bad = |field, why: String| Err(TrainError::Config { method: "sparc", field, why });
        if self.window < 2 {
            return bad("window", format!("is {}, must be at least 2", self.window));
        }
        if self.position.is_empty() {
            return bad("position", "is empty: name the state components of the position".into());
        }
        if let Some(&c) = self.position.iter().find(|&&c| c >= state_dim) {
            return bad("position", format!("names component {c}, the state has {state_dim}"));
        }
        if !(self.fps.is_finite() && self.fps > 0.0) {
            return bad("fps", format!("is {}, must be positive", self.fps));
        }
        let s = &self.spectrum;
        if !(s.cutoff_hz.is_finite() && s.cutoff_hz > 0.0) {
            return bad("spectrum.cutoff_hz", format!("is {}, must be positive", s.cutoff_hz));
        }
        if !(s.amplitude_threshold > 0.0 && s.amplitude_threshold <= 1.0) {
            return bad("spectrum.amplitude_threshold", format!("is {}, must be in (0, 1]", s.amplitude_threshold));
        }
        if s.pad_level > 8 {
            return bad("spectrum.pad_level", format!("is {}, at most 8", s.pad_level));
        }
        Ok(())
    }
}

/// FFT points for `n` speeds: `2^(ceil(log2 n) + pad_level)`.
fn fft_len(n: usize, pad_level: u32) -> usize {
    n.max(1).next_power_of_two() << pad_level
}

/// SPARC of a speed profile sampled at `fs` Hz (negative; closer to 0 is smoother), with the
/// FFT `fft` of [`fft_len`] points and `buf` as scratch.
fn sparc_with(fft: &dyn Fft<f64>, buf: &mut Vec<Complex<f64>>, speed: &[f64], fs: f64, p: &SpectrumParams) -> f64 {
    let nfft = fft.len();
    // Standing still: score as a constant speed (see the module doc).
    let still = speed.iter().all(|&v| v == 0.0);
    buf.clear();
    buf.extend(speed.iter().map(|&v| Complex::new(if still { 1.0 } else { v }, 0.0)));
    buf.resize(nfft, Complex::new(0.0, 0.0));
    fft.process(buf);
    let magnitude: Vec<f64> = buf.iter().map(|c| c.norm()).collect();
    let max = magnitude.iter().copied().fold(0.0, f64::max);
    // Bins at or below the cut-off (capped at Nyquist), as the reference's `f <= fc`.
    let step = fs / nfft as f64;
    let cutoff = p.cutoff_hz.min(fs / 2.0);
    let below = (0..nfft).take_while(|&k| k as f64 * step <= cutoff).count();
    let m: Vec<f64> = magnitude[..below].iter().map(|v| v / max).collect();
    let (Some(first), Some(last)) =
        (m.iter().position(|&v| v >= p.amplitude_threshold), m.iter().rposition(|&v| v >= p.amplitude_threshold))
    else {
        return 0.0;
    };
    if last == first {
        // One bin: no arc to measure.
        return 0.0;
    }
    let span = (last - first) as f64 * step;
    -(first..last)
        .map(|k| {
            let df = step / span;
            let dm = m[k + 1] - m[k];
            (df * df + dm * dm).sqrt()
        })
        .sum::<f64>()
}

/// SPARC of a speed profile sampled at `fs` Hz: negative, closer to 0 is smoother.
pub fn sparc(speed: &[f64], fs: f64, params: &SpectrumParams) -> f64 {
    let fft = FftPlanner::new().plan_fft_forward(fft_len(speed.len(), params.pad_level));
    sparc_with(fft.as_ref(), &mut Vec::new(), speed, fs, params)
}

/// SPARC as a non-conformity score.
pub struct Sparc {
    config: SparcConfig,
    card: BaselineCard,
    /// A forward FFT per window length's FFT size, indexed by `ceil(log2 n)`.
    ffts: Vec<Arc<dyn Fft<f64>>>,
}

impl std::fmt::Debug for Sparc {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let sizes: Vec<usize> = self.ffts.iter().map(|f| f.len()).collect();
        f.debug_struct("Sparc")
            .field("config", &self.config)
            .field("card", &self.card)
            .field("fft_sizes", &sizes)
            .finish()
    }
}

/// One robot's SPARC stream: the last position and the window of speeds.
#[derive(Debug, Clone, Default)]
pub struct SparcState {
    last: Option<Vec<f64>>,
    speeds: VecDeque<f64>,
    scratch: Vec<Complex<f64>>,
}

impl Sparc {
    /// "Trains" SPARC: checks the settings against the data and records its identity.
    pub fn train(config: &SparcConfig, data: &TrainData) -> Result<Self, TrainError> {
        let start = Instant::now();
        let input = input_shape(data, "sparc")?;
        config.validate(input.state_dim)?;
        let card = BaselineCard {
            format_version: CARD_FORMAT_VERSION,
            config: CardConfig::new(Method::Sparc, config),
            dataset: data.dataset.clone(),
            encoder: data.encoder.clone(),
            input,
            param_count: 0,
            train_steps: steps_in(&data.train),
            val_steps: steps_in(&data.val),
            training_seconds: start.elapsed().as_secs_f64(),
            epochs: Vec::new(),
            summary: Default::default(),
            departures: vec![
                "cut-off capped at the Nyquist frequency fps / 2".into(),
                "a window without movement scores as a constant speed".into(),
            ],
        };
        Ok(Self::from_card(config.clone(), card))
    }

    /// SPARC from its card (nothing else is stored).
    fn from_card(config: SparcConfig, card: BaselineCard) -> Self {
        let mut planner = FftPlanner::new();
        let levels = config.window.max(1).next_power_of_two().trailing_zeros() as usize;
        let ffts = (0..=levels).map(|l| planner.plan_fft_forward((1usize << l) << config.spectrum.pad_level)).collect();
        Self { config, card, ffts }
    }

    /// The settings.
    pub fn config(&self) -> &SparcConfig {
        &self.config
    }
}

impl Stored for Sparc {
    const METHOD: Method = Method::Sparc;

    type Config = SparcConfig;

    fn from_dir(config: SparcConfig, card: BaselineCard, _: &Path) -> Result<Self, DirError> {
        Ok(Self::from_card(config, card))
    }
}

impl NonConformity for Sparc {
    type State = SparcState;

    fn card(&self) -> &BaselineCard {
        &self.card
    }

    fn new_state(&self) -> SparcState {
        SparcState { last: None, speeds: VecDeque::with_capacity(self.config.window + 1), scratch: Vec::new() }
    }

    fn step(&self, s: &mut SparcState, input: &StepInput<'_>) -> Result<Option<f64>, ScoreError> {
        self.card.input.check(input.latents, input.state)?;
        let position: Vec<f64> = self.config.position.iter().map(|&c| f64::from(input.state[c])).collect();
        let Some(last) = s.last.replace(position.clone()) else {
            return Ok(None);
        };
        let distance = position.iter().zip(&last).map(|(a, b)| (a - b) * (a - b)).sum::<f64>().sqrt();
        s.speeds.push_back(distance * self.config.fps);
        if s.speeds.len() > self.config.window {
            s.speeds.pop_front();
        }
        let speeds = s.speeds.make_contiguous();
        let fft = &self.ffts[speeds.len().next_power_of_two().trailing_zeros() as usize];
        Ok(Some(-sparc_with(fft.as_ref(), &mut s.scratch, speeds, self.config.fps, &self.config.spectrum)))
    }

    fn save(&self, dir: &Path) -> Result<(), DirError> {
        self.card.save(dir)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn bell(t: f64, centre: f64, width: f64) -> f64 {
        (-0.5 * ((t - centre) / width).powi(2)).exp()
    }

    #[test]
    fn matches_the_reference_implementation() {
        // Values from tests/sparc_reference.py (the authors' `sparc`, numpy 2.4).
        let p = SpectrumParams::default();
        let smooth: Vec<f64> = (0..100).map(|i| bell(i as f64 / 100.0, 0.5, 0.12)).collect();
        let jerky: Vec<f64> = smooth
            .iter()
            .enumerate()
            .map(|(i, v)| v * (1.0 + 0.4 * (std::f64::consts::TAU * 8.0 * i as f64 / 100.0).sin()))
            .collect();
        let (s, j) = (sparc(&smooth, 100.0, &p), sparc(&jerky, 100.0, &p));
        assert!((s - -1.414111503795491).abs() < 1e-9, "{s}");
        assert!((j - -1.8083099629665016).abs() < 1e-9, "{j}");
        // Scale does not matter.
        let scaled: Vec<f64> = smooth.iter().map(|v| 7.5 * v).collect();
        assert!((sparc(&scaled, 100.0, &p) - s).abs() < 1e-12);
    }

    #[test]
    fn fft_sizes_follow_the_reference() {
        // int(2 ** (ceil(log2(n)) + 4)).
        assert_eq!([1, 2, 3, 20, 32, 33].map(|n| fft_len(n, 4)), [16, 32, 64, 512, 512, 1024]);
    }
}
