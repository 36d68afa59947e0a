//! PCA K-means (after Liu et al. 2024): the step's latents projected onto their first principal
//! components, K-means in that space, and the score: the Euclidean distance to the nearest
//! centroid, `min_c ||P(z) - mu_c||`. PCA and K-means are linfa's (`linfa-reduction`,
//! `linfa-clustering` 0.8); scoring applies the fitted mean, components and centroids with
//! plain loops, so the live path needs no `ndarray`.
//!
//! The paper's variant fits two clusters on nominal **and failure** data. This one sees only
//! the nominal training steps (the same data every other method is trained on), with
//! [`PcaKMeansConfig::clusters`] clusters (2 by default): a failure then lies far from every
//! nominal centroid instead of near a failure centroid.

use std::collections::BTreeMap;
use std::path::Path;
use std::time::Instant;

use linfa::DatasetBase;
use linfa::traits::{Fit, Predict};
use linfa_clustering::KMeans;
use linfa_reduction::Pca;
use ndarray::Array2;
use rand_xoshiro::Xoshiro256Plus;
use rand_xoshiro::rand_core::SeedableRng;
use serde::{Deserialize, Serialize};
use wmwatch_model::{EpisodeSource, TrainData};

use crate::card::{BaselineCard, CARD_FORMAT_VERSION, CardConfig, WEIGHTS_FILE, input_shape, steps_in};
use crate::error::{DirError, ScoreError, TrainError};
use crate::method::Method;
use crate::nearest::NearestIndex;
use crate::nonconformity::{NonConformity, StepInput, Stored};
use crate::weights::{self, Arrays, Values};

/// PCA K-means' settings.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct PcaKMeansConfig {
    /// Principal components kept.
    pub components: usize,
    /// K-means clusters.
    pub clusters: usize,
    /// At most this many training steps are fitted on (every `ceil(S / max_samples)`-th step):
    /// bounds the SVD's cost, which dominates training (measured: 108 s for 5,000 steps of
    /// 2,304 random latents, 16 components, on the 2-core dev machine in a debug build, where
    /// linfa and ndarray are built at opt-level 1).
    pub max_samples: usize,
    /// K-means restarts (the best inertia wins).
    pub runs: usize,
    /// K-means iterations per run at most.
    pub max_iterations: u64,
    /// K-means convergence tolerance.
    pub tolerance: f64,
    /// Seed of K-means' initialisation (linfa's PCA seeds its own SVD with 42).
    pub seed: u64,
}

impl Default for PcaKMeansConfig {
    fn default() -> Self {
        Self {
            components: 16,
            clusters: 2,
            max_samples: 4_000,
            runs: 10,
            max_iterations: 300,
            tolerance: 1e-4,
            seed: 0,
        }
    }
}

impl PcaKMeansConfig {
    fn validate(&self, latent_len: usize) -> Result<(), TrainError> {
        let bad = |field, why: String| Err(TrainError::Config { method: "pca-kmeans", field, why });
        if self.components == 0 || self.components > latent_len {
            return bad(
                "components",
                format!("is {}, must be in 1..={latent_len} (the latent length)", self.components),
            );
        }
        if self.clusters == 0 {
            return bad("clusters", "is 0".into());
        }
        if self.max_samples == 0 || self.runs == 0 || self.max_iterations == 0 {
            return bad("max_samples, runs and max_iterations", "must be positive".into());
        }
        if !self.tolerance.is_finite() || self.tolerance <= 0.0 {
            return bad("tolerance", format!("is {}, must be positive", self.tolerance));
        }
        Ok(())
    }
}

/// PCA K-means as a non-conformity score.
#[derive(Debug)]
pub struct PcaKMeans {
    card: BaselineCard,
    /// The training mean `[D]`.
    mean: Vec<f64>,
    /// The principal components, row-major `[k, D]`.
    components: Vec<f64>,
    /// The centroids in PCA space.
    centroids: NearestIndex,
}

/// Every `stride`-th step of `episodes`' latents as rows of f64, with the stride that keeps at
/// most `max` rows.
fn latent_rows(episodes: &[Box<dyn EpisodeSource>], latent_len: usize, max: usize) -> (Array2<f64>, usize) {
    let total = steps_in(episodes);
    let stride = total.div_ceil(max).max(1);
    let mut values = Vec::with_capacity(total.div_ceil(stride) * latent_len);
    let mut i = 0usize;
    for e in episodes {
        for t in 0..e.steps() {
            if i.is_multiple_of(stride) {
                values.extend(e.latents(t).iter().map(|&v| f64::from(v)));
            }
            i += 1;
        }
    }
    let rows = values.len() / latent_len;
    (Array2::from_shape_vec((rows, latent_len), values).expect("rows of the latent length"), stride)
}

