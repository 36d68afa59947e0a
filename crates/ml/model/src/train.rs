//! Training: AdamW on the paper's loss, with the paper's curriculum and early stopping.
//!
//! Curriculum: epochs `0 .. double_every` predict one step; every `double_every` (16) epochs
//! the horizon doubles, up to `max_horizon` (32). A horizon-`k` sample rolls the model out
//! autoregressively: each predicted `mu` becomes the next window's latent, with the true
//! action of that step and, by default, the model's own predicted state
//! ([`FedBackState::Predicted`]: an open-loop rollout); gradients flow through the rollout. Each
//! loss term is averaged over the `k` steps.
//!
//! Validation is always at horizon 1 (the one-step prediction the scores are made of), so it
//! compares across curriculum stages; early stopping and the best epoch use its total loss.
//!
//! Determinism: weights start from the seed; epoch `e` draws its windows from a stream of the
//! seed and `e`; nothing else is random. On the CPU a run is bit-reproducible, and resuming
//! from a checkpoint (weights, AdamW moments and step, epoch history) continues it exactly.

use std::collections::BTreeMap;
use std::path::PathBuf;
use std::time::Instant;

use candle_core::{Device, Tensor, Var};
use wmwatch_rng::SplitMix64;

use crate::adamw::AdamW;
use crate::card::{self, EpochRecord, ModelCard, PIXEL_TERM_OMITTED, StopReason};

use crate::data::{self, Batch, TrainData, Window};
use crate::error::{ModelError, TrainError};
use crate::loss::{self, LossTensors, LossTerms, PixelDecoder, VarianceLoss};
use crate::model::WorldModel;
use crate::params::stream_seed;
pub use crate::train_config::{Curriculum, FedBackState, TrainConfig};

/// Progress, reported to the caller's callback (which may draw bars and plots).
#[derive(Debug, Clone, PartialEq)]
#[non_exhaustive]
pub enum TrainEvent {
    /// An epoch begins.
    EpochStarted {
        /// Epoch, from 0.
        epoch: u32,
        /// Its curriculum horizon.
        horizon: usize,
        /// Batches it will run.
        batches: usize,
        /// Windows it will use.
        samples: usize,
    },
    /// A training batch is done.
    Batch {
        /// Epoch.
        epoch: u32,
        /// Batch, from 0.
        batch: usize,
        /// Batches in the epoch.
        batches: usize,
        /// This batch's loss per term.
        loss: LossTerms,
        /// Global gradient norm before clipping.
        grad_norm: f64,
    },
    /// An epoch and its validation are done.
    EpochFinished {
        /// The epoch's record (train and validation loss per term).
        record: EpochRecord,
        /// Whether its validation loss is the best so far.
        improved: bool,
    },
    /// A checkpoint was written.
    CheckpointSaved {
        /// Its folder.
        dir: PathBuf,
        /// The epoch it holds.
        epoch: u32,
    },
    /// Training stopped.
    Stopped(StopReason),
}

/// What training produced.
#[derive(Debug)]
pub struct TrainOutcome {
    /// The model with the best validation epoch's weights.
    pub model: WorldModel,
    /// Its card.
    pub card: ModelCard,
}

/// A training run that can go epoch by epoch, save, and resume.
#[derive(Debug)]
pub struct Trainer<'a> {
    cfg: TrainConfig,
    data: &'a TrainData,
    device: Device,
    vars: Vec<Var>,
    model: WorldModel,
    opt: AdamW,
    best: Vec<Tensor>,
    card: ModelCard,
    decoder: Option<&'a dyn PixelDecoder>,
    val_windows: Vec<Window>,
}

/// Trains until `max_epochs` or early stopping; checkpoints after every epoch if
/// `cfg.checkpoint_dir` is set (and resumes from it if `cfg.resume`).
pub fn train(
    cfg: TrainConfig,
    data: &TrainData,
    progress: &mut dyn FnMut(&TrainEvent),
) -> Result<TrainOutcome, TrainError> {
    let mut t = Trainer::new(cfg, data, &Device::Cpu)?;
    t.run(progress)?;
    t.into_outcome()
}

