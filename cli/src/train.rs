//! `wmwatch train`: the world model on a data set's nominal episodes.

use std::path::PathBuf;

use wmwatch_model::{
    Curriculum, Ensemble, MemberEvent, Preset, PresetValues, TrainConfig, TrainEvent, VarianceLoss, WorldModelConfig,
};
use wmwatch_pipeline::NominalData;

use crate::say;

/// Flags of `wmwatch train`.
#[derive(Debug, clap::Args)]
pub struct TrainArgs {
    #[command(flatten)]
    pub data: NominalArgs,
    /// Model folder: checkpoints, model card, loss curve.
    #[arg(long)]
    pub out: PathBuf,
    /// Continue from the checkpoint in --out.
    #[arg(long)]
    pub resume: bool,
    /// Seed of the weights and of the window order.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// What the other defaults are: `detector` (an ensemble of small members with randomized
    /// priors, trained at horizon 1: docs/pusht/ablation.md) or `paper` (one world model, the
    /// paper's width and curriculum). Any flag below overrides its preset value.
    #[arg(long, value_enum, default_value_t = PresetArg::Detector)]
    pub preset: PresetArg,
    /// Most epochs (detector: 16, paper: 200).
    #[arg(long)]
    pub epochs: Option<u32>,
    /// Training windows per epoch, drawn at random (detector: 4096, paper: all).
    #[arg(long)]
    pub samples_per_epoch: Option<usize>,
    /// Validation windows (an evenly spaced subset; detector: 512, paper: all).
    #[arg(long)]
    pub val_samples: Option<usize>,
    /// Windows per batch.
    #[arg(long, default_value_t = 64)]
    pub batch: usize,
    /// AdamW learning rate (detector: 2e-3, paper: 3e-4).
    #[arg(long)]
    pub lr: Option<f64>,
    /// Early stopping: epochs without a lower validation loss.
    #[arg(long, default_value_t = 10)]
    pub patience: u32,
    /// Curriculum: epochs between doublings of the rollout horizon (paper: 16).
    #[arg(long, default_value_t = 16)]
    pub double_every: u32,
    /// Curriculum: largest horizon (detector: 1, paper: 32).
    #[arg(long)]
    pub max_horizon: Option<usize>,
    /// History window H.
    #[arg(long, default_value_t = 4)]
    pub history: usize,
    /// Patch size of the latent tokens.
    #[arg(long, default_value_t = 4)]
    pub patch: usize,
    /// Transformer width (detector: 64, paper: 128).
    #[arg(long)]
    pub d_model: Option<usize>,
    /// Blocks of the world model (default: the model config's, 2, for detector and paper).
    #[arg(long)]
    pub blocks: Option<usize>,
    /// How many of the first blocks attend within each step only, with the time embedding
    /// added after them: a scorer then runs them once per step and keeps their output, and
    /// each scoring step computes only the blocks across time (0: every block across time, the
    /// shipped model's form).
    #[arg(long, default_value_t = 0)]
    pub step_local_blocks: usize,
    /// Lower bound of the predicted log-sigma (default: the model config's, -0.5).
    #[arg(long, allow_hyphen_values = true)]
    pub log_sigma_min: Option<f32>,
    /// Ensemble members, each trained from its own seed (seed, seed + 1, ...) into
    /// OUT/member-<k>; 1 trains one model into OUT itself (detector: 5, paper: 1).
    #[arg(long)]
    pub members: Option<usize>,
    /// How the NLL term trains mean and variance: `coupled` (the paper's), `beta-nll` (with
    /// --beta) or `faithful` (mu by the MSE only, sigma head on stop-gradient features).
    #[arg(long, value_enum, default_value_t = VarianceArg::Coupled)]
    pub variance_loss: VarianceArg,
    /// beta of --variance-loss beta-nll.
    #[arg(long, default_value_t = 0.5)]
    pub beta: f64,
    /// Scale of a randomized prior function added to each member's mean (0: none; detector: 1,
    /// paper: 0).
    #[arg(long)]
    pub prior_scale: Option<f32>,
    /// Hidden width of the randomized prior.
    #[arg(long, default_value_t = 64)]
    pub prior_hidden: usize,
    /// Training windows the nominal statistics (feature distance, sigma deviation) are fitted
    /// on after training; 0 fits none.
    #[arg(long, default_value_t = 8192)]
    pub nominal_windows: usize,
}

/// `--preset`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum PresetArg {
    /// The default detector: 5 members of width 64, randomized prior 1, horizon 1, lr 2e-3,
    /// 16 epochs of 4096 windows, 512 validation windows.
    Detector,
    /// The paper's setting: one model of width 128, no prior, lr 3e-4, curriculum to horizon
    /// 32, up to 200 epochs of every window.
    Paper,
}

