//! The probabilistic world model: one member's weights, its input layout (patches,
//! standardisation) and the training forward pass. The network itself, which runs K members
//! at once, is [`crate::net`]; an ensemble of members is [`crate::Ensemble`].

use candle_core::{Device, Tensor};

use crate::config::{ParamSpec, WorldModelConfig};
use crate::error::ModelError;
use crate::net::{Net, check_window};
use crate::params;

/// What the model predicts for the step after its window, for a batch of B windows.
#[derive(Debug, Clone)]
pub struct Prediction {
    /// Mean of the next latent map, token layout `[B, N, C p p]`.
    pub mu: Tensor,
    /// Bounded log standard deviation, `[B, N, C p p]`.
    pub log_sigma: Tensor,
    /// Standard deviation `exp(log_sigma)`, `[B, N, C p p]`.
    pub sigma: Tensor,
    /// Next proprioceptive state, `[B, P]`, standardised (see [`WorldModel::state_into`]).
    pub state: Tensor,
}

/// The world model: configuration, weights and the fixed tensors derived from the config.
#[derive(Debug, Clone)]
pub struct WorldModel {
    config: WorldModelConfig,
    device: Device,
    specs: Vec<ParamSpec>,
    tensors: Vec<Tensor>,
    net: Net,
    /// For token-layout position k, the index in the `[V, C, h, w]` map.
    patch_index: Vec<u32>,
    /// For token-layout position k, the (mean, 1 / std) that standardise it (empty: none).
    standardise: Vec<(f32, f32)>,
    /// For each of the P + A state-then-action elements, the (mean, 1 / std) that standardise it
    /// (empty: none).
    standardise_state_action: Vec<(f32, f32)>,
}

impl WorldModel {
    /// A freshly initialised model; the same seed gives the same weights.
    pub fn new(config: WorldModelConfig, seed: u64, device: &Device) -> Result<Self, ModelError> {
        config.validate()?;
        let specs = config.param_specs();
        let tensors = specs
            .iter()
            .map(|s| Tensor::from_vec(params::init_values(s, seed), s.shape.clone(), device))
            .collect::<candle_core::Result<Vec<_>>>()?;
        Self::from_tensors(config, tensors, device)
    }

    /// A model on given weights, one per [`WorldModelConfig::param_specs`] entry in that order
    /// (they may be the tensors of `candle_core::Var`s, for training).
    pub fn from_tensors(config: WorldModelConfig, tensors: Vec<Tensor>, device: &Device) -> Result<Self, ModelError> {
        config.validate()?;
        let specs = config.param_specs();
        if tensors.len() != specs.len() {
            return Err(ModelError::ShapeMismatch {
                what: "number of weight tensors".into(),
                expected: vec![specs.len()],
                found: vec![tensors.len()],
            });
        }
        for (s, t) in specs.iter().zip(&tensors) {
            if t.dims() != s.shape.as_slice() {
                return Err(ModelError::ShapeMismatch {
                    what: format!("tensor {}", s.name),
                    expected: s.shape.clone(),
                    found: t.dims().to_vec(),
                });
            }
        }
        let net = Net::new(&config, &specs, &[tensors.as_slice()], device)?;
        let patch_index = patch_index(&config);
        let plane = config.latent_height * config.latent_width;
        let standardise = if config.latent_mean.is_empty() {
            Vec::new()
        } else {
            patch_index
                .iter()
                .map(|&i| {
                    let c = i as usize / plane;
                    (config.latent_mean[c], 1.0 / config.latent_std[c])
                })
                .collect()
        };
        let pairs = |mean: &[f32], std: &[f32], n: usize| -> Vec<(f32, f32)> {
            if mean.is_empty() {
                vec![(0.0, 1.0); n]
            } else {
                mean.iter().zip(std).map(|(&m, &s)| (m, 1.0 / s)).collect()
            }
        };
        let standardise_state_action = if config.state_mean.is_empty() && config.action_mean.is_empty() {
            Vec::new()
        } else {
            let mut v = pairs(&config.state_mean, &config.state_std, config.state_dim);
            v.extend(pairs(&config.action_mean, &config.action_std, config.action_dim));
            v
        };
        Ok(Self {
            config,
            device: device.clone(),
            specs,
            tensors,
            net,
            patch_index,
            standardise,
            standardise_state_action,
        })
    }

