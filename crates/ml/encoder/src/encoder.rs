//! [`Encoder`]: an ONNX image encoder, checked against the contract at load and run through
//! ONNX Runtime.

use std::path::{Path, PathBuf};

use ort::session::Session;
use ort::value::{DynValue, TensorRef};

use crate::batch::{INPUT_CHANNELS, InputBatch, Latents, check_view};
use crate::error::{EncodeError, EncoderLoadError, OptionsError};
use crate::runtime::runtime;
use crate::validate::{
    LatentGeometry, MAX_LATENT_CHANNELS, check_declared, check_latent, check_model_proto, is_static,
};

/// Frames per run when neither the model nor the options fix the batch.
pub const DEFAULT_MAX_BATCH: usize = 32;

/// Where ONNX Runtime runs the model.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
#[non_exhaustive]
pub enum ExecutionProvider {
    /// ONNX Runtime's CPU kernels.
    #[default]
    Cpu,
    /// NVIDIA CUDA on the given device. Needs the `cuda` cargo feature and a CUDA build of
    /// ONNX Runtime (the PyPI `onnxruntime-gpu` wheel's library, not the CPU one that
    /// `scripts/setup` fetches); a session that cannot register it fails to load.
    Cuda {
        /// The CUDA device ordinal.
        device: i32,
    },
}

/// How to load an encoder.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct EncoderOptions {
    /// ONNX Runtime intra-op threads; 0 lets ONNX Runtime choose (one per core). Each encoder
    /// has its own thread pool, whose idle workers spin for a while after each run: on a small
    /// machine, run one encoder per process (two sessions' pools on 2 cores cost about 5-10 %).
    pub threads: usize,
    /// Where to run.
    pub provider: ExecutionProvider,
    /// Most frames per run. `None`: the model's fixed batch, else [`DEFAULT_MAX_BATCH`]. A model
    /// with a fixed batch runs exactly that many frames per run (short batches are padded).
    pub batch: Option<usize>,
    /// Most frames per ONNX Runtime run inside one batch ([`Encoder::encode_batch`],
    /// [`Encoder::encode`]): a batch of more is run in pieces of this many, and the latents are
    /// the same. `None`: a batch is one run. For a model with a fixed batch it has no effect.
    /// Some models run slower per frame in large runs: MobileNetV2 at 128 px gave about 1,450
    /// frames/s at runs of 1-4 frames and 800-880 at 16-32 on the project's 2-core machine
    /// (the README's encoder bench), its activations no longer in cache.
    pub run_frames: Option<usize>,
    /// Input `(height, width)`. `None`: the model's fixed size. Required for a model whose
    /// height or width is dynamic; must equal a fixed one.
    pub input_size: Option<(usize, usize)>,
    /// Expected downsampling factor. `None`: 8 or 16, read from the model.
    pub downsample: Option<usize>,
    /// Expected latent channels. `None`: any count in 1..=[`MAX_LATENT_CHANNELS`], read from the
    /// model (16 for Cosmos CI8x8 and the bundled encoder, 32 for the MobileNetV2 trunk).
    pub latent_channels: Option<usize>,
    /// ONNX Runtime library to load, overriding `ORT_DYLIB_PATH` and the workspace search (see
    /// [`runtime`](crate::runtime)).
    pub ort_library: Option<PathBuf>,
}

/// An image encoder: `[B,3,H,W]` f32 RGB in [-1, 1] to `[B,C,H/f,W/f]` f32 latents, C read
/// from the model.
pub struct Encoder {
    session: Session,
    file: PathBuf,
    identity: String,
    content_hash: u64,
    input_size: (usize, usize),
    latent: LatentGeometry,
    /// The model's fixed batch, if it has one.
    model_batch: Option<usize>,
    output_name: String,
    max_batch: usize,
    /// Reused by [`Encoder::encode`].
    scratch: Option<InputBatch>,
    /// Most frames per ONNX Runtime run (`EncoderOptions::run_frames`, at most `max_batch`).
    run_frames: usize,
}

impl std::fmt::Debug for Encoder {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Encoder")
            .field("identity", &self.identity)
            .field("input_size", &self.input_size)
            .field("latent", &self.latent)
            .field("model_batch", &self.model_batch)
            .field("max_batch", &self.max_batch)
            .finish_non_exhaustive()
    }
}

/// FNV-1a, 64 bit: a small, stable content hash for [`Encoder::identity`] (not for security).
/// The `fnv` crate's, as every content hash in the project (latent caches and model cards
/// record the same value: `wmwatch_dataset::latent_cache::fnv1a`).
pub fn fnv1a64(bytes: &[u8]) -> u64 {
    use std::hash::Hasher;
    let mut h = fnv::FnvHasher::default();
    h.write(bytes);
    h.finish()
}

