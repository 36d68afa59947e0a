//! Training an ensemble: K members of one config, each from its own seed into its own model
//! directory, resumable member by member, listed in `ensemble.json` ([`crate::ensemble`]).
//! One member is trained into the directory itself, as a single model.

use std::path::Path;

use crate::TrainData;
use crate::card::ModelCard;
use crate::ensemble::{ENSEMBLE_FILE, EnsembleCard, MemberEntry};
use crate::error::{ModelError, TrainError};
use crate::train::{TrainConfig, TrainEvent, TrainOutcome, train};

/// Progress of [`train_ensemble`], for the caller's bars and plots.
#[derive(Debug)]
#[non_exhaustive]
pub enum MemberEvent<'a> {
    /// A member already trained in a resumed ensemble is kept as it is.
    Kept {
        /// Its index.
        member: usize,
        /// Its seed.
        seed: u64,
    },
    /// A member starts (or continues) training.
    Started {
        /// Its index.
        member: usize,
        /// Its seed.
        seed: u64,
    },
    /// One of the member's training events.
    Train {
        /// Its index.
        member: usize,
        /// The event.
        event: &'a TrainEvent,
    },
    /// A member finished training.
    Finished {
        /// Its index.
        member: usize,
        /// What it produced.
        outcome: &'a TrainOutcome,
    },
}

/// The directory name of member `k`.
pub fn member_dir_name(k: usize) -> String {
    format!("member-{k}")
}

/// Trains `members` world models with `cfg` into `out`: member `k` from seed `cfg.seed + k`
/// into `out/member-<k>` (one member: into `out` itself), then writes the ensemble card. With
/// `cfg.resume`, members whose training stopped are kept and the rest continue; without it, a
/// folder that already holds an ensemble is refused. Returns every member's card, in order.
pub fn train_ensemble(
    cfg: &TrainConfig,
    members: usize,
    out: &Path,
    data: &TrainData,
    progress: &mut dyn FnMut(MemberEvent<'_>),
) -> Result<Vec<ModelCard>, TrainError> {
    if members == 0 {
        return Err(TrainError::BadSetting { field: "members", problem: "must be at least 1" });
    }
    let one = |member: usize, seed: u64, dir: &Path, progress: &mut dyn FnMut(MemberEvent<'_>)| {
        progress(MemberEvent::Started { member, seed });
        let member_cfg = TrainConfig { seed, checkpoint_dir: Some(dir.to_path_buf()), ..cfg.clone() };
        let outcome = train(member_cfg, data, &mut |event| progress(MemberEvent::Train { member, event }))?;
        progress(MemberEvent::Finished { member, outcome: &outcome });
        Ok::<_, TrainError>(outcome.card)
    };
    if members == 1 {
        return Ok(vec![one(0, cfg.seed, out, progress)?]);
    }
    if !cfg.resume && out.join(ENSEMBLE_FILE).exists() {
        return Err(TrainError::CheckpointExists { dir: out.to_path_buf() });
    }
    std::fs::create_dir_all(out).map_err(|source| ModelError::Io { file: out.to_path_buf(), source })?;
    let mut entries = Vec::with_capacity(members);
    let mut cards = Vec::with_capacity(members);
    for k in 0..members {
        let (dir, seed) = (member_dir_name(k), cfg.seed + k as u64);
        let path = out.join(&dir);
        let done = ModelCard::read(&path).ok().filter(|c| c.stopped.is_some());
        let card = match done {
            Some(card) if cfg.resume => {
                // Kept only on latents of the encoder it was trained on (else the nominal
                // statistics fitted next read latents of another shape).
                card.check_encoder(&data.encoder)?;
                progress(MemberEvent::Kept { member: k, seed });
                card
            }
            _ => one(k, seed, &path, progress)?,
        };
        cards.push(card);
        entries.push(MemberEntry { dir, seed });
    }
    EnsembleCard { format_version: 1, members: entries }.write(out)?;
    Ok(cards)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::Curriculum;
    use crate::synthetic;

    fn tiny() -> (TrainConfig, TrainData) {
        let model = crate::net::tests::tiny();
        let shape = crate::DataShape::of_config(&model);
        let ep = |seed| Box::new(synthetic::blob_episode(shape, 12, seed)) as Box<dyn crate::EpisodeSource>;
        let encoder = wmwatch_latents::EncoderIdentity {
            name: "synthetic".into(),
            hash: "0".into(),
            input: [32, 48],
            latent: [2, 4, 6],
        };
        let data = TrainData { train: vec![ep(1), ep(2)], val: vec![ep(3)], dataset: "synthetic".into(), encoder };
        let cfg = TrainConfig {
            model,
            max_epochs: 1,
            samples_per_epoch: Some(16),
            val_samples: Some(8),
            batch_size: 8,
            curriculum: Curriculum { start_horizon: 1, double_every: 100, max_horizon: 1 },
            ..TrainConfig::default()
        };
        (cfg, data)
    }

    #[test]
    fn members_get_consecutive_seeds_and_a_resume_keeps_the_trained_ones() {
        let (cfg, data) = tiny();
        let dir = tempfile::tempdir().unwrap();
        let cfg = TrainConfig { seed: 7, ..cfg };
        let mut started = Vec::new();
        let cards = train_ensemble(&cfg, 2, dir.path(), &data, &mut |e| {
            if let MemberEvent::Started { member, seed } = e {
                started.push((member, seed));
            }
        })
        .unwrap();
        assert_eq!(started, [(0, 7), (1, 8)]);
        assert_eq!(cards.len(), 2);
        let card = EnsembleCard::read(dir.path()).unwrap();
        let listed: Vec<(&str, u64)> = card.members.iter().map(|m| (m.dir.as_str(), m.seed)).collect();
        assert_eq!(listed, [("member-0", 7), ("member-1", 8)]);
        // Again without resume: refused, the ensemble is left alone.
        let again = train_ensemble(&cfg, 2, dir.path(), &data, &mut |_| {});
        assert!(matches!(again, Err(TrainError::CheckpointExists { .. })), "{again:?}");
        // With resume: both members are done, both kept, nothing trained.
        let mut kept = 0;
        let resumed = TrainConfig { resume: true, ..cfg.clone() };
        let cards2 = train_ensemble(&resumed, 2, dir.path(), &data, &mut |e| {
            kept += usize::from(matches!(e, MemberEvent::Kept { .. }));
            assert!(!matches!(e, MemberEvent::Started { .. }));
        })
        .unwrap();
        assert_eq!(kept, 2);
        assert_eq!(cards2, cards);
        // A resume on latents of another encoder is refused, naming both; nothing is kept.
        let mut other = tiny().1;
        other.encoder.name = "other".into();
        let e = train_ensemble(&resumed, 2, dir.path(), &other, &mut |e| {
            assert!(!matches!(e, MemberEvent::Kept { .. }), "kept a member of another encoder");
        })
        .unwrap_err();
        assert!(matches!(e, TrainError::Model(ModelError::EncoderMismatch { .. })), "{e:?}");
    }

    #[test]
    fn one_member_is_a_single_model_in_the_folder_itself() {
        let (cfg, data) = tiny();
        let dir = tempfile::tempdir().unwrap();
        train_ensemble(&cfg, 1, dir.path(), &data, &mut |_| {}).unwrap();
        assert!(ModelCard::read(dir.path()).is_ok());
        assert!(!dir.path().join(ENSEMBLE_FILE).exists());
        assert!(train_ensemble(&cfg, 0, dir.path(), &data, &mut |_| {}).is_err());
    }
}
