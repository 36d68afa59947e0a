//! Each baseline on data with a known answer, through the public interface: trained from
//! `TrainData`, scored step by step and per episode, saved and loaded back.

// Integration tests: a failed unwrap is a failed test, with its message.
#![allow(clippy::unwrap_used)]

use wmwatch_baselines::{AeConfig, AeRecon, AeZsim, FrameData, FrameSet};
use wmwatch_baselines::{
    Baseline, LogpzoConfig, Method, MethodConfig, NonConformity, PcaKMeans, PcaKMeansConfig, Sparc, SparcConfig,
    StepInput,
};
use wmwatch_latents::EncoderIdentity;
use wmwatch_model::{DataShape, EpisodeSource, MemoryEpisode, TrainData};
use wmwatch_rng::SplitMix64;

fn encoder(latent_len: u32) -> EncoderIdentity {
    EncoderIdentity { name: "test".into(), hash: "00".into(), input: [8, 8], latent: [latent_len, 1, 1] }
}

fn shape(latent_len: usize, state_dim: usize) -> DataShape {
    DataShape { views: 1, latent: [latent_len, 1, 1], state_dim, action_dim: 1 }
}

/// An episode of the given latents and states (rows), actions zero.
fn episode(latent_len: usize, latents: Vec<f32>, states: Vec<f32>, state_dim: usize) -> MemoryEpisode {
    let s = states.len() / state_dim;
    MemoryEpisode::new(shape(latent_len, state_dim), latents, states, vec![0.0; s]).unwrap()
}

fn data(latent_len: usize, train: Vec<MemoryEpisode>, val: Vec<MemoryEpisode>) -> TrainData {
    let boxed = |v: Vec<MemoryEpisode>| v.into_iter().map(|e| Box::new(e) as Box<dyn EpisodeSource>).collect();
    TrainData { train: boxed(train), val: boxed(val), dataset: "test".into(), encoder: encoder(latent_len as u32) }
}

fn bell(t: f64, centre: f64, width: f64) -> f64 {
    (-0.5 * ((t - centre) / width).powi(2)).exp()
}

/// Positions `(x, y)` at 10 fps moving along a line at angle 0.3 with the given per-step speeds
/// (units per second), from `(0.5, -1)`, as f32 states.
fn walk(speeds: &[f64]) -> Vec<f32> {
    let (mut x, mut y) = (0.5f64, -1.0f64);
    let (mut sx, mut sy) = (0.0f64, 0.0f64);
    let mut out = vec![x as f32, y as f32];
    for v in speeds {
        // As numpy's cumsum: the running sum of step lengths, times the direction.
        sx += v / 10.0;
        sy += v / 10.0;
        x = 0.5 + sx * 0.3f64.cos();
        y = -1.0 + sy * 0.3f64.sin();
        out.extend([x as f32, y as f32]);
    }
    out
}

fn sparc_model() -> Sparc {
    let e = episode(1, vec![0.0; 3], vec![0.0; 6], 2);
    Sparc::train(&SparcConfig::default(), &data(1, vec![e], vec![])).unwrap()
}

#[test]
fn sparc_stream_matches_the_reference_and_ranks_jerky_above_smooth() {
    let m = sparc_model();
    let speeds: Vec<f64> = (1..=20).map(|k| bell(k as f64 / 10.0, 1.0, 0.4)).collect();
    let states = walk(&speeds);
    let e = episode(1, vec![0.0; 21], states, 2);
    let scores = m.score_episode(&e).unwrap();
    assert_eq!(scores.len(), 21);
    assert_eq!(scores[0], None, "no speed at step 0");
    assert!(scores[1..].iter().all(|s| s.is_some_and(f64::is_finite)));
    // tests/sparc_reference.py, "stream 10 fps" (score = -SPARC).
    let last = scores[20].unwrap();
    assert!((last - 1.4114510669088882).abs() < 1e-9, "{last}");

    // The same path with a 3-step zig-zag in speed scores higher, over every full window.
    let jerky: Vec<f64> = speeds.iter().enumerate().map(|(k, v)| v * if k % 3 == 0 { 0.3 } else { 1.2 }).collect();
    let j = m.score_episode(&episode(1, vec![0.0; 21], walk(&jerky), 2)).unwrap();
    assert!(j[20].unwrap() > last + 0.3, "jerky {:?} smooth {last}", j[20]);

    // Standing still scores as a constant speed does (up to the f32 rounding of the walk's
    // positions, which makes its speed constant to about 1e-7 only).
    let still = m.score_episode(&episode(1, vec![0.0; 21], vec![0.25; 42], 2)).unwrap();
    let constant = m.score_episode(&episode(1, vec![0.0; 21], walk(&[0.7; 20]), 2)).unwrap();
    assert!((still[20].unwrap() - constant[20].unwrap()).abs() < 1e-5, "{still:?} {constant:?}");
}