impl<'a> Trainer<'a> {
    /// A run on `device`: fresh, or continuing `cfg.checkpoint_dir` when `cfg.resume` is set and
    /// a checkpoint is there. Refuses data whose shapes differ from the model config.
    pub fn new(mut cfg: TrainConfig, data: &'a TrainData, device: &Device) -> Result<Self, TrainError> {
        cfg.validate()?;
        if cfg.model.latent_mean.is_empty() || cfg.model.state_mean.is_empty() || cfg.model.action_mean.is_empty() {
            // Standardisation: the checkpoint's when resuming, else the training split's.
            let from_card = cfg
                .checkpoint_dir
                .as_deref()
                .filter(|d| cfg.resume && card::has_checkpoint(d))
                .map(ModelCard::read)
                .transpose()?;
            let m = &mut cfg.model;
            match from_card {
                Some(c) => {
                    (m.latent_mean, m.latent_std) = (c.config.latent_mean, c.config.latent_std);
                    (m.state_mean, m.state_std) = (c.config.state_mean, c.config.state_std);
                    (m.action_mean, m.action_std) = (c.config.action_mean, c.config.action_std);
                }
                None => {
                    if m.latent_mean.is_empty() {
                        (m.latent_mean, m.latent_std) = data::latent_statistics(&data.train, m.views * m.channels);
                    }
                    if m.state_mean.is_empty() {
                        (m.state_mean, m.state_std) = data::vector_statistics(&data.train, |e, t| e.state(t));
                    }
                    if m.action_mean.is_empty() {
                        (m.action_mean, m.action_std) = data::vector_statistics(&data.train, |e, t| e.action(t));
                    }
                }
            }
        }
        cfg.model.validate().map_err(ModelError::from)?;
        for e in data.train.iter().chain(&data.val) {
            cfg.model.check_data(&e.shape())?;
        }
        let resume_dir = cfg.checkpoint_dir.clone().filter(|d| card::has_checkpoint(d));
        match resume_dir {
            Some(dir) if cfg.resume => Self::resume(cfg, data, device, dir),
            Some(dir) => Err(TrainError::CheckpointExists { dir }),
            None => {
                let init = WorldModel::new(cfg.model.clone(), cfg.seed, device)?;
                let vars = init.tensors().iter().map(Var::from_tensor).collect::<candle_core::Result<Vec<_>>>()?;
                let best = init.tensors().iter().map(Tensor::copy).collect::<candle_core::Result<Vec<_>>>()?;
                let card = new_card(&cfg, data);
                Self::assemble(cfg, data, device, vars, AdamW::new(init.specs(), device)?, best, card)
            }
        }
    }

    fn resume(cfg: TrainConfig, data: &'a TrainData, device: &Device, dir: PathBuf) -> Result<Self, TrainError> {
        let mut card = ModelCard::read(&dir)?;
        if card.config != cfg.model {
            return Err(TrainError::ConfigChanged { dir });
        }
        card.check_encoder(&data.encoder)?;
        let last = WorldModel::load_weights(cfg.model.clone(), &dir.join(card::LAST_WEIGHTS_FILE), device)?;
        let best = WorldModel::load_weights(cfg.model.clone(), &dir.join(card::WEIGHTS_FILE), device)?;
        let opt = AdamW::load(last.specs(), &dir.join(card::OPTIMIZER_FILE), device)?;
        let vars = last.tensors().iter().map(Var::from_tensor).collect::<candle_core::Result<Vec<_>>>()?;
        card.train = cfg.clone();
        card.stopped = None;
        let best = best.tensors().to_vec();
        Self::assemble(cfg, data, device, vars, opt, best, card)
    }

    fn assemble(
        cfg: TrainConfig,
        data: &'a TrainData,
        device: &Device,
        vars: Vec<Var>,
        opt: AdamW,
        best: Vec<Tensor>,
        mut card: ModelCard,
    ) -> Result<Self, TrainError> {
        let mut model =
            WorldModel::from_tensors(cfg.model.clone(), vars.iter().map(|v| v.as_tensor().clone()).collect(), device)?;
        model.set_sigma_stop_gradient(cfg.variance_loss == VarianceLoss::Faithful);
        let mut val_windows = data::windows(&data.val, 1);
        if val_windows.is_empty() {
            return Err(TrainError::NoWindows { split: "val", needed: 2, horizon: 1 });
        }
        let available = val_windows.len();
        if let Some(cap) = cfg.val_samples.filter(|&c| c < available) {
            val_windows = (0..cap).map(|i| val_windows[i * available / cap]).collect();
        }
        card.scaled = scaled_notes(&cfg, data, available);
        Ok(Self { cfg, data, device: device.clone(), vars, model, opt, best, card, decoder: None, val_windows })
    }

