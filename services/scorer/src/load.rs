//! Loading at start-up: the world model (one or an ensemble), checked against the configured
//! encoder, and the baselines, checked against the model.

use anyhow::Context;
use wmwatch_baselines::{Baseline, NonConformity};
use wmwatch_dataset::latent_cache;
use wmwatch_model::Ensemble;

use crate::SCORE_NAMES;
use crate::config::{ScorerConfig, ScoringPath};

/// The hash a model card records (hex), as the number latent headers carry; at start-up.
fn parse_hash(hex: &str) -> Option<u64> {
    u64::from_str_radix(hex, 16).ok()
}

/// Loads the model (one or an ensemble) and checks it against the configured encoder.
pub fn load(config: &ScorerConfig) -> anyhow::Result<(Ensemble, Option<u64>, u64)> {
    let (model, cards) =
        Ensemble::load(&config.model).with_context(|| format!("cannot load the model {}", config.model.display()))?;
    let model = model
        .with_engine(config.scoring_path != ScoringPath::Candle)?
        .with_bf16(config.scoring_path == ScoringPath::EngineBf16)?;
    let card = &cards[0];
    let encoder_hash = parse_hash(&card.encoder.hash);
    if let Some(enc) = &config.encoder {
        let path = wmwatch_encoder_config::model_path(enc)?;
        let bytes = std::fs::read(&path).with_context(|| format!("encoder {}", path.display()))?;
        let hash = latent_cache::fnv1a_hex(&bytes);
        anyhow::ensure!(
            hash == card.encoder.hash,
            "model {} was trained on latents of encoder {} ({}), but the tokenizer runs {} ({hash}); retrain or change encoder",
            config.model.display(),
            card.encoder.name,
            card.encoder.hash,
            path.display()
        );
    }
    let hash = wmwatch_model::model_hash(&config.model)
        .with_context(|| format!("cannot hash the model {}", config.model.display()))?;
    Ok((model, encoder_hash, hash))
}

/// Loads the configured baselines and checks each against the model: latents of the same
/// encoder, a score name of its own.
pub fn load_baselines(config: &ScorerConfig) -> anyhow::Result<Vec<Baseline>> {
    let (_, cards) =
        Ensemble::load(&config.model).with_context(|| format!("cannot load the model {}", config.model.display()))?;
    let encoder = &cards[0].encoder;
    let mut out: Vec<Baseline> = Vec::new();
    for dir in &config.baselines {
        let b = Baseline::load(dir).with_context(|| format!("baseline {}", dir.display()))?;
        let (method, card) = (b.method(), b.card());
        anyhow::ensure!(
            card.encoder.hash == encoder.hash,
            "baseline {}: trained on latents of encoder {} ({}), the model on {} ({})",
            dir.display(),
            card.encoder.name,
            card.encoder.hash,
            encoder.name,
            encoder.hash
        );
        let name = method.score_name();
        anyhow::ensure!(
            !SCORE_NAMES.contains(&name) && !out.iter().any(|o| o.method().score_name() == name),
            "baseline {}: a second score named {name}",
            dir.display()
        );
        out.push(b);
    }
    Ok(out)
}
