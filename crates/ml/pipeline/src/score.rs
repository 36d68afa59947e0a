//! Every episode of a data set scored with the world model, offline, through the scorer's own
//! code (`wmwatch score`, `calibrate`, `eval`), and what one streaming step costs.

use std::collections::BTreeMap;
use std::path::Path;
use std::sync::atomic::{AtomicUsize, Ordering};

use wmwatch_dataset::manifest::EpisodeEntry;
use wmwatch_dataset::{Dataset, DatasetError, Split};
use wmwatch_eval::{EpisodeScores, ScoreFile};
use wmwatch_latents::{CacheError, LatentCache};
use wmwatch_model::{Ensemble, ModelError};

use crate::Progress;

/// Why a data set cannot be scored.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum ScoreDatasetError {
    /// The data set does not open.
    #[error(transparent)]
    Dataset(#[from] DatasetError),
    /// The model folder does not load, or does not hash.
    #[error(transparent)]
    Model(#[from] ModelError),
    /// The cache, or an episode of it, does not open (or is of another encoder).
    #[error(transparent)]
    Cache(#[from] CacheError),
    /// The splits asked for hold no episode.
    #[error("no episodes in splits {splits:?}")]
    NoEpisodes {
        /// The splits.
        splits: Vec<Split>,
    },
    /// A scores file without an episode to time the model on.
    #[error("no episode to time the world model on")]
    NothingToTime,
    /// The model refused an episode (its shapes).
    #[error("episode {id}")]
    Episode {
        /// The episode.
        id: String,
        /// Why.
        source: ModelError,
    },
}

/// Hash of a model folder's weights (every member's, and its nominal statistics), hex.
pub fn model_hash(dir: &Path) -> Result<String, ModelError> {
    Ok(format!("{:016x}", wmwatch_model::model_hash(dir)?))
}

/// Scores every episode of `splits` with the model in `model_dir`, from the latent cache
/// `cache` (which must be of the model's encoder), on one worker per core, each scoring whole
/// episodes; `progress` hears of each episode. The episodes keep the manifest's order.
pub fn score_dataset(
    dataset: &Path,
    model_dir: &Path,
    cache: &Path,
    splits: &[Split],
    progress: &dyn Progress,
) -> Result<ScoreFile, ScoreDatasetError> {
    let ds = Dataset::open(dataset)?;
    let (model, cards) = Ensemble::load(model_dir)?;
    if model.scores_in_bf16() {
        eprintln!("scoring with the engine's products in bf16 ({}=1)", wmwatch_model::ensemble::BF16_VAR);
    }
    let cache = LatentCache::open(cache, Some(&cards[0].encoder))?;
    let episodes: Vec<_> =
        ds.manifest.episodes.iter().filter(|e| e.split.is_some_and(|s| splits.contains(&s))).collect();
    if episodes.is_empty() {
        return Err(ScoreDatasetError::NoEpisodes { splits: splits.to_vec() });
    }
    progress.start("scoring", "episode", episodes.len() as u64);
    // Episodes are independent: one worker per core, each with candle's matmul on its own
    // thread (the scoring process's setting, `wmwatch_scorer::prepare_scoring_process`).
    let next = AtomicUsize::new(0);
    let workers = std::thread::available_parallelism().map_or(1, |n| n.get()).min(episodes.len());
    let results: Vec<(usize, Result<EpisodeScores, ScoreDatasetError>)> = std::thread::scope(|scope| {
        let handles: Vec<_> = (0..workers)
            .map(|_| {
                scope.spawn(|| {
                    let mut done = Vec::new();
                    loop {
                        let i = next.fetch_add(1, Ordering::Relaxed);
                        let Some(e) = episodes.get(i) else { break };
                        done.push((i, score_episode(&model, &cache, e)));
                        progress.inc();
                    }
                    done
                })
            })
            .collect();
        handles.into_iter().flat_map(|h| h.join().expect("a scoring worker panicked")).collect()
    });
    let mut out: Vec<Option<EpisodeScores>> = (0..episodes.len()).map(|_| None).collect();
    for (i, r) in results {
        out[i] = Some(r?);
    }
    progress.finish();
    Ok(ScoreFile {
        model: model_dir.display().to_string(),
        model_hash: model_hash(model_dir)?,
        dataset: dataset.display().to_string(),
        episodes: out.into_iter().map(|e| e.expect("every episode scored")).collect(),
    })
}

/// One episode's score series: every score the model provides and its step measurements,
/// under their names; a score the model does not provide at all (an ensemble score of one
/// model, a nominal one without statistics) is left out rather than written as all-null.
pub fn score_episode(
    model: &Ensemble,
    cache: &LatentCache,
    e: &EpisodeEntry,
) -> Result<EpisodeScores, ScoreDatasetError> {
    let lat = cache.episode(&e.id)?;
    let s = wmwatch_model::score_episode(model, &lat)
        .map_err(|source| ScoreDatasetError::Episode { id: e.id.clone(), source })?;
    let mut scores = BTreeMap::new();
    let measured: Vec<Vec<Option<f64>>> = s.iter().map(|x| x.measurements().to_vec()).collect();
    let values: Vec<Vec<Option<f64>>> = s.iter().map(|x| x.values().to_vec()).collect();
    let columns = wmwatch_model::SCORE_NAMES.iter().enumerate().map(|(i, n)| (*n, &values, i));
    let columns = columns.chain(wmwatch_model::MEASUREMENT_NAMES.iter().enumerate().map(|(i, n)| (*n, &measured, i)));
    for (name, rows, i) in columns {
        let series: Vec<Option<f64>> = rows.iter().map(|x| x[i]).collect();
        if series.iter().any(Option::is_some) {
            scores.insert(name.to_string(), series);
        }
    }
    Ok(EpisodeScores { scores, ..unscored(e) })
}

/// An episode's entry in a scores file, its series still to be added.
pub(crate) fn unscored(e: &EpisodeEntry) -> EpisodeScores {
    EpisodeScores {
        id: e.id.clone(),
        split: e.split,
        label: e.label,
        fault_mode: e.fault_mode.clone(),
        fault_onset_step: e.fault_onset_step,
        first_evidence_step: e.first_evidence_step,
        fps: e.fps,
        scores: BTreeMap::new(),
    }
}

/// What scoring a method cost: wall-clock seconds per step of its streaming path on this
/// process's matmul threads, over every step it scored.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Timing {
    /// Mean seconds per step.
    pub seconds_per_step: f64,
    /// Steps timed.
    pub steps: usize,
}

impl Timing {
    /// `seconds` over `steps` steps (0 steps count as 1: no division by zero).
    pub fn of(seconds: f64, steps: usize) -> Self {
        Self { seconds_per_step: seconds / steps.max(1) as f64, steps }
    }
}

/// What the Random baseline costs per step: one draw, timed like the other methods' streaming
/// steps (over 100,000 draws).
pub fn random_timing() -> Timing {
    let mut rng = wmwatch_rng::SplitMix64::new(0);
    let steps = 100_000;
    let start = std::time::Instant::now();
    let mut sum = 0.0;
    for _ in 0..steps {
        sum += std::hint::black_box(rng.next_f64());
    }
    std::hint::black_box(sum);
    Timing::of(start.elapsed().as_secs_f64(), steps)
}

/// The world model's trainable parameters (every member's) and the time of one streaming step
/// of the ensemble (batch 1, every score at once), over the first evaluation episode of `file`
/// (else its first), on this process's matmul threads.
pub fn wm_cost(model_dir: &Path, cache: &Path, file: &ScoreFile) -> Result<(usize, Timing), ScoreDatasetError> {
    let (model, cards) = Ensemble::load(model_dir)?;
    let params = cards.iter().map(|c| c.param_count).sum();
    let cache = LatentCache::open(cache, Some(&cards[0].encoder))?;
    let e = file
        .episodes
        .iter()
        .find(|e| e.split == Some(Split::Evaluation))
        .or(file.episodes.first())
        .ok_or(ScoreDatasetError::NothingToTime)?;
    let lat = cache.episode(&e.id)?;
    let mut state = wmwatch_model::ScoreState::new();
    let start = std::time::Instant::now();
    for t in 0..lat.steps() {
        let input = wmwatch_model::StepInput {
            episode_id: &e.id,
            step: t as u64,
            latents: lat.latents(t),
            state: lat.state(t),
            action: lat.action(t),
        };
        wmwatch_model::score_batch(&model, &mut [&mut state], &[input])?;
    }
    Ok((params, Timing::of(start.elapsed().as_secs_f64(), lat.steps())))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::fixture::{Counter, Fixture};
    use wmwatch_dataset::Label;

    #[test]
    fn scores_every_episode_of_the_splits_in_manifest_order_as_the_model_does() {
        let f = Fixture::with_model();
        let counter = Counter::default();
        let file =
            score_dataset(&f.dataset, &f.model, &f.cache, &[Split::Calibration, Split::Evaluation], &counter).unwrap();
        let ds = Dataset::open(&f.dataset).unwrap();
        let want: Vec<&EpisodeEntry> = ds
            .manifest
            .episodes
            .iter()
            .filter(|e| matches!(e.split, Some(Split::Calibration | Split::Evaluation)))
            .collect();
        assert_eq!(
            file.episodes.iter().map(|e| &e.id).collect::<Vec<_>>(),
            want.iter().map(|e| &e.id).collect::<Vec<_>>()
        );
        assert_eq!(counter.get(), (want.len() as u64, want.len() as u64, 1));
        assert_eq!(file.model_hash, model_hash(&f.model).unwrap());
        let (model, _) = Ensemble::load(&f.model).unwrap();
        let cache = LatentCache::open(&f.cache, None).unwrap();
        for (got, entry) in file.episodes.iter().zip(want) {
            assert_eq!(
                (got.split, got.label, got.fault_onset_step),
                (entry.split, entry.label, entry.fault_onset_step)
            );
            // The series are the model's own, step for step.
            let direct = wmwatch_model::score_episode(&model, &cache.episode(&entry.id).unwrap()).unwrap();
            let unc = &got.scores["wm_uncertainty"];
            assert_eq!(unc.len(), Fixture::STEPS);
            assert_eq!(unc, &direct.iter().map(|s| s.values()[0]).collect::<Vec<_>>());
            // One model without nominal statistics: no ensemble score, no all-null column.
            assert!(got.scores.values().all(|s| s.iter().any(Option::is_some)));
        }
        assert!(file.episodes.iter().any(|e| e.label == Label::Failure));
        let e = score_dataset(&f.dataset, &f.model, &f.cache, &[], &counter).unwrap_err();
        assert_eq!(e.to_string(), "no episodes in splits []");
    }

    #[test]
    fn wm_cost_counts_every_member_and_times_one_episode() {
        let f = Fixture::with_model();
        let file = score_dataset(&f.dataset, &f.model, &f.cache, &[Split::Evaluation], &crate::Silent).unwrap();
        let (params, timing) = wm_cost(&f.model, &f.cache, &file).unwrap();
        let (_, cards) = Ensemble::load(&f.model).unwrap();
        assert_eq!(params, cards[0].param_count);
        assert_eq!(timing.steps, Fixture::STEPS);
        assert!(timing.seconds_per_step > 0.0);
        assert_eq!(Timing::of(3.0, 4), Timing { seconds_per_step: 0.75, steps: 4 });
        assert_eq!(Timing::of(3.0, 0).seconds_per_step, 3.0);
        let random = random_timing();
        assert_eq!(random.steps, 100_000);
        assert!(random.seconds_per_step.is_finite() && random.seconds_per_step > 0.0, "{random:?}");
    }
}