/// The preset's values, with every flag given overriding its own.
fn resolve(a: &TrainArgs) -> PresetValues {
    let p = match a.preset {
        PresetArg::Detector => Preset::Detector,
        PresetArg::Paper => Preset::Paper,
    }
    .values();
    PresetValues {
        epochs: a.epochs.unwrap_or(p.epochs),
        samples_per_epoch: a.samples_per_epoch.or(p.samples_per_epoch),
        val_samples: a.val_samples.or(p.val_samples),
        lr: a.lr.unwrap_or(p.lr),
        max_horizon: a.max_horizon.unwrap_or(p.max_horizon),
        d_model: a.d_model.unwrap_or(p.d_model),
        members: a.members.unwrap_or(p.members),
        prior_scale: a.prior_scale.unwrap_or(p.prior_scale),
    }
}

/// `--variance-loss`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum VarianceArg {
    /// The paper's NLL, gradients to mean and variance.
    Coupled,
    /// beta-NLL (Seitzer et al. 2022).
    BetaNll,
    /// The faithful split (Stirn et al. 2023).
    Faithful,
}

/// The data flags of `wmwatch train` and `wmwatch baseline train`.
#[derive(Debug, Clone, clap::Args)]
pub struct NominalArgs {
    /// Data set folder (its train and val splits are used; both must be nominal only).
    pub dataset: PathBuf,
    /// Latent cache of the data set (`wmwatch encode`).
    #[arg(long)]
    pub cache: PathBuf,
}

impl NominalArgs {
    /// The nominal train and val episodes these flags name.
    pub fn open(&self) -> anyhow::Result<NominalData> {
        Ok(NominalData::open(&self.dataset, &self.cache)?)
    }
}