#[test]
fn sparc_refuses_a_position_outside_the_state() {
    let e = episode(1, vec![0.0; 3], vec![0.0; 3], 1);
    let err = Sparc::train(&SparcConfig::default(), &data(1, vec![e], vec![])).unwrap_err();
    assert!(err.to_string().contains("names component 1"), "{err}");
}

/// Steps of two blobs in 6-D latents, around `a` and `b`, spread 0.1, alternating.
fn blobs(n: usize, a: [f32; 6], b: [f32; 6], seed: u64) -> MemoryEpisode {
    let mut rng = SplitMix64::new(seed);
    let mut latents = Vec::new();
    for i in 0..n {
        let c = if i % 2 == 0 { a } else { b };
        latents.extend(c.iter().map(|v| v + 0.1 * rng.normal() as f32));
    }
    episode(6, latents, vec![0.0; n], 1)
}

#[test]
fn pca_kmeans_finds_two_blobs_and_scores_a_far_point_higher() {
    let a = [3.0, 3.0, 0.0, 0.0, 1.0, 0.0];
    let b = [-3.0, 3.0, 0.0, 0.0, -1.0, 0.0];
    let config = PcaKMeansConfig { components: 2, clusters: 2, ..PcaKMeansConfig::default() };
    let m = PcaKMeans::train(&config, &data(6, vec![blobs(200, a, b, 1)], vec![blobs(20, a, b, 2)])).unwrap();
    assert_eq!(m.param_count(), 6 + 2 * 6 + 2 * 2);
    assert!(m.card().summary["explained_variance_fraction"] > 0.95, "{:?}", m.card().summary);
    // Each blob centre, projected, is within 0.1 of a centroid, and they are different ones.
    let near = |c: [f32; 6]| m.centroids().nearest(&m.project(&c)).unwrap();
    let (na, nb) = (near(a), near(b));
    assert_ne!(na.index, nb.index);
    assert!(na.squared_distance < 0.01 && nb.squared_distance < 0.01, "{na:?} {nb:?}");
    // A point of blob a scores low, one far from both high.
    let inside = m.step(&mut (), &StepInput::latent(&[3.05, 2.9, 0.0, 0.05, 1.0, 0.0], &[0.0])).unwrap().unwrap();
    let far = m.step(&mut (), &StepInput::latent(&[0.0, -4.0, 0.0, 0.0, 0.0, 0.0], &[0.0])).unwrap().unwrap();
    assert!(inside < 0.3 && far > 3.0, "inside {inside} far {far}");
    // A step of another shape is refused.
    assert!(m.step(&mut (), &StepInput::latent(&[0.0; 5], &[0.0])).is_err());
}

