//! One contract, every method: [`conformance`] is generic over [`NonConformity`] and runs on
//! each method's own type and on the registry's [`Baseline`] holding it. What a single method
//! scores on data with a known answer is in `tests/methods.rs`; this holds every method to what
//! the pipeline relies on: offline equals live, streams are independent per robot, a score
//! exists after an episode's start and is finite, a step of another shape is refused, and a
//! method directory gives back the same method.

// Integration tests: a failed unwrap is a failed test, with its message.
#![allow(clippy::unwrap_used)]

use std::path::Path;

use wmwatch_baselines::card::CARD_FORMAT_VERSION;
use wmwatch_baselines::{
    AeConfig, AeRecon, AeZsim, Baseline, DirError, FrameData, FrameSet, Logpzo, LogpzoConfig, Method, MethodConfig,
    NonConformity, PcaKMeans, PcaKMeansConfig, ScoreError, Sparc, SparcConfig, StepInput, Stored,
};
use wmwatch_latents::EncoderIdentity;
use wmwatch_model::{DataShape, EpisodeSource, MemoryEpisode, TrainData};
use wmwatch_rng::SplitMix64;

/// Latents per step of the test data (one camera, `[1, 6, 1, 1]`), state components.
const LATENT: usize = 6;
const STATE: usize = 2;

/// One step's inputs, owned: latents, state and one 16x16 RGB image.
#[derive(Debug, Clone)]
struct Step {
    latents: Vec<f32>,
    state: Vec<f32>,
    images: Vec<Vec<u8>>,
}

impl Step {
    fn input(&self) -> StepInput<'_> {
        StepInput { latents: &self.latents, state: &self.state, images: &self.images }
    }
}

/// A 16x16 RGB image of a soft disc at `(cx, cy)`.
fn disc(cx: f64, cy: f64) -> Vec<u8> {
    let mut out = Vec::with_capacity(16 * 16 * 3);
    for y in 0..16 {
        for x in 0..16 {
            let r2 = (x as f64 - cx).powi(2) + (y as f64 - cy).powi(2);
            let v = (230.0 * (-r2 / 8.0).exp() + 10.0) as u8;
            out.extend([v, v / 2, 255 - v]);
        }
    }
    out
}

/// `n` steps of a seeded walk: latents near one of two blobs, a moving 2-D state, a disc image.
fn steps(n: usize, seed: u64) -> Vec<Step> {
    let mut rng = SplitMix64::new(seed);
    let (mut x, mut y) = (0.0f32, 0.0f32);
    (0..n)
        .map(|i| {
            let centre = if i % 2 == 0 { 1.0 } else { -1.0 };
            let latents = (0..LATENT).map(|j| centre * (j % 2) as f32 + 0.1 * rng.normal() as f32).collect();
            x += 0.05 + 0.01 * rng.normal() as f32;
            y += 0.02 * rng.normal() as f32;
            let images = vec![disc(rng.range(4.0, 12.0), rng.range(4.0, 12.0))];
            Step { latents, state: vec![x, y], images }
        })
        .collect()
}

fn encoder() -> EncoderIdentity {
    EncoderIdentity { name: "test".into(), hash: "00".into(), input: [8, 8], latent: [LATENT as u32, 1, 1] }
}

fn episode(steps: &[Step]) -> Box<dyn EpisodeSource> {
    let shape = DataShape { views: 1, latent: [LATENT, 1, 1], state_dim: STATE, action_dim: 1 };
    let latents = steps.iter().flat_map(|s| s.latents.clone()).collect();
    let states = steps.iter().flat_map(|s| s.state.clone()).collect();
    Box::new(MemoryEpisode::new(shape, latents, states, vec![0.0; steps.len()]).unwrap())
}

fn latent_data() -> TrainData {
    TrainData {
        train: vec![episode(&steps(64, 1)), episode(&steps(40, 2))],
        val: vec![episode(&steps(16, 3))],
        dataset: "test".into(),
        encoder: encoder(),
    }
}

fn frame_data(size: usize) -> FrameData {
    let set = |steps: &[Step]| {
        let mut s = FrameSet::new([1, 16, 16], size);
        for step in steps {
            s.push(&step.images).unwrap();
        }
        s
    };
    FrameData {
        train: set(&steps(32, 4)),
        val: set(&steps(8, 5)),
        dataset: "test".into(),
        encoder: encoder(),
        state_dim: STATE,
        latent: [1, LATENT, 1, 1],
    }
}

/// Small settings of each method, so the suite trains each in moments.
fn small(method: Method) -> MethodConfig {
    let ae = AeConfig { size: 8, channels: [4, 8, 8], latent_dim: 4, epochs: 2, batch_size: 8, ..AeConfig::default() };
    match MethodConfig::default_for(method) {
        MethodConfig::Sparc(c) => MethodConfig::Sparc(SparcConfig { window: 8, ..c }),
        MethodConfig::PcaKmeans(c) => MethodConfig::PcaKmeans(PcaKMeansConfig { components: 2, ..c }),
        MethodConfig::Logpzo(c) => MethodConfig::Logpzo(LogpzoConfig { pool: 1, hidden: 8, epochs: 2, ..c }),
        MethodConfig::AeRecon(_) => MethodConfig::AeRecon(ae),
        MethodConfig::AeZsim(_) => MethodConfig::AeZsim(ae),
        other => panic!("a new method {other:?}: give it small settings here"),
    }
}

