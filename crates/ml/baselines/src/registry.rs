//! The registry: every method by name, for callers that choose one at run time (the CLI's
//! `wmwatch baseline train`, `score`/`calibrate`/`eval --baseline`, `eval --methods all`, and
//! the scorer service). [`MethodConfig`] is a method with its typed settings, [`Baseline`] any
//! trained method, dispatching to it through [`NonConformity`]. No method imports this module:
//! each sits behind the trait alone.

use std::path::Path;

use serde::{Deserialize, Serialize};
use wmwatch_model::TrainData;

use crate::autoencoder::{AeConfig, AeRecon, AeZsim, FrameData};
use crate::card::{BaselineCard, CardConfig, EpochLoss};
use crate::error::{DirError, ScoreError, TrainError};
use crate::logpzo::{Logpzo, LogpzoConfig};
use crate::method::Method;
use crate::nonconformity::{NonConformity, StepInput, from_card};
use crate::pca_kmeans::{PcaKMeans, PcaKMeansConfig};
use crate::sparc::{Sparc, SparcConfig, SparcState};

/// A method and its settings.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "method", content = "settings", rename_all = "kebab-case")]
#[non_exhaustive]
pub enum MethodConfig {
    /// SPARC.
    Sparc(SparcConfig),
    /// PCA K-means.
    PcaKmeans(PcaKMeansConfig),
    /// logpZO.
    Logpzo(LogpzoConfig),
    /// AE reconstruction error.
    AeRecon(AeConfig),
    /// AE z-sim.
    AeZsim(AeConfig),
}

impl MethodConfig {
    /// The method.
    pub fn method(&self) -> Method {
        match self {
            Self::Sparc(_) => Method::Sparc,
            Self::PcaKmeans(_) => Method::PcaKmeans,
            Self::Logpzo(_) => Method::Logpzo,
            Self::AeRecon(_) => Method::AeRecon,
            Self::AeZsim(_) => Method::AeZsim,
        }
    }

    /// The method's default settings.
    pub fn default_for(method: Method) -> Self {
        match method {
            Method::Sparc => Self::Sparc(SparcConfig::default()),
            Method::PcaKmeans => Self::PcaKmeans(PcaKMeansConfig::default()),
            Method::Logpzo => Self::Logpzo(LogpzoConfig::default()),
            Method::AeRecon => Self::AeRecon(AeConfig::default()),
            Method::AeZsim => Self::AeZsim(AeConfig::default()),
        }
    }

    /// As a card holds it.
    pub fn to_card(&self) -> CardConfig {
        match self {
            Self::Sparc(c) => CardConfig::new(self.method(), c),
            Self::PcaKmeans(c) => CardConfig::new(self.method(), c),
            Self::Logpzo(c) => CardConfig::new(self.method(), c),
            Self::AeRecon(c) | Self::AeZsim(c) => CardConfig::new(self.method(), c),
        }
    }

    /// From a card's method and settings.
    pub fn from_card(config: &CardConfig) -> Result<Self, serde_json::Error> {
        Ok(match config.method {
            Method::Sparc => Self::Sparc(config.settings()?),
            Method::PcaKmeans => Self::PcaKmeans(config.settings()?),
            Method::Logpzo => Self::Logpzo(config.settings()?),
            Method::AeRecon => Self::AeRecon(config.settings()?),
            Method::AeZsim => Self::AeZsim(config.settings()?),
        })
    }
}

/// Why a setting cannot be set.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum SettingError {
    /// The method has no setting of that name.
    #[error("{method} has no such setting (it has {})", known.join(", "))]
    Unknown {
        /// The method.
        method: Method,
        /// Its settings.
        known: Vec<String>,
    },
    /// The value does not fit the setting.
    #[error(transparent)]
    Value(#[from] serde_json::Error),
}

