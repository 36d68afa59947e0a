//! The two autoencoder baselines of the paper's Table I, in pixel space: a small convolutional
//! autoencoder trained on nominal camera frames only.
//!
//! - **AE reconstruction** ([`AeRecon`]): score = mean squared error between the step's frames
//!   and their reconstruction, `||s_t - s_hat_t||^2 / n` (Japkowicz et al. 1995).
//! - **AE z-sim** ([`AeZsim`]): score = mean squared error between the step's embedding `z_t`
//!   and the nearest embedding of a nominal safe set (every
//!   [`AeConfig::safe_stride`]-th training step), through the exact [`NearestIndex`].
//!
//! Frames: the `V` camera images of a step, RGB, area-averaged down to [`AeConfig::size`] px
//! square (each output pixel the mean of its block of input pixels), scaled to `[0, 1]`,
//! stacked as `3V` channels.
//!
//! The network (every layer a 3x3 convolution with padding 1):
//!
//! ```text
//! encoder  [3V, S, S] -conv s2-> [c0, S/2] -conv s2-> [c1, S/4] -conv s2-> [c2, S/8] -linear-> z [latent_dim]
//! decoder  z -linear-> [c2, S/8] -up2, conv-> [c1, S/4] -up2, conv-> [c0, S/2] -up2, conv-> [3V, S]
//! ```
//!
//! with SiLU between layers and a linear output (pixels are in `[0, 1]`; the reconstruction is
//! not squashed, see `decode`). The decoder upsamples by nearest neighbour and convolves (rather
//! than transposed convolutions), which avoids checkerboard artefacts and uses only ops whose
//! backward pass candle has (a test checks every variable gets a gradient). Weights are
//! initialised from [`SplitMix64`] (PyTorch's default bound `1/sqrt(fan_in)`), one stream per
//! tensor; training draws come from it too, so a seed gives the same model on the CPU.

use std::collections::BTreeMap;
use std::path::Path;
use std::time::Instant;

use candle_core::{Device, Tensor, Var};
use candle_nn::{AdamW, Optimizer, ParamsAdamW};
use serde::{Deserialize, Serialize};
use wmwatch_latents::EncoderIdentity;
use wmwatch_rng::SplitMix64;

use crate::card::{BaselineCard, CARD_FORMAT_VERSION, CardConfig, EpochLoss, InputShape, WEIGHTS_FILE};
use crate::error::{DirError, ScoreError, TrainError};
use crate::method::Method;
use crate::nearest::NearestIndex;
use crate::nonconformity::{NonConformity, StepInput, Stored};
use crate::weights::{self, Arrays, Values};

/// The autoencoder's settings (the same for both methods; `safe_stride` only matters to z-sim).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct AeConfig {
    /// Side of the square input the frames are area-averaged down to (a multiple of 8, at most
    /// the frame's height and width).
    pub size: usize,
    /// Channels of the three encoder convolutions (the decoder mirrors them).
    pub channels: [usize; 3],
    /// Embedding dimension.
    pub latent_dim: usize,
    /// Epochs (the weights of the one with the lowest validation loss are kept).
    pub epochs: u32,
    /// Training frames per epoch, drawn without replacement (0: every training frame).
    pub samples_per_epoch: usize,
    /// Validation frames the epochs are compared on (0: every validation frame).
    pub val_samples: usize,
    /// Batch size.
    pub batch_size: usize,
    /// AdamW learning rate.
    pub lr: f64,
    /// Every how many training steps one joins z-sim's nominal safe set.
    pub safe_stride: usize,
    /// Seed of the initialisation and of every training draw.
    pub seed: u64,
}

impl Default for AeConfig {
    fn default() -> Self {
        Self {
            size: 64,
            channels: [16, 32, 64],
            latent_dim: 64,
            epochs: 6,
            samples_per_epoch: 8192,
            val_samples: 1024,
            batch_size: 64,
            lr: 1e-3,
            safe_stride: 5,
            seed: 0,
        }
    }
}