impl PcaKMeans {
    /// Fits PCA and then K-means on the nominal training steps' latents.
    pub fn train(config: &PcaKMeansConfig, data: &TrainData) -> Result<Self, TrainError> {
        let start = Instant::now();
        let input = input_shape(data, "pca-kmeans")?;
        config.validate(input.latent_len)?;
        let (records, stride) = latent_rows(&data.train, input.latent_len, config.max_samples);
        let needed = config.clusters.max(config.components + 1);
        if records.nrows() < needed {
            return Err(TrainError::NotEnoughData { method: "pca-kmeans", needed, found: records.nrows() });
        }
        let pca = Pca::params(config.components).fit(&DatasetBase::from(records.clone()))?;
        let projected: Array2<f64> = pca.predict(&records);
        let kmeans = KMeans::params_with_rng(config.clusters, Xoshiro256Plus::seed_from_u64(config.seed))
            .n_runs(config.runs)
            .max_n_iterations(config.max_iterations)
            .tolerance(config.tolerance)
            .fit(&DatasetBase::from(projected))?;

        // Fraction of the total variance the kept components explain (linfa's ratio is over
        // the kept components only).
        let n = records.nrows() as f64;
        let total_variance: f64 = records.var_axis(ndarray::Axis(0), 1.0).sum();
        let kept: f64 = pca.singular_values().iter().map(|s| s * s / (n - 1.0)).sum();
        let k = config.components;
        let d = input.latent_len;
        let mut m = Self {
            card: BaselineCard {
                format_version: CARD_FORMAT_VERSION,
                config: CardConfig::new(Method::PcaKmeans, config),
                dataset: data.dataset.clone(),
                encoder: data.encoder.clone(),
                input,
                param_count: d + k * d + config.clusters * k,
                train_steps: steps_in(&data.train),
                val_steps: steps_in(&data.val),
                training_seconds: 0.0,
                epochs: Vec::new(),
                summary: BTreeMap::from([
                    ("explained_variance_fraction".to_string(), kept / total_variance.max(f64::MIN_POSITIVE)),
                    ("kmeans_inertia".to_string(), kmeans.inertia()),
                    ("fitted_steps".to_string(), records.nrows() as f64),
                    ("step_stride".to_string(), stride as f64),
                ]),
                departures: vec![
                    "fitted on nominal training steps only (the paper's K-means also sees failure data)".into(),
                    "param_count counts fitted statistics (mean, components, centroids), not gradient-trained weights"
                        .into(),
                ],
            },
            mean: pca.mean().to_vec(),
            components: pca.components().iter().copied().collect(),
            centroids: NearestIndex::new(k, kmeans.centroids().iter().copied().collect())
                .expect("centroids of the component count"),
        };
        if !data.val.is_empty() {
            let mut sum = 0.0;
            for e in &data.val {
                for t in 0..e.steps() {
                    sum += m.distance(e.latents(t));
                }
            }
            m.card.summary.insert("val_mean_score".into(), sum / steps_in(&data.val).max(1) as f64);
        }
        m.card.training_seconds = start.elapsed().as_secs_f64();
        Ok(m)
    }

    /// The latents' coordinates in PCA space `[k]`.
    pub fn project(&self, latents: &[f32]) -> Vec<f64> {
        let d = self.mean.len();
        let centred: Vec<f64> = latents.iter().zip(&self.mean).map(|(&v, m)| f64::from(v) - m).collect();
        self.components.chunks_exact(d).map(|row| row.iter().zip(&centred).map(|(a, b)| a * b).sum()).collect()
    }

    /// The centroids, in PCA space.
    pub fn centroids(&self) -> &NearestIndex {
        &self.centroids
    }

    fn distance(&self, latents: &[f32]) -> f64 {
        self.centroids.nearest(&self.project(latents)).map_or(f64::INFINITY, |n| n.squared_distance.sqrt())
    }
}

impl Stored for PcaKMeans {
    const METHOD: Method = Method::PcaKmeans;

    type Config = PcaKMeansConfig;

    fn from_dir(config: PcaKMeansConfig, card: BaselineCard, dir: &Path) -> Result<Self, DirError> {
        let file = dir.join(WEIGHTS_FILE);
        let mut a = weights::read(&file)?;
        let (d, k, c) = (card.input.latent_len, config.components, config.clusters);
        let mean = weights::take_f64(&mut a, &file, "pca.mean", &[d])?;
        let components = weights::take_f64(&mut a, &file, "pca.components", &[k, d])?;
        let centroids = weights::take_f64(&mut a, &file, "kmeans.centroids", &[c, k])?;
        let centroids = NearestIndex::new(k, centroids).expect("checked shape");
        Ok(Self { card, mean, components, centroids })
    }
}

impl NonConformity for PcaKMeans {
    type State = ();

    fn card(&self) -> &BaselineCard {
        &self.card
    }

    fn new_state(&self) {}

    fn step(&self, _: &mut (), input: &StepInput<'_>) -> Result<Option<f64>, ScoreError> {
        self.card.input.check(input.latents, input.state)?;
        Ok(Some(self.distance(input.latents)))
    }

    fn save(&self, dir: &Path) -> Result<(), DirError> {
        self.card.save(dir)?;
        let (d, k) = (self.mean.len(), self.centroids.dim());
        let a: Arrays = BTreeMap::from([
            ("pca.mean".to_string(), (vec![d], Values::F64(self.mean.clone()))),
            ("pca.components".to_string(), (vec![k, d], Values::F64(self.components.clone()))),
            (
                "kmeans.centroids".to_string(),
                (
                    vec![self.centroids.len(), k],
                    Values::F64((0..self.centroids.len()).flat_map(|i| self.centroids.point(i).to_vec()).collect()),
                ),
            ),
        ]);
        weights::write(&dir.join(WEIGHTS_FILE), &a)
    }
}
