//! The world model's shape: [`WorldModelConfig`], its validation, and its parameter list.
//!
//! The parameter list ([`WorldModelConfig::param_specs`]) is the one place that names every
//! learned tensor with its shape and initialisation; the model, the optimizer, the safetensors
//! files and [`WorldModelConfig::param_count`] all go through it.

use serde::{Deserialize, Serialize};

use crate::error::ConfigError;

/// Shape and size of the world model. The defaults are the Push-T model of the paper: one view
/// of 16x16x16 latents (128 px frames), 2-d state and action, 4 history steps, about 0.55 M
/// parameters.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct WorldModelConfig {
    /// Camera views V whose latent maps are modelled together.
    pub views: usize,
    /// Latent channels C of one view's map.
    pub channels: usize,
    /// Per latent channel of every view (`views * channels` entries, view-major): the mean
    /// the training split's latents have. Latents are standardised, `(z - mean) / std`, before
    /// the model sees them, so that the loss's N(0, 1) prior (the KL term) and the scores are
    /// on a common scale whatever the encoder's output range. Empty: no standardisation;
    /// training fills it from the training split.
    pub latent_mean: Vec<f32>,
    /// Per latent channel: the training split's standard deviation (see `latent_mean`).
    pub latent_std: Vec<f32>,
    /// Per state element: the training split's mean. States and actions are standardised the
    /// same way as latents before the model sees them (raw Push-T positions are in the
    /// hundreds, which would swamp the latent tokens they are added to), and the predicted
    /// next state is in standardised units. Empty: no standardisation; training fills it.
    pub state_mean: Vec<f32>,
    /// Per state element: the training split's standard deviation.
    pub state_std: Vec<f32>,
    /// Per action element: the training split's mean (see `state_mean`).
    pub action_mean: Vec<f32>,
    /// Per action element: the training split's standard deviation.
    pub action_std: Vec<f32>,
    /// Latent map height h.
    pub latent_height: usize,
    /// Latent map width w.
    pub latent_width: usize,
    /// Proprioceptive state dimension P.
    pub state_dim: usize,
    /// Action dimension A.
    pub action_dim: usize,
    /// History H: steps of (latents, state, action) the model sees.
    pub history: usize,
    /// Patch size p: each view's `[C, h, w]` map becomes `(h/p)(w/p)` tokens of `C p p`
    /// features. Must divide h and w.
    pub patch: usize,
    /// Transformer width.
    pub d_model: usize,
    /// Attention heads; must divide `d_model`.
    pub heads: usize,
    /// Transformer blocks (at least 1).
    pub blocks: usize,
    /// How many of the first blocks are step-local: their attention stays within each step's
    /// own `N` tokens, and the time embedding is added only after them, at the input of the
    /// first block that attends across steps. A step-local block's output depends on its step
    /// alone, so a scorer computes it once per step, when the step arrives, and keeps it in the
    /// step's cached embedding, like a key-value cache: each scoring step then runs only the
    /// blocks that attend across time (issue 25's "do less work per step"). 0 (the default, and
    /// every model trained before): every block attends across the window, causally in time.
    /// Must be less than `blocks`.
    pub step_local_blocks: usize,
    /// MLP hidden width as a multiple of `d_model`.
    pub mlp_ratio: usize,
    /// Lower bound of the predicted log-sigma (sigma = exp of it). The default -0.5 (sigma >=
    /// 0.61, for standardised latents): the NLL weighs an element's error by `1/sigma^2`, and
    /// with a low floor the near-constant background, predicted at the floor, outweighs the
    /// few moving elements so much that the mean stays at "nothing moves". On the Push-T data
    /// set (README, "Push-T experiment"), 8 epochs of 2048 windows reached a validation latent
    /// MSE of 0.1592 with -3, 0.1499 with -1.5 and 0.1442 with -0.5 (predicting "no change": 0.162).
    pub log_sigma_min: f32,
    /// Upper bound of the predicted log-sigma.
    pub log_sigma_max: f32,
    /// Predict the next latent and state as the last input plus a learned change (true), or
    /// directly (false). The residual form starts training at "nothing moves".
    pub residual: bool,
    /// Scale of a randomized prior function (Osband et al., NeurIPS 2018): a fixed, untrained
    /// per-token MLP of the last step's latent tokens, drawn from the member's seed, whose
    /// output times this scale is added to `mu`. Training fits the rest of the network around
    /// it on nominal data; off the data the members' different priors no longer cancel, so
    /// they disagree where nothing was learned. 0: no prior (the paper's model).
    pub prior_scale: f32,
    /// Hidden width of the prior MLP.
    pub prior_hidden: usize,
}