impl AeConfig {
    fn validate(&self, frame: [usize; 3]) -> Result<(), TrainError> {
        let bad = |field, why: String| Err(TrainError::Config { method: "autoencoder", field, why });
        let [_, h, w] = frame;
        if self.size == 0 || !self.size.is_multiple_of(8) || self.size > h || self.size > w {
            return bad("size", format!("is {}, must be a multiple of 8 no larger than the {h}x{w} frames", self.size));
        }
        if self.channels.contains(&0) || self.latent_dim == 0 {
            return bad("channels and latent_dim", "must be positive".into());
        }
        if self.epochs == 0 || self.batch_size == 0 || self.safe_stride == 0 {
            return bad("epochs, batch_size and safe_stride", "must be positive".into());
        }
        if !(self.lr.is_finite() && self.lr > 0.0) {
            return bad("lr", format!("is {}, must be positive", self.lr));
        }
        Ok(())
    }

    /// `(name, shape)` of every tensor of the network for `views` cameras, in order.
    fn tensors(&self, views: usize) -> Vec<(String, Vec<usize>)> {
        let [c0, c1, c2] = self.channels;
        let input = 3 * views;
        let cell = self.size / 8;
        let flat = c2 * cell * cell;
        let mut out = Vec::new();
        let mut conv = |name: &str, cin: usize, cout: usize| {
            out.push((format!("{name}.weight"), vec![cout, cin, 3, 3]));
            out.push((format!("{name}.bias"), vec![cout]));
        };
        conv("enc.0", input, c0);
        conv("enc.1", c0, c1);
        conv("enc.2", c1, c2);
        out.push(("enc.z.weight".into(), vec![self.latent_dim, flat]));
        out.push(("enc.z.bias".into(), vec![self.latent_dim]));
        out.push(("dec.z.weight".into(), vec![flat, self.latent_dim]));
        out.push(("dec.z.bias".into(), vec![flat]));
        let mut conv = |name: &str, cin: usize, cout: usize| {
            out.push((format!("{name}.weight"), vec![cout, cin, 3, 3]));
            out.push((format!("{name}.bias"), vec![cout]));
        };
        conv("dec.2", c2, c1);
        conv("dec.1", c1, c0);
        conv("dec.0", c0, input);
        out
    }

    /// Trainable parameters of the autoencoder for `views` cameras.
    pub fn param_count(&self, views: usize) -> usize {
        self.tensors(views).iter().map(|(_, s)| s.iter().product::<usize>()).sum()
    }
}

/// Frames prepared for the autoencoder: each step's `V` images area-averaged to `size` px and
/// stored as `u8` `[3V, size, size]` (channel `3v + c` is colour `c` of view `v`).
#[derive(Debug, Clone, PartialEq)]
pub struct FrameSet {
    frame: [usize; 3],
    size: usize,
    pixels: Vec<u8>,
}

impl FrameSet {
    /// An empty set of frames of `[V, H, W]`, to be reduced to `size` px.
    pub fn new(frame: [usize; 3], size: usize) -> Self {
        Self { frame, size, pixels: Vec::new() }
    }

    /// The camera images `[V, H, W]` the set takes.
    pub fn frame(&self) -> [usize; 3] {
        self.frame
    }

    /// The side the frames are reduced to.
    pub fn size(&self) -> usize {
        self.size
    }

    /// Floats of one prepared step, `3V size size`.
    pub fn step_len(&self) -> usize {
        3 * self.frame[0] * self.size * self.size
    }

    /// Steps held.
    pub fn len(&self) -> usize {
        self.pixels.len().checked_div(self.step_len()).unwrap_or(0)
    }

    /// Whether no step is held.
    pub fn is_empty(&self) -> bool {
        self.pixels.is_empty()
    }

    /// Adds one step's images (one RGB `[H, W, 3]` image per view); refuses images of another
    /// count or size.
    pub fn push(&mut self, images: &[Vec<u8>]) -> Result<(), ScoreError> {
        check_images(self.frame, images)?;
        let [_, h, w] = self.frame;
        let s = self.size;
        for image in images {
            for c in 0..3 {
                for y in 0..s {
                    // Output pixel `y` averages input rows `[y H / S, (y + 1) H / S)`.
                    let (y0, y1) = (y * h / s, ((y + 1) * h / s).max(y * h / s + 1));
                    for x in 0..s {
                        let (x0, x1) = (x * w / s, ((x + 1) * w / s).max(x * w / s + 1));
                        let mut sum = 0u32;
                        for row in y0..y1 {
                            for col in x0..x1 {
                                sum += u32::from(image[(row * w + col) * 3 + c]);
                            }
                        }
                        let area = ((y1 - y0) * (x1 - x0)) as u32;
                        self.pixels.push(((sum + area / 2) / area) as u8);
                    }
                }
            }
        }
        Ok(())
    }

