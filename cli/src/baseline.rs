//! `wmwatch baseline`: the paper's baselines (Table I) as non-conformity scores, trained offline
//! on the same nominal train/val episodes as the world model (from the latent cache, or from the
//! data set's frames for the autoencoder methods), and scored by `wmwatch score`, `calibrate`
//! and `eval` (`--baseline DIR`, or `eval --methods all`) and by the scorer service next to the
//! world model's scores.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::Context;
use wmwatch_baselines::{
    AeZsim, Baseline, CARD_FILE, EpochLoss, FrameData, FrameSet, Method, MethodConfig, NonConformity, StepInput,
};
use wmwatch_dataset::latent_cache::LatentCache;
use wmwatch_dataset::{Dataset, EpisodeReader};
use wmwatch_eval::ScoreFile;

use crate::train::{NominalArgs, NominalData};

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
            let nominal = a.data.open()?;
            train_into(&config, &a.data.dataset, &nominal, a.autoencoder.as_deref(), &a.out).map(|_| ())
        }
    }
}

/// The method's default settings with `KEY=VALUE` overrides; an unknown key or a value of the
/// wrong type is an error that names it.
pub fn config_with(method: Method, sets: &[String]) -> anyhow::Result<MethodConfig> {
    let mut json = serde_json::to_value(MethodConfig::default_for(method))?;
    for kv in sets {
        let (key, value) =
            kv.split_once('=').with_context(|| format!("--set {kv:?}: expected KEY=VALUE, e.g. epochs=4"))?;
        let settings = json
            .get_mut("settings")
            .and_then(serde_json::Value::as_object_mut)
            .context("a method config serialises with its settings")?;
        anyhow::ensure!(
            settings.contains_key(key),
            "--set {key}: {method} has no such setting (it has {})",
            settings.keys().cloned().collect::<Vec<_>>().join(", ")
        );
        let value = serde_json::from_str(value).unwrap_or_else(|_| serde_json::Value::String(value.into()));
        settings.insert(key.to_string(), value);
        // Each override on its own, so that the error names the one that is wrong.
        serde_json::from_value::<MethodConfig>(json.clone()).map_err(|e| anyhow::anyhow!("--set {kv}: {e}"))?;
    }
    Ok(serde_json::from_value(json)?)
}

/// A progress bar of `len` items: `<what> <elapsed> [bar] <pos>/<len> <unit> <msg>`.
fn bar(len: u64, what: &str, unit: &str) -> indicatif::ProgressBar {
    let template = format!("{what} {{elapsed_precise}} [{{bar:40}}] {unit} {{pos}}/{{len}} {{msg}}");
    indicatif::ProgressBar::new(len)
        .with_style(indicatif::ProgressStyle::with_template(&template).expect("valid").progress_chars("=> "))
}

fn epochs_of(config: &MethodConfig) -> u32 {
    match config {
        MethodConfig::Logpzo(c) => c.epochs,
        MethodConfig::AeRecon(c) | MethodConfig::AeZsim(c) => c.epochs,
        _ => 0,
    }
}

