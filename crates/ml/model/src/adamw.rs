//! AdamW (Loshchilov & Hutter) with moments that save and restore, so a resumed run continues
//! exactly where it stopped. candle-nn's `AdamW` keeps its moments private.
//!
//! Per parameter `theta` with gradient `g`, at step `t` (from 1):
//! `m = b1 m + (1 - b1) g`, `v = b2 v + (1 - b2) g^2`,
//! `theta = theta (1 - lr wd) - lr (m / (1 - b1^t)) / (sqrt(v / (1 - b2^t)) + eps)`;
//! the decay term applies only to parameters marked `decay` (Linear weight matrices).

use std::collections::HashMap;
use std::path::Path;

use candle_core::{Device, Tensor, Var, backprop::GradStore};
use serde::{Deserialize, Serialize};

use crate::config::ParamSpec;
use crate::error::ModelError;
use crate::params;

/// AdamW's hyper-parameters.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct AdamWConfig {
    /// Learning rate.
    pub lr: f64,
    /// First-moment decay.
    pub beta1: f64,
    /// Second-moment decay.
    pub beta2: f64,
    /// Denominator epsilon.
    pub eps: f64,
    /// Decoupled weight decay.
    pub weight_decay: f64,
}

impl Default for AdamWConfig {
    fn default() -> Self {
        Self { lr: 3e-4, beta1: 0.9, beta2: 0.999, eps: 1e-8, weight_decay: 0.01 }
    }
}

/// The optimizer's state: step count and the two moments per parameter.
#[derive(Debug)]
pub struct AdamW {
    step: u64,
    m: Vec<Tensor>,
    v: Vec<Tensor>,
}

impl AdamW {
    /// Zero moments for these parameters.
    pub fn new(specs: &[ParamSpec], device: &Device) -> Result<Self, ModelError> {
        let zeros = || {
            specs
                .iter()
                .map(|s| Tensor::zeros(s.shape.clone(), candle_core::DType::F32, device))
                .collect::<candle_core::Result<Vec<_>>>()
        };
        Ok(Self { step: 0, m: zeros()?, v: zeros()? })
    }

    /// Updates taken so far.
    pub fn step_count(&self) -> u64 {
        self.step
    }

    /// One update of `vars` (in `specs` order) from `grads`, whose global L2 norm is first
    /// clipped to `clip` if given. Returns the gradient norm before clipping.
    pub fn step(
        &mut self,
        cfg: &AdamWConfig,
        specs: &[ParamSpec],
        vars: &[Var],
        grads: &GradStore,
        clip: Option<f64>,
    ) -> Result<f64, ModelError> {
        // A fixed parameter (a randomized prior) is neither clipped with nor updated.
        let gs: Vec<Option<&Tensor>> =
            vars.iter().zip(specs).map(|(v, s)| if s.trainable { grads.get(v.as_tensor()) } else { None }).collect();
        let mut norm2 = 0.0f64;
        for g in gs.iter().flatten() {
            norm2 += f64::from(g.sqr()?.sum_all()?.to_scalar::<f32>()?);
        }
        let norm = norm2.sqrt();
        let scale = match clip {
            Some(c) if norm > c => c / norm,
            _ => 1.0,
        };
        self.step += 1;
        let t = self.step as i32;
        let (b1, b2) = (cfg.beta1, cfg.beta2);
        let (bc1, bc2) = (1.0 - b1.powi(t), 1.0 - b2.powi(t));
        for (i, (var, g)) in vars.iter().zip(&gs).enumerate() {
            if !specs[i].trainable {
                continue;
            }
            // A parameter without a gradient (none should be) keeps decaying its moments.
            let g = match g {
                Some(g) => g.affine(scale, 0.0)?,
                None => self.m[i].zeros_like()?,
            };
            self.m[i] = ((&self.m[i] * b1)? + (&g * (1.0 - b1))?)?;
            self.v[i] = ((&self.v[i] * b2)? + (g.sqr()? * (1.0 - b2))?)?;
            let m_hat = (&self.m[i] / bc1)?;
            let v_hat = (&self.v[i] / bc2)?;
            let update = (m_hat / (v_hat.sqrt()? + cfg.eps)?)?;
            let theta = var.as_tensor().detach();
            let theta = if specs[i].decay { (theta * (1.0 - cfg.lr * cfg.weight_decay))? } else { theta };
            var.set(&(theta - (update * cfg.lr)?)?)?;
        }
        Ok(norm)
    }