    /// The configuration.
    pub fn config(&self) -> &WorldModelConfig {
        &self.config
    }

    /// The device the weights live on.
    pub fn device(&self) -> &Device {
        &self.device
    }

    /// The parameter list, in the order of [`Self::tensors`].
    pub fn specs(&self) -> &[ParamSpec] {
        &self.specs
    }

    /// The weights, in the order of [`Self::specs`].
    pub fn tensors(&self) -> &[Tensor] {
        &self.tensors
    }

    /// A copy of the weights as they are now, cut from any autograd graph (for evaluation and
    /// scoring; later training steps do not change it).
    pub fn detached(&self) -> Result<Self, ModelError> {
        let tensors = self.tensors.iter().map(|t| t.detach().copy()).collect::<candle_core::Result<Vec<_>>>()?;
        Self::from_tensors(self.config.clone(), tensors, &self.device)
    }

    /// Copies one step's `[V, C, h, w]` latent map into token layout `[N, C p p]`, appending to `out`.
    pub fn patchify_into(&self, map: &[f32], out: &mut Vec<f32>) {
        if self.standardise.is_empty() {
            out.extend(self.patch_index.iter().map(|&i| map[i as usize]));
        } else {
            out.extend(self.patch_index.iter().zip(&self.standardise).map(|(&i, &(m, k))| (map[i as usize] - m) * k));
        }
    }

    /// Appends one step's state then action `[P + A]`, standardised, in the form
    /// [`Self::forward`] takes.
    pub fn state_action_into(&self, state: &[f32], action: &[f32], out: &mut Vec<f32>) {
        self.state_into(state, out);
        self.action_into(action, out);
    }

    /// Appends a state `[P]`, standardised: the units of [`Prediction::state`].
    pub fn state_into(&self, state: &[f32], out: &mut Vec<f32>) {
        if self.standardise_state_action.is_empty() {
            out.extend_from_slice(state);
        } else {
            out.extend(state.iter().zip(&self.standardise_state_action).map(|(&x, &(m, k))| (x - m) * k));
        }
    }

    /// Appends an action `[A]`, standardised (as fed with rolled-out steps).
    pub fn action_into(&self, action: &[f32], out: &mut Vec<f32>) {
        if self.standardise_state_action.is_empty() {
            out.extend_from_slice(action);
        } else {
            let k = &self.standardise_state_action[self.config.state_dim..];
            out.extend(action.iter().zip(k).map(|(&x, &(m, k))| (x - m) * k));
        }
    }

    /// Token layout `[N, C p p]` back to a `[V, C, h, w]` map.
    pub fn unpatchify(&self, tokens: &[f32]) -> Vec<f32> {
        let mut map = vec![0.0; tokens.len()];
        for (&i, &v) in self.patch_index.iter().zip(tokens) {
            map[i as usize] = v;
        }
        map
    }

    /// Standardised tokens `[N, C p p]` back to the encoder's `[V, C, h, w]` latent map: the
    /// inverse of [`Self::patchify_into`] (so a predicted step can be fed back as an observed
    /// one, as in an open-loop rollout).
    pub fn latents_of_tokens(&self, tokens: &[f32]) -> Vec<f32> {
        if self.standardise.is_empty() {
            return self.unpatchify(tokens);
        }
        let mut map = vec![0.0; tokens.len()];
        for ((&i, &v), &(m, k)) in self.patch_index.iter().zip(tokens).zip(&self.standardise) {
            map[i as usize] = v / k + m;
        }
        map
    }

    /// Token layout `[B, N, C p p]` to maps `[B, V, C, h, w]`, on the device (for a pixel decoder).
    pub fn tokens_to_maps(&self, tokens: &Tensor) -> candle_core::Result<Tensor> {
        let c = &self.config;
        let (p, hp, wp) = (c.patch, c.latent_height / c.patch, c.latent_width / c.patch);
        let b = tokens.dim(0)?;
        tokens.reshape(vec![b, c.views, hp, wp, c.channels, p, p])?.permute(vec![0, 1, 4, 2, 5, 3, 6])?.reshape((
            b,
            c.views,
            c.channels,
            c.latent_height,
            c.latent_width,
        ))
    }

