//! An ensemble of world models: K members of one config, trained independently (each from its
//! own seed), scored together in one batched pass (their weights stacked, one batched matmul per
//! layer, [`crate::net`]). A single model is an ensemble of one.
//!
//! The paper's WM uncertainty survives unchanged: the mean over latent elements of the
//! predictive standard deviation, where the predictive distribution is the members' equal
//! mixture, `var = mean_k sigma_k^2 + var_k mu_k` (Lakshminarayanan et al., 2017). With one
//! member it is the mean predicted sigma, the paper's exact score.
//!
//! A model directory is either one model (`model.json` and its weights, [`crate::card`]), or an
//! ensemble:
//!
//! ```text
//! DIR/ensemble.json          EnsembleCard: the members, in order, with their seeds
//! DIR/member-<k>/            one model directory per member (card, weights, optimizer)
//! DIR/nominal.safetensors    optional: nominal statistics (NominalStats), either layout
//! ```

use std::path::{Path, PathBuf};

use candle_core::{Device, Tensor};
use serde::{Deserialize, Serialize};
use wmwatch_latents::{EncoderIdentity, fnv1a_extend};

use crate::card::{self, ModelCard};
use crate::config::WorldModelConfig;
use crate::engine::Engine;
use crate::error::ModelError;
use crate::model::WorldModel;
use crate::net::{MemberPredictions, Net, check_window};
use crate::nominal::{self, NominalStats};

/// File name of an ensemble's card.
pub const ENSEMBLE_FILE: &str = "ensemble.json";

/// One member of an ensemble directory.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct MemberEntry {
    /// Its model directory, relative to the ensemble's.
    pub dir: String,
    /// The seed of its weights and window order.
    pub seed: u64,
}

/// `ensemble.json`: which model directories make the ensemble. Each member's own card holds its
/// config, loss curve and training time.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct EnsembleCard {
    /// Format version, 1.
    pub format_version: u32,
    /// The members, in scoring order.
    pub members: Vec<MemberEntry>,
}

impl EnsembleCard {
    /// Reads `dir/ensemble.json`.
    pub fn read(dir: &Path) -> Result<Self, ModelError> {
        let file = dir.join(ENSEMBLE_FILE);
        let text = std::fs::read(&file).map_err(|source| ModelError::Io { file: file.clone(), source })?;
        let c: Self =
            serde_json::from_slice(&text).map_err(|source| ModelError::Card { file: file.clone(), source })?;
        if c.members.is_empty() {
            return Err(ModelError::EmptyEnsemble { file });
        }
        Ok(c)
    }

    /// Writes `dir/ensemble.json` (through a temporary file and a rename).
    pub fn write(&self, dir: &Path) -> Result<(), ModelError> {
        let file = dir.join(ENSEMBLE_FILE);
        let tmp = dir.join(format!("{ENSEMBLE_FILE}.tmp"));
        let text = serde_json::to_vec_pretty(self).expect("a card serialises");
        std::fs::write(&tmp, text).map_err(|source| ModelError::Io { file: tmp.clone(), source })?;
        std::fs::rename(&tmp, &file).map_err(|source| ModelError::Io { file, source })
    }
}

/// The model directories of `dir`'s members, in order: the ensemble's members, or `dir` itself
/// for a single model.
pub fn member_dirs(dir: &Path) -> Result<Vec<PathBuf>, ModelError> {
    if dir.join(ENSEMBLE_FILE).is_file() {
        Ok(EnsembleCard::read(dir)?.members.iter().map(|m| dir.join(&m.dir)).collect())
    } else {
        Ok(vec![dir.to_path_buf()])
    }
}

/// The identity of a model directory, as every score sample and thresholds file carries it:
/// FNV-1a 64 over the bytes of each member's best weights in order, then of the nominal
/// statistics if there are any. For a single model without statistics it is the hash of its
/// `model.safetensors` alone.
pub fn model_hash(dir: &Path) -> Result<u64, ModelError> {
    let mut files: Vec<PathBuf> = member_dirs(dir)?.iter().map(|d| d.join(card::WEIGHTS_FILE)).collect();
    let stats = dir.join(nominal::NOMINAL_FILE);
    if stats.is_file() {
        files.push(stats);
    }
    let mut h = wmwatch_latents::fnv1a(&[]);
    for f in files {
        let bytes = std::fs::read(&f).map_err(|source| ModelError::Io { file: f.clone(), source })?;
        h = fnv1a_extend(h, &bytes);
    }
    Ok(h)
}