/// Scores `steps` through one fresh stream.
fn scores<M: NonConformity>(m: &M, steps: &[Step]) -> Vec<Option<f64>> {
    m.score_inputs(&mut steps.iter().map(Step::input)).unwrap()
}

/// The contract every method keeps, on two probe episodes of the shape it was trained on.
/// `load` reads a method directory back as `M`.
fn conformance<M: NonConformity>(m: &M, method: Method, load: impl Fn(&Path) -> Result<M, DirError>) {
    let (a, b) = (steps(12, 10), steps(9, 11));

    // The card names the method, and what the trait reports is what the card says.
    assert_eq!(m.method(), method);
    assert_eq!(m.card().method(), method);
    assert_eq!(m.card().format_version, CARD_FORMAT_VERSION);
    assert_eq!(m.param_count(), m.card().param_count);
    assert_eq!(MethodConfig::from_card(&m.card().config).unwrap().method(), method, "the registry reads its settings");

    // Offline equals live: an episode's scores are its steps, one by one, through one stream.
    let offline = scores(m, &a);
    let mut s = m.new_state();
    let live: Vec<Option<f64>> = a.iter().map(|step| m.step(&mut s, &step.input()).unwrap()).collect();
    assert_eq!(live, offline, "{method}: offline and live");
    assert_eq!(scores(m, &a), offline, "{method}: a fresh stream scores the same again");
    if !method.needs_frames() {
        assert_eq!(m.score_episode(episode(&a).as_ref()).unwrap(), offline, "{method}: score_episode");
    }

    // Streams are independent: two robots' steps interleaved score as each alone.
    let (mut sa, mut sb) = (m.new_state(), m.new_state());
    let (mut ia, mut ib) = (Vec::new(), Vec::new());
    for t in 0..a.len().max(b.len()) {
        if let Some(step) = a.get(t) {
            ia.push(m.step(&mut sa, &step.input()).unwrap());
        }
        if let Some(step) = b.get(t) {
            ib.push(m.step(&mut sb, &step.input()).unwrap());
        }
    }
    assert_eq!((ia, ib), (offline.clone(), scores(m, &b)), "{method}: interleaved streams");

    // A score is missing only at an episode's start, and is finite once it exists.
    assert_eq!(offline.len(), a.len());
    let start = offline.iter().take_while(|s| s.is_none()).count();
    assert!(start < a.len(), "{method}: no score in {} steps", a.len());
    assert!(offline[start..].iter().all(|s| s.is_some_and(f64::is_finite)), "{method}: {offline:?}");

    // A step of another shape (one more latent, state component and pixel) is refused.
    let mut odd = a[0].clone();
    odd.latents.push(0.0);
    odd.state.push(0.0);
    odd.images[0].extend([0, 0, 0]);
    let refused = m.step(&mut m.new_state(), &odd.input());
    assert!(matches!(refused, Err(ScoreError::Shape { .. })), "{method}: {refused:?}");

    // Its method directory gives back the same method, scoring bit for bit the same.
    let dir = tempfile::tempdir().unwrap();
    m.save(dir.path()).unwrap();
    let back = load(dir.path()).unwrap();
    assert_eq!(back.card(), m.card(), "{method}");
    assert_eq!(scores(&back, &a), offline, "{method}: loaded back");
    assert_eq!(Baseline::load(dir.path()).unwrap().method(), method, "the registry loads it by its card");
}

/// Each method's own type: the suite, and [`Stored::load`] refusing another method's directory.
fn conforms<M: Stored + std::fmt::Debug>(m: M) {
    conformance(&m, M::METHOD, M::load);
    let other = Method::ALL.into_iter().find(|&o| o != M::METHOD).unwrap();
    let dir = tempfile::tempdir().unwrap();
    train(other).save(dir.path()).unwrap();
    let err = M::load(dir.path()).unwrap_err();
    assert!(
        matches!(err, DirError::Method { expected, found, .. } if expected == M::METHOD && found == other),
        "{err}"
    );
}

/// The registry's [`Baseline`] for `method`, trained with [`small`] settings.
fn train(method: Method) -> Baseline {
    let config = small(method);
    if method.needs_frames() {
        let size = match &config {
            MethodConfig::AeRecon(c) | MethodConfig::AeZsim(c) => c.size,
            _ => unreachable!("a method in pixel space has autoencoder settings"),
        };
        Baseline::train_on_frames(&config, &frame_data(size), &mut |_| {}).unwrap()
    } else {
        Baseline::train(&config, &latent_data(), &mut |_| {}).unwrap()
    }
}

#[test]
fn sparc_conforms() {
    let Baseline::Sparc(m) = train(Method::Sparc) else { unreachable!() };
    conforms::<Sparc>(m);
}

#[test]
fn pca_kmeans_conforms() {
    let Baseline::PcaKmeans(m) = train(Method::PcaKmeans) else { unreachable!() };
    conforms::<PcaKMeans>(m);
}

#[test]
fn logpzo_conforms() {
    let Baseline::Logpzo(m) = train(Method::Logpzo) else { unreachable!() };
    conforms::<Logpzo>(m);
}

#[test]
fn ae_recon_conforms() {
    let Baseline::AeRecon(m) = train(Method::AeRecon) else { unreachable!() };
    conforms::<AeRecon>(m);
}

#[test]
fn ae_zsim_conforms() {
    let Baseline::AeZsim(m) = train(Method::AeZsim) else { unreachable!() };
    conforms::<AeZsim>(m);
}

#[test]
fn the_registry_conforms_for_every_method() {
    for method in Method::ALL {
        conformance(&train(method), method, Baseline::load);
    }
}