    /// Predicts the step after a batch of windows.
    ///
    /// `tokens`: `[B, H, N, C p p]` latents in token layout (see [`Self::patchify_into`]);
    /// `state_action`: `[B, H, P + A]`, each step's state followed by its action (the action
    /// taken at that step, which leads to the predicted one), standardised (see
    /// [`Self::state_action_into`]).
    pub fn forward(&self, tokens: &Tensor, state_action: &Tensor) -> Result<Prediction, ModelError> {
        let c = &self.config;
        let (hist, n, f, d) = (c.history, c.tokens_per_step(), c.token_features(), c.d_model);
        let sa_dim = c.state_dim + c.action_dim;
        let b = check_window(c, tokens, state_action)?;
        let embedded = self
            .embed_steps(&tokens.reshape((b * hist, n, f))?, &state_action.reshape((b * hist, sa_dim))?)?
            .reshape((b, hist, n, d))?;
        let last_tokens = tokens.narrow(1, hist - 1, 1)?.squeeze(1)?;
        let last_state_action = state_action.narrow(1, hist - 1, 1)?.squeeze(1)?;
        self.forward_embedded(&embedded, &last_tokens, &last_state_action)
    }

    /// The part of the input that depends on one step alone, `Linear(patch) +
    /// Linear([state, action])` for each token: `tokens [R, N, C p p]` and `state_action
    /// [R, P + A]` of R steps give `[R, N, d]`.
    pub fn embed_steps(&self, tokens: &Tensor, state_action: &Tensor) -> Result<Tensor, ModelError> {
        Ok(self.net.embed_steps(tokens, state_action)?.squeeze(0)?)
    }

    /// Predicts the step after a batch of windows given as step embeddings: `embedded [B, H, N,
    /// d]` from [`Self::embed_steps`], and each window's last step as tokens `[B, N, C p p]` and
    /// state-action `[B, P + A]` (the residual heads add to them). [`Self::forward`] is
    /// [`Self::embed_steps`] then this.
    pub fn forward_embedded(
        &self,
        embedded: &Tensor,
        last_tokens: &Tensor,
        last_state_action: &Tensor,
    ) -> Result<Prediction, ModelError> {
        let p = self.net.forward_embedded(&embedded.unsqueeze(0)?, last_tokens, last_state_action)?;
        Ok(Prediction {
            mu: p.mu.squeeze(0)?,
            log_sigma: p.log_sigma.squeeze(0)?,
            sigma: p.sigma.squeeze(0)?,
            state: p.state.squeeze(0)?,
        })
    }

    /// Routes the sigma head's input through a stop-gradient, so that the NLL trains the sigma
    /// head alone (the "faithful" split, [`crate::VarianceLoss::Faithful`]); values unchanged.
    pub fn set_sigma_stop_gradient(&mut self, on: bool) {
        self.net.set_sigma_stop_gradient(on);
    }
}

