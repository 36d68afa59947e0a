//! The paper's training loss, `L = 1/10 L_recon + 2 L_z + 1/20 L_KL + L_NLL`.
//!
//! Reductions: every term is a mean over all its elements and the batch, so terms do not grow
//! with the latent size or the batch. Over a rollout of `k` steps (the curriculum), each term
//! is the mean over the `k` steps.
//!
//! - `L_z`: mean of `(mu - z)^2` over the latent elements `[B, V, C, h, w]`. It uses `mu`, the
//!   mean prediction (not a reparameterised sample): the same quantity the WM prediction error
//!   score measures, and a noiseless gradient.
//! - `L_KL`: mean of `0.5 (sigma^2 + mu^2 - 1 - ln sigma^2)`, the KL of `N(mu, sigma^2)` from
//!   `N(0, 1)` per element.
//! - `L_NLL`: mean of `0.5 ln(2 pi sigma^2) + (z - mu)^2 / (2 sigma^2)`, the negative
//!   log-likelihood of the observed next latent `z`. (Read literally, the paper's
//!   `-E_{z ~ N(mu, sigma^2)}[log N(z; mu, sigma^2)]` takes the expectation under the model's own
//!   distribution: that is its entropy, `0.5 ln(2 pi e sigma^2)`, which has no data term and is
//!   minimised by the smallest sigma allowed. A term that makes sigma say how far `mu` is from
//!   what happens needs the observed latent, so the code uses it; the model card says so.)
//!   What the gradient sees of it is the [`VarianceLoss`]: the paper's coupled form, beta-NLL or
//!   the faithful split; the reported `L_NLL` is always the plain one.
//! - `L_recon = 1/2 L_proprio + L_pixel`, `L_proprio` the mean of `(s_hat - s)^2` over `[B, P]`,
//!   `L_pixel` the perceptual loss of a [`PixelDecoder`] (mean over views) when one is given;
//!   without a decoder it is omitted and the model card says so.

use candle_core::Tensor;
use serde::{Deserialize, Serialize};

use crate::model::Prediction;

/// How the NLL term trains mean and variance.
///
/// The NLL's gradient on `mu` is `(mu - z) / sigma^2`: elements that are easy get a small sigma
/// and dominate the mean's training, and hard ones are given up (Seitzer et al., ICLR 2022).
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case", deny_unknown_fields)]
pub enum VarianceLoss {
    /// The paper's: the NLL with its gradient to both `mu` and `sigma`.
    #[default]
    Coupled,
    /// beta-NLL: each element's NLL times `stop_gradient(sigma^(2 beta))` (beta = 0.5 in
    /// Seitzer et al.; 0 is the coupled NLL, 1 gives `mu` the MSE's gradient).
    BetaNll {
        /// The exponent beta.
        beta: f64,
    },
    /// The "faithful" split (Stirn et al., AISTATS 2023): `mu` trained by the MSE term only (the
    /// NLL and KL see `stop_gradient(mu)`), the sigma head reading stop-gradient features, so the
    /// NLL trains the sigma head alone.
    Faithful,
}

/// Weight of `L_recon`.
pub const W_RECON: f64 = 0.1;
/// Weight of `L_z`.
pub const W_LATENT: f64 = 2.0;
/// Weight of `L_KL`.
pub const W_KL: f64 = 0.05;
/// Weight of `L_NLL`.
pub const W_NLL: f64 = 1.0;

/// `0.5 ln(2 pi)`.
const HALF_LN_TAU: f64 = 0.918_938_533_204_672_8;

/// The seam for the perceptual pixel term: decodes predicted latents to frames and compares
/// them with the true next frames. No decoder ships with this crate.
pub trait PixelDecoder: std::fmt::Debug {
    /// A name for the model card's `pixel_term`.
    fn name(&self) -> String;

    /// The perceptual loss `L_V` averaged over views, a scalar tensor with a backward pass to
    /// `predicted`. Both arguments are latent maps `[B, V, C, h, w]`: the prediction and the
    /// true next latents (whose frames the decoder may decode or look up).
    fn perceptual_loss(&self, predicted: &Tensor, target: &Tensor) -> candle_core::Result<Tensor>;
}