    /// Writes `m.<name>`, `v.<name>` and the step (metadata `step`) to a safetensors file.
    pub fn save(&self, specs: &[ParamSpec], path: &Path) -> Result<(), ModelError> {
        let mut tensors = Vec::with_capacity(2 * specs.len());
        for (s, (m, v)) in specs.iter().zip(self.m.iter().zip(&self.v)) {
            tensors.push((format!("m.{}", s.name), s.shape.clone(), params::to_vec(m)?));
            tensors.push((format!("v.{}", s.name), s.shape.clone(), params::to_vec(v)?));
        }
        // One metadata key: safetensors writes the map in hash order, and a file should be a
        // function of its contents.
        let meta = HashMap::from([("step".to_string(), self.step.to_string())]);
        params::write_f32(path, &tensors, meta)
    }

    /// Reads what [`Self::save`] wrote, checking every moment's shape against `specs`.
    pub fn load(specs: &[ParamSpec], path: &Path, device: &Device) -> Result<Self, ModelError> {
        let (mut stored, meta) = params::read_f32(path)?;
        let step = meta.get("step").and_then(|s| s.parse().ok()).ok_or_else(|| ModelError::Safetensors {
            file: path.to_path_buf(),
            what: "no step in the metadata".into(),
        })?;
        let m = params::tensors_for(path, specs, "m.", &mut stored, device)?;
        let v = params::tensors_for(path, specs, "v.", &mut stored, device)?;
        Ok(Self { step, m, v })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::Init;

    #[test]
    fn first_step_by_hand() {
        // Adam's first step moves each parameter by lr * sign(g) (m_hat = g, v_hat = g^2),
        // plus the decay: theta = 1 (1 - 0.1 * 0.5) - 0.1 * 1 = 0.85 for g = 3 > 0.
        let dev = Device::Cpu;
        let specs = vec![
            ParamSpec {
                name: "w".into(),
                shape: vec![1],
                init: Init::Const(1.0),
                decay: true,
                part: "x",
                trainable: true,
            },
            ParamSpec {
                name: "b".into(),
                shape: vec![1],
                init: Init::Const(1.0),
                decay: false,
                part: "x",
                trainable: true,
            },
        ];
        let vars = vec![Var::new(&[1.0f32], &dev).unwrap(), Var::new(&[1.0f32], &dev).unwrap()];
        // loss = 3 w - 2 b: g_w = 3, g_b = -2.
        let loss = ((vars[0].as_tensor() * 3.0).unwrap() - (vars[1].as_tensor() * 2.0).unwrap()).unwrap();
        let grads = loss.sum_all().unwrap().backward().unwrap();
        let cfg = AdamWConfig { lr: 0.1, weight_decay: 0.5, eps: 0.0, ..Default::default() };
        let mut opt = AdamW::new(&specs, &dev).unwrap();
        let norm = opt.step(&cfg, &specs, &vars, &grads, None).unwrap();
        assert!((norm - 13f64.sqrt()).abs() < 1e-6);
        let w = vars[0].as_tensor().to_vec1::<f32>().unwrap()[0];
        let b = vars[1].as_tensor().to_vec1::<f32>().unwrap()[0];
        assert!((w - 0.85).abs() < 1e-6, "{w}");
        assert!((b - 1.1).abs() < 1e-6, "{b}");
        // Save and load: the same moments and step.
        // Removed when the test ends.
        let scratch_dir = tempfile::Builder::new().prefix("wmwatch-adamw-").tempdir().unwrap();
        let dir = scratch_dir.path().to_path_buf();
        let p = dir.join("opt.safetensors");
        opt.save(&specs, &p).unwrap();
        let back = AdamW::load(&specs, &p, &dev).unwrap();
        assert_eq!(back.step_count(), 1);
        assert_eq!(back.m[0].to_vec1::<f32>().unwrap(), opt.m[0].to_vec1::<f32>().unwrap());
        assert_eq!(back.v[1].to_vec1::<f32>().unwrap(), opt.v[1].to_vec1::<f32>().unwrap());
    }
}