/// Runs `wmwatch train`.
pub fn train(a: TrainArgs) -> anyhow::Result<()> {
    let r = resolve(&a);
    let NominalData { cache, train_ids, val_ids, data } = a.data.open()?;
    let first = cache.episode(&train_ids[0])?;
    let h = first.header();
    let [c, lh, lw] = h.encoder.latent;
    let model = WorldModelConfig {
        views: h.views as usize,
        channels: c as usize,
        latent_height: lh as usize,
        latent_width: lw as usize,
        state_dim: h.state_dim as usize,
        action_dim: h.action_dim as usize,
        history: a.history,
        patch: a.patch,
        d_model: r.d_model,
        blocks: a.blocks.unwrap_or(WorldModelConfig::default().blocks),
        step_local_blocks: a.step_local_blocks,
        log_sigma_min: a.log_sigma_min.unwrap_or(WorldModelConfig::default().log_sigma_min),
        prior_scale: r.prior_scale,
        prior_hidden: a.prior_hidden,
        ..WorldModelConfig::default()
    };
    model.validate()?;
    let cfg = TrainConfig {
        model: model.clone(),
        seed: a.seed,
        batch_size: a.batch,
        lr: r.lr,
        max_epochs: r.epochs,
        samples_per_epoch: r.samples_per_epoch,
        val_samples: r.val_samples,
        patience: a.patience,
        curriculum: Curriculum { start_horizon: 1, double_every: a.double_every, max_horizon: r.max_horizon },
        checkpoint_dir: Some(a.out.clone()),
        resume: a.resume,
        variance_loss: match a.variance_loss {
            VarianceArg::Coupled => VarianceLoss::Coupled,
            VarianceArg::BetaNll => VarianceLoss::BetaNll { beta: a.beta },
            VarianceArg::Faithful => VarianceLoss::Faithful,
        },
        ..TrainConfig::default()
    };
    anyhow::ensure!(r.members >= 1, "--members must be at least 1");
    println!(
        "world model: {} trainable parameters ({} views, latent {c}x{lh}x{lw}, P {}, A {}, history {}, patch {}, d {}, {} blocks ({} step-local)); \
         {} train / {} val episodes",
        model.param_count(),
        model.views,
        model.state_dim,
        model.action_dim,
        model.history,
        model.patch,
        model.d_model,
        model.blocks,
        model.step_local_blocks,
        train_ids.len(),
        val_ids.len()
    );
    println!(
        "preset {:?}: {} member(s), {} epochs of {} windows, lr {}, horizon up to {}, prior scale {}",
        a.preset,
        r.members,
        r.epochs,
        r.samples_per_epoch.map_or("all".to_string(), |n| n.to_string()),
        r.lr,
        r.max_horizon,
        r.prior_scale
    );
    let start = std::time::Instant::now();
    let bar = indicatif::ProgressBar::new(0).with_style(
        indicatif::ProgressStyle::with_template("epoch {prefix} [{bar:30}] {pos}/{len} {msg}")
            .expect("valid")
            .progress_chars("=> "),
    );
    let ensemble = r.members > 1;
    let label = |k: usize| if ensemble { format!("member {k}: ") } else { String::new() };
    let member_dir = |k: usize| if ensemble { a.out.join(wmwatch_model::member_dir_name(k)) } else { a.out.clone() };
    let cards = wmwatch_model::train_ensemble(&cfg, r.members, &a.out, &data, &mut |e| match e {
        MemberEvent::Kept { member, seed } => {
            say(&bar, format!("member {member} (seed {seed}): already trained, kept"))
        }
        MemberEvent::Started { member, seed } if ensemble => {
            say(&bar, format!("member {member} of {} (seed {seed}) -> {}", r.members, member_dir(member).display()))
        }
        MemberEvent::Train { member, event } => show_train_event(&bar, &label(member), event),
        MemberEvent::Finished { member, outcome } => {
            let card = &outcome.card;
            let out = member_dir(member);
            if let Err(e) = fs_err::write(out.join("loss-curve.png"), wmwatch_pipeline::figures::loss_curve(card)) {
                say(&bar, format!("{}could not write the loss curve: {e}", label(member)));
            }
            say(
                &bar,
                format!(
                    "{}best epoch {:?}, val loss {:?}, {} epochs in {:.0} s -> {} (model.safetensors, model.json, loss-curve.png)",
                    label(member),
                    card.best_epoch,
                    card.best_val_loss,
                    card.epochs.len(),
                    card.training_seconds,
                    out.display()
                ),
            );
            say(&bar, format!("{}pixel term: {}; scaled: {}", label(member), card.pixel_term, card.scaled.join("; ")));
        }
        _ => {}
    })?;
    bar.finish_and_clear();
    if ensemble {
        fs_err::write(a.out.join("loss-curve.png"), wmwatch_pipeline::figures::ensemble_loss_curve(&cards))?;
        let secs: f64 = cards.iter().map(|c| c.training_seconds).sum();
        println!("ensemble of {} members ({secs:.0} s of training in all) -> {}", cards.len(), a.out.display());
    }
    if a.nominal_windows > 0 {
        let (model, _) = Ensemble::load(&a.out)?;
        let bar = indicatif::ProgressBar::new(0).with_style(
            indicatif::ProgressStyle::with_template("nominal statistics [{bar:30}] {pos}/{len} windows")
                .expect("valid")
                .progress_chars("=> "),
        );
        let t = std::time::Instant::now();
        let stats = wmwatch_model::nominal_fit::fit_and_save(
            &a.out,
            &model,
            &data.train,
            a.nominal_windows,
            &mut |done, of| {
                bar.set_length(of as u64);
                bar.set_position(done.min(of) as u64);
            },
        )?;
        bar.finish_and_clear();
        println!(
            "nominal statistics on {} training windows in {:.1} s -> {}",
            stats.windows,
            t.elapsed().as_secs_f64(),
            a.out.join(wmwatch_model::nominal::NOMINAL_FILE).display()
        );
    }
    println!("done in {:.0} s", start.elapsed().as_secs_f64());
    Ok(())
}

/// One training event on the progress bar.
fn show_train_event(bar: &indicatif::ProgressBar, label: &str, e: &TrainEvent) {
    match e {
        TrainEvent::EpochStarted { epoch, horizon, batches, .. } => {
            bar.reset();
            bar.set_length(*batches as u64);
            bar.set_prefix(format!("{label}{epoch} (horizon {horizon})"));
        }
        TrainEvent::Batch { loss, .. } => {
            bar.inc(1);
            bar.set_message(format!(
                "loss {:.4} = 0.1 recon {:.4} + 2 z {:.5} + 0.05 kl {:.4} + nll {:.4}",
                loss.total, loss.recon, loss.latent, loss.kl, loss.nll
            ));
        }
        TrainEvent::EpochFinished { record, improved } => {
            say(
                bar,
                format!(
                    "{label}epoch {:>3} horizon {:>2}: train {:.5} val {:.5} (z {:.6} nll {:.4}){} {:.1} s",
                    record.epoch,
                    record.horizon,
                    record.train.total,
                    record.val.total,
                    record.val.latent,
                    record.val.nll,
                    if *improved { " best" } else { "" },
                    record.seconds
                ),
            );
        }
        TrainEvent::Stopped(reason) => say(bar, format!("{label}stopped: {reason:?}")),
        _ => {}
    }
}