    /// The mean of each of the `3V` channels over every step held, in `[0, 1]`, as `[1, 3V, 1, 1]`.
    fn channel_mean(&self, device: &Device) -> candle_core::Result<Tensor> {
        let channels = 3 * self.frame[0];
        let plane = self.size * self.size;
        let mut sum = vec![0u64; channels];
        for (k, chunk) in self.pixels.chunks_exact(plane).enumerate() {
            sum[k % channels] += chunk.iter().map(|&p| u64::from(p)).sum::<u64>();
        }
        let n = (self.len() * plane).max(1) as f64 * 255.0;
        let mean: Vec<f32> = sum.iter().map(|&s| (s as f64 / n) as f32).collect();
        Tensor::from_vec(mean, (1, channels, 1, 1), device)
    }

    /// Step `i` as floats in `[0, 1]`, appended to `out`.
    fn extend_step(&self, i: usize, out: &mut Vec<f32>) {
        let n = self.step_len();
        out.extend(self.pixels[i * n..(i + 1) * n].iter().map(|&p| f32::from(p) / 255.0));
    }
}

fn check_images(frame: [usize; 3], images: &[Vec<u8>]) -> Result<(), ScoreError> {
    let [v, h, w] = frame;
    if images.len() != v {
        return Err(ScoreError::Shape { what: "camera images", expected: v, found: images.len() });
    }
    if let Some(bad) = images.iter().find(|i| i.len() != h * w * 3) {
        return Err(ScoreError::Shape { what: "image bytes", expected: h * w * 3, found: bad.len() });
    }
    Ok(())
}

/// The nominal frames an autoencoder is trained on, with the identity the card records.
#[derive(Debug)]
pub struct FrameData {
    /// Training frames (nominal train split).
    pub train: FrameSet,
    /// Validation frames (nominal val split): they pick the epoch.
    pub val: FrameSet,
    /// The data set's identity.
    pub dataset: String,
    /// The encoder of the data set's latent cache (recorded; the autoencoder does not use it).
    pub encoder: EncoderIdentity,
    /// The state dimension of the data set's steps.
    pub state_dim: usize,
    /// The latents' layout `[V, C, h, w]` of the data set's cache.
    pub latent: [usize; 4],
}

fn stream_seed(seed: u64, label: &str) -> u64 {
    seed ^ wmwatch_latents::fnv1a(label.as_bytes())
}

/// The convolutional autoencoder.
#[derive(Debug)]
pub struct Autoencoder {
    config: AeConfig,
    views: usize,
    vars: BTreeMap<String, Var>,
    /// The training frames' mean of each of the `3V` input channels (fixed, not trained): the
    /// input is centred by it and the reconstruction is relative to it, so the network starts
    /// at the mean image and learns what differs from it.
    channel_mean: Tensor,
    device: Device,
}

impl Autoencoder {
    fn new(config: &AeConfig, views: usize) -> candle_core::Result<Self> {
        let device = Device::Cpu;
        let mut vars = BTreeMap::new();
        for (name, shape) in config.tensors(views) {
            let fan_in: usize = if shape.len() == 1 { 0 } else { shape[1..].iter().product() };
            // A bias shares its weight's fan-in, as in PyTorch.
            let fan_in = if fan_in == 0 {
                let weight = name.replace(".bias", ".weight");
                config.tensors(views).iter().find(|(n, _)| *n == weight).map_or(1, |(_, s)| s[1..].iter().product())
            } else {
                fan_in
            };
            let bound = 1.0 / (fan_in as f64).sqrt();
            let mut rng = SplitMix64::new(stream_seed(config.seed, &name));
            let n: usize = shape.iter().product();
            let values: Vec<f32> = (0..n).map(|_| rng.range(-bound, bound) as f32).collect();
            vars.insert(name, Var::from_vec(values, shape, &device)?);
        }
        let channel_mean = Tensor::from_vec(vec![0.5f32; 3 * views], (1, 3 * views, 1, 1), &device)?;
        Ok(Self { config: config.clone(), views, vars, channel_mean, device })
    }

    /// Its settings.
    pub fn config(&self) -> &AeConfig {
        &self.config
    }

    fn var(&self, name: &str) -> &Tensor {
        self.vars.get(name).map(Var::as_tensor).expect("every tensor of AeConfig::tensors exists")
    }

