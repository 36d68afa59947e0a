//! `wmwatch baseline`: the paper's baselines (Table I) as non-conformity scores, trained offline
//! on the same nominal train/val episodes as the world model (from the latent cache, or from the
//! data set's frames for the autoencoder methods), and scored by `wmwatch score`, `calibrate`
//! and `eval` (`--baseline DIR`, or `eval --methods all`) and by the scorer service next to the
//! world model's scores.

use std::path::{Path, PathBuf};

use anyhow::Context;
use wmwatch_baselines::{Baseline, Method, MethodConfig, NonConformity};
use wmwatch_pipeline::NominalData;

use crate::train::NominalArgs;

/// `wmwatch baseline ...`.
#[derive(Debug, clap::Subcommand)]
pub enum BaselineCmd {
    /// Fit a baseline on a data set's nominal train/val splits (from its latent cache, or from its
    /// frames for ae-recon and ae-zsim) and write its method directory (card.json, and
    /// weights.safetensors where the method fits arrays).
    Train(TrainArgs),
}

/// Flags of `wmwatch baseline train`.
#[derive(Debug, clap::Args)]
pub struct TrainArgs {
    #[command(flatten)]
    pub data: NominalArgs,
    /// The method: `sparc` (spectral arc length of the speed of the state's first two
    /// components; nothing fitted), `pca-kmeans` (distance to the nearest K-means centroid in PCA
    /// space of the latents), `logpzo` (flow matching on the pooled latents and state),
    /// `ae-recon` (a convolutional autoencoder's reconstruction error on the frames) or `ae-zsim`
    /// (distance of its embedding to the nearest nominal one).
    #[arg(long)]
    pub method: Method,
    /// One of the method's settings, as `KEY=VALUE` (repeatable; VALUE in JSON, a bare word is a
    /// string), over its defaults: e.g. `--set epochs=4 --set hidden=256`. The card lists every
    /// setting with its value.
    #[arg(long = "set", value_name = "KEY=VALUE")]
    pub set: Vec<String>,
    /// For `ae-zsim`: the `ae-recon` method directory whose autoencoder to embed the safe set
    /// with, instead of training another (the paper's two AE rows share one network).
    #[arg(long, value_name = "DIR")]
    pub autoencoder: Option<PathBuf>,
    /// Method directory to write (must not hold a method yet).
    #[arg(long)]
    pub out: PathBuf,
}

/// Runs `wmwatch baseline ...`.
pub fn run(cmd: BaselineCmd) -> anyhow::Result<()> {
    match cmd {
        BaselineCmd::Train(a) => {
            anyhow::ensure!(
                a.autoencoder.is_none() || a.set.is_empty(),
                "--set with --autoencoder: ae-zsim takes the ae-recon directory's settings as they are"
            );
            let config = config_with(a.method, &a.set)?;
            anyhow::ensure!(
                a.autoencoder.is_none() || a.method == Method::AeZsim,
                "--autoencoder is for ae-zsim only, not {}",
                a.method
            );
            let nominal = a.data.open()?;
            train(&config, &a.data.dataset, &nominal, a.autoencoder.as_deref(), &a.out).map(|_| ())
        }
    }
}

/// The method's default settings with `KEY=VALUE` overrides; an unknown key or a value of the
/// wrong type is an error that names it.
pub fn config_with(method: Method, sets: &[String]) -> anyhow::Result<MethodConfig> {
    let mut config = MethodConfig::default_for(method);
    for kv in sets {
        let (key, value) =
            kv.split_once('=').with_context(|| format!("--set {kv:?}: expected KEY=VALUE, e.g. epochs=4"))?;
        // Each override on its own, so that the error names the one that is wrong.
        config = config.with_setting(key, value).with_context(|| format!("--set {key}"))?;
    }
    Ok(config)
}

/// Trains `config` on the nominal data into the method directory `out`
/// (`wmwatch_pipeline::baselines::train_baseline`), saying what it trains on and what came out.
pub fn train(
    config: &MethodConfig,
    dataset: &Path,
    nominal: &NominalData,
    autoencoder: Option<&Path>,
    out: &Path,
) -> anyhow::Result<Baseline> {
    let bars = crate::Bars::default();
    let baseline = wmwatch_pipeline::baselines::train_baseline(config, dataset, nominal, autoencoder, out, &bars)?;
    trained(config.method(), nominal, &baseline);
    Ok(baseline)
}

/// What a trained method came out as: its data, parameters, steps and time.
pub fn trained(method: Method, nominal: &NominalData, baseline: &Baseline) {
    let card = baseline.card();
    println!(
        "{method}: {} train / {} val episodes, {} trainable parameters, {} train / {} val steps, {:.1} s",
        nominal.train_ids.len(),
        nominal.val_ids.len(),
        card.param_count,
        card.train_steps,
        card.val_steps,
        card.training_seconds,
    );
}