/// For each token-layout position, its index in the `[V, C, h, w]` map.
fn patch_index(c: &WorldModelConfig) -> Vec<u32> {
    let (p, h, w) = (c.patch, c.latent_height, c.latent_width);
    let mut idx = Vec::with_capacity(c.latent_len());
    for v in 0..c.views {
        for i in 0..h / p {
            for j in 0..w / p {
                for ch in 0..c.channels {
                    for di in 0..p {
                        for dj in 0..p {
                            idx.push((((v * c.channels + ch) * h + i * p + di) * w + j * p + dj) as u32);
                        }
                    }
                }
            }
        }
    }
    idx
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::net::tests::tiny;

    #[test]
    fn state_and_action_are_standardised_by_the_training_statistics() {
        let raw = WorldModel::new(tiny(), 0, &Device::Cpu).unwrap();
        let mut out = Vec::new();
        raw.state_action_into(&[200.0, 400.0, 1.0], &[3.0, -3.0], &mut out);
        assert_eq!(out, vec![200.0, 400.0, 1.0, 3.0, -3.0], "no statistics: unchanged");
        let c = WorldModelConfig {
            state_mean: vec![100.0, 300.0, 0.0],
            state_std: vec![50.0, 25.0, 2.0],
            action_mean: vec![1.0, -1.0],
            action_std: vec![2.0, 4.0],
            ..tiny()
        };
        let m = WorldModel::new(c, 0, &Device::Cpu).unwrap();
        out.clear();
        m.state_action_into(&[200.0, 400.0, 1.0], &[3.0, -3.0], &mut out);
        assert_eq!(out, vec![2.0, 4.0, 0.5, 1.0, -0.5]);
        out.clear();
        m.state_into(&[150.0, 275.0, -2.0], &mut out);
        m.action_into(&[-1.0, 7.0], &mut out);
        assert_eq!(out, vec![1.0, -1.0, -1.0, -1.0, 2.0]);
    }

    #[test]
    fn patch_layout_round_trips_and_matches_the_device_form() {
        let c = tiny();
        let m = WorldModel::new(c.clone(), 1, &Device::Cpu).unwrap();
        let map: Vec<f32> = (0..c.latent_len()).map(|i| i as f32).collect();
        let mut tok = Vec::new();
        m.patchify_into(&map, &mut tok);
        // Token 0 = view 0, patch (0, 0): channel 0 rows 0..2, cols 0..2 = 0, 1, 6, 7.
        assert_eq!(&tok[..4], &[0.0, 1.0, 6.0, 7.0]);
        assert_eq!(m.unpatchify(&tok), map);
        let t = Tensor::from_vec(tok, (1, c.tokens_per_step(), c.token_features()), &Device::Cpu).unwrap();
        let back = m.tokens_to_maps(&t).unwrap().flatten_all().unwrap().to_vec1::<f32>().unwrap();
        assert_eq!(back, map);
    }

    #[test]
    fn standardised_tokens_go_back_to_the_encoders_latents() {
        // Without statistics the inverse is the layout's alone; with them, each channel's
        // standardisation is undone.
        let c = tiny();
        let map: Vec<f32> = (0..c.latent_len()).map(|i| (i % 37) as f32 * 0.25 - 3.0).collect();
        let raw = WorldModel::new(c.clone(), 1, &Device::Cpu).unwrap();
        let mut tok = Vec::new();
        raw.patchify_into(&map, &mut tok);
        assert_eq!(raw.latents_of_tokens(&tok), map);
        // One (mean, std) per view and channel.
        let channels = c.views * c.channels;
        let c = WorldModelConfig {
            latent_mean: (0..channels).map(|k| k as f32 - 1.0).collect(),
            latent_std: (0..channels).map(|k| 0.5 + k as f32).collect(),
            ..c
        };
        let m = WorldModel::new(c, 1, &Device::Cpu).unwrap();
        tok.clear();
        m.patchify_into(&map, &mut tok);
        assert_ne!(m.unpatchify(&tok), map, "the tokens are standardised");
        let back = m.latents_of_tokens(&tok);
        assert!(back.iter().zip(&map).all(|(a, b)| (a - b).abs() < 1e-5), "{:?}", &back[..8]);
    }

    #[test]
    fn forward_shapes_and_bounded_sigma() {
        let c = tiny();
        let m = WorldModel::new(c.clone(), 5, &Device::Cpu).unwrap();
        let (h, n, f) = (c.history, c.tokens_per_step(), c.token_features());
        let tokens = Tensor::ones((3, h, n, f), candle_core::DType::F32, &Device::Cpu).unwrap();
        let sa = Tensor::zeros((3, h, 5), candle_core::DType::F32, &Device::Cpu).unwrap();
        let p = m.forward(&tokens, &sa).unwrap();
        assert_eq!(p.mu.dims(), &[3, n, f]);
        assert_eq!(p.state.dims(), &[3, 3]);
        let s = p.sigma.flatten_all().unwrap().to_vec1::<f32>().unwrap();
        assert!(s.iter().all(|&s| s >= c.log_sigma_min.exp() && s <= c.log_sigma_max.exp()));
        let bad = Tensor::zeros((3, h, 4), candle_core::DType::F32, &Device::Cpu).unwrap();
        assert!(matches!(m.forward(&tokens, &bad), Err(ModelError::ShapeMismatch { .. })));
    }
}