    fn conv(&self, x: &Tensor, name: &str, stride: usize) -> candle_core::Result<Tensor> {
        let b = self.var(&format!("{name}.bias")).reshape((1, (), 1, 1))?;
        x.conv2d(self.var(&format!("{name}.weight")), 1, stride, 1, 1)?.broadcast_add(&b)
    }

    fn linear(&self, x: &Tensor, name: &str) -> candle_core::Result<Tensor> {
        x.matmul(&self.var(&format!("{name}.weight")).t()?)?.broadcast_add(self.var(&format!("{name}.bias")))
    }

    /// `z [B, latent_dim]` of `x [B, 3V, S, S]`.
    fn encode(&self, x: &Tensor) -> candle_core::Result<Tensor> {
        let h = self.conv(&x.broadcast_sub(&self.channel_mean)?, "enc.0", 2)?.silu()?;
        let h = self.conv(&h, "enc.1", 2)?.silu()?;
        let h = self.conv(&h, "enc.2", 2)?.silu()?;
        self.linear(&h.flatten_from(1)?, "enc.z")
    }

    /// The reconstruction `[B, 3V, S, S]` of `z`.
    fn decode(&self, z: &Tensor) -> candle_core::Result<Tensor> {
        let cell = self.config.size / 8;
        let h = self.linear(z, "dec.z")?.silu()?.reshape(((), self.config.channels[2], cell, cell))?;
        let h = self.conv(&h.upsample_nearest2d(2 * cell, 2 * cell)?, "dec.2", 1)?.silu()?;
        let h = self.conv(&h.upsample_nearest2d(4 * cell, 4 * cell)?, "dec.1", 1)?.silu()?;
        // A linear output: a sigmoid here saturates at 1 on Push-T's near-white background early
        // in training, where its gradient is exactly 0 in f32 and the network stays at a blank
        // image for good (seen: the same validation loss to 10 digits for 5 epochs).
        self.conv(&h.upsample_nearest2d(8 * cell, 8 * cell)?, "dec.0", 1)?.broadcast_add(&self.channel_mean)
    }

    fn batch(&self, set: &FrameSet, indices: &[usize]) -> candle_core::Result<Tensor> {
        let mut x = Vec::with_capacity(indices.len() * set.step_len());
        for &i in indices {
            set.extend_step(i, &mut x);
        }
        let s = self.config.size;
        Tensor::from_vec(x, (indices.len(), 3 * self.views, s, s), &self.device)
    }

    fn loss(&self, x: &Tensor) -> candle_core::Result<Tensor> {
        (self.decode(&self.encode(x)?)? - x)?.sqr()?.mean_all()
    }

    fn values(&self) -> candle_core::Result<Vec<Vec<f32>>> {
        self.vars.values().map(|v| v.as_tensor().flatten_all()?.to_vec1::<f32>()).collect()
    }

    fn set_values(&self, values: &[Vec<f32>]) -> candle_core::Result<()> {
        for (v, x) in self.vars.values().zip(values) {
            v.set(&Tensor::from_vec(x.clone(), v.shape(), v.device())?)?;
        }
        Ok(())
    }