    /// Adds the pixel perceptual term through a decoder (recorded in the card's `pixel_term`).
    pub fn with_pixel_decoder(mut self, decoder: &'a dyn PixelDecoder) -> Self {
        self.card.pixel_term = decoder.name();
        self.card.scaled.retain(|n| !n.starts_with("pixel"));
        self.decoder = Some(decoder);
        self
    }

    /// Epochs completed (the next epoch's index).
    pub fn epoch(&self) -> u32 {
        self.card.epochs.len() as u32
    }

    /// The card as it stands.
    pub fn card(&self) -> &ModelCard {
        &self.card
    }

    /// The model being trained (its weights change with every batch).
    pub fn model(&self) -> &WorldModel {
        &self.model
    }

    /// Why the run is over, if it is: `max_epochs` reached or patience exhausted.
    pub fn finished(&self) -> Option<StopReason> {
        if self.epoch() >= self.cfg.max_epochs {
            return Some(StopReason::MaxEpochs { epochs: self.epoch() });
        }
        let best = self.card.best_epoch?;
        (self.epoch() - 1 - best >= self.cfg.patience)
            .then_some(StopReason::EarlyStopped { best_epoch: best, patience: self.cfg.patience })
    }

    /// Runs epochs until [`Self::finished`], reporting [`TrainEvent::Stopped`] at the end.
    pub fn run(&mut self, progress: &mut dyn FnMut(&TrainEvent)) -> Result<StopReason, TrainError> {
        loop {
            if let Some(reason) = self.finished() {
                self.card.stopped = Some(reason.clone());
                if let Some(dir) = self.cfg.checkpoint_dir.clone() {
                    self.card.write(&dir)?;
                }
                progress(&TrainEvent::Stopped(reason.clone()));
                return Ok(reason);
            }
            self.run_epoch(progress)?;
        }
    }

    /// Trains one epoch, validates, and checkpoints if a folder is set.
    pub fn run_epoch(&mut self, progress: &mut dyn FnMut(&TrainEvent)) -> Result<EpochRecord, TrainError> {
        let started = Instant::now();
        let epoch = self.epoch();
        let horizon = self.cfg.curriculum.horizon(epoch);
        let mut ws = data::windows(&self.data.train, horizon);
        let available = ws.len();
        if available == 0 {
            return Err(TrainError::NoWindows { split: "train", needed: horizon + 1, horizon });
        }
        let mut rng = SplitMix64::new(stream_seed(self.cfg.seed, &format!("epoch {epoch}")));
        for i in (1..ws.len()).rev() {
            ws.swap(i, rng.below(i + 1));
        }
        ws.truncate(self.cfg.samples_per_epoch.unwrap_or(usize::MAX));
        let batches = ws.len().div_ceil(self.cfg.batch_size);
        progress(&TrainEvent::EpochStarted { epoch, horizon, batches, samples: ws.len() });
        let adamw = self.cfg.adamw();
        let mut train = LossTerms::default();
        for (batch, chunk) in ws.chunks(self.cfg.batch_size).enumerate() {
            let b = data::assemble(&self.model, &self.data.train, chunk, horizon, &self.device)?;
            let loss = rollout(&self.model, &b, horizon, &self.cfg, self.decoder)?;
            let terms = LossTerms::from_tensors(&loss)?;
            if !terms.total.is_finite() {
                return Err(TrainError::NonFinite { epoch, batch });
            }
            let grads = loss.total.backward()?;
            let grad_norm = self.opt.step(&adamw, self.model.specs(), &self.vars, &grads, self.cfg.grad_clip)?;
            train.add_scaled(&terms, chunk.len() as f64 / ws.len() as f64);
            progress(&TrainEvent::Batch { epoch, batch, batches, loss: terms, grad_norm });
        }
        let val = self.validate()?;
        let improved = self.card.best_val_loss.is_none_or(|b| val.total < b);
        if improved {
            self.best = self.model.tensors().iter().map(Tensor::copy).collect::<candle_core::Result<Vec<_>>>()?;
            self.card.best_epoch = Some(epoch);
            self.card.best_val_loss = Some(val.total);
        }
        let seconds = started.elapsed().as_secs_f64();
        let record = EpochRecord { epoch, horizon, samples: ws.len(), windows: available, train, val, seconds };
        self.card.epochs.push(record.clone());
        self.card.training_seconds += seconds;
        progress(&TrainEvent::EpochFinished { record: record.clone(), improved });
        if let Some(dir) = self.cfg.checkpoint_dir.clone() {
            self.save(&dir)?;
            progress(&TrainEvent::CheckpointSaved { dir, epoch });
        }
        Ok(record)
    }