/// Trains `config` on the nominal data (frames read from `dataset` for a method in pixel space)
/// and writes its method directory `out`.
pub fn train_into(
    config: &MethodConfig,
    dataset: &Path,
    nominal: &NominalData,
    autoencoder: Option<&Path>,
    out: &Path,
) -> anyhow::Result<Baseline> {
    let method = config.method();
    anyhow::ensure!(
        !out.join(CARD_FILE).exists(),
        "{}: already holds a method directory; choose another folder",
        out.display()
    );
    anyhow::ensure!(
        autoencoder.is_none() || method == Method::AeZsim,
        "--autoencoder is for ae-zsim only, not {method}"
    );
    println!("{method}: {} train / {} val episodes", nominal.train_ids.len(), nominal.val_ids.len());
    let bar = bar(u64::from(epochs_of(config)), method.name(), "epoch");
    let mut progress = |e: &EpochLoss| {
        bar.set_message(format!("train {:.4} val {:.4} ({:.0} s)", e.train, e.val, e.seconds));
        bar.inc(1);
    };
    let baseline = if method.needs_frames() {
        // The autoencoder given, or the one to train, decides the frame size.
        let recon = match autoencoder {
            Some(dir) => {
                let Baseline::AeRecon(recon) =
                    Baseline::load(dir).map_err(|e| anyhow::anyhow!("--autoencoder {}: {e}", dir.display()))?
                else {
                    anyhow::bail!("--autoencoder {}: not an ae-recon method directory", dir.display());
                };
                Some(recon)
            }
            None => None,
        };
        let size = match (&recon, config) {
            (Some(r), _) => r.autoencoder().config().size,
            (None, MethodConfig::AeRecon(c) | MethodConfig::AeZsim(c)) => c.size,
            _ => unreachable!("only the autoencoder methods need frames"),
        };
        let frames = frame_data(dataset, nominal, size)?;
        match recon {
            Some(recon) => {
                Baseline::AeZsim(AeZsim::from_recon(recon, &frames).map_err(|e| anyhow::anyhow!("ae-zsim: {e}"))?)
            }
            None => Baseline::train_on_frames(config, &frames, &mut progress)
                .map_err(|e| anyhow::anyhow!("training {method}: {e}"))?,
        }
    } else {
        Baseline::train(config, &nominal.data, &mut progress).map_err(|e| anyhow::anyhow!("training {method}: {e}"))?
    };
    bar.finish_and_clear();
    baseline.save(out).map_err(|e| anyhow::anyhow!("saving {method} into {}: {e}", out.display()))?;
    let card = baseline.card();
    println!(
        "{method}: {} trainable parameters, {} train / {} val steps, {:.1} s -> {}",
        card.param_count,
        card.train_steps,
        card.val_steps,
        card.training_seconds,
        out.display()
    );
    Ok(baseline)
}

/// One episode's camera images, step by step, as the latent cache has its steps (the steps of
/// the file that read cleanly, in order).
pub fn episode_images(ds: &Dataset, id: &str) -> anyhow::Result<Vec<Vec<Vec<u8>>>> {
    let path = ds.episode_path(id);
    let reader = EpisodeReader::open(&path)?;
    let (steps, _) = reader.read_all();
    Ok(steps.into_iter().map(|s| s.images).collect())
}

/// The nominal train and val frames, box-averaged to `size` px, for the autoencoder methods.
pub fn frame_data(dataset: &Path, nominal: &NominalData, size: usize) -> anyhow::Result<FrameData> {
    let ds = Dataset::open(dataset)?;
    let first = EpisodeReader::open(&ds.episode_path(&nominal.train_ids[0]))?;
    let m = first.meta();
    let frame = [m.cameras.len(), m.image_height as usize, m.image_width as usize];
    let n = nominal.train_ids.len() + nominal.val_ids.len();
    let bar = bar(n as u64, "frames", "episode");
    let read = |ids: &[String]| -> anyhow::Result<FrameSet> {
        let mut set = FrameSet::new(frame, size);
        for id in ids {
            for images in episode_images(&ds, id)? {
                set.push(&images).map_err(|e| anyhow::anyhow!("episode {id}: {e}"))?;
            }
            bar.inc(1);
        }
        Ok(set)
    };
    let train = read(&nominal.train_ids)?;
    let val = read(&nominal.val_ids)?;
    bar.finish_and_clear();
    let shape = nominal.data.train[0].shape();
    let [c, h, w] = shape.latent;
    Ok(FrameData {
        train,
        val,
        dataset: nominal.data.dataset.clone(),
        encoder: nominal.data.encoder.clone(),
        state_dim: shape.state_dim,
        latent: [shape.views, c, h, w],
    })
}

