//! Data sets: a folder of episodes and a `manifest.json` assigning each to a split.
//!
//! ```text
//! DIR/manifest.json
//! DIR/episodes/<episode id>.mcap
//! ```
//!
//! The default split follows the paper's Push-T proportions for nominal episodes,
//! train : val : held-out = 1028 : 128 : 512, with the held-out half going to the conformal
//! calibration split and half to evaluation (the jackknife re-splits held-out nominals anyway);
//! every failure episode goes to evaluation. Nothing with a failure label is ever placed in
//! train or val.

use std::collections::{BTreeMap, BTreeSet};
use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};
use wmwatch_rng::SplitMix64;

use crate::meta::{EpisodeMeta, Label};
use crate::reader::{EpisodeError, EpisodeReader};

/// Manifest format version.
pub const MANIFEST_VERSION: u32 = 1;
/// File name of the manifest in a data set folder.
pub const MANIFEST_FILE: &str = "manifest.json";
/// Folder of the episodes in a data set folder.
pub const EPISODES_DIR: &str = "episodes";

/// The splits of a data set.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Split {
    /// World-model training (nominal only).
    Train,
    /// Validation for early stopping (nominal only).
    Val,
    /// Held-out nominal episodes that fit the conformal threshold.
    Calibration,
    /// Held-out nominal and failure episodes for evaluation.
    Evaluation,
}

impl Split {
    /// All splits in order.
    pub const ALL: [Split; 4] = [Split::Train, Split::Val, Split::Calibration, Split::Evaluation];

    /// The name used in the manifest and on the command line.
    pub fn as_str(self) -> &'static str {
        match self {
            Split::Train => "train",
            Split::Val => "val",
            Split::Calibration => "calibration",
            Split::Evaluation => "evaluation",
        }
    }
}

impl std::str::FromStr for Split {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        Split::ALL
            .into_iter()
            .find(|x| x.as_str() == s)
            .ok_or_else(|| format!("unknown split {s:?} (train, val, calibration, evaluation)"))
    }
}

/// One episode's line in the manifest.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct EpisodeEntry {
    /// Episode id.
    pub id: String,
    /// Path relative to the data set folder.
    pub file: String,
    /// Nominal or failure.
    pub label: Label,
    /// Fault mode (`none` for nominal).
    pub fault_mode: String,
    /// Fault onset step, if any.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub fault_onset_step: Option<u64>,
    /// The first step at which the fault can be seen, if known ([`crate::EpisodeMeta::first_evidence_step`]).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub first_evidence_step: Option<u64>,
    /// Split, once assigned.
    #[serde(default)]
    pub split: Option<Split>,
    /// Steps in the episode.
    pub steps: u64,
    /// Frames per second.
    pub fps: f64,
    /// Generating seed, if any.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub seed: Option<u64>,
    /// Task success, if known.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub success: Option<bool>,
}

/// The manifest.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Manifest {
    /// [`MANIFEST_VERSION`].
    pub format_version: u32,
    /// The episodes, sorted by id.
    pub episodes: Vec<EpisodeEntry>,
}

/// Problems with a data set as a whole.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum DatasetError {
    /// The manifest could not be read or written.
    #[error("{}: {source}", file.display())]
    Io {
        /// The file.
        file: PathBuf,
        /// The cause.
        source: std::io::Error,
    },
    /// The manifest does not parse.
    #[error("{}: {source}", file.display())]
    Json {
        /// The file.
        file: PathBuf,
        /// The cause.
        source: serde_json::Error,
    },
    /// The manifest's version is not supported.
    #[error("{}: manifest format_version {found}, this build reads {MANIFEST_VERSION}", file.display())]
    Version {
        /// The file.
        file: PathBuf,
        /// The version found.
        found: u32,
    },
    /// Two entries share an id.
    #[error("{}: episode id {id:?} appears twice", file.display())]
    DuplicateId {
        /// The manifest.
        file: PathBuf,
        /// The id.
        id: String,
    },
    /// An entry's file does not exist.
    #[error("{}: episode {id:?}: file {} does not exist", file.display(), episode_file.display())]
    MissingFile {
        /// The manifest.
        file: PathBuf,
        /// The episode.
        id: String,
        /// The missing file.
        episode_file: PathBuf,
    },
    /// A failure episode is in a training split.
    #[error(
        "episode {id:?} is a failure ({fault_mode}) but is in the {split} split; train and val must be nominal only"
    )]
    FailureInTraining {
        /// The episode.
        id: String,
        /// Its fault.
        fault_mode: String,
        /// The split.
        split: &'static str,
    },
    /// An episode file could not be read while indexing.
    #[error(transparent)]
    Episode(#[from] EpisodeError),
}