#[test]
fn logpzo_scores_its_training_distribution_below_a_shifted_one() {
    // N(mu, I) in 3 dims (latents) with a 1-D state, included in the embedding.
    let mu = [2.0f32, -1.0, 0.5, 3.0];
    let gaussian = |n: usize, shift: f32, seed: u64| {
        let mut rng = SplitMix64::new(seed);
        let mut latents = Vec::new();
        let mut states = Vec::new();
        for _ in 0..n {
            for (j, m) in mu.iter().enumerate() {
                let v = m + shift + rng.normal() as f32;
                if j < 3 { latents.push(v) } else { states.push(v) }
            }
        }
        episode(3, latents, states, 1)
    };
    let config = LogpzoConfig {
        pool: 1,
        hidden: 32,
        hidden_layers: 2,
        epochs: 40,
        batch_size: 64,
        lr: 3e-3,
        ..LogpzoConfig::default()
    };
    let d = data(3, vec![gaussian(512, 0.0, 1)], vec![gaussian(128, 0.0, 2)]);
    let m = Baseline::train(&MethodConfig::Logpzo(config.clone()), &d, &mut |_| {}).unwrap();
    assert_eq!(m.method(), Method::Logpzo);
    assert_eq!(m.param_count(), (4 + 1) * 32 + 32 + 32 * 32 + 32 + 32 * 4 + 4);
    let epochs = &m.card().epochs;
    assert!(epochs.last().unwrap().train < epochs[0].train, "{epochs:?}");
    let mean = |e: &MemoryEpisode| {
        let s = m.score_episode(e).unwrap();
        s.iter().map(|v| v.unwrap()).sum::<f64>() / s.len() as f64
    };
    let nominal = mean(&gaussian(200, 0.0, 3));
    let shifted = mean(&gaussian(200, 3.0, 4));
    assert!(shifted > 2.0 * nominal, "nominal {nominal} shifted {shifted}");

    // Saved and loaded back, it scores the same, bit for bit.
    let dir = tempfile::tempdir().unwrap();
    m.save(dir.path()).unwrap();
    let back = Baseline::load(dir.path()).unwrap();
    let e = gaussian(10, 1.0, 5);
    assert_eq!(back.score_episode(&e).unwrap(), m.score_episode(&e).unwrap());
    assert_eq!(back.card(), m.card());
}

/// A 16x16 RGB image of a soft bright disc at `(cx, cy)` on a dark background: the nominal frames.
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

/// Nominal frames (discs at random places) of `n` steps, one camera.
fn disc_frames(n: usize, seed: u64) -> Vec<Vec<Vec<u8>>> {
    let mut rng = SplitMix64::new(seed);
    (0..n).map(|_| vec![disc(rng.range(4.0, 12.0), rng.range(4.0, 12.0))]).collect()
}

fn ae_config() -> AeConfig {
    AeConfig {
        size: 8,
        channels: [4, 8, 8],
        latent_dim: 4,
        epochs: 30,
        samples_per_epoch: 0,
        batch_size: 16,
        lr: 1e-2,
        safe_stride: 2,
        ..AeConfig::default()
    }
}

fn frame_data(train: &[Vec<Vec<u8>>], val: &[Vec<Vec<u8>>], size: usize) -> FrameData {
    let set = |frames: &[Vec<Vec<u8>>]| {
        let mut s = FrameSet::new([1, 16, 16], size);
        for f in frames {
            s.push(f).unwrap();
        }
        s
    };
    FrameData {
        train: set(train),
        val: set(val),
        dataset: "test".into(),
        encoder: encoder(6),
        state_dim: 1,
        latent: [1, 6, 1, 1],
    }
}

fn with_images(images: &[Vec<u8>]) -> StepInput<'_> {
    StepInput { latents: &[0.0; 6], state: &[0.0], images }
}

#[test]
fn the_autoencoder_scores_its_nominal_frames_below_other_ones() {
    let train = disc_frames(160, 21);
    let data = frame_data(&train, &disc_frames(16, 22), 8);
    let mut epochs = 0;
    let recon = AeRecon::train(&ae_config(), &data, &mut |_| epochs += 1).unwrap();
    assert_eq!(epochs, 30, "progress hears of every epoch");
    let first = &recon.card().epochs[0];
    let last = recon.card().epochs.last().unwrap();
    assert!(last.train < first.train, "training lowers the loss: {first:?} -> {last:?}");
    let zsim = AeZsim::from_recon(recon, &data).unwrap();
    let recon = AeRecon::train(&ae_config(), &data, &mut |_| {}).unwrap();
    assert_eq!(zsim.card().summary["safe_set_size"], 80.0, "every 2nd of 160 steps");
    // Held-out nominal frames against a shifted distribution: a checkerboard of two colours.
    let nominal = disc_frames(20, 23);
    let checker: Vec<u8> =
        (0..16 * 16).flat_map(|i| if (i / 16 + i % 16) % 2 == 0 { [250, 250, 0] } else { [0, 80, 250] }).collect();
    let r = |images: &[Vec<u8>]| recon.step(&mut (), &with_images(images)).unwrap().unwrap();
    let z = |images: &[Vec<u8>]| zsim.step(&mut (), &with_images(images)).unwrap().unwrap();
    let mean = |f: &dyn Fn(&[Vec<u8>]) -> f64| nominal.iter().map(|i| f(i)).sum::<f64>() / nominal.len() as f64;
    let (r_nominal, r_other) = (mean(&r), r(std::slice::from_ref(&checker)));
    let (z_nominal, z_other) = (mean(&z), z(std::slice::from_ref(&checker)));
    assert!(r_other > 3.0 * r_nominal, "reconstruction: nominal {r_nominal}, checkerboard {r_other}");
    assert!(z_other > z_nominal, "z-sim: nominal {z_nominal}, checkerboard {z_other}");
    // A training frame is in the safe set (every 2nd, from the first): z-sim 0 there.
    assert_eq!(z(&train[0]), 0.0);
    // Frames of another size or count are refused, not scored.
    assert!(recon.step(&mut (), &StepInput { latents: &[0.0; 6], state: &[0.0], images: &[vec![0; 12]] }).is_err());
    assert!(zsim.step(&mut (), &StepInput::latent(&[0.0; 6], &[0.0])).is_err());
}