impl Encoder {
    /// Loads the ONNX model at `path` and checks it against the contract and `options`.
    ///
    /// Starts ONNX Runtime on first use (see [`runtime`](crate::runtime)). A model whose
    /// latent shape is not fully declared is run once on zeros to learn it.
    pub fn load(path: impl AsRef<Path>, options: &EncoderOptions) -> Result<Self, EncoderLoadError> {
        let file = path.as_ref().to_path_buf();
        if options.batch == Some(0) {
            return Err(OptionsError::ZeroBatch.into());
        }
        if options.run_frames == Some(0) {
            return Err(OptionsError::ZeroRunFrames.into());
        }
        if options.downsample == Some(0) {
            return Err(OptionsError::ZeroDownsample.into());
        }
        if let Some(channels) = options.latent_channels
            && !(1..=MAX_LATENT_CHANNELS).contains(&channels)
        {
            return Err(OptionsError::LatentChannels { channels }.into());
        }
        let bytes = match std::fs::read(&file) {
            Ok(bytes) => bytes,
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => {
                return Err(EncoderLoadError::MissingFile { file });
            }
            Err(source) => return Err(EncoderLoadError::Read { file, source }),
        };
        let content_hash = fnv1a64(&bytes);
        let name = file.file_name().map_or_else(|| file.display().to_string(), |n| n.to_string_lossy().into_owned());
        let identity = format!("{name}@fnv1a64:{content_hash:016x}");

        if let Err(offset) = check_model_proto(&bytes) {
            return Err(EncoderLoadError::NotOnnx { file, offset });
        }
        let runtime = runtime(options.ort_library.as_deref())?;
        let session_error = |source: ort::Error| EncoderLoadError::Session { file: file.clone(), source };
        let mut builder = Session::builder(runtime.environment()).map_err(session_error)?;
        if options.threads > 0 {
            builder = builder.with_intra_threads(options.threads).map_err(|e| session_error(e.into()))?;
        }
        builder = with_provider(builder, options.provider).map_err(|e| match e {
            ProviderError::NotBuilt => EncoderLoadError::Options(OptionsError::CudaNotBuilt),
            ProviderError::Ort(source) => session_error(source),
        })?;
        // From memory: the bytes are read already, and a model with external data would not be
        // an encoder this crate ships or exports.
        let mut session = builder
            .commit_from_memory(&bytes)
            .map_err(|source| EncoderLoadError::CorruptOnnx { file: file.clone(), source })?;

        let declared = check_declared(&file, &session, options.input_size, options.batch)?;
        let input_size = declared.input_size;
        let model_batch = declared.batch;
        let max_batch = options.batch.or(model_batch).unwrap_or(DEFAULT_MAX_BATCH);
        let latent_shape = if is_static(&declared.output[1..]) {
            declared.output.clone()
        } else {
            trial_run(&mut session, &file, input_size, model_batch.unwrap_or(1))?
        };
        let latent = check_latent(&file, &latent_shape, input_size, options.latent_channels, options.downsample)?;
        Ok(Self {
            session,
            file,
            identity,
            content_hash,
            input_size,
            latent,
            model_batch,
            output_name: declared.output_name,
            max_batch,
            // A fixed-batch model always runs its whole batch.
            run_frames: match model_batch {
                Some(_) => max_batch,
                None => options.run_frames.unwrap_or(max_batch).min(max_batch),
            },
            scratch: None,
        })
    }

    /// The model file.
    pub fn file(&self) -> &Path {
        &self.file
    }

    /// Input `(height, width)` in pixels.
    pub fn input_size(&self) -> (usize, usize) {
        self.input_size
    }

    /// One frame's latent shape `(channels, height / f, width / f)`.
    pub fn latent_shape(&self) -> (usize, usize, usize) {
        (self.latent.channels, self.latent.height, self.latent.width)
    }

    /// Latent channels C, as the model declares (or, if dynamic, produces) them: 1..=64.
    pub fn latent_channels(&self) -> usize {
        self.latent.channels
    }

    /// The downsampling factor `f` (8 or 16 for the contract's encoders).
    pub fn downsample(&self) -> usize {
        self.latent.downsample
    }

    /// Most frames per ONNX Runtime run (the capacity of [`input_batch`](Self::input_batch)).
    pub fn max_batch(&self) -> usize {
        self.max_batch
    }