    /// Trains on `data.train`; `data.val` picks the epoch. `progress` hears of each epoch.
    pub fn train(
        config: &AeConfig,
        data: &FrameData,
        progress: &mut dyn FnMut(&EpochLoss),
    ) -> Result<(Self, Vec<EpochLoss>, f64), TrainError> {
        config.validate(data.train.frame())?;
        let n = data.train.len();
        if n < 2 {
            return Err(TrainError::NotEnoughData { method: "autoencoder", needed: 2, found: n });
        }
        let mut ae = Self::new(config, data.train.frame()[0])?;
        ae.channel_mean = data.train.channel_mean(&ae.device)?;
        let mut opt =
            AdamW::new(ae.vars.values().cloned().collect(), ParamsAdamW { lr: config.lr, ..ParamsAdamW::default() })?;
        // Fixed validation frames (training frames stand in without any), so epochs compare.
        let (val_set, val_n) = if data.val.is_empty() { (&data.train, n) } else { (&data.val, data.val.len()) };
        let mut rng = SplitMix64::new(stream_seed(config.seed, "val"));
        let mut val_idx: Vec<usize> = (0..val_n).collect();
        rng.shuffle(&mut val_idx);
        if config.val_samples > 0 {
            val_idx.truncate(config.val_samples);
        }
        val_idx.sort_unstable();
        let per_epoch = if config.samples_per_epoch == 0 { n } else { config.samples_per_epoch.min(n) };
        let mut epochs = Vec::new();
        let mut best: Option<(f64, Vec<Vec<f32>>)> = None;
        for epoch in 0..config.epochs {
            let start = Instant::now();
            let mut rng = SplitMix64::new(stream_seed(config.seed, &format!("epoch.{epoch}")));
            let mut order: Vec<usize> = (0..n).collect();
            rng.shuffle(&mut order);
            order.truncate(per_epoch);
            let (mut sum, mut count) = (0.0, 0usize);
            for batch in order.chunks(config.batch_size) {
                let loss = ae.loss(&ae.batch(&data.train, batch)?)?;
                opt.backward_step(&loss)?;
                sum += f64::from(loss.to_scalar::<f32>()?) * batch.len() as f64;
                count += batch.len();
            }
            let mut val = 0.0;
            for batch in val_idx.chunks(config.batch_size) {
                val += f64::from(ae.loss(&ae.batch(val_set, batch)?)?.to_scalar::<f32>()?) * batch.len() as f64;
            }
            let e = EpochLoss {
                epoch,
                train: sum / count as f64,
                val: val / val_idx.len() as f64,
                seconds: start.elapsed().as_secs_f64(),
            };
            progress(&e);
            if !(e.train.is_finite() && e.val.is_finite()) {
                return Err(TrainError::Config {
                    method: "autoencoder",
                    field: "lr",
                    why: format!("{}: the loss is not finite after epoch {epoch} ({e:?}); try a lower one", config.lr),
                });
            }
            if best.as_ref().is_none_or(|(b, _)| e.val < *b) {
                best = Some((e.val, ae.values()?));
            }
            epochs.push(e);
        }
        let mut best_val = f64::NAN;
        if let Some((loss, values)) = best {
            ae.set_values(&values)?;
            best_val = loss;
        }
        Ok((ae, epochs, best_val))
    }

    /// The step's frames as the network's input `[1, 3V, S, S]`, refusing images of another
    /// count or size than the frames of `card`.
    fn input(&self, card: &BaselineCard, images: &[Vec<u8>]) -> Result<Tensor, ScoreError> {
        let mut set = FrameSet::new(frame_of(card)?, self.config.size);
        set.push(images)?;
        Ok(self.batch(&set, &[0])?)
    }

    /// Embeddings of `indices` of `set`, `[n, latent_dim]` row-major.
    fn embed(&self, set: &FrameSet, indices: &[usize]) -> candle_core::Result<Vec<f32>> {
        let mut out = Vec::with_capacity(indices.len() * self.config.latent_dim);
        for batch in indices.chunks(self.config.batch_size) {
            out.extend(self.encode(&self.batch(set, batch)?)?.flatten_all()?.to_vec1::<f32>()?);
        }
        Ok(out)
    }

    fn arrays(&self, a: &mut Arrays) -> candle_core::Result<()> {
        let mean = self.channel_mean.flatten_all()?.to_vec1::<f32>()?;
        a.insert("ae.channel_mean".into(), (vec![mean.len()], Values::F32(mean)));
        for (name, v) in &self.vars {
            a.insert(format!("ae.{name}"), (v.dims().to_vec(), Values::F32(v.as_tensor().flatten_all()?.to_vec1()?)));
        }
        Ok(())
    }

    /// Writes a method directory: `card`, and the network's arrays with `extra` beside them.
    fn save_with(&self, card: &BaselineCard, mut extra: Arrays, dir: &Path) -> Result<(), DirError> {
        card.save(dir)?;
        let file = dir.join(WEIGHTS_FILE);
        self.arrays(&mut extra).map_err(|e| DirError::Weights { file: file.clone(), what: e.to_string() })?;
        weights::write(&file, &extra)
    }

    /// Reads the network of a method directory whose card is `card`; returns it with the rest
    /// of the weights file's arrays and the file's path.
    fn load(
        config: &AeConfig,
        card: &BaselineCard,
        dir: &Path,
    ) -> Result<(Self, Arrays, std::path::PathBuf), DirError> {
        let file = dir.join(WEIGHTS_FILE);
        let mut a = weights::read(&file)?;
        let views = card.input.image.map_or(1, |f| f[0]);
        let ae = Self::from_arrays(config, views, &mut a, &file)?;
        Ok((ae, a, file))
    }