/// A data set folder and its manifest.
#[derive(Debug, Clone)]
pub struct Dataset {
    dir: PathBuf,
    /// The manifest.
    pub manifest: Manifest,
}

impl Dataset {
    /// Opens `dir/manifest.json` and checks ids and files.
    pub fn open(dir: &Path) -> Result<Self, DatasetError> {
        let file = dir.join(MANIFEST_FILE);
        let text = std::fs::read_to_string(&file).map_err(|source| DatasetError::Io { file: file.clone(), source })?;
        let manifest: Manifest =
            serde_json::from_str(&text).map_err(|source| DatasetError::Json { file: file.clone(), source })?;
        if manifest.format_version != MANIFEST_VERSION {
            return Err(DatasetError::Version { file, found: manifest.format_version });
        }
        let mut ids = BTreeSet::new();
        for e in &manifest.episodes {
            if !ids.insert(e.id.clone()) {
                return Err(DatasetError::DuplicateId { file, id: e.id.clone() });
            }
            let path = dir.join(&e.file);
            if !path.exists() {
                return Err(DatasetError::MissingFile { file, id: e.id.clone(), episode_file: path });
            }
        }
        Ok(Self { dir: dir.to_path_buf(), manifest })
    }

    /// Builds a manifest from every `*.mcap` under `dir/episodes` (for episodes written by
    /// other tools), keeping the splits of an existing manifest for episodes it already lists.
    /// Files that cannot be read are returned beside the data set, not fatal.
    pub fn index(dir: &Path) -> Result<(Self, Vec<EpisodeError>), DatasetError> {
        let old: BTreeMap<String, Option<Split>> = Dataset::open(dir)
            .map(|d| d.manifest.episodes.into_iter().map(|e| (e.id, e.split)).collect())
            .unwrap_or_default();
        let ep_dir = dir.join(EPISODES_DIR);
        let io = |source| DatasetError::Io { file: ep_dir.clone(), source };
        let mut files = Vec::new();
        for entry in std::fs::read_dir(&ep_dir).map_err(io)? {
            let path = entry.map_err(io)?.path();
            if path.extension().is_some_and(|x| x == "mcap") {
                files.push(path);
            }
        }
        files.sort();
        let mut episodes = Vec::new();
        let mut errors = Vec::new();
        for path in files {
            match EpisodeReader::open(&path) {
                Ok(r) => {
                    let steps = r.steps().filter(Result::is_ok).count() as u64;
                    let rel = path.strip_prefix(dir).unwrap_or(&path).to_string_lossy().into_owned();
                    let mut e = entry(r.meta(), rel, steps);
                    e.split = old.get(&e.id).copied().flatten();
                    episodes.push(e);
                }
                Err(err) => errors.push(err),
            }
        }
        episodes.sort_by(|a, b| a.id.cmp(&b.id));
        let mut seen = BTreeSet::new();
        for e in &episodes {
            if !seen.insert(e.id.clone()) {
                return Err(DatasetError::DuplicateId { file: ep_dir, id: e.id.clone() });
            }
        }
        Ok((Self { dir: dir.to_path_buf(), manifest: Manifest { format_version: MANIFEST_VERSION, episodes } }, errors))
    }

    /// A new, empty data set in `dir` (not yet written).
    pub fn new(dir: &Path) -> Self {
        Self { dir: dir.to_path_buf(), manifest: Manifest { format_version: MANIFEST_VERSION, episodes: Vec::new() } }
    }

    /// The data set in `dir` to add episodes to, its `episodes/` folder made: the one there,
    /// or a new, empty one (the manifest not yet written) where `dir` has no manifest.
    pub fn open_or_new(dir: &Path) -> Result<Self, DatasetError> {
        let episodes = dir.join(EPISODES_DIR);
        std::fs::create_dir_all(&episodes).map_err(|source| DatasetError::Io { file: episodes, source })?;
        if dir.join(MANIFEST_FILE).exists() { Self::open(dir) } else { Ok(Self::new(dir)) }
    }