    /// The validation loss per term at horizon 1 (weights unchanged).
    pub fn validate(&self) -> Result<LossTerms, TrainError> {
        let model = self.model.detached()?;
        let mut val = LossTerms::default();
        let n = self.val_windows.len() as f64;
        for chunk in self.val_windows.chunks(self.cfg.batch_size) {
            let b = data::assemble(&model, &self.data.val, chunk, 1, &self.device)?;
            let loss = rollout(&model, &b, 1, &self.cfg, self.decoder)?;
            val.add_scaled(&LossTerms::from_tensors(&loss)?, chunk.len() as f64 / n);
        }
        Ok(val)
    }

    /// Writes the checkpoint: best and last weights, optimizer state, then the card.
    pub fn save(&self, dir: &std::path::Path) -> Result<(), ModelError> {
        std::fs::create_dir_all(dir).map_err(|source| ModelError::Io { file: dir.to_path_buf(), source })?;
        let best = WorldModel::from_tensors(self.cfg.model.clone(), self.best.clone(), &self.device)?;
        best.save_weights(&dir.join(card::WEIGHTS_FILE))?;
        self.model.save_weights(&dir.join(card::LAST_WEIGHTS_FILE))?;
        self.opt.save(self.model.specs(), &dir.join(card::OPTIMIZER_FILE))?;
        self.card.write(dir)
    }

    /// The best epoch's model and the card.
    pub fn into_outcome(self) -> Result<TrainOutcome, TrainError> {
        let model = WorldModel::from_tensors(self.cfg.model.clone(), self.best, &self.device)?;
        Ok(TrainOutcome { model, card: self.card })
    }
}

/// The loss of a batch rolled out `k` steps from its windows (mean over the steps).
fn rollout(
    model: &WorldModel,
    b: &Batch,
    k: usize,
    cfg: &TrainConfig,
    decoder: Option<&dyn PixelDecoder>,
) -> Result<LossTensors, ModelError> {
    let hist = model.config().history;
    let (mut tokens, mut sa) = (b.tokens.clone(), b.state_action.clone());
    let mut steps = Vec::with_capacity(k);
    for j in 0..k {
        let pred = model.forward(&tokens, &sa)?;
        let target = b.target_tokens.narrow(1, j, 1)?.squeeze(1)?;
        let target_state = b.target_states.narrow(1, j, 1)?.squeeze(1)?;
        let pixel = match decoder {
            Some(d) => Some(d.perceptual_loss(&model.tokens_to_maps(&pred.mu)?, &model.tokens_to_maps(&target)?)?),
            None => None,
        };
        steps.push(loss::step_loss(&pred, &target, &target_state, pixel, cfg.variance_loss)?);
        if j + 1 < k {
            let state = match cfg.fed_back_state {
                FedBackState::Predicted => pred.state.clone(),
                FedBackState::True => target_state,
            };
            let action = b.next_actions.narrow(1, j, 1)?.squeeze(1)?;
            let next_sa = Tensor::cat(&[state, action], 1)?.unsqueeze(1)?;
            let next_tok = pred.mu.unsqueeze(1)?;
            (tokens, sa) = if hist == 1 {
                (next_tok, next_sa)
            } else {
                (
                    Tensor::cat(&[tokens.narrow(1, 1, hist - 1)?, next_tok], 1)?,
                    Tensor::cat(&[sa.narrow(1, 1, hist - 1)?, next_sa], 1)?,
                )
            };
        }
    }
    Ok(loss::mean_loss(&steps)?)
}