/// The scoring engine of these members (one config), where it applies: weights that do not
/// train, on the CPU.
fn engine_for(members: &[WorldModel]) -> Result<Option<Engine>, ModelError> {
    let tensors: Vec<&[Tensor]> = members.iter().map(WorldModel::tensors).collect();
    let fixed = tensors.iter().all(|m| m.iter().all(|t| !t.is_variable()));
    let first = &members[0];
    if fixed && first.device().is_cpu() {
        Ok(Some(Engine::new(first.config(), first.specs(), &tensors)?))
    } else {
        Ok(None)
    }
}

/// `WMWATCH_SCORING_BF16=1`: [`Ensemble::load`] gives an ensemble that scores in bf16
/// ([`Ensemble::with_bf16`]).
pub const BF16_VAR: &str = "WMWATCH_SCORING_BF16";

/// K world models of one config, run as one.
#[derive(Debug, Clone)]
pub struct Ensemble {
    members: Vec<WorldModel>,
    net: Net,
    /// The scoring engine ([`crate::engine`]), for weights that do not train, on the CPU.
    engine: Option<Engine>,
    nominal: Option<NominalStats>,
}

impl Ensemble {
    /// The ensemble of these members; they must share one config (shape and standardisation).
    pub fn new(members: Vec<WorldModel>) -> Result<Self, ModelError> {
        let Some(first) = members.first() else {
            return Err(ModelError::ShapeMismatch {
                what: "ensemble members".into(),
                expected: vec![1],
                found: vec![0],
            });
        };
        if let Some(k) = members.iter().position(|m| m.config() != first.config()) {
            return Err(ModelError::MemberConfig { member: k });
        }
        let tensors: Vec<&[Tensor]> = members.iter().map(WorldModel::tensors).collect();
        let net = Net::new(first.config(), first.specs(), &tensors, first.device())?;
        let engine = engine_for(&members)?;
        Ok(Self { members, net, engine, nominal: None })
    }

    /// Scores through candle's ops instead of the scoring engine (`false`), or back through the
    /// engine where the weights allow it (`true`, the default): the two compute the same
    /// scores; the choice is for measuring one against the other (the world-model bench).
    pub fn with_engine(mut self, on: bool) -> Result<Self, ModelError> {
        self.engine = if on { engine_for(&self.members)? } else { None };
        Ok(self)
    }

    /// Scores through the scoring engine with its large matrix products in bf16
    /// ([`crate::bf16`]: the weights and each product's input rounded to bf16, accumulated in
    /// f32), or back in f32 (`false`). An error where the CPU lacks AVX512-BF16 or the weights
    /// cannot go through the engine (training, or not on the CPU). [`Self::load`] asks for it
    /// under `WMWATCH_SCORING_BF16=1` (so `wmwatch score` and `eval` do); the scorer has its
    /// `scoring_path = "engine-bf16"`, the world-model bench a case of its own.
    pub fn with_bf16(mut self, on: bool) -> Result<Self, ModelError> {
        if !on {
            self.engine = self.engine.map(|e| e.with_bf16(false));
            return Ok(self);
        }
        if !crate::bf16::available() {
            return Err(ModelError::Bf16("this CPU has no AVX512-BF16".into()));
        }
        let engine = match self.engine.take() {
            Some(e) => e,
            None => engine_for(&self.members)?
                .ok_or_else(|| ModelError::Bf16("the weights are training or not on the CPU".into()))?,
        };
        self.engine = Some(engine.with_bf16(true));
        Ok(self)
    }

    /// Whether scoring multiplies in bf16 ([`Self::with_bf16`]).
    pub fn scores_in_bf16(&self) -> bool {
        self.engine.as_ref().is_some_and(Engine::uses_bf16)
    }

    /// The scoring engine, if this ensemble scores through it.
    pub(crate) fn engine(&self) -> Option<&Engine> {
        self.engine.as_ref()
    }

    /// Whether scoring runs through the scoring engine ([`crate::engine`]) rather than
    /// candle's ops.
    pub fn scores_through_engine(&self) -> bool {
        self.engine.is_some()
    }

    /// Floating-point operations of one robot-step of scoring (every member's embedding of the
    /// new step and its forward pass over the window; elementwise work not counted): what a
    /// bench divides by its time for the rate achieved.
    pub fn step_flops(&self) -> u64 {
        crate::engine::step_flops(self.config(), self.members())
    }

    /// One model as an ensemble of one.
    pub fn single(model: WorldModel) -> Result<Self, ModelError> {
        Self::new(vec![model])
    }

    /// Adds nominal statistics (for the feature-distance and sigma-deviation scores), checking
    /// that they were fitted for this ensemble's shape.
    pub fn with_nominal(mut self, stats: NominalStats) -> Result<Self, ModelError> {
        stats.check(self.members(), self.config())?;
        self.nominal = Some(stats);
        Ok(self)
    }