    /// Most frames per ONNX Runtime run ([`EncoderOptions::run_frames`], at most
    /// [`max_batch`](Self::max_batch); a fixed-batch model's batch).
    pub fn run_frames(&self) -> usize {
        self.run_frames
    }

    /// The model's fixed batch, or `None` if its batch dimension is dynamic.
    pub fn fixed_batch(&self) -> Option<usize> {
        self.model_batch
    }

    /// Names the model by file name and content hash, e.g.
    /// `bundled-dct8-128.onnx@fnv1a64:0123456789abcdef`, so latents cached with one encoder
    /// are refused by another.
    pub fn identity(&self) -> &str {
        &self.identity
    }

    /// The FNV-1a 64 hash of the model file's bytes.
    pub fn content_hash(&self) -> u64 {
        self.content_hash
    }

    /// An empty input batch that fits this encoder.
    pub fn input_batch(&self) -> InputBatch {
        InputBatch::new(self.max_batch, self.input_size.0, self.input_size.1)
    }

    /// An empty latent buffer that fits this encoder.
    pub fn latents(&self) -> Latents {
        let (c, h, w) = self.latent_shape();
        Latents::new(c, h, w)
    }

    /// Encodes `views`, each `src_h x src_w` 8-bit RGB (HWC), in runs of up to
    /// [`max_batch`](Self::max_batch) frames. Every view is checked before any is encoded.
    pub fn encode(&mut self, views: &[&[u8]], src_h: usize, src_w: usize) -> Result<Latents, EncodeError> {
        for (index, view) in views.iter().enumerate() {
            check_view(view, src_h, src_w, index)?;
        }
        let mut out = self.latents();
        if views.is_empty() {
            return Ok(out);
        }
        let mut inputs = self.scratch.take().unwrap_or_else(|| self.input_batch());
        let result = if views.len() <= self.run_frames {
            // One run: keep ONNX Runtime's output buffer.
            self.encode_chunk(&mut inputs, views, src_h, src_w)
                .map(|value| out.set_runtime(value, [views.len(), out.shape[1], out.shape[2], out.shape[3]]))
        } else {
            let shape = [views.len(), out.shape[1], out.shape[2], out.shape[3]];
            let frame_len = out.frame_len();
            let data = out.set_owned(shape);
            data.clear();
            data.reserve(views.len() * frame_len);
            views.chunks(self.run_frames).try_for_each(|chunk| {
                let value = self.encode_chunk(&mut inputs, chunk, src_h, src_w)?;
                let (_, latents) = value.try_extract_tensor::<f32>().map_err(|source| EncodeError::Run { source })?;
                data.extend_from_slice(&latents[..chunk.len() * frame_len]);
                Ok(())
            })
        };
        self.scratch = Some(inputs);
        result?;
        Ok(out)
    }

    /// Pre-processes up to `max_batch` views into `inputs` and runs them.
    fn encode_chunk(
        &mut self,
        inputs: &mut InputBatch,
        views: &[&[u8]],
        src_h: usize,
        src_w: usize,
    ) -> Result<DynValue, EncodeError> {
        inputs.clear();
        for view in views {
            inputs.push_rgb8(view, src_h, src_w)?;
        }
        self.run(inputs)
    }

    /// Encodes the frames of `inputs` (made by [`input_batch`](Self::input_batch)) into `out`,
    /// replacing its contents. The latents stay in ONNX Runtime's output buffer (no copy);
    /// `inputs` keeps its buffer for the next batch.
    pub fn encode_batch(&mut self, inputs: &mut InputBatch, out: &mut Latents) -> Result<(), EncodeError> {
        if inputs.input_size() != self.input_size || inputs.capacity() > self.max_batch {
            return Err(EncodeError::BatchShape {
                expected_size: self.input_size,
                expected_capacity: self.max_batch,
                found_size: inputs.input_size(),
                found_capacity: inputs.capacity(),
            });
        }
        let (c, h, w) = self.latent_shape();
        if inputs.is_empty() {
            out.set_owned([0, c, h, w]).clear();
        } else if inputs.len() > self.run_frames {
            // Runs of `run_frames` frames, their latents copied into `out` one after another.
            let (ih, iw) = self.input_size;
            let (frame_in, frame_out) = (INPUT_CHANNELS * ih * iw, c * h * w);
            let frames = inputs.len();
            let data = out.set_owned([frames, c, h, w]);
            data.clear();
            data.reserve(frames * frame_out);
            for chunk in inputs.as_slice()[..frames * frame_in].chunks(self.run_frames * frame_in) {
                let n = chunk.len() / frame_in;
                let value = self.run_slice(chunk, n)?;
                let (_, latents) = value.try_extract_tensor::<f32>().map_err(|source| EncodeError::Run { source })?;
                data.extend_from_slice(&latents[..n * frame_out]);
            }
        } else {
            // The output stays in ONNX Runtime's buffer: no copy (Python's onnxruntime hands out
            // its outputs the same way).
            let value = self.run(inputs)?;
            out.set_runtime(value, [inputs.len(), c, h, w]);
        }
        Ok(())
    }

