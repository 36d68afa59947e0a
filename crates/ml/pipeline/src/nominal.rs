//! A data set's nominal train and val episodes from its latent cache: what `wmwatch train` and
//! `wmwatch baseline train` fit on.

use std::path::{Path, PathBuf};

use wmwatch_dataset::{Dataset, DatasetError, Split};
use wmwatch_latents::{CacheError, LatentCache};

/// Why the nominal training data cannot be opened.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum NominalError {
    /// The data set does not open, or has a failure in train or val.
    #[error(transparent)]
    Dataset(#[from] DatasetError),
    /// The cache, or an episode of it, does not open.
    #[error(transparent)]
    Cache(#[from] CacheError),
    /// The train or val split has no episode.
    #[error("{}: the {split} split is empty (wmwatch dataset split)", dataset.display())]
    EmptySplit {
        /// The data set folder.
        dataset: PathBuf,
        /// `train` or `val`.
        split: &'static str,
    },
    /// An episode of train or val is not in the cache.
    #[error("{}: episode {id} is not in the cache (re-run wmwatch encode)", cache.display())]
    NotCached {
        /// The cache folder.
        cache: PathBuf,
        /// The episode.
        id: String,
    },
}

/// A data set's nominal train and val episodes, mapped from its latent cache.
#[derive(Debug)]
pub struct NominalData {
    /// The latent cache, opened with the encoder it was written by.
    pub cache: LatentCache,
    /// Ids of the train split.
    pub train_ids: Vec<String>,
    /// Ids of the val split.
    pub val_ids: Vec<String>,
    /// The train and val episodes, mapped from the cache.
    pub data: wmwatch_model::TrainData,
}

impl NominalData {
    /// Opens the data set (its train and val splits must be nominal and non-empty) and maps
    /// their episodes from the cache (each must be in it).
    pub fn open(dataset: &Path, cache_dir: &Path) -> Result<Self, NominalError> {
        let ds = Dataset::open(dataset)?;
        ds.check_training_splits()?;
        let cache = LatentCache::open(cache_dir, None)?;
        let ids = |s: Split| -> Vec<String> { ds.split(s).map(|e| e.id.clone()).collect() };
        let (train_ids, val_ids) = (ids(Split::Train), ids(Split::Val));
        for (ids, split) in [(&train_ids, Split::Train), (&val_ids, Split::Val)] {
            if ids.is_empty() {
                return Err(NominalError::EmptySplit { dataset: dataset.to_path_buf(), split: split.as_str() });
            }
        }
        if let Some(id) = train_ids.iter().chain(&val_ids).find(|id| !cache.index.episodes.contains(id)) {
            return Err(NominalError::NotCached { cache: cache_dir.to_path_buf(), id: id.clone() });
        }
        let data = wmwatch_model::TrainData::from_cache(&cache, &train_ids, &val_ids)?;
        Ok(Self { cache, train_ids, val_ids, data })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::fixture::Fixture;

    #[test]
    fn opens_train_and_val_or_names_what_is_missing() {
        let f = Fixture::new();
        let n = NominalData::open(&f.dataset, &f.cache).unwrap();
        assert_eq!((n.train_ids.len(), n.val_ids.len()), (Fixture::TRAIN, 1));
        assert_eq!((n.data.train.len(), n.data.val.len()), (Fixture::TRAIN, 1));
        assert_eq!(n.data.train[0].steps(), Fixture::STEPS);

        // An episode of train missing from the cache.
        std::fs::write(
            f.cache.join(wmwatch_latents::INDEX_FILE),
            serde_json::to_vec(&wmwatch_latents::CacheIndex { episodes: vec![], ..n.cache.index.clone() }).unwrap(),
        )
        .unwrap();
        let e = NominalData::open(&f.dataset, &f.cache).unwrap_err();
        assert!(matches!(&e, NominalError::NotCached { id, .. } if id == "nominal-00000"), "{e}");
        assert!(e.to_string().ends_with("episode nominal-00000 is not in the cache (re-run wmwatch encode)"), "{e}");

        // No val split.
        let mut ds = Dataset::open(&f.dataset).unwrap();
        ds.manifest.episodes.iter_mut().filter(|e| e.split == Some(Split::Val)).for_each(|e| e.split = None);
        ds.save().unwrap();
        let e = NominalData::open(&f.dataset, &f.cache).unwrap_err();
        assert!(e.to_string().ends_with("the val split is empty (wmwatch dataset split)"), "{e}");
    }
}