    fn from_arrays(config: &AeConfig, views: usize, a: &mut Arrays, file: &Path) -> Result<Self, DirError> {
        let device = Device::Cpu;
        let mut vars = BTreeMap::new();
        for (name, shape) in config.tensors(views) {
            let values = weights::take_f32(a, file, &format!("ae.{name}"), &shape)?;
            let var = Var::from_vec(values, shape, &device)
                .map_err(|e| DirError::Weights { file: file.to_path_buf(), what: e.to_string() })?;
            vars.insert(name, var);
        }
        let mean = weights::take_f32(a, file, "ae.channel_mean", &[3 * views])?;
        let channel_mean = Tensor::from_vec(mean, (1, 3 * views, 1, 1), &device)
            .map_err(|e| DirError::Weights { file: file.to_path_buf(), what: e.to_string() })?;
        Ok(Self { config: config.clone(), views, vars, channel_mean, device })
    }
}

fn card(
    method: Method,
    config: &AeConfig,
    data: &FrameData,
    param_count: usize,
    epochs: Vec<EpochLoss>,
    summary: BTreeMap<String, f64>,
    start: Instant,
) -> BaselineCard {
    let mut departures = vec![format!(
        "frames area-averaged to {s}x{s} px before the autoencoder ({p} parameters)",
        s = config.size,
        p = config.param_count(data.train.frame()[0])
    )];
    if data.val.is_empty() {
        departures.push("no validation frames: the epoch was picked on training frames".into());
    }
    BaselineCard {
        format_version: CARD_FORMAT_VERSION,
        config: CardConfig::new(method, config),
        dataset: data.dataset.clone(),
        encoder: data.encoder.clone(),
        input: InputShape {
            latent_len: data.latent.iter().product(),
            latent: data.latent,
            state_dim: data.state_dim,
            image: Some(data.train.frame()),
        },
        param_count,
        train_steps: data.train.len(),
        val_steps: data.val.len(),
        training_seconds: start.elapsed().as_secs_f64(),
        epochs,
        summary,
        departures,
    }
}

fn frame_of(card: &BaselineCard) -> Result<[usize; 3], ScoreError> {
    card.input.image.ok_or(ScoreError::Shape {
        what: "camera images (the card has no frame size)",
        expected: 1,
        found: 0,
    })
}

/// AE reconstruction error as a non-conformity score.
#[derive(Debug)]
pub struct AeRecon {
    card: BaselineCard,
    ae: Autoencoder,
}

impl AeRecon {
    /// Trains the autoencoder on the nominal frames.
    pub fn train(
        config: &AeConfig,
        data: &FrameData,
        progress: &mut dyn FnMut(&EpochLoss),
    ) -> Result<Self, TrainError> {
        let start = Instant::now();
        let (ae, epochs, best) = Autoencoder::train(config, data, progress)?;
        let summary = BTreeMap::from([("best_val_loss".to_string(), best)]);
        let card = card(Method::AeRecon, config, data, config.param_count(ae.views), epochs, summary, start);
        Ok(Self { card, ae })
    }

    /// The trained autoencoder.
    pub fn autoencoder(&self) -> &Autoencoder {
        &self.ae
    }
}

impl Stored for AeRecon {
    const METHOD: Method = Method::AeRecon;

    type Config = AeConfig;

    fn from_dir(config: AeConfig, card: BaselineCard, dir: &Path) -> Result<Self, DirError> {
        let (ae, _, _) = Autoencoder::load(&config, &card, dir)?;
        Ok(Self { ae, card })
    }
}

impl NonConformity for AeRecon {
    type State = ();

    fn card(&self) -> &BaselineCard {
        &self.card
    }

    fn new_state(&self) {}

    fn step(&self, _: &mut (), input: &StepInput<'_>) -> Result<Option<f64>, ScoreError> {
        let x = self.ae.input(&self.card, input.images)?;
        let recon = self.ae.decode(&self.ae.encode(&x)?)?;
        Ok(Some(f64::from((recon - &x)?.sqr()?.mean_all()?.to_scalar::<f32>()?)))
    }

    fn save(&self, dir: &Path) -> Result<(), DirError> {
        self.ae.save_with(&self.card, Arrays::new(), dir)
    }
}

/// AE z-sim as a non-conformity score: the autoencoder and its nominal safe set.
#[derive(Debug)]
pub struct AeZsim {
    card: BaselineCard,
    ae: Autoencoder,
    safe: NearestIndex,
}