impl Default for WorldModelConfig {
    fn default() -> Self {
        Self {
            views: 1,
            channels: 16,
            latent_mean: Vec::new(),
            latent_std: Vec::new(),
            state_mean: Vec::new(),
            state_std: Vec::new(),
            action_mean: Vec::new(),
            action_std: Vec::new(),
            latent_height: 16,
            latent_width: 16,
            state_dim: 2,
            action_dim: 2,
            history: 4,
            patch: 4,
            d_model: 128,
            heads: 4,
            blocks: 2,
            step_local_blocks: 0,
            mlp_ratio: 4,
            log_sigma_min: -0.5,
            log_sigma_max: 2.0,
            residual: true,
            prior_scale: 0.0,
            prior_hidden: 64,
        }
    }
}

/// How a parameter starts before training.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Init {
    /// Uniform in `[-1/sqrt(fan_in), 1/sqrt(fan_in)]` (PyTorch's Linear default), times a gain.
    Uniform {
        /// Fan-in of the layer.
        fan_in: usize,
        /// Multiplier of the bound (small for output heads so training starts near identity).
        gain: f32,
    },
    /// Normal with mean 0 and this standard deviation.
    Normal(f32),
    /// Every element this value.
    Const(f32),
}

/// One learned tensor: name, shape, initialisation and whether weight decay applies.
#[derive(Debug, Clone, PartialEq)]
pub struct ParamSpec {
    /// Name in the safetensors files, e.g. `blocks.0.attn.qkv.weight`.
    pub name: String,
    /// Shape.
    pub shape: Vec<usize>,
    /// Initialisation.
    pub init: Init,
    /// AdamW's decoupled weight decay applies (Linear weight matrices only; not biases,
    /// norms or position embeddings).
    pub decay: bool,
    /// Which part of the model it belongs to (for the size breakdown).
    pub part: &'static str,
    /// Trained (true), or fixed at its initial value (a randomized prior).
    pub trainable: bool,
}

impl ParamSpec {
    /// Number of elements.
    pub fn numel(&self) -> usize {
        self.shape.iter().product()
    }
}

impl WorldModelConfig {
    /// The bimanual (WR1-shaped) model: `views` gripper views of 16x16x16 latents, 52-d state,
    /// 41-d action.
    pub fn bimanual(views: usize) -> Self {
        Self { views, state_dim: 52, action_dim: 41, ..Self::default() }
    }

    /// Checks every constraint between the fields.
    pub fn validate(&self) -> Result<(), ConfigError> {
        for (field, v) in [
            ("views", self.views),
            ("channels", self.channels),
            ("latent_height", self.latent_height),
            ("latent_width", self.latent_width),
            ("state_dim", self.state_dim),
            ("history", self.history),
            ("patch", self.patch),
            ("d_model", self.d_model),
            ("heads", self.heads),
            ("blocks", self.blocks),
            ("mlp_ratio", self.mlp_ratio),
        ] {
            if v == 0 {
                return Err(ConfigError::Zero { field });
            }
        }
        if !self.latent_height.is_multiple_of(self.patch) || !self.latent_width.is_multiple_of(self.patch) {
            return Err(ConfigError::PatchDoesNotDivide {
                patch: self.patch,
                height: self.latent_height,
                width: self.latent_width,
            });
        }
        if self.step_local_blocks >= self.blocks {
            return Err(ConfigError::StepLocalBlocks { step_local: self.step_local_blocks, blocks: self.blocks });
        }
        if !self.d_model.is_multiple_of(self.heads) {
            return Err(ConfigError::HeadsDoNotDivide { d_model: self.d_model, heads: self.heads });
        }
        let stats = [
            ("latent_mean/latent_std", self.views * self.channels, &self.latent_mean, &self.latent_std),
            ("state_mean/state_std", self.state_dim, &self.state_mean, &self.state_std),
            ("action_mean/action_std", self.action_dim, &self.action_mean, &self.action_std),
        ];
        for (what, n, mean, std) in stats {
            let ok = |v: &[f32], positive: bool| {
                v.is_empty() || (v.len() == n && v.iter().all(|x| x.is_finite() && (!positive || *x > 0.0)))
            };
            if !ok(mean, false) || !ok(std, true) || mean.len() != std.len() {
                return Err(ConfigError::Standardisation { what, expected: n, mean: mean.len(), std: std.len() });
            }
        }
        let (lo, hi) = (self.log_sigma_min, self.log_sigma_max);
        if !(lo.is_finite() && hi.is_finite() && lo < hi) {
            return Err(ConfigError::LogSigmaBounds { min: lo, max: hi });
        }
        if !self.prior_scale.is_finite() || (self.prior_scale != 0.0 && self.prior_hidden == 0) {
            return Err(ConfigError::Zero { field: "prior_hidden (with a prior_scale)" });
        }
        Ok(())
    }

