//! The methods by name: what `wmwatch baseline train --method` takes, what a card records and
//! what `scores.json` calls each score. Names only: the methods themselves are their modules,
//! and the registry (`Baseline`) picks one at run time.

use std::fmt;
use std::str::FromStr;

use serde::{Deserialize, Serialize};

/// A baseline method, by the name `wmwatch train --method` takes.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
#[non_exhaustive]
pub enum Method {
    /// SPARC: spectral arc length of the speed profile.
    Sparc,
    /// PCA K-means: distance to the nearest centroid in PCA space.
    PcaKmeans,
    /// logpZO: flow-matching zero-order score.
    Logpzo,
    /// AE reconstruction error: a convolutional autoencoder's mean squared error on the frames.
    AeRecon,
    /// AE z-sim: the same autoencoder's embedding, distance to the nearest nominal embedding.
    AeZsim,
}

impl Method {
    /// Every method this crate has.
    pub const ALL: [Method; 5] = [Method::Sparc, Method::PcaKmeans, Method::Logpzo, Method::AeRecon, Method::AeZsim];

    /// The name on the command line and in the card: `sparc`, `pca-kmeans`, `logpzo`,
    /// `ae-recon`, `ae-zsim`.
    pub fn name(self) -> &'static str {
        match self {
            Self::Sparc => "sparc",
            Self::PcaKmeans => "pca-kmeans",
            Self::Logpzo => "logpzo",
            Self::AeRecon => "ae-recon",
            Self::AeZsim => "ae-zsim",
        }
    }

    /// Whether the method scores camera images ([`StepInput::images`]) rather than latents.
    pub fn needs_frames(self) -> bool {
        matches!(self, Self::AeRecon | Self::AeZsim)
    }

    /// The score's name in `scores.json` (snake case, like `wm_uncertainty` and `random`).
    pub fn score_name(self) -> &'static str {
        match self {
            Self::Sparc => "sparc",
            Self::PcaKmeans => "pca_kmeans",
            Self::Logpzo => "logpzo",
            Self::AeRecon => "ae_recon",
            Self::AeZsim => "ae_zsim",
        }
    }
}

impl fmt::Display for Method {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

/// A method name that is not one of [`Method::ALL`].
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("unknown baseline method {name:?} (known: sparc, pca-kmeans, logpzo, ae-recon, ae-zsim)")]
pub struct UnknownMethod {
    /// The name given.
    pub name: String,
}

impl FromStr for Method {
    type Err = UnknownMethod;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        Method::ALL.into_iter().find(|m| m.name() == s).ok_or_else(|| UnknownMethod { name: s.to_string() })
    }
}
