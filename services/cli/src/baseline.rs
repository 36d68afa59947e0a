//! `wmwatch baseline`: the paper's baselines (Table I) as non-conformity scores, trained offline
//! on the same nominal train/val episodes of the latent cache as the world model, and scored by
//! `wmwatch eval --baseline DIR` next to the world model's scores.

use std::path::{Path, PathBuf};

use wmwatch_baselines::{Baseline, CARD_FILE, Method, MethodConfig, NonConformity};
use wmwatch_dataset::latent_cache::LatentCache;
use wmwatch_eval::ScoreFile;

use crate::train::{NominalArgs, NominalData};

/// `wmwatch baseline ...`.
#[derive(Debug, clap::Subcommand)]
pub enum BaselineCmd {
    /// Fit a baseline on a data set's nominal train/val splits (from its latent cache) and write
    /// its method directory (card.json, and weights.safetensors where the method fits arrays).
    Train(TrainArgs),
}

/// Flags of `wmwatch baseline train`.
#[derive(Debug, clap::Args)]
pub struct TrainArgs {
    #[command(flatten)]
    pub data: NominalArgs,
    /// The method, with its default settings: `sparc` (spectral arc length of the speed of the
    /// state's first two components; nothing fitted), `pca-kmeans` (distance to the nearest
    /// K-means centroid in PCA space of the latents) or `logpzo` (flow matching on the
    /// standardised latents and state).
    #[arg(long)]
    pub method: Method,
    /// Method directory to write (must not hold a method yet).
    #[arg(long)]
    pub out: PathBuf,
}

/// Runs `wmwatch baseline ...`.
pub fn run(cmd: BaselineCmd) -> anyhow::Result<()> {
    match cmd {
        BaselineCmd::Train(a) => train(a),
    }
}

fn train(a: TrainArgs) -> anyhow::Result<()> {
    anyhow::ensure!(
        !a.out.join(CARD_FILE).exists(),
        "{}: already holds a method directory; choose another folder",
        a.out.display()
    );
    let NominalData { train_ids, val_ids, data, .. } = a.data.open()?;
    println!("{}: {} train / {} val episodes", a.method, train_ids.len(), val_ids.len());
    let baseline = Baseline::train(&MethodConfig::default_for(a.method), &data)
        .map_err(|e| anyhow::anyhow!("training {}: {e}", a.method))?;
    baseline.save(&a.out).map_err(|e| anyhow::anyhow!("saving {} into {}: {e}", a.method, a.out.display()))?;
    let card = baseline.card();
    println!(
        "{}: {} fitted parameters, {} train / {} val steps, {:.1} s -> {}",
        a.method,
        card.param_count,
        card.train_steps,
        card.val_steps,
        card.training_seconds,
        a.out.display()
    );
    Ok(())
}

/// A method directory loaded for `wmwatch eval --baseline`.
pub struct Loaded {
    /// Where it was loaded from.
    pub dir: PathBuf,
    /// The method.
    pub baseline: Baseline,
}

impl Loaded {
    /// The method's score name (`sparc`, `pca_kmeans`, `logpzo`).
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

/// Adds each baseline's series (under its score name) to every episode of `file`, scored from
/// the latent cache through the method's streaming path, as live.
pub fn add_scores(file: &mut ScoreFile, baselines: &[Loaded], cache_dir: &Path) -> anyhow::Result<()> {
    for l in baselines {
        let card = l.baseline.card();
        let name = l.score_name();
        // The latents must be the encoder's the method was fitted on.
        let cache = LatentCache::open(cache_dir, Some(&card.encoder))
            .map_err(|e| anyhow::anyhow!("--baseline {}: {e}", l.dir.display()))?;
        for e in &mut file.episodes {
            anyhow::ensure!(
                !e.scores.contains_key(name),
                "--baseline {}: episode {} already has a score {name}",
                l.dir.display(),
                e.id
            );
            let lat = cache.episode(&e.id)?;
            let series = l
                .baseline
                .score_episode(&lat)
                .map_err(|err| anyhow::anyhow!("--baseline {}: episode {}: {err}", l.dir.display(), e.id))?;
            e.scores.insert(name.to_string(), series);
        }
    }
    Ok(())
}