    /// One ONNX Runtime run over the frames of `inputs`: the output value, its shape checked
    /// (`[run frames, C, h, w]`, where a fixed-batch model's run frames may exceed
    /// `inputs.len()`).
    fn run(&mut self, inputs: &mut InputBatch) -> Result<DynValue, EncodeError> {
        let frames = inputs.len();
        // A fixed-batch model always gets its full batch; the padding frames are zeros.
        let run_frames = self.model_batch.unwrap_or(frames);
        let data = match self.model_batch {
            Some(n) => inputs.padded(n),
            None => inputs.as_slice(),
        };
        self.run_slice(data, run_frames)
    }

    /// One run of `run_frames` planar frames `data` (`[run_frames, 3, H, W]`).
    fn run_slice(&mut self, data: &[f32], run_frames: usize) -> Result<DynValue, EncodeError> {
        let (h, w) = self.input_size;
        let (c, lh, lw) = self.latent_shape();
        let run_error = |source| EncodeError::Run { source };
        let tensor = TensorRef::from_array_view(([run_frames, INPUT_CHANNELS, h, w], data)).map_err(run_error)?;
        let mut outputs = self.session.run(ort::inputs![tensor]).map_err(run_error)?;
        let value = outputs.remove(&self.output_name).expect("the validated output is always produced");
        let (shape, _) = value.try_extract_tensor::<f32>().map_err(run_error)?;
        let expected = [run_frames, c, lh, lw];
        if shape.len() != 4 || shape.iter().zip(expected).any(|(&d, e)| d != e as i64) {
            return Err(EncodeError::WrongLatentShape { expected, found: shape.to_vec() });
        }
        Ok(value)
    }
}

/// Runs the model once on zeros to learn a latent shape that is not fully declared.
fn trial_run(
    session: &mut Session,
    file: &Path,
    (h, w): (usize, usize),
    batch: usize,
) -> Result<Vec<i64>, EncoderLoadError> {
    let error = |source| EncoderLoadError::TrialRun { file: file.to_path_buf(), source };
    let zeros = vec![0.0f32; batch * INPUT_CHANNELS * h * w];
    let tensor = TensorRef::from_array_view(([batch, INPUT_CHANNELS, h, w], &zeros[..])).map_err(error)?;
    let outputs = session.run(ort::inputs![tensor]).map_err(error)?;
    let shape = outputs[0].try_extract_tensor::<f32>().map_err(error)?.0.to_vec();
    Ok(shape)
}

enum ProviderError {
    #[cfg_attr(feature = "cuda", allow(dead_code))]
    NotBuilt,
    #[cfg_attr(not(feature = "cuda"), allow(dead_code))]
    Ort(ort::Error),
}

fn with_provider(
    builder: ort::session::builder::SessionBuilder,
    provider: ExecutionProvider,
) -> Result<ort::session::builder::SessionBuilder, ProviderError> {
    match provider {
        ExecutionProvider::Cpu => Ok(builder),
        #[cfg(feature = "cuda")]
        ExecutionProvider::Cuda { device } => builder
            .with_execution_providers([ort::ep::CUDA::default().with_device_id(device).build().error_on_failure()])
            .map_err(|e| ProviderError::Ort(e.into())),
        #[cfg(not(feature = "cuda"))]
        ExecutionProvider::Cuda { .. } => Err(ProviderError::NotBuilt),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn encoders_and_buffers_can_move_to_a_worker_thread() {
        fn send<T: Send>() {}
        send::<Encoder>();
        send::<InputBatch>();
        send::<Latents>();
    }

    #[test]
    fn fnv1a64_matches_the_published_test_vectors() {
        // From the FNV reference test suite (Fowler, Noll, Vo).
        assert_eq!(fnv1a64(b""), 0xcbf2_9ce4_8422_2325);
        assert_eq!(fnv1a64(b"a"), 0xaf63_dc4c_8601_ec8c);
        assert_eq!(fnv1a64(b"foobar"), 0x8594_4171_f739_67e8);
    }
}
