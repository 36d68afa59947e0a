//! The paper's baselines over a data set: trained on its nominal train/val episodes (from the
//! latent cache, or from the episodes' camera frames for the methods in pixel space), loaded
//! from their method directories, and scored through each method's streaming path into a
//! scores file beside the world model's series, as the scorer service scores them live.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::time::Instant;

use wmwatch_baselines::{
    AeZsim, Baseline, CARD_FILE, DirError, EpochLoss, FrameData, FrameSet, Method, MethodConfig, NonConformity,
    ScoreError, StepInput, TrainError,
};
use wmwatch_dataset::{Dataset, DatasetError, EpisodeError, EpisodeReader};
use wmwatch_eval::ScoreFile;
use wmwatch_latents::{CacheError, LatentCache};

use crate::{NominalData, Progress, Timing};

/// A method directory loaded for scoring.
#[derive(Debug)]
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

/// Why method directories cannot be loaded.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum LoadError {
    /// A directory does not load.
    #[error("baseline {}", dir.display())]
    Dir {
        /// The method directory.
        dir: PathBuf,
        /// Why.
        source: DirError,
    },
    /// Two directories give the same score.
    #[error("baseline {} and {} both give the score {name}", first.display(), second.display())]
    SameScore {
        /// The first directory.
        first: PathBuf,
        /// The second.
        second: PathBuf,
        /// The score name.
        name: &'static str,
    },
}

/// Loads the method directories, refusing two that give the same score name.
pub fn load_all(dirs: &[PathBuf]) -> Result<Vec<Loaded>, LoadError> {
    let mut out: Vec<Loaded> = Vec::new();
    for dir in dirs {
        let baseline = Baseline::load(dir).map_err(|source| LoadError::Dir { dir: dir.clone(), source })?;
        let name = baseline.method().score_name();
        if let Some(other) = out.iter().find(|l| l.score_name() == name) {
            return Err(LoadError::SameScore { first: other.dir.clone(), second: dir.clone(), name });
        }
        out.push(Loaded { dir: dir.clone(), baseline });
    }
    Ok(out)
}