    /// The folder.
    pub fn dir(&self) -> &Path {
        &self.dir
    }

    /// Path of an entry's episode file.
    pub fn path_of(&self, e: &EpisodeEntry) -> PathBuf {
        self.dir.join(&e.file)
    }

    /// Path where an episode of this id is written.
    pub fn episode_path(&self, id: &str) -> PathBuf {
        self.dir.join(EPISODES_DIR).join(format!("{id}.mcap"))
    }

    /// Writes `manifest.json` (atomically, via a temporary file).
    pub fn save(&mut self) -> Result<(), DatasetError> {
        self.manifest.episodes.sort_by(|a, b| a.id.cmp(&b.id));
        let file = self.dir.join(MANIFEST_FILE);
        let tmp = self.dir.join(format!("{MANIFEST_FILE}.tmp"));
        let text = serde_json::to_string_pretty(&self.manifest).expect("a manifest serialises") + "\n";
        std::fs::write(&tmp, text).map_err(|source| DatasetError::Io { file: tmp.clone(), source })?;
        std::fs::rename(&tmp, &file).map_err(|source| DatasetError::Io { file, source })
    }

    /// Episodes of a split.
    pub fn split(&self, split: Split) -> impl Iterator<Item = &EpisodeEntry> {
        self.manifest.episodes.iter().filter(move |e| e.split == Some(split))
    }

    /// Refuses a data set with a failure episode in train or val.
    pub fn check_training_splits(&self) -> Result<(), DatasetError> {
        for e in &self.manifest.episodes {
            if let (Label::Failure, Some(s @ (Split::Train | Split::Val))) = (e.label, e.split) {
                return Err(DatasetError::FailureInTraining {
                    id: e.id.clone(),
                    fault_mode: e.fault_mode.clone(),
                    split: s.as_str(),
                });
            }
        }
        Ok(())
    }

    /// Assigns splits: nominal episodes in the proportions `weights` (train, val, calibration,
    /// evaluation), shuffled by `seed`; failures to evaluation. Deterministic.
    pub fn assign_splits(&mut self, weights: [f64; 4], seed: u64) {
        let mut nominal: Vec<usize> =
            (0..self.manifest.episodes.len()).filter(|&i| self.manifest.episodes[i].label == Label::Nominal).collect();
        // The same seed and ids give the same split.
        SplitMix64::new(seed).shuffle(&mut nominal);
        let counts = apportion(nominal.len(), weights);
        let mut k = 0;
        for (split, &n) in Split::ALL.iter().zip(&counts) {
            for &i in &nominal[k..k + n] {
                self.manifest.episodes[i].split = Some(*split);
            }
            k += n;
        }
        for e in &mut self.manifest.episodes {
            if e.label == Label::Failure {
                e.split = Some(Split::Evaluation);
            }
        }
    }
}

/// The paper's Push-T proportions for nominal episodes: 1028 train, 128 val, 512 held out
/// (split evenly into calibration and evaluation).
pub const PAPER_PROPORTIONS: [f64; 4] = [1028.0, 128.0, 256.0, 256.0];

/// The manifest line for an episode.
pub fn entry(meta: &EpisodeMeta, file: String, steps: u64) -> EpisodeEntry {
    EpisodeEntry {
        id: meta.episode_id.to_string(),
        file,
        label: meta.label,
        fault_mode: meta.fault_mode.clone(),
        fault_onset_step: meta.fault_onset_step,
        first_evidence_step: meta.first_evidence_step,
        split: None,
        steps,
        fps: meta.fps,
        seed: meta.seed,
        success: meta.success,
    }
}