fn new_card(cfg: &TrainConfig, data: &TrainData) -> ModelCard {
    ModelCard {
        format_version: 1,
        config: cfg.model.clone(),
        train: cfg.clone(),
        dataset: data.dataset.clone(),
        encoder: data.encoder.clone(),
        param_count: cfg.model.param_count(),
        fixed_param_count: cfg.model.fixed_param_count(),
        param_breakdown: cfg
            .model
            .param_breakdown()
            .into_iter()
            .map(|(k, v)| (k.to_string(), v))
            .collect::<BTreeMap<_, _>>(),
        loss: format!(
            "L = 1/10 L_recon + 2 L_z + 1/20 L_KL + L_NLL; L_recon = 1/2 state MSE + pixel term; \
             every term a mean over elements and batch, and over the rollout steps; L_z on mu; \
             L_NLL of the observed next latent (not the literal expectation under the model's own \
             distribution, which is its entropy), trained as {:?}",
            cfg.variance_loss
        ),
        pixel_term: PIXEL_TERM_OMITTED.into(),
        scaled: Vec::new(),
        epochs: Vec::new(),
        best_epoch: None,
        best_val_loss: None,
        training_seconds: 0.0,
        stopped: None,
    }
}

/// The departures from the paper's training, in words, for the card.
fn scaled_notes(cfg: &TrainConfig, data: &TrainData, val_available: usize) -> Vec<String> {
    let mut notes = vec!["pixel perceptual term L_V omitted (no decoder): L_recon is the state term only".to_string()];
    let train_available = data::windows(&data.train, 1).len();
    if let Some(cap) = cfg.samples_per_epoch.filter(|&c| c < train_available) {
        notes.push(format!("train windows capped at {cap} of {train_available} per epoch (random each epoch)"));
    }
    if let Some(cap) = cfg.val_samples.filter(|&c| c < val_available) {
        notes.push(format!("validation windows capped at {cap} of {val_available} (fixed subset)"));
    }
    let c = Curriculum::default();
    if cfg.curriculum != c {
        notes.push(format!(
            "curriculum {}..{} doubling every {} epochs (paper: {}..{} every {})",
            cfg.curriculum.start_horizon,
            cfg.curriculum.max_horizon,
            cfg.curriculum.double_every,
            c.start_horizon,
            c.max_horizon,
            c.double_every
        ));
    }
    let full_curriculum = c.double_every * (c.max_horizon.ilog2() + 1);
    if cfg.max_epochs < full_curriculum {
        notes.push(format!("max_epochs {} stops before the horizon reaches 32 (epoch 80)", cfg.max_epochs));
    }
    notes
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::WorldModelConfig;

    fn tiny_data() -> (WorldModelConfig, TrainData) {
        let model = WorldModelConfig {
            channels: 2,
            latent_height: 8,
            latent_width: 8,
            history: 3,
            d_model: 16,
            heads: 2,
            mlp_ratio: 2,
            ..Default::default()
        };
        let shape = crate::DataShape::of_config(&model);
        let ep = |seed| Box::new(crate::synthetic::blob_episode(shape, 12, seed)) as Box<dyn crate::EpisodeSource>;
        let encoder = wmwatch_latents::EncoderIdentity {
            name: "synthetic".into(),
            hash: "0".into(),
            input: [32, 32],
            latent: [2, 8, 8],
        };
        (model, TrainData { train: vec![ep(1), ep(2)], val: vec![ep(3)], dataset: "synthetic".into(), encoder })
    }

    #[test]
    fn every_variable_receives_a_gradient() {
        // The candle trap: ops without a backward pass leave layers silently frozen.
        let (model, data) = tiny_data();
        let variants = [
            (FedBackState::Predicted, VarianceLoss::Coupled),
            (FedBackState::True, VarianceLoss::Coupled),
            (FedBackState::Predicted, VarianceLoss::BetaNll { beta: 0.5 }),
            (FedBackState::Predicted, VarianceLoss::Faithful),
        ];
        for (fed_back_state, variance_loss) in variants {
            let cfg = TrainConfig { model: model.clone(), fed_back_state, variance_loss, ..Default::default() };
            gradients_reach_every_trainable_variable(&cfg, &data);
        }
        // A step-local first block (pos_time after it).
        let local = WorldModelConfig { step_local_blocks: 1, ..model.clone() };
        gradients_reach_every_trainable_variable(&TrainConfig { model: local, ..Default::default() }, &data);
        // With a randomized prior: the prior's weights get no update, everything else trains.
        let with_prior = WorldModelConfig { prior_scale: 1.0, prior_hidden: 8, ..model };
        let cfg = TrainConfig { model: with_prior, ..Default::default() };
        gradients_reach_every_trainable_variable(&cfg, &data);
        let mut t = Trainer::new(TrainConfig { max_epochs: 1, samples_per_epoch: Some(8), ..cfg }, &data, &Device::Cpu)
            .unwrap();
        let before: Vec<Vec<f32>> =
            t.model.tensors().iter().map(|x| x.flatten_all().unwrap().to_vec1().unwrap()).collect();
        t.run_epoch(&mut |_| {}).unwrap();
        for ((s, x), b) in t.model.specs().iter().zip(t.model.tensors()).zip(before) {
            let after: Vec<f32> = x.flatten_all().unwrap().to_vec1().unwrap();
            assert_eq!(after == b, !s.trainable, "{}: changed = {}", s.name, after != b);
        }
        // Token features 2 x 4 x 4 = 32, hidden 8: 32 x 8 + 8 + 8 x 32 + 32.
        assert_eq!(t.card().fixed_param_count, 552);
    }

    /// A rollout of 2 steps gives every trainable weight a non-zero, finite gradient.
    fn gradients_reach_every_trainable_variable(cfg: &TrainConfig, data: &TrainData) {
        let t = Trainer::new(cfg.clone(), data, &Device::Cpu).unwrap();
        let ws = data::windows(&data.train, 2);
        let b = data::assemble(&t.model, &data.train, &ws[..6], 2, &Device::Cpu).unwrap();
        let loss = rollout(&t.model, &b, 2, cfg, None).unwrap();
        let grads = loss.total.backward().unwrap();
        for (s, v) in t.model.specs().iter().zip(&t.vars).filter(|(s, _)| s.trainable) {
            let g = grads.get(v.as_tensor()).unwrap_or_else(|| panic!("no gradient for {}", s.name));
            let mass = g.abs().unwrap().sum_all().unwrap().to_scalar::<f32>().unwrap();
            assert!(mass > 0.0 && mass.is_finite(), "{}: gradient mass {mass}", s.name);
        }
    }

    /// A stand-in decoder: the "perceptual" loss is the map-space MSE.
    #[derive(Debug)]
    struct MapMse;

    impl PixelDecoder for MapMse {
        fn name(&self) -> String {
            "map-mse stand-in".into()
        }
        fn perceptual_loss(&self, predicted: &Tensor, target: &Tensor) -> candle_core::Result<Tensor> {
            assert_eq!(predicted.dims(), &[predicted.dim(0)?, 1, 2, 8, 8]);
            (predicted - target)?.sqr()?.mean_all()
        }
    }

    #[test]
    fn a_pixel_decoder_adds_its_term_and_names_itself_in_the_card() {
        let (model, data) = tiny_data();
        let cfg = TrainConfig { model, max_epochs: 1, ..Default::default() };
        let mut t = Trainer::new(cfg, &data, &Device::Cpu).unwrap().with_pixel_decoder(&MapMse);
        let r = t.run_epoch(&mut |_| {}).unwrap();
        assert!(r.train.pixel > 0.0);
        // With the decoder's term equal to L_z here: L_recon = 1/2 L_proprio + L_pixel.
        assert!((r.val.pixel - r.val.latent).abs() < 1e-6 * r.val.latent.max(1e-3), "{:?}", r.val);
        assert!((r.val.recon - (0.5 * r.val.proprio + r.val.pixel)).abs() < 1e-6);
        assert_eq!(t.card().pixel_term, "map-mse stand-in");
        assert!(!t.card().scaled.iter().any(|n| n.starts_with("pixel")));
    }

    #[test]
    fn curriculum_doubles_every_16_epochs_up_to_32() {
        let c = Curriculum::default();
        let h: Vec<usize> = [0, 15, 16, 31, 32, 48, 64, 80, 200].iter().map(|&e| c.horizon(e)).collect();
        assert_eq!(h, vec![1, 1, 2, 2, 4, 8, 16, 32, 32]);
        let short = Curriculum { start_horizon: 1, double_every: 1, max_horizon: 3 };
        assert_eq!((0..4).map(|e| short.horizon(e)).collect::<Vec<_>>(), vec![1, 2, 3, 3]);
    }

    #[test]
    fn train_config_defaults_and_strictness() {
        let c: TrainConfig = serde_json::from_str(r#"{"seed": 7, "curriculum": {"max_horizon": 8}}"#).unwrap();
        assert_eq!((c.seed, c.batch_size, c.curriculum.max_horizon, c.curriculum.double_every), (7, 64, 8, 16));
        assert!(serde_json::from_str::<TrainConfig>(r#"{"epochs": 3}"#).is_err());
    }
}