/// Why a data set's frames cannot be read.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum FramesError {
    /// The data set does not open.
    #[error(transparent)]
    Dataset(#[from] DatasetError),
    /// An episode file does not open.
    #[error(transparent)]
    Episode(#[from] EpisodeError),
    /// An episode's images do not fit the first episode's frame.
    #[error("episode {id}")]
    Frame {
        /// The episode.
        id: String,
        /// Why.
        source: ScoreError,
    },
}

/// One episode's camera images, step by step, as the latent cache has its steps (the steps of
/// the file that read cleanly, in order).
pub fn episode_images(ds: &Dataset, id: &str) -> Result<Vec<Vec<Vec<u8>>>, EpisodeError> {
    let reader = EpisodeReader::open(&ds.episode_path(id))?;
    let (steps, _) = reader.read_all();
    Ok(steps.into_iter().map(|s| s.images).collect())
}

/// The nominal train and val frames of `dataset`, box-averaged to `size` px, for the
/// autoencoder methods; `progress` hears of each episode.
pub fn frame_data(
    dataset: &Path,
    nominal: &NominalData,
    size: usize,
    progress: &dyn Progress,
) -> Result<FrameData, FramesError> {
    let ds = Dataset::open(dataset)?;
    let first = EpisodeReader::open(&ds.episode_path(&nominal.train_ids[0]))?;
    let m = first.meta();
    let frame = [m.cameras.len(), m.image_height as usize, m.image_width as usize];
    progress.start("frames", "episode", (nominal.train_ids.len() + nominal.val_ids.len()) as u64);
    let read = |ids: &[String]| -> Result<FrameSet, FramesError> {
        let mut set = FrameSet::new(frame, size);
        for id in ids {
            for images in episode_images(&ds, id)? {
                set.push(&images).map_err(|source| FramesError::Frame { id: id.clone(), source })?;
            }
            progress.inc();
        }
        Ok(set)
    };
    let train = read(&nominal.train_ids)?;
    let val = read(&nominal.val_ids)?;
    progress.finish();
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

/// Why a baseline cannot be trained into its method directory.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum TrainBaselineError {
    /// The folder already holds a method.
    #[error("{}: already holds a method directory; choose another folder", out.display())]
    AlreadyTrained {
        /// The folder.
        out: PathBuf,
    },
    /// An autoencoder to share was given for another method than ae-zsim.
    #[error("an ae-recon autoencoder is shared by ae-zsim only, not {method}")]
    SharedForOther {
        /// The method.
        method: Method,
    },
    /// The autoencoder to share does not load.
    #[error("autoencoder {}", dir.display())]
    Autoencoder {
        /// Its method directory.
        dir: PathBuf,
        /// Why.
        source: DirError,
    },
    /// The autoencoder to share is not an ae-recon method directory.
    #[error("autoencoder {}: not an ae-recon method directory", dir.display())]
    NotAeRecon {
        /// The directory.
        dir: PathBuf,
    },
    /// The frames do not read.
    #[error(transparent)]
    Frames(#[from] FramesError),
    /// Training failed.
    #[error("training {method}")]
    Train {
        /// The method.
        method: Method,
        /// Why.
        source: TrainError,
    },
    /// The method directory cannot be written.
    #[error("saving {method} into {}", out.display())]
    Save {
        /// The method.
        method: Method,
        /// The folder.
        out: PathBuf,
        /// Why.
        source: DirError,
    },
}

/// Epochs of an iterative method's training (0 for the others).
fn epochs_of(config: &MethodConfig) -> u32 {
    match config {
        MethodConfig::Logpzo(c) => c.epochs,
        MethodConfig::AeRecon(c) | MethodConfig::AeZsim(c) => c.epochs,
        _ => 0,
    }
}

/// Trains `config` on the nominal data (frames read from `dataset` for a method in pixel
/// space; ae-zsim on the network of the ae-recon directory `autoencoder` where one is given)
/// and writes its method directory `out`, which must not hold one yet. `progress` hears of each
/// epoch (`train L val L (S s)`), and of each episode while frames are read.
pub fn train_baseline(
    config: &MethodConfig,
    dataset: &Path,
    nominal: &NominalData,
    autoencoder: Option<&Path>,
    out: &Path,
    progress: &dyn Progress,
) -> Result<Baseline, TrainBaselineError> {
    let method = config.method();
    if out.join(CARD_FILE).exists() {
        return Err(TrainBaselineError::AlreadyTrained { out: out.to_path_buf() });
    }
    if autoencoder.is_some() && method != Method::AeZsim {
        return Err(TrainBaselineError::SharedForOther { method });
    }
    let train_err = |source| TrainBaselineError::Train { method, source };
    let mut epoch = |e: &EpochLoss| {
        progress.message(format!("train {:.4} val {:.4} ({:.0} s)", e.train, e.val, e.seconds));
        progress.inc();
    };
    let baseline = if method.needs_frames() {
        // The autoencoder given, or the one to train, decides the frame size.
        let recon = match autoencoder {
            Some(dir) => match Baseline::load(dir) {
                Ok(Baseline::AeRecon(recon)) => Some(recon),
                Ok(_) => return Err(TrainBaselineError::NotAeRecon { dir: dir.to_path_buf() }),
                Err(source) => return Err(TrainBaselineError::Autoencoder { dir: dir.to_path_buf(), source }),
            },
            None => None,
        };
        let size = match (&recon, config) {
            (Some(r), _) => r.autoencoder().config().size,
            (None, MethodConfig::AeRecon(c) | MethodConfig::AeZsim(c)) => c.size,
            _ => unreachable!("only the autoencoder methods need frames"),
        };
        let frames = frame_data(dataset, nominal, size, progress)?;
        progress.start(method.name(), "epoch", u64::from(epochs_of(config)));
        match recon {
            Some(recon) => Baseline::AeZsim(AeZsim::from_recon(recon, &frames).map_err(train_err)?),
            None => Baseline::train_on_frames(config, &frames, &mut epoch).map_err(train_err)?,
        }
    } else {
        progress.start(method.name(), "epoch", u64::from(epochs_of(config)));
        Baseline::train(config, &nominal.data, &mut epoch).map_err(train_err)?
    };
    progress.finish();
    baseline.save(out).map_err(|source| TrainBaselineError::Save { method, out: out.to_path_buf(), source })?;
    Ok(baseline)
}

/// Why [`method_dirs`] failed.
#[derive(Debug, thiserror::Error)]
pub enum MethodDirsError {
    /// The nominal data to train a missing method on could not be opened.
    #[error(transparent)]
    Nominal(#[from] crate::NominalError),
    /// A missing method could not be trained.
    #[error(transparent)]
    Train(#[from] TrainBaselineError),
}

/// The method directories `root/<method>` of `methods`, in order, each trained first with its
/// default settings where it holds none: on the nominal data `nominal` opens (once, at the
/// first method to train), ae-zsim on the autoencoder of `root/ae-recon` where that directory
/// holds one (so trained before it in [`Method::ALL`]'s order). `trained` hears of each method
/// trained, before (`None`) and after (`Some`).
pub fn method_dirs(
    methods: &[Method],
    root: &Path,
    dataset: &Path,
    nominal: &mut dyn FnMut() -> Result<NominalData, crate::NominalError>,
    progress: &dyn Progress,
    trained: &mut dyn FnMut(Method, &NominalData, Option<&Baseline>),
) -> Result<Vec<PathBuf>, MethodDirsError> {
    let mut data = None;
    let mut dirs = Vec::new();
    for &method in methods {
        let dir = root.join(method.name());
        if !dir.join(CARD_FILE).exists() {
            let data = match &mut data {
                Some(d) => d,
                None => data.insert(nominal()?),
            };
            let recon = root.join(Method::AeRecon.name());
            let shared = (method == Method::AeZsim && recon.join(CARD_FILE).exists()).then_some(recon);
            trained(method, data, None);
            let config = wmwatch_baselines::MethodConfig::default_for(method);
            let b = train_baseline(&config, dataset, data, shared.as_deref(), &dir, progress)?;
            trained(method, data, Some(&b));
        }
        dirs.push(dir);
    }
    Ok(dirs)
}

/// Why baselines cannot score a data set.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum AddScoresError {
    /// The data set does not open.
    #[error(transparent)]
    Dataset(#[from] DatasetError),
    /// The cache does not open with the method's encoder.
    #[error("baseline {}", dir.display())]
    Cache {
        /// The method directory.
        dir: PathBuf,
        /// Why.
        source: CacheError,
    },
    /// An episode of the cache does not open.
    #[error(transparent)]
    CacheEpisode(#[from] CacheError),
    /// An episode's frames do not read.
    #[error(transparent)]
    Episode(#[from] EpisodeError),
    /// The scores file already has the method's score.
    #[error("baseline {}: episode {id} already has a score {name}", dir.display())]
    AlreadyScored {
        /// The method directory.
        dir: PathBuf,
        /// The episode.
        id: String,
        /// The score.
        name: &'static str,
    },
    /// An episode's readable frames and its cached latent steps differ in number.
    #[error("episode {id}: {frames} readable frames against {steps} cached latent steps (re-run wmwatch encode)")]
    FramesAgainstLatents {
        /// The episode.
        id: String,
        /// Readable frames.
        frames: usize,
        /// Cached steps.
        steps: usize,
    },
    /// The method refused a step.
    #[error("baseline {}: episode {id}", dir.display())]
    Score {
        /// The method directory.
        dir: PathBuf,
        /// The episode.
        id: String,
        /// Why.
        source: Box<ScoreError>,
    },
}

/// Adds each baseline's series (under its score name) to every episode of `file`, scored
/// through the method's streaming path, as live: from the latent cache `cache_dir` (which must
/// be of the method's encoder), with the episode's frames from `dataset` for a method in pixel
/// space. Returns each method's timing, by score name; `progress` hears of each episode.
pub fn add_scores(
    file: &mut ScoreFile,
    baselines: &[Loaded],
    dataset: &Path,
    cache_dir: &Path,
    progress: &dyn Progress,
) -> Result<BTreeMap<String, Timing>, AddScoresError> {
    let mut timings = BTreeMap::new();
    if baselines.is_empty() {
        return Ok(timings);
    }
    let ds = Dataset::open(dataset)?;
    for l in baselines {
        let name = l.score_name();
        let needs_frames = l.baseline.method().needs_frames();
        let cache = LatentCache::open(cache_dir, Some(&l.baseline.card().encoder))
            .map_err(|source| AddScoresError::Cache { dir: l.dir.clone(), source })?;
        progress.start(name, "episode", file.episodes.len() as u64);
        let (mut seconds, mut steps) = (0.0, 0usize);
        for e in &mut file.episodes {
            if e.scores.contains_key(name) {
                return Err(AddScoresError::AlreadyScored { dir: l.dir.clone(), id: e.id.clone(), name });
            }
            let lat = cache.episode(&e.id)?;
            let images = if needs_frames { episode_images(&ds, &e.id)? } else { Vec::new() };
            if needs_frames && images.len() != lat.steps() {
                let (frames, steps) = (images.len(), lat.steps());
                return Err(AddScoresError::FramesAgainstLatents { id: e.id.clone(), frames, steps });
            }
            let start = Instant::now();
            let mut inputs = (0..lat.steps()).map(|t| StepInput {
                latents: lat.latents(t),
                state: lat.state(t),
                images: images.get(t).map_or(&[], Vec::as_slice),
            });
            let series = l.baseline.score_inputs(&mut inputs).map_err(|source| AddScoresError::Score {
                dir: l.dir.clone(),
                id: e.id.clone(),
                source: Box::new(source),
            })?;
            seconds += start.elapsed().as_secs_f64();
            steps += series.len();
            e.scores.insert(name.to_string(), series);
            progress.inc();
        }
        progress.finish();
        timings.insert(name.to_string(), Timing::of(seconds, steps));
    }
    Ok(timings)
}

/// The report's note on which of the paper's baselines it holds (the others are named as not
/// given) and how their time per step was measured.
pub fn note(baselines: &[Loaded]) -> String {
    let given: Vec<String> = baselines.iter().map(|l| format!("{} ({})", l.score_name(), l.dir.display())).collect();
    let missing: Vec<&str> = Method::ALL
        .iter()
        .map(|m| m.score_name())
        .filter(|n| !baselines.iter().any(|l| l.score_name() == *n))
        .collect();
    let mut note = if given.is_empty() {
        "Baselines evaluated: Random only.".to_string()
    } else {
        format!("Baselines evaluated: {}, and Random.", given.join(", "))
    };
    if !missing.is_empty() {
        note.push_str(&format!(" Not given (--baseline or --methods all): {}.", missing.join(", ")));
    }
    note.push_str(
        " Timing: mean wall-clock seconds per score step of each method's streaming path on one matmul thread, \
         over every step scored here (the world model's scores share one forward pass: its time is one step of the \
         ensemble, batch 1, over one evaluation episode).",
    );
    note
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::fixture::{Counter, Fixture};
    use wmwatch_dataset::Split;

    /// A scores file of `split`'s episodes with no series yet.
    fn unscored(dataset: &std::path::Path, split: Split) -> ScoreFile {
        let ds = Dataset::open(dataset).unwrap();
        let episodes = ds.split(split).map(crate::score::unscored).collect();
        ScoreFile { model: "m".into(), model_hash: "0".into(), dataset: "d".into(), episodes }
    }

    #[test]
    fn trains_loads_and_scores_a_latent_method_as_its_streaming_path() {
        let f = Fixture::new();
        let nominal = NominalData::open(&f.dataset, &f.cache).unwrap();
        let dir = f.cache.parent().unwrap().join("sparc");
        let config = MethodConfig::default_for(Method::Sparc);
        let trained = train_baseline(&config, &f.dataset, &nominal, None, &dir, &crate::Silent).unwrap();
        assert_eq!(trained.card().train_steps, Fixture::TRAIN * Fixture::STEPS);
        // A second training into the same folder is refused; so is a shared autoencoder.
        let e = train_baseline(&config, &f.dataset, &nominal, None, &dir, &crate::Silent).unwrap_err();
        assert!(e.to_string().ends_with("already holds a method directory; choose another folder"), "{e}");
        let other = dir.with_file_name("other");
        let e = train_baseline(&config, &f.dataset, &nominal, Some(&dir), &other, &crate::Silent).unwrap_err();
        assert!(matches!(e, TrainBaselineError::SharedForOther { method: Method::Sparc }), "{e}");

        let loaded = load_all(std::slice::from_ref(&dir)).unwrap();
        assert_eq!(loaded[0].score_name(), "sparc");
        let e = load_all(&[dir.clone(), dir.clone()]).unwrap_err();
        assert!(matches!(e, LoadError::SameScore { name: "sparc", .. }), "{e}");

        let mut file = unscored(&f.dataset, Split::Evaluation);
        let cache = LatentCache::open(&f.cache, None).unwrap();
        let counter = Counter::default();
        let timings = add_scores(&mut file, &loaded, &f.dataset, &f.cache, &counter).unwrap();
        assert_eq!(counter.get(), (2, 2, 1));
        assert_eq!(timings["sparc"].steps, 2 * Fixture::STEPS);
        for e in &file.episodes {
            assert_eq!(e.scores["sparc"], trained.score_episode(&cache.episode(&e.id).unwrap()).unwrap());
        }
        // A score the file holds already is not overwritten.
        let e = add_scores(&mut file, &loaded, &f.dataset, &f.cache, &crate::Silent).unwrap_err();
        assert!(e.to_string().ends_with("already has a score sparc"), "{e}");

        let note = note(&loaded);
        let want = format!(
            "Baselines evaluated: sparc ({}), and Random. Not given (--baseline or --methods all): pca_kmeans, logpzo, \
             ae_recon, ae_zsim. Timing:",
            dir.display()
        );
        assert!(note.starts_with(&want), "{note}");
        assert!(super::note(&[]).starts_with("Baselines evaluated: Random only. Not given"));
    }

    #[test]
    fn pixel_methods_train_on_the_frames_and_ae_zsim_shares_ae_recons_network() {
        let f = Fixture::new();
        let nominal = NominalData::open(&f.dataset, &f.cache).unwrap();
        let root = f.cache.parent().unwrap();
        let small = wmwatch_baselines::AeConfig {
            size: 8,
            channels: [2, 2, 2],
            latent_dim: 2,
            epochs: 2,
            samples_per_epoch: 16,
            val_samples: 4,
            ..Default::default()
        };
        let counter = Counter::default();
        let (recon_dir, zsim_dir) = (root.join("ae-recon"), root.join("ae-zsim"));
        let config = MethodConfig::AeRecon(small.clone());
        let recon = train_baseline(&config, &f.dataset, &nominal, None, &recon_dir, &counter).unwrap();
        // The frames (5 episodes), then the 2 epochs; two stages.
        assert_eq!(counter.get(), (5 + 2, 5 + 2, 2));
        let config = MethodConfig::AeZsim(small);
        let zsim = train_baseline(&config, &f.dataset, &nominal, Some(&recon_dir), &zsim_dir, &crate::Silent).unwrap();
        assert_eq!(zsim.method(), Method::AeZsim);
        assert_eq!(zsim.card().param_count, recon.card().param_count, "one network");
        let sparc_dir = root.join("sparc");
        train_baseline(
            &MethodConfig::default_for(Method::Sparc),
            &f.dataset,
            &nominal,
            None,
            &sparc_dir,
            &crate::Silent,
        )
        .unwrap();
        let e = train_baseline(&config, &f.dataset, &nominal, Some(&sparc_dir), &root.join("z2"), &crate::Silent)
            .unwrap_err();
        assert!(matches!(e, TrainBaselineError::NotAeRecon { .. }), "{e}");

        // Scored on the frames: one score per cached step.
        let loaded = load_all(&[recon_dir]).unwrap();
        let mut file = unscored(&f.dataset, Split::Calibration);
        add_scores(&mut file, &loaded, &f.dataset, &f.cache, &crate::Silent).unwrap();
        let images = episode_images(&Dataset::open(&f.dataset).unwrap(), &file.episodes[0].id).unwrap();
        let mut state = recon.new_state();
        for (t, step) in images.iter().enumerate() {
            let input = StepInput { latents: &[], state: &[], images: step };
            assert_eq!(file.episodes[0].scores["ae_recon"][t], recon.step(&mut state, &input).unwrap(), "step {t}");
        }
    }

    #[test]
    fn method_dirs_train_what_is_missing_once_on_one_opening_of_the_data() {
        let f = Fixture::new();
        let root = f.cache.parent().unwrap().join("methods");
        let (mut opened, mut heard) = (0, Vec::new());
        let methods = [Method::Sparc, Method::PcaKmeans];
        let mut open = || {
            opened += 1;
            NominalData::open(&f.dataset, &f.cache)
        };
        let dirs = method_dirs(&methods, &root, &f.dataset, &mut open, &crate::Silent, &mut |m, _, b| {
            heard.push((m, b.is_some()));
        })
        .unwrap();
        assert_eq!(dirs, [root.join("sparc"), root.join("pca-kmeans")]);
        assert!(dirs.iter().all(|d| d.join(CARD_FILE).is_file()));
        assert_eq!(opened, 1);
        assert_eq!(
            heard,
            [(Method::Sparc, false), (Method::Sparc, true), (Method::PcaKmeans, false), (Method::PcaKmeans, true)]
        );
        // Again: every directory is there, nothing is trained or opened.
        let mut open = || -> Result<NominalData, crate::NominalError> { panic!("opened the data again") };
        let again = method_dirs(&methods, &root, &f.dataset, &mut open, &crate::Silent, &mut |m, _, _| {
            panic!("trained {m} again")
        })
        .unwrap();
        assert_eq!(again, dirs);
    }

    #[test]
    fn frames_are_the_train_then_val_episodes_images() {
        let f = Fixture::new();
        let nominal = NominalData::open(&f.dataset, &f.cache).unwrap();
        let ds = Dataset::open(&f.dataset).unwrap();
        let images = episode_images(&ds, &nominal.train_ids[1]).unwrap();
        assert_eq!(images.len(), Fixture::STEPS);
        assert_eq!(images[3], vec![Fixture::image(1, 3)]);
        let counter = Counter::default();
        let frames = frame_data(&f.dataset, &nominal, 4, &counter).unwrap();
        assert_eq!(counter.get(), (Fixture::TRAIN as u64 + 1, Fixture::TRAIN as u64 + 1, 1));
        assert_eq!((frames.train.len(), frames.val.len()), (Fixture::TRAIN * Fixture::STEPS, Fixture::STEPS));
        assert_eq!((frames.train.frame(), frames.train.size()), ([1, 8, 8], 4));
        assert_eq!(frames.latent, [1, 2, 4, 4]);
    }
}