/// The loss terms as scalar tensors (for the backward pass).
#[derive(Debug, Clone)]
pub struct LossTensors {
    /// The weighted total `L`, with the NLL term as the [`VarianceLoss`] trains it.
    pub total: Tensor,
    /// `L_recon = 1/2 L_proprio + L_pixel`.
    pub recon: Tensor,
    /// `L_proprio`, the state MSE.
    pub proprio: Tensor,
    /// `L_pixel`, when a decoder is given.
    pub pixel: Option<Tensor>,
    /// `L_z`, the latent MSE.
    pub latent: Tensor,
    /// `L_KL`.
    pub kl: Tensor,
    /// `L_NLL`, the plain negative log-likelihood (whatever the [`VarianceLoss`]).
    pub nll: Tensor,
}

/// The loss terms as numbers, for progress and the model card.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LossTerms {
    /// The weighted total `L`.
    pub total: f64,
    /// `L_recon`.
    pub recon: f64,
    /// `L_proprio` (state MSE).
    pub proprio: f64,
    /// `L_pixel` (0 when omitted).
    pub pixel: f64,
    /// `L_z` (latent MSE).
    pub latent: f64,
    /// `L_KL`.
    pub kl: f64,
    /// `L_NLL`.
    pub nll: f64,
}

impl LossTerms {
    /// Reads the scalars.
    pub fn from_tensors(t: &LossTensors) -> candle_core::Result<Self> {
        let f = |t: &Tensor| t.to_scalar::<f32>().map(f64::from);
        Ok(Self {
            total: f(&t.total)?,
            recon: f(&t.recon)?,
            proprio: f(&t.proprio)?,
            pixel: t.pixel.as_ref().map(f).transpose()?.unwrap_or(0.0),
            latent: f(&t.latent)?,
            kl: f(&t.kl)?,
            nll: f(&t.nll)?,
        })
    }

    /// `self + other * weight`, term by term (for running means).
    pub fn add_scaled(&mut self, other: &Self, weight: f64) {
        self.total += other.total * weight;
        self.recon += other.recon * weight;
        self.proprio += other.proprio * weight;
        self.pixel += other.pixel * weight;
        self.latent += other.latent * weight;
        self.kl += other.kl * weight;
        self.nll += other.nll * weight;
    }
}

/// The loss of one predicted step. `target_tokens` is the true next latent in the layout of
/// `pred.mu`; `target_state` `[B, P]`; `pixel` is the decoder's term if a decoder is in use.
pub fn step_loss(
    pred: &Prediction,
    target_tokens: &Tensor,
    target_state: &Tensor,
    pixel: Option<Tensor>,
    variance: VarianceLoss,
) -> candle_core::Result<LossTensors> {
    let err2 = (&pred.mu - target_tokens)?.sqr()?;
    let latent = err2.mean_all()?;
    let sigma2 = pred.sigma.sqr()?;
    // The mean as the KL and NLL terms see it: detached in the faithful split.
    let (mu_v, err2_v) = match variance {
        VarianceLoss::Faithful => {
            let mu = pred.mu.detach();
            let e = (&mu - target_tokens)?.sqr()?;
            (mu, e)
        }
        _ => (pred.mu.clone(), err2.clone()),
    };
    // KL(N(mu, s^2) || N(0, 1)) = 0.5 (s^2 + mu^2 - 1 - ln s^2), ln s^2 = 2 log_sigma.
    let kl = ((&sigma2 + mu_v.sqr()?)? - (pred.log_sigma.affine(2.0, 1.0))?)?.affine(0.5, 0.0)?.mean_all()?;
    // -ln N(z; mu, s^2) = 0.5 ln(2 pi) + ln s + (z - mu)^2 / (2 s^2), per element.
    let nll_of = |e2: &Tensor| pred.log_sigma.affine(1.0, HALF_LN_TAU)? + (e2 / sigma2.affine(2.0, 0.0)?)?;
    let nll_elements = nll_of(&err2)?;
    let nll = nll_elements.mean_all()?;
    let nll_objective = match variance {
        VarianceLoss::Coupled => nll.clone(),
        VarianceLoss::BetaNll { beta } => (nll_elements * sigma2.detach().powf(beta)?)?.mean_all()?,
        VarianceLoss::Faithful => nll_of(&err2_v)?.mean_all()?,
    };
    let proprio = (&pred.state - target_state)?.sqr()?.mean_all()?;
    let mut recon = proprio.affine(0.5, 0.0)?;
    if let Some(p) = &pixel {
        recon = (recon + p)?;
    }
    let total = (((recon.affine(W_RECON, 0.0)? + latent.affine(W_LATENT, 0.0)?)? + kl.affine(W_KL, 0.0)?)?
        + nll_objective.affine(W_NLL, 0.0)?)?;
    Ok(LossTensors { total, recon, proprio, pixel, latent, kl, nll })
}