/// Splits `n` items by `weights` with largest remainders (counts sum to `n`).
pub fn apportion(n: usize, weights: [f64; 4]) -> [usize; 4] {
    let total: f64 = weights.iter().sum();
    let exact: Vec<f64> = weights.iter().map(|w| n as f64 * w / total).collect();
    let mut counts = [0usize; 4];
    for (c, e) in counts.iter_mut().zip(&exact) {
        *c = e.floor() as usize;
    }
    let mut order: Vec<usize> = (0..4).collect();
    order.sort_by(|&a, &b| (exact[b] - exact[b].floor()).total_cmp(&(exact[a] - exact[a].floor())).then(a.cmp(&b)));
    let mut left = n - counts.iter().sum::<usize>();
    for i in order {
        if left == 0 {
            break;
        }
        counts[i] += 1;
        left -= 1;
    }
    counts
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn apportion_by_hand() {
        assert_eq!(apportion(1668, PAPER_PROPORTIONS), [1028, 128, 256, 256].map(|x: i32| x as usize));
        // 20 nominal at 1028:128:256:256 -> 12.3, 1.5, 3.0, 3.0 -> 12, 2, 3, 3 (largest remainder)
        assert_eq!(apportion(20, PAPER_PROPORTIONS), [12, 2, 3, 3]);
        assert_eq!(apportion(0, PAPER_PROPORTIONS), [0, 0, 0, 0]);
    }

    fn ds(n_nominal: usize, n_fail: usize) -> Dataset {
        let mut d = Dataset::new(Path::new("/nonexistent"));
        for i in 0..n_nominal + n_fail {
            let failure = i >= n_nominal;
            d.manifest.episodes.push(EpisodeEntry {
                id: format!("ep{i:03}"),
                file: format!("episodes/ep{i:03}.mcap"),
                label: if failure { Label::Failure } else { Label::Nominal },
                fault_mode: if failure { "friction-zero".into() } else { "none".into() },
                fault_onset_step: None,
                first_evidence_step: None,
                split: None,
                steps: 10,
                fps: 10.0,
                seed: None,
                success: None,
            });
        }
        d
    }

    #[test]
    fn open_or_new_starts_a_data_set_and_then_opens_it() {
        let dir = tempfile::tempdir().unwrap();
        let out = dir.path().join("data");
        let mut d = Dataset::open_or_new(&out).unwrap();
        assert!(d.manifest.episodes.is_empty() && out.join(EPISODES_DIR).is_dir());
        d.manifest.episodes = ds(2, 1).manifest.episodes;
        for e in &d.manifest.episodes {
            std::fs::write(out.join(&e.file), b"").unwrap();
        }
        d.save().unwrap();
        assert_eq!(Dataset::open_or_new(&out).unwrap().manifest.episodes.len(), 3);
    }

    #[test]
    fn splits_are_deterministic_and_never_train_on_failures() {
        let mut a = ds(40, 10);
        let mut b = ds(40, 10);
        a.assign_splits(PAPER_PROPORTIONS, 3);
        b.assign_splits(PAPER_PROPORTIONS, 3);
        assert_eq!(a.manifest, b.manifest);
        a.check_training_splits().unwrap();
        assert_eq!(a.split(Split::Evaluation).filter(|e| e.label == Label::Failure).count(), 10);
        let counts: Vec<usize> =
            Split::ALL.iter().map(|s| a.split(*s).filter(|e| e.label == Label::Nominal).count()).collect();
        assert_eq!(counts, apportion(40, PAPER_PROPORTIONS).to_vec());
        let mut c = ds(40, 10);
        c.assign_splits(PAPER_PROPORTIONS, 4);
        assert_ne!(a.manifest, c.manifest, "another seed shuffles differently");
        a.manifest.episodes[45].split = Some(Split::Train);
        assert!(matches!(a.check_training_splits(), Err(DatasetError::FailureInTraining { .. })));
    }

    #[test]
    fn a_seed_gives_the_split_computed_by_hand() {
        // Seed 42 shuffles indices 0..6 to [4, 3, 0, 2, 5, 1] (SplitMix64 Fisher-Yates, computed
        // in Python); weights 1:1:1:3 take one each for train, val, calibration, the rest for
        // evaluation.
        let mut d = ds(6, 0);
        d.assign_splits([1.0, 1.0, 1.0, 3.0], 42);
        let ids = |s: Split| d.split(s).map(|e| e.id.as_str()).collect::<Vec<_>>();
        assert_eq!(ids(Split::Train), ["ep004"]);
        assert_eq!(ids(Split::Val), ["ep003"]);
        assert_eq!(ids(Split::Calibration), ["ep000"]);
        assert_eq!(ids(Split::Evaluation), ["ep001", "ep002", "ep005"]);
    }
}