impl AeZsim {
    /// Trains the autoencoder on the nominal frames and embeds the safe set.
    pub fn train(
        config: &AeConfig,
        data: &FrameData,
        progress: &mut dyn FnMut(&EpochLoss),
    ) -> Result<Self, TrainError> {
        let start = Instant::now();
        let (ae, epochs, best) = Autoencoder::train(config, data, progress)?;
        Self::with_autoencoder(ae, epochs, best, data, start)
    }

    /// z-sim on an autoencoder already trained by [`AeRecon::train`] on the same frames (the
    /// two methods then share one network, as in the paper).
    pub fn from_recon(recon: AeRecon, data: &FrameData) -> Result<Self, TrainError> {
        let start = Instant::now();
        let AeRecon { card, ae } = recon;
        if data.train.frame()
            != frame_of(&card).map_err(|_| TrainError::NotEnoughData { method: "ae-zsim", needed: 1, found: 0 })?
        {
            return Err(TrainError::Config {
                method: "ae-zsim",
                field: "autoencoder",
                why: format!("was trained on frames {:?}, these are {:?}", card.input.image, data.train.frame()),
            });
        }
        if data.train.size() != ae.config.size || data.val.size() != ae.config.size {
            return Err(TrainError::Config {
                method: "ae-zsim",
                field: "size",
                why: format!(
                    "the autoencoder takes {} px frames, these are reduced to {}",
                    ae.config.size,
                    data.train.size()
                ),
            });
        }
        let best = card.summary.get("best_val_loss").copied().unwrap_or(f64::NAN);
        let mut z = Self::with_autoencoder(ae, card.epochs, best, data, start)?;
        z.card.training_seconds += card.training_seconds;
        Ok(z)
    }

    fn with_autoencoder(
        ae: Autoencoder,
        epochs: Vec<EpochLoss>,
        best: f64,
        data: &FrameData,
        start: Instant,
    ) -> Result<Self, TrainError> {
        let config = ae.config.clone();
        let indices: Vec<usize> = (0..data.train.len()).step_by(config.safe_stride).collect();
        let z = ae.embed(&data.train, &indices)?;
        let safe = NearestIndex::new(config.latent_dim, z.iter().map(|&v| f64::from(v)).collect())
            .ok_or(TrainError::NotEnoughData { method: "ae-zsim", needed: 1, found: 0 })?;
        let summary =
            BTreeMap::from([("best_val_loss".to_string(), best), ("safe_set_size".to_string(), safe.len() as f64)]);
        let params = config.param_count(ae.views);
        let mut card = card(Method::AeZsim, &config, data, params, epochs, summary, start);
        card.departures.push(format!(
            "safe set: every {}th training step's embedding ({} of {}), searched exactly",
            config.safe_stride,
            safe.len(),
            data.train.len()
        ));
        Ok(Self { card, ae, safe })
    }
}

impl Stored for AeZsim {
    const METHOD: Method = Method::AeZsim;

    type Config = AeConfig;

    fn from_dir(config: AeConfig, card: BaselineCard, dir: &Path) -> Result<Self, DirError> {
        let (ae, mut a, file) = Autoencoder::load(&config, &card, dir)?;
        let n = card.summary.get("safe_set_size").copied().unwrap_or(0.0) as usize;
        let z = weights::take_f32(&mut a, &file, "safe.z", &[n, config.latent_dim])?;
        let safe = NearestIndex::new(config.latent_dim, z.iter().map(|&v| f64::from(v)).collect())
            .ok_or_else(|| DirError::Weights { file: file.clone(), what: "an empty safe set".into() })?;
        Ok(Self { card, ae, safe })
    }
}

impl NonConformity for AeZsim {
    type State = ();

    fn card(&self) -> &BaselineCard {
        &self.card
    }

    fn new_state(&self) {}

    fn step(&self, _: &mut (), input: &StepInput<'_>) -> Result<Option<f64>, ScoreError> {
        let x = self.ae.input(&self.card, input.images)?;
        let z: Vec<f64> = self.ae.encode(&x)?.flatten_all()?.to_vec1::<f32>()?.into_iter().map(f64::from).collect();
        Ok(self.safe.nearest_mse(&z))
    }