/// A method directory loaded for `wmwatch score`, `calibrate` and `eval`.
pub struct Loaded {
    /// Where it was loaded from.
    pub dir: PathBuf,
    /// The method.
    pub baseline: Baseline,
}

impl Loaded {
    /// The method's score name (`sparc`, `pca_kmeans`, `logpzo`, `ae_recon`, `ae_zsim`).
    pub fn score_name(&self) -> &'static str {
        self.baseline.method().score_name()
    }
}

/// Loads the method directories, refusing two that give the same score name.
pub fn load_all(dirs: &[PathBuf]) -> anyhow::Result<Vec<Loaded>> {
    let mut out: Vec<Loaded> = Vec::new();
    for dir in dirs {
        let baseline = Baseline::load(dir).map_err(|e| anyhow::anyhow!("--baseline {}: {e}", dir.display()))?;
        let name = baseline.method().score_name();
        if let Some(other) = out.iter().find(|l| l.score_name() == name) {
            anyhow::bail!("--baseline {} and {} both give the score {name}", other.dir.display(), dir.display());
        }
        out.push(Loaded { dir: dir.clone(), baseline });
    }
    Ok(out)
}

/// What scoring a method cost: wall-clock seconds per step of its streaming path on this
/// process's one matmul thread, over every step it scored.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Timing {
    /// Mean seconds per step.
    pub seconds_per_step: f64,
    /// Steps timed.
    pub steps: usize,
}

/// Adds each baseline's series (under its score name) to every episode of `file`, scored
/// through the method's streaming path, as live: from the latent cache, with the episode's
/// frames from `dataset` for a method in pixel space. Returns each method's timing.
pub fn add_scores(
    file: &mut ScoreFile,
    baselines: &[Loaded],
    dataset: &Path,
    cache_dir: &Path,
) -> anyhow::Result<BTreeMap<String, Timing>> {
    let mut timings = BTreeMap::new();
    if baselines.is_empty() {
        return Ok(timings);
    }
    let ds = Dataset::open(dataset)?;
    for l in baselines {
        let card = l.baseline.card();
        let name = l.score_name();
        let needs_frames = l.baseline.method().needs_frames();
        // The latents must be the encoder's the method was fitted on.
        let cache = LatentCache::open(cache_dir, Some(&card.encoder))
            .map_err(|e| anyhow::anyhow!("--baseline {}: {e}", l.dir.display()))?;
        let bar = bar(file.episodes.len() as u64, name, "episode");
        let (mut seconds, mut steps) = (0.0, 0usize);
        for e in &mut file.episodes {
            anyhow::ensure!(
                !e.scores.contains_key(name),
                "--baseline {}: episode {} already has a score {name}",
                l.dir.display(),
                e.id
            );
            let lat = cache.episode(&e.id)?;
            let images = if needs_frames { episode_images(&ds, &e.id)? } else { Vec::new() };
            anyhow::ensure!(
                !needs_frames || images.len() == lat.steps(),
                "episode {}: {} readable frames against {} cached latent steps (re-run wmwatch encode)",
                e.id,
                images.len(),
                lat.steps()
            );
            let start = Instant::now();
            let mut inputs = (0..lat.steps()).map(|t| StepInput {
                latents: lat.latents(t),
                state: lat.state(t),
                images: images.get(t).map_or(&[], Vec::as_slice),
            });
            let series = l
                .baseline
                .score_inputs(&mut inputs)
                .map_err(|err| anyhow::anyhow!("--baseline {}: episode {}: {err}", l.dir.display(), e.id))?;
            seconds += start.elapsed().as_secs_f64();
            steps += series.len();
            e.scores.insert(name.to_string(), series);
            bar.inc(1);
        }
        bar.finish_and_clear();
        timings.insert(name.to_string(), Timing { seconds_per_step: seconds / steps.max(1) as f64, steps });
    }
    Ok(timings)
}