/// The mean of several steps' losses, term by term.
pub fn mean_loss(steps: &[LossTensors]) -> candle_core::Result<LossTensors> {
    let k = steps.len() as f64;
    let mean = |f: &dyn Fn(&LossTensors) -> Tensor| -> candle_core::Result<Tensor> {
        let parts: Vec<Tensor> = steps.iter().map(f).collect();
        Tensor::stack(&parts, 0)?.sum_all()? / k
    };
    let pixel = if steps.iter().all(|s| s.pixel.is_some()) {
        Some(mean(&|s| s.pixel.clone().expect("checked"))?)
    } else {
        None
    };
    Ok(LossTensors {
        total: mean(&|s| s.total.clone())?,
        recon: mean(&|s| s.recon.clone())?,
        proprio: mean(&|s| s.proprio.clone())?,
        pixel,
        latent: mean(&|s| s.latent.clone())?,
        kl: mean(&|s| s.kl.clone())?,
        nll: mean(&|s| s.nll.clone())?,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use candle_core::Device;

    fn pred(mu: &[f32], sigma: &[f32], state: &[f32]) -> Prediction {
        let t = |v: &[f32]| Tensor::from_slice(v, (1, 1, v.len()), &Device::Cpu).unwrap();
        let log_sigma: Vec<f32> = sigma.iter().map(|s| s.ln()).collect();
        Prediction {
            mu: t(mu),
            log_sigma: t(&log_sigma),
            sigma: t(sigma),
            state: Tensor::from_slice(state, (1, state.len()), &Device::Cpu).unwrap(),
        }
    }

    fn terms(p: &Prediction, z: &[f32], s: &[f32]) -> LossTerms {
        let z = Tensor::from_slice(z, (1, 1, z.len()), &Device::Cpu).unwrap();
        let s = Tensor::from_slice(s, (1, s.len()), &Device::Cpu).unwrap();
        LossTerms::from_tensors(&step_loss(p, &z, &s, None, VarianceLoss::Coupled).unwrap()).unwrap()
    }

    fn close(a: f64, b: f64) {
        assert!((a - b).abs() < 1e-5, "{a} != {b}");
    }

    #[test]
    fn each_term_by_hand() {
        // mu = 0.5, sigma = 2, z = 1; state prediction 1 vs truth 3.
        let t = terms(&pred(&[0.5], &[2.0], &[1.0]), &[1.0], &[3.0]);
        // L_z = (0.5 - 1)^2 = 0.25.
        close(t.latent, 0.25);
        // L_KL = 0.5 (4 + 0.25 - 1 - ln 4) = 0.5 (3.25 - 1.386294) = 0.931853.
        close(t.kl, 0.931_853);
        // L_NLL = 0.5 ln(2 pi 4) + 0.25 / 8 = 1.612086 + 0.03125 = 1.643336.
        close(t.nll, 1.643_336);
        // L_proprio = (1 - 3)^2 = 4; L_recon = 2.
        close(t.proprio, 4.0);
        close(t.recon, 2.0);
        // L = 0.1 * 2 + 2 * 0.25 + 0.05 * 0.931853 + 1.643336 = 2.389929.
        close(t.total, 2.389_929);
    }

    #[test]
    fn terms_are_means_over_elements() {
        // Two elements: mu = (0, 1), sigma = (1, 1), z = (0, 3); two states, both right.
        let t = terms(&pred(&[0.0, 1.0], &[1.0, 1.0], &[0.0, 0.0]), &[0.0, 3.0], &[0.0, 0.0]);
        // L_z = (0 + 4) / 2 = 2.
        close(t.latent, 2.0);
        // KL: element 1 = 0.5 (1 + 0 - 1 - 0) = 0, element 2 = 0.5 (1 + 1 - 1 - 0) = 0.5; mean 0.25.
        close(t.kl, 0.25);
        // NLL: 0.918939 + 0 and 0.918939 + 4/2; mean 1.918939.
        close(t.nll, 1.918_939);
        close(t.proprio, 0.0);
    }

    #[test]
    fn rollout_mean_averages_steps() {
        let a = step_loss(
            &pred(&[0.5], &[2.0], &[1.0]),
            &Tensor::from_slice(&[1.0f32], (1, 1, 1), &Device::Cpu).unwrap(),
            &Tensor::from_slice(&[3.0f32], (1, 1), &Device::Cpu).unwrap(),
            None,
            VarianceLoss::Coupled,
        )
        .unwrap();
        let b = step_loss(
            &pred(&[0.0], &[1.0], &[0.0]),
            &Tensor::from_slice(&[0.0f32], (1, 1, 1), &Device::Cpu).unwrap(),
            &Tensor::from_slice(&[0.0f32], (1, 1), &Device::Cpu).unwrap(),
            None,
            VarianceLoss::Coupled,
        )
        .unwrap();
        let m = LossTerms::from_tensors(&mean_loss(&[a, b]).unwrap()).unwrap();
        // L_z: (0.25 + 0) / 2; L_NLL: (1.643336 + 0.918939) / 2.
        close(m.latent, 0.125);
        close(m.nll, 1.281_137);
    }

    /// d total / d mu and d total / d sigma-raw for a one-element prediction, through candle's
    /// backward pass: mu and log_sigma are leaves here.
    fn grads(variance: VarianceLoss, mu: f32, sigma: f32, z: f32) -> (f64, f64, LossTerms) {
        let mu_v = candle_core::Var::from_slice(&[mu], (1, 1, 1), &Device::Cpu).unwrap();
        let ls_v = candle_core::Var::from_slice(&[sigma.ln()], (1, 1, 1), &Device::Cpu).unwrap();
        let p = Prediction {
            mu: mu_v.as_tensor().clone(),
            log_sigma: ls_v.as_tensor().clone(),
            sigma: ls_v.as_tensor().exp().unwrap(),
            state: Tensor::zeros((1, 1), candle_core::DType::F32, &Device::Cpu).unwrap(),
        };
        let zt = Tensor::from_slice(&[z], (1, 1, 1), &Device::Cpu).unwrap();
        let st = Tensor::zeros((1, 1), candle_core::DType::F32, &Device::Cpu).unwrap();
        let l = step_loss(&p, &zt, &st, None, variance).unwrap();
        let g = l.total.backward().unwrap();
        let get = |v: &candle_core::Var| {
            f64::from(g.get(v.as_tensor()).unwrap().flatten_all().unwrap().to_vec1::<f32>().unwrap()[0])
        };
        (get(&mu_v), get(&ls_v), LossTerms::from_tensors(&l).unwrap())
    }

    #[test]
    fn variance_losses_by_hand() {
        // mu = 0.5, sigma = 2, z = 1 (e = mu - z = -0.5).
        // Coupled: dL/dmu = 2 * 2 e (L_z) + 0.05 mu (KL) + e / s^2 (NLL) = -2 + 0.025 - 0.125 = -2.1;
        // dL/dlog s = 0.05 (s^2 - 1) (KL) + 1 - e^2 / s^2 (NLL) = 0.15 + 1 - 0.0625 = 1.0875.
        let (gm, gs, t) = grads(VarianceLoss::Coupled, 0.5, 2.0, 1.0);
        assert!((gm + 2.1).abs() < 1e-5 && (gs - 1.0875).abs() < 1e-5, "{gm} {gs}");
        close(t.nll, 1.643_336);
        // beta-NLL, beta = 0.5: the NLL's gradients times s^(2 beta) = 2, value times 2 too.
        let (gm, gs, b) = grads(VarianceLoss::BetaNll { beta: 0.5 }, 0.5, 2.0, 1.0);
        assert!((gm - (-2.0 + 0.025 - 0.25)).abs() < 1e-5, "{gm}");
        assert!((gs - (0.15 + 2.0 * 0.9375)).abs() < 1e-5, "{gs}");
        close(b.nll, 1.643_336);
        close(b.total - t.total, 1.643_336);
        // Faithful: mu sees only L_z (-2); log s sees the same KL and NLL terms as coupled.
        let (gm, gs, f) = grads(VarianceLoss::Faithful, 0.5, 2.0, 1.0);
        assert!((gm + 2.0).abs() < 1e-5 && (gs - 1.0875).abs() < 1e-5, "{gm} {gs}");
        close(f.total, t.total);
    }
}