    fn save(&self, dir: &Path) -> Result<(), DirError> {
        let z: Vec<f32> = (0..self.safe.len()).flat_map(|i| self.safe.point(i).iter().map(|&v| v as f32)).collect();
        let safe = Arrays::from([("safe.z".to_string(), (vec![self.safe.len(), self.safe.dim()], Values::F32(z)))]);
        self.ae.save_with(&self.card, safe, dir)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn tiny() -> AeConfig {
        AeConfig { size: 8, channels: [2, 3, 4], latent_dim: 3, batch_size: 4, ..AeConfig::default() }
    }

    #[test]
    fn every_variable_gets_a_gradient() {
        let config = tiny();
        let ae = Autoencoder::new(&config, 2).unwrap();
        assert_eq!(ae.vars.values().map(|v| v.elem_count()).sum::<usize>(), config.param_count(2));
        let mut rng = SplitMix64::new(3);
        let x: Vec<f32> = (0..2 * 6 * 8 * 8).map(|_| rng.next_f64() as f32).collect();
        let x = Tensor::from_vec(x, (2, 6, 8, 8), &Device::Cpu).unwrap();
        let grads = ae.loss(&x).unwrap().backward().unwrap();
        for (name, v) in &ae.vars {
            let g = grads.get(v).unwrap_or_else(|| panic!("{name} has no gradient"));
            let norm = g.sqr().unwrap().sum_all().unwrap().to_scalar::<f32>().unwrap();
            assert!(norm > 0.0, "{name} has a zero gradient");
        }
    }

    #[test]
    fn the_default_parameter_count_is_the_layers_sum() {
        // One camera, 64 px, channels 16/32/64, z 64: convs 3-16-32-64, linear 64*8*8 <-> 64,
        // convs 64-32-16-3.
        let conv = |i: usize, o: usize| i * o * 9 + o;
        let flat = 64 * 8 * 8;
        let expected = conv(3, 16)
            + conv(16, 32)
            + conv(32, 64)
            + flat * 64
            + 64
            + 64 * flat
            + flat
            + conv(64, 32)
            + conv(32, 16)
            + conv(16, 3);
        assert_eq!(AeConfig::default().param_count(1), expected);
    }

    #[test]
    fn frames_are_box_averaged_per_channel_and_view() {
        // One view of 16x16 reduced to 8: each output pixel is the mean of a 2x2 block.
        let mut image = vec![0u8; 16 * 16 * 3];
        for y in 0..2 {
            for x in 0..2 {
                image[(y * 16 + x) * 3] = [10, 20, 30, 41][y * 2 + x];
            }
        }
        image[(15 * 16 + 15) * 3 + 2] = 200;
        let mut set = FrameSet::new([1, 16, 16], 8);
        set.push(&[image]).unwrap();
        assert_eq!(set.len(), 1);
        assert_eq!(set.pixels[0], 25, "(10 + 20 + 30 + 41) / 4, rounded");
        assert_eq!(set.pixels[2 * 64 + 63], 50, "blue of the last block: 200 / 4");
        assert!(set.push(&[vec![0; 10]]).is_err(), "an image of the wrong size is refused");
        // 12 px to 8: blocks of one or two rows and columns, [0, 1), [1, 3), [3, 4), ...
        let mut set12 = FrameSet::new([1, 12, 12], 8);
        let ramp: Vec<u8> = (0..12 * 12).flat_map(|i| [(i % 12) as u8 * 10, 0, 0]).collect();
        set12.push(&[ramp]).unwrap();
        assert_eq!(&set12.pixels[..4], &[0, 15, 30, 45], "columns 0, 1-2, 3, 4-5 (rounded half up)");
        assert!(set.push(&[]).is_err(), "a step without its camera is refused");
        assert_eq!(set.len(), 1, "a refused step is not added");
    }

    #[test]
    fn the_output_does_not_saturate() {
        // A decoder driven far positive still passes a gradient back (a sigmoid output would not).
        let ae = Autoencoder::new(&tiny(), 1).unwrap();
        let x = Tensor::ones((1, 3, 8, 8), candle_core::DType::F32, &Device::Cpu).unwrap();
        let bias = ae.vars.get("dec.0.bias").unwrap();
        bias.set(&Tensor::new(&[50.0f32, 50.0, 50.0], &Device::Cpu).unwrap()).unwrap();
        let grads = ae.loss(&x).unwrap().backward().unwrap();
        let g = grads.get(bias).unwrap().abs().unwrap().sum_all().unwrap().to_scalar::<f32>().unwrap();
        assert!(g > 1.0, "the output bias's gradient: {g}");
    }
}