    /// The nominal statistics, if any.
    pub fn nominal(&self) -> Option<&NominalStats> {
        self.nominal.as_ref()
    }

    /// Members K.
    pub fn members(&self) -> usize {
        self.net.members()
    }

    /// Member `k`.
    pub fn member(&self, k: usize) -> &WorldModel {
        &self.members[k]
    }

    /// The members' shared config.
    pub fn config(&self) -> &WorldModelConfig {
        self.members[0].config()
    }

    /// The device the weights live on.
    pub fn device(&self) -> &Device {
        self.members[0].device()
    }

    /// The input layout (patches and standardisation), shared by every member.
    pub fn layout(&self) -> &WorldModel {
        &self.members[0]
    }

    /// Every member's step embeddings, `tokens [R, N, C p p]` and `state_action [R, P + A]` of
    /// R steps to `[K, R, N, d]` (see [`WorldModel::embed_steps`]).
    pub fn embed_steps(&self, tokens: &Tensor, state_action: &Tensor) -> Result<Tensor, ModelError> {
        self.net.embed_steps(tokens, state_action)
    }

    /// Every member's prediction from step embeddings `[K, B, H, N, d]` and each window's last
    /// step (see [`WorldModel::forward_embedded`]).
    pub fn forward_embedded(
        &self,
        embedded: &Tensor,
        last_tokens: &Tensor,
        last_state_action: &Tensor,
    ) -> Result<MemberPredictions, ModelError> {
        self.net.forward_embedded(embedded, last_tokens, last_state_action)
    }

    /// [`Self::forward_embedded`] up to the sigma head's logits, for scoring.
    pub(crate) fn heads(
        &self,
        embedded: &Tensor,
        last_tokens: &Tensor,
        last_state_action: &Tensor,
    ) -> Result<crate::net::Heads, ModelError> {
        self.net.heads(embedded, last_tokens, last_state_action)
    }

    /// Every member's prediction for the step after each window: `tokens [B, H, N, C p p]`,
    /// `state_action [B, H, P + A]`, as [`WorldModel::forward`] takes them.
    pub fn forward(&self, tokens: &Tensor, state_action: &Tensor) -> Result<MemberPredictions, ModelError> {
        let c = self.config();
        let (hist, n, f, d) = (c.history, c.tokens_per_step(), c.token_features(), c.d_model);
        let sa_dim = c.state_dim + c.action_dim;
        let b = check_window(c, tokens, state_action)?;
        let embedded = self
            .embed_steps(&tokens.reshape((b * hist, n, f))?, &state_action.reshape((b * hist, sa_dim))?)?
            .reshape((self.members(), b, hist, n, d))?;
        let last_tokens = tokens.narrow(1, hist - 1, 1)?.squeeze(1)?;
        let last_state_action = state_action.narrow(1, hist - 1, 1)?.squeeze(1)?;
        self.forward_embedded(&embedded, &last_tokens, &last_state_action)
    }

    /// Loads a model directory (one model or an ensemble, with its nominal statistics if it has
    /// them) on the CPU, with every member's card.
    pub fn load(dir: &Path) -> Result<(Self, Vec<ModelCard>), ModelError> {
        Self::load_on(dir, &Device::Cpu)
    }

    /// [`Self::load`] onto `device`.
    pub fn load_on(dir: &Path, device: &Device) -> Result<(Self, Vec<ModelCard>), ModelError> {
        let mut models = Vec::new();
        let mut cards = Vec::new();
        for d in member_dirs(dir)? {
            let (m, c) = WorldModel::load_on(&d, device)?;
            if let Some(first) = cards.first().map(|c: &ModelCard| &c.encoder)
                && *first != c.encoder
            {
                return Err(ModelError::EncoderMismatch {
                    expected: Box::new(first.clone()),
                    found: Box::new(c.encoder),
                });
            }
            models.push(m);
            cards.push(c);
        }
        let mut e = Self::new(models)?;
        let stats = dir.join(nominal::NOMINAL_FILE);
        if stats.is_file() {
            e = e.with_nominal(NominalStats::load(&stats)?)?;
        }
        if std::env::var(BF16_VAR).is_ok_and(|v| v == "1") {
            e = e.with_bf16(true)?;
        }
        Ok((e, cards))
    }
}

/// The encoder a model directory was trained on (its first member's).
pub fn encoder_of(cards: &[ModelCard]) -> Option<&EncoderIdentity> {
    cards.first().map(|c| &c.encoder)
}