    /// Floats of one step's latents for all views, `V C h w`.
    pub fn latent_len(&self) -> usize {
        self.views * self.channels * self.latent_height * self.latent_width
    }

    /// Tokens of one view's map, `(h/p)(w/p)`.
    pub fn patches_per_view(&self) -> usize {
        (self.latent_height / self.patch) * (self.latent_width / self.patch)
    }

    /// Tokens of one step, all views: `V (h/p)(w/p)`.
    pub fn tokens_per_step(&self) -> usize {
        self.views * self.patches_per_view()
    }

    /// Features of one token, `C p p`.
    pub fn token_features(&self) -> usize {
        self.channels * self.patch * self.patch
    }

    /// Tokens the transformer attends over: `H` steps of [`Self::tokens_per_step`].
    pub fn tokens(&self) -> usize {
        self.history * self.tokens_per_step()
    }

    /// Every learned tensor, in a fixed order.
    pub fn param_specs(&self) -> Vec<ParamSpec> {
        let d = self.d_model;
        let f = self.token_features();
        let hidden = self.mlp_ratio * d;
        let mut specs = Vec::new();
        let linear = |specs: &mut Vec<ParamSpec>, name: &str, part: &'static str, i: usize, o: usize, gain| {
            specs.push(ParamSpec {
                name: format!("{name}.weight"),
                shape: vec![o, i],
                init: Init::Uniform { fan_in: i, gain },
                decay: true,
                part,
                trainable: true,
            });
            specs.push(ParamSpec {
                name: format!("{name}.bias"),
                shape: vec![o],
                init: Init::Const(0.0),
                decay: false,
                part,
                trainable: true,
            });
        };
        let norm = |specs: &mut Vec<ParamSpec>, name: &str, part: &'static str| {
            for (suffix, v) in [("weight", 1.0), ("bias", 0.0)] {
                specs.push(ParamSpec {
                    name: format!("{name}.{suffix}"),
                    shape: vec![d],
                    init: Init::Const(v),
                    decay: false,
                    part,
                    trainable: true,
                });
            }
        };
        linear(&mut specs, "embed.patch", "embed", f, d, 1.0);
        linear(&mut specs, "embed.state_action", "embed", self.state_dim + self.action_dim, d, 1.0);
        for (name, rows) in [("embed.pos_space", self.tokens_per_step()), ("embed.pos_time", self.history)] {
            specs.push(ParamSpec {
                name: name.into(),
                shape: vec![rows, d],
                init: Init::Normal(0.02),
                decay: false,
                part: "embed",
                trainable: true,
            });
        }
        for b in 0..self.blocks {
            norm(&mut specs, &format!("blocks.{b}.norm1"), "blocks");
            linear(&mut specs, &format!("blocks.{b}.attn.qkv"), "blocks", d, 3 * d, 1.0);
            linear(&mut specs, &format!("blocks.{b}.attn.out"), "blocks", d, d, 1.0);
            norm(&mut specs, &format!("blocks.{b}.norm2"), "blocks");
            linear(&mut specs, &format!("blocks.{b}.mlp.fc1"), "blocks", d, hidden, 1.0);
            linear(&mut specs, &format!("blocks.{b}.mlp.fc2"), "blocks", hidden, d, 1.0);
        }
        norm(&mut specs, "head.norm", "latent_head");
        linear(&mut specs, "head.mu.fc1", "latent_head", d, d, 1.0);
        linear(&mut specs, "head.mu.fc2", "latent_head", d, f, 0.1);
        linear(&mut specs, "head.sigma.fc1", "latent_head", d, d, 1.0);
        linear(&mut specs, "head.sigma.fc2", "latent_head", d, f, 0.1);
        // Start at sigma = 1 (log-sigma 0) where the bounds allow it.
        let (lo, hi) = (self.log_sigma_min, self.log_sigma_max);
        let unit = (2.0 * (0.0 - lo) / (hi - lo) - 1.0).clamp(-0.9, 0.9);
        specs.last_mut().expect("just pushed").init = Init::Const(unit.atanh());
        linear(&mut specs, "head.state.fc1", "state_head", d, d, 1.0);
        linear(&mut specs, "head.state.fc2", "state_head", d, self.state_dim, 0.1);
        if self.prior_scale != 0.0 {
            let from = specs.len();
            linear(&mut specs, "prior.fc1", "prior", f, self.prior_hidden, 1.0);
            linear(&mut specs, "prior.fc2", "prior", self.prior_hidden, f, 1.0);
            for s in &mut specs[from..] {
                // A random function needs random biases too (zero biases would make it odd).
                if s.name.ends_with(".bias") {
                    s.init = Init::Uniform { fan_in: s.shape[0], gain: 1.0 };
                }
                (s.trainable, s.decay) = (false, false);
            }
        }
        specs
    }

    /// Trainable parameters (a randomized prior's are fixed and not counted).
    pub fn param_count(&self) -> usize {
        self.param_specs().iter().filter(|s| s.trainable).map(ParamSpec::numel).sum()
    }

    /// Fixed (untrained) parameters: the randomized prior's.
    pub fn fixed_param_count(&self) -> usize {
        self.param_specs().iter().filter(|s| !s.trainable).map(ParamSpec::numel).sum()
    }

    /// Trainable parameters per part: `embed`, `blocks`, `latent_head`, `state_head`.
    pub fn param_breakdown(&self) -> Vec<(&'static str, usize)> {
        let mut out: Vec<(&'static str, usize)> = Vec::new();
        for s in self.param_specs().into_iter().filter(|s| s.trainable) {
            match out.iter_mut().find(|(p, _)| *p == s.part) {
                Some((_, n)) => *n += s.numel(),
                None => out.push((s.part, s.numel())),
            }
        }
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn push_t_default_is_paper_sized() {
        let c = WorldModelConfig::default();
        c.validate().unwrap();
        let n = c.param_count();
        println!("Push-T world model: {n} parameters, {:?}", c.param_breakdown());
        assert!((500_000..650_000).contains(&n), "{n}");
        assert_eq!(c.param_breakdown().iter().map(|(_, n)| n).sum::<usize>(), n);
        // 16x16 map, patch 4: 16 tokens of 256 features per step; 4 steps.
        assert_eq!((c.tokens_per_step(), c.token_features(), c.tokens()), (16, 256, 64));
    }

    #[test]
    fn shapes_are_validated() {
        let c = WorldModelConfig { latent_height: 12, latent_width: 12, ..Default::default() };
        c.validate().unwrap();
        assert_eq!(c.tokens_per_step(), 9);
        let bad = WorldModelConfig { patch: 5, ..c.clone() };
        assert!(matches!(bad.validate(), Err(ConfigError::PatchDoesNotDivide { patch: 5, height: 12, width: 12 })));
        let bad = WorldModelConfig { heads: 3, ..c.clone() };
        assert!(matches!(bad.validate(), Err(ConfigError::HeadsDoNotDivide { .. })));
        // At least one block must attend across steps.
        WorldModelConfig { step_local_blocks: 1, ..c.clone() }.validate().unwrap();
        let bad = WorldModelConfig { step_local_blocks: 2, ..c.clone() };
        assert!(matches!(bad.validate(), Err(ConfigError::StepLocalBlocks { step_local: 2, blocks: 2 })));
        let bad = WorldModelConfig { log_sigma_min: 1.0, log_sigma_max: 1.0, ..c.clone() };
        assert!(matches!(bad.validate(), Err(ConfigError::LogSigmaBounds { .. })));
        // P = 2: a state std of one entry, or one that is zero, is refused and named.
        let bad = WorldModelConfig { state_mean: vec![0.0, 0.0], state_std: vec![1.0], ..c.clone() };
        let e = bad.validate().unwrap_err();
        assert!(e.to_string().starts_with("state_mean/state_std must both hold 2"), "{e}");
        let bad = WorldModelConfig { action_mean: vec![0.0, 0.0], action_std: vec![1.0, 0.0], ..c };
        assert!(matches!(bad.validate(), Err(ConfigError::Standardisation { what: "action_mean/action_std", .. })));
        let bi = WorldModelConfig::bimanual(2);
        bi.validate().unwrap();
        println!("bimanual (2 views) world model: {} parameters", bi.param_count());
    }

    #[test]
    fn config_rejects_unknown_fields() {
        let e = serde_json::from_str::<WorldModelConfig>(r#"{"views": 2, "colour": 1}"#).unwrap_err();
        assert!(e.to_string().contains("colour"), "{e}");
        let c: WorldModelConfig = serde_json::from_str(r#"{"views": 2}"#).unwrap();
        assert_eq!(c.views, 2);
        assert_eq!(c.history, 4);
    }
}