impl MethodConfig {
    /// This config with one setting `key` replaced by `value`: JSON (`4`, `[4,4,4]`, `true`),
    /// or else a bare word taken as a string. An unknown key, or a value of the wrong type or
    /// out of what the setting's type holds, is an error.
    pub fn with_setting(&self, key: &str, value: &str) -> Result<Self, SettingError> {
        let mut json = serde_json::to_value(self)?;
        let settings =
            json.get_mut("settings").and_then(serde_json::Value::as_object_mut).expect("a config has its settings");
        if !settings.contains_key(key) {
            return Err(SettingError::Unknown { method: self.method(), known: settings.keys().cloned().collect() });
        }
        let value = serde_json::from_str(value).unwrap_or_else(|_| serde_json::Value::String(value.into()));
        settings.insert(key.to_string(), value);
        Ok(serde_json::from_value(json)?)
    }
}

/// Any method, chosen at run time.
#[derive(Debug)]
#[non_exhaustive]
pub enum Baseline {
    /// SPARC.
    Sparc(Sparc),
    /// PCA K-means.
    PcaKmeans(PcaKMeans),
    /// logpZO.
    Logpzo(Logpzo),
    /// AE reconstruction error.
    AeRecon(AeRecon),
    /// AE z-sim.
    AeZsim(AeZsim),
}

/// A stream of any method (made by [`Baseline::new_state`]).
#[derive(Debug, Clone)]
#[non_exhaustive]
pub enum BaselineState {
    /// SPARC's window of speeds.
    Sparc(SparcState),
    /// A method that scores each step on its own.
    Stateless(Method),
}

impl Baseline {
    /// Trains the method `config` names on the nominal `data`; `progress` hears of each epoch
    /// of an iterative method.
    pub fn train(
        config: &MethodConfig,
        data: &TrainData,
        progress: &mut dyn FnMut(&EpochLoss),
    ) -> Result<Self, TrainError> {
        Ok(match config {
            MethodConfig::Sparc(c) => Self::Sparc(Sparc::train(c, data)?),
            MethodConfig::PcaKmeans(c) => Self::PcaKmeans(PcaKMeans::train(c, data)?),
            MethodConfig::Logpzo(c) => Self::Logpzo(Logpzo::train(c, data, progress)?),
            MethodConfig::AeRecon(_) | MethodConfig::AeZsim(_) => {
                return Err(TrainError::NeedsFrames { method: config.method() });
            }
        })
    }

    /// Trains a method in pixel space ([`Method::needs_frames`]) on the nominal `frames`;
    /// `progress` hears of each epoch.
    pub fn train_on_frames(
        config: &MethodConfig,
        frames: &FrameData,
        progress: &mut dyn FnMut(&EpochLoss),
    ) -> Result<Self, TrainError> {
        Ok(match config {
            MethodConfig::AeRecon(c) => Self::AeRecon(AeRecon::train(c, frames, progress)?),
            MethodConfig::AeZsim(c) => Self::AeZsim(AeZsim::train(c, frames, progress)?),
            _ => return Err(TrainError::NeedsLatents { method: config.method() }),
        })
    }

    /// Loads a method directory, whichever method its card names.
    pub fn load(dir: &Path) -> Result<Self, DirError> {
        let card = BaselineCard::load(dir)?;
        Ok(match card.method() {
            Method::Sparc => Self::Sparc(from_card(card, dir)?),
            Method::PcaKmeans => Self::PcaKmeans(from_card(card, dir)?),
            Method::Logpzo => Self::Logpzo(from_card(card, dir)?),
            Method::AeRecon => Self::AeRecon(from_card(card, dir)?),
            Method::AeZsim => Self::AeZsim(from_card(card, dir)?),
        })
    }
}

impl NonConformity for Baseline {
    type State = BaselineState;

    fn card(&self) -> &BaselineCard {
        match self {
            Self::Sparc(m) => m.card(),
            Self::PcaKmeans(m) => m.card(),
            Self::Logpzo(m) => m.card(),
            Self::AeRecon(m) => m.card(),
            Self::AeZsim(m) => m.card(),
        }
    }