#[test]
fn every_method_saves_and_loads_by_name() {
    let a = [1.0, 0.0, 0.0, 0.0, 0.0, 0.0];
    let b = [0.0, 1.0, 0.0, 0.0, 0.0, 0.0];
    let train = || data(6, vec![blobs(64, a, b, 7)], vec![blobs(8, a, b, 8)]);
    let probe = blobs(12, a, b, 9);
    let probe_frames = disc_frames(12, 10);
    let frames = frame_data(&disc_frames(24, 11), &disc_frames(4, 12), 8);
    for method in Method::ALL {
        assert_eq!(method.name().parse::<Method>().unwrap(), method);
        let short = AeConfig { epochs: 2, ..ae_config() };
        let config = match MethodConfig::default_for(method) {
            MethodConfig::Sparc(c) => MethodConfig::Sparc(SparcConfig { position: vec![0], ..c }),
            MethodConfig::PcaKmeans(c) => MethodConfig::PcaKmeans(PcaKMeansConfig { components: 2, ..c }),
            MethodConfig::Logpzo(c) => MethodConfig::Logpzo(LogpzoConfig { pool: 1, hidden: 8, epochs: 2, ..c }),
            MethodConfig::AeRecon(_) => MethodConfig::AeRecon(short),
            MethodConfig::AeZsim(_) => MethodConfig::AeZsim(short),
            other => panic!("a new method {other:?}: add it here"),
        };
        let m = if method.needs_frames() {
            assert!(Baseline::train(&config, &train(), &mut |_| {}).is_err(), "{method} refuses latents only");
            Baseline::train_on_frames(&config, &frames, &mut |_| {}).unwrap()
        } else {
            assert!(Baseline::train_on_frames(&config, &frames, &mut |_| {}).is_err(), "{method} refuses frames");
            Baseline::train(&config, &train(), &mut |_| {}).unwrap()
        };
        assert_eq!(m.method(), method);
        let dir = tempfile::tempdir().unwrap();
        m.save(dir.path()).unwrap();
        let back = Baseline::load(dir.path()).unwrap();
        assert_eq!(back.card(), m.card(), "{method}");
        let inputs = || {
            (0..probe.steps()).map(|t| StepInput {
                latents: probe.latents(t),
                state: probe.state(t),
                images: &probe_frames[t],
            })
        };
        let scores = back.score_inputs(&mut inputs()).unwrap();
        assert_eq!(scores, m.score_inputs(&mut inputs()).unwrap(), "{method}");
        if !method.needs_frames() {
            assert_eq!(scores, back.score_episode(&probe).unwrap(), "{method}");
        }
        // Offline equals live: the episode is its steps, one by one through one stream.
        let mut s = back.new_state();
        let live: Vec<Option<f64>> = inputs().map(|i| back.step(&mut s, &i).unwrap()).collect();
        assert_eq!(live, scores, "{method}");
        let card = std::fs::read_to_string(dir.path().join(wmwatch_baselines::CARD_FILE)).unwrap();
        assert!(card.contains(&format!("\"method\": \"{}\"", method.name())), "{card}");
    }
    assert!("ae".parse::<Method>().is_err());
}