    fn new_state(&self) -> BaselineState {
        match self {
            Self::Sparc(m) => BaselineState::Sparc(m.new_state()),
            Self::PcaKmeans(_) => BaselineState::Stateless(Method::PcaKmeans),
            Self::Logpzo(_) => BaselineState::Stateless(Method::Logpzo),
            Self::AeRecon(_) => BaselineState::Stateless(Method::AeRecon),
            Self::AeZsim(_) => BaselineState::Stateless(Method::AeZsim),
        }
    }

    fn step(&self, state: &mut BaselineState, input: &StepInput<'_>) -> Result<Option<f64>, ScoreError> {
        match (self, state) {
            (Self::Sparc(m), BaselineState::Sparc(s)) => m.step(s, input),
            (Self::PcaKmeans(m), BaselineState::Stateless(Method::PcaKmeans)) => m.step(&mut (), input),
            (Self::Logpzo(m), BaselineState::Stateless(Method::Logpzo)) => m.step(&mut (), input),
            (Self::AeRecon(m), BaselineState::Stateless(Method::AeRecon)) => m.step(&mut (), input),
            (Self::AeZsim(m), BaselineState::Stateless(Method::AeZsim)) => m.step(&mut (), input),
            (m, s) => Err(ScoreError::ForeignState { method: m.method(), state: format!("{s:?}") }),
        }
    }

    fn save(&self, dir: &Path) -> Result<(), DirError> {
        match self {
            Self::Sparc(m) => m.save(dir),
            Self::PcaKmeans(m) => m.save(dir),
            Self::Logpzo(m) => m.save(dir),
            Self::AeRecon(m) => m.save(dir),
            Self::AeZsim(m) => m.save(dir),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_method_config_is_written_as_its_card_holds_it() {
        for method in Method::ALL {
            let config = MethodConfig::default_for(method);
            assert_eq!(config.method(), method);
            let card = config.to_card();
            assert_eq!(card.method, method);
            // The CLI's `--set` edits the serialised MethodConfig: the same JSON as the card's.
            assert_eq!(serde_json::to_value(&config).unwrap(), serde_json::to_value(&card).unwrap(), "{method}");
            assert_eq!(MethodConfig::from_card(&card).unwrap(), config, "{method}");
        }
        let json = serde_json::to_value(MethodConfig::default_for(Method::PcaKmeans)).unwrap();
        assert_eq!(json["method"], "pca-kmeans");
        assert!(json["settings"].is_object(), "{json}");
    }

    #[test]
    fn one_setting_is_replaced_or_the_error_says_why() {
        let config = MethodConfig::default_for(Method::Logpzo);
        let MethodConfig::Logpzo(set) = config.with_setting("epochs", "4").unwrap() else { unreachable!() };
        let MethodConfig::Logpzo(default) = &config else { unreachable!() };
        assert_eq!(set, LogpzoConfig { epochs: 4, ..default.clone() });
        let MethodConfig::AeRecon(ae) =
            MethodConfig::default_for(Method::AeRecon).with_setting("channels", "[4,4,4]").unwrap()
        else {
            unreachable!()
        };
        assert_eq!(ae.channels, [4, 4, 4]);
        let e = config.with_setting("widht", "3").unwrap_err();
        assert!(e.to_string().starts_with("logpzo has no such setting (it has "), "{e}");
        assert!(e.to_string().contains("epochs"), "{e}");
        assert!(matches!(config.with_setting("epochs", "many"), Err(SettingError::Value(_))));
        assert!(matches!(config.with_setting("epochs", "-1"), Err(SettingError::Value(_))));
    }

    #[test]
    fn settings_of_another_method_do_not_read() {
        let mut card = MethodConfig::default_for(Method::Sparc).to_card();
        card.method = Method::Logpzo;
        assert!(MethodConfig::from_card(&card).is_err(), "SPARC's settings are no logpZO settings");
    }
}
