//! Errors of loading an encoder ([`EncoderLoadError`]) and of encoding ([`EncodeError`]).
//!
//! Shapes are reported as ONNX reports them: `-1` stands for a dynamic (symbolic) dimension.

use std::path::PathBuf;

use ort::value::TensorElementType;

use crate::runtime::RuntimeError;

/// Why [`Encoder::load`](crate::Encoder::load) refused a model.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum EncoderLoadError {
    /// ONNX Runtime could not be started.
    #[error(transparent)]
    Runtime(#[from] RuntimeError),
    /// The options are inconsistent on their own (no model involved).
    #[error("bad encoder options: {0}")]
    Options(#[from] OptionsError),
    /// The model file does not exist.
    #[error("encoder model {} does not exist", file.display())]
    MissingFile {
        /// The model file.
        file: PathBuf,
    },
    /// The model file exists but could not be read.
    #[error("cannot read encoder model {}: {source}", file.display())]
    Read {
        /// The model file.
        file: PathBuf,
        /// The I/O error.
        #[source]
        source: std::io::Error,
    },
    /// The file is not an ONNX model: not a protobuf `ModelProto` with a graph.
    #[error("{} is not an ONNX model (no protobuf ModelProto with a graph; unreadable from byte {offset})", file.display())]
    NotOnnx {
        /// The model file.
        file: PathBuf,
        /// Where the file stops making sense as a `ModelProto` (its length if no graph).
        offset: usize,
    },
    /// The file is an ONNX protobuf, but ONNX Runtime cannot build a session from it: a
    /// malformed graph, a missing opset, an operator this runtime lacks. (ONNX Runtime reports
    /// most of these with a generic error code, so they are not told apart.)
    #[error("ONNX Runtime refuses {} as a model: {source}", file.display())]
    CorruptOnnx {
        /// The model file.
        file: PathBuf,
        /// What ONNX Runtime reported.
        #[source]
        source: ort::Error,
    },
    /// The session options could not be set up (threads, execution provider).
    #[error("cannot create an ONNX Runtime session for {}: {source}", file.display())]
    Session {
        /// The model file.
        file: PathBuf,
        /// What ONNX Runtime reported.
        #[source]
        source: ort::Error,
    },
    /// The model does not have exactly one input.
    #[error("encoder {} must have exactly one input (the image batch), it has {}: {names:?}", file.display(), names.len())]
    WrongInputCount {
        /// The model file.
        file: PathBuf,
        /// The names of the model's inputs.
        names: Vec<String>,
    },
    /// The model does not have exactly one output.
    #[error("encoder {} must have exactly one output (the latent), it has {}: {names:?}", file.display(), names.len())]
    WrongOutputCount {
        /// The model file.
        file: PathBuf,
        /// The names of the model's outputs.
        names: Vec<String>,
    },
    /// An input or output is not a tensor (a sequence, a map, an optional).
    #[error("{} of encoder {} is not a tensor", name, file.display())]
    NotATensor {
        /// The model file.
        file: PathBuf,
        /// The input or output name.
        name: String,
    },
    /// The input's element type is not float32.
    #[error("input {name} of encoder {} is {found}, expected f32", file.display())]
    WrongInputType {
        /// The model file.
        file: PathBuf,
        /// The input name.
        name: String,
        /// The element type the model declares.
        found: TensorElementType,
    },
    /// The output's element type is not float32.
    #[error("output {name} of encoder {} is {found}, expected f32", file.display())]
    WrongOutputType {
        /// The model file.
        file: PathBuf,
        /// The output name.
        name: String,
        /// The element type the model declares.
        found: TensorElementType,
    },
    /// The input is not a rank-4 `[B,3,H,W]` tensor.
    #[error("input of encoder {} has shape {found:?}, expected rank 4 [B,3,H,W]", file.display())]
    WrongInputRank {
        /// The model file.
        file: PathBuf,
        /// The declared shape.
        found: Vec<i64>,
    },
    /// The output is not a rank-4 `[B,C,h,w]` tensor.
    #[error("output of encoder {} has shape {found:?}, expected rank 4 [B,C,h,w]", file.display())]
    WrongOutputRank {
        /// The model file.
        file: PathBuf,
        /// The declared (or, for dynamic models, the produced) shape.
        found: Vec<i64>,
    },
    /// The input does not take 3 (RGB) channels.
    #[error("input of encoder {} has shape {found:?}: {} channels, expected 3 (RGB)", file.display(), found[1])]
    WrongInputChannels {
        /// The model file.
        file: PathBuf,
        /// The declared shape.
        found: Vec<i64>,
    },
    /// The output's latent channel count is outside 1..=[`MAX_LATENT_CHANNELS`](crate::MAX_LATENT_CHANNELS),
    /// or not the configured one ([`EncoderOptions::latent_channels`](crate::EncoderOptions::latent_channels)).
    #[error("output of encoder {} has shape {found:?}: {} channels, expected {}", file.display(), found[1], expected.map_or_else(|| format!("1 to {}", crate::MAX_LATENT_CHANNELS), |c| format!("{c} (configured)")))]
    WrongOutputChannels {
        /// The model file.
        file: PathBuf,
        /// The configured channel count, if any (else the range 1..=64 applies).
        expected: Option<usize>,
        /// The declared (or produced) shape.
        found: Vec<i64>,
    },
    /// The model's fixed input size differs from the configured one.
    #[error("input of encoder {} has shape {found:?}, expected H x W = {} x {}", file.display(), expected.0, expected.1)]
    WrongInputShape {
        /// The model file.
        file: PathBuf,
        /// The configured `(height, width)`.
        expected: (usize, usize),
        /// The declared shape.
        found: Vec<i64>,
    },
    /// The model's input height or width is dynamic and no input size was configured.
    #[error("input of encoder {} has dynamic size {found:?}; set the input size (height, width) in the options", file.display())]
    InputSizeUnknown {
        /// The model file.
        file: PathBuf,
        /// The declared shape.
        found: Vec<i64>,
    },
    /// The encoder's input height or width is not a positive multiple of 16.
    #[error("input size {height} x {width} of encoder {} is not a positive multiple of 16", file.display())]
    InputSizeNotMultipleOf16 {
        /// The model file.
        file: PathBuf,
        /// Input height.
        height: usize,
        /// Input width.
        width: usize,
    },
    /// The latent's height and width are not the input's divided by one integer factor (or not
    /// by the configured one).
    #[error("encoder {} maps {} x {} to a {} x {} latent, expected a downsampling of {}", file.display(), input.0, input.1, output.0, output.1, expected.map_or("8 or 16 on both axes".to_string(), |f| f.to_string()))]
    WrongDownsample {
        /// The model file.
        file: PathBuf,
        /// The input `(height, width)`.
        input: (usize, usize),
        /// The latent `(height, width)`.
        output: (i64, i64),
        /// The configured factor, if any.
        expected: Option<usize>,
    },
    /// The model's batch dimension is fixed and differs from the configured batch.
    #[error("encoder {} has a fixed batch of {model}, but a batch of {requested} was configured", file.display())]
    BatchMismatch {
        /// The model file.
        file: PathBuf,
        /// The model's fixed batch.
        model: usize,
        /// The configured batch.
        requested: usize,
    },
    /// The latent's batch dimension differs from the input's.
    #[error("encoder {} maps a batch of {input} to a batch of {output}", file.display())]
    WrongOutputBatch {
        /// The model file.
        file: PathBuf,
        /// The input's batch.
        input: i64,
        /// The output's batch.
        output: i64,
    },
    /// A trial run, needed to learn a dynamic output shape, failed.
    #[error("trial run of encoder {} failed: {source}", file.display())]
    TrialRun {
        /// The model file.
        file: PathBuf,
        /// What ONNX Runtime reported.
        #[source]
        source: ort::Error,
    },
}

/// Options that are wrong before any model is read.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[non_exhaustive]
pub enum OptionsError {
    /// A batch of zero frames was configured.
    #[error("batch must be at least 1")]
    ZeroBatch,
    /// Runs of zero frames were configured.
    #[error("run_frames must be at least 1")]
    ZeroRunFrames,
    /// A downsampling factor of zero was configured.
    #[error("downsample factor must be at least 1")]
    ZeroDownsample,
    /// The configured latent channel count is outside 1..=[`MAX_LATENT_CHANNELS`](crate::MAX_LATENT_CHANNELS).
    #[error("latent_channels = {channels} is out of range 1..={}", crate::MAX_LATENT_CHANNELS)]
    LatentChannels {
        /// The configured count.
        channels: usize,
    },
    /// The CUDA provider was asked for but this build has no `cuda` feature.
    #[error("the CUDA execution provider needs wmwatch-encoder built with the `cuda` feature")]
    CudaNotBuilt,
}

/// Why a batch could not be encoded.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum EncodeError {
    /// A view's byte length is not `src_h * src_w * 3`.
    #[error("frame {index} has {found} bytes, expected {expected} (RGB of the given size)")]
    WrongFrameSize {
        /// The frame's index in the call (or its slot in the [`InputBatch`](crate::InputBatch)).
        index: usize,
        /// `src_h * src_w * 3`.
        expected: usize,
        /// The view's length.
        found: usize,
    },
    /// The source height or width is zero.
    #[error("source frames are {height} x {width}: empty")]
    EmptySource {
        /// Source height.
        height: usize,
        /// Source width.
        width: usize,
    },
    /// A frame was pushed into a full [`InputBatch`](crate::InputBatch).
    #[error("input batch is full ({capacity} frames)")]
    BatchFull {
        /// The batch's capacity.
        capacity: usize,
    },
    /// The [`InputBatch`](crate::InputBatch) was made for another encoder (size or capacity).
    #[error("input batch holds up to {found_capacity} frames of {} x {}, this encoder takes up to {expected_capacity} of {} x {}", found_size.0, found_size.1, expected_size.0, expected_size.1)]
    BatchShape {
        /// The encoder's `(height, width)`.
        expected_size: (usize, usize),
        /// The encoder's maximum batch.
        expected_capacity: usize,
        /// The batch's `(height, width)`.
        found_size: (usize, usize),
        /// The batch's capacity.
        found_capacity: usize,
    },
    /// ONNX Runtime failed to run the model.
    #[error("encoder run failed: {source}")]
    Run {
        /// What ONNX Runtime reported.
        #[source]
        source: ort::Error,
    },
    /// The model produced a latent of another shape than it was validated for.
    #[error("encoder produced a latent of shape {found:?}, expected {expected:?}")]
    WrongLatentShape {
        /// `[B, C, h, w]`.
        expected: [usize; 4],
        /// What the model produced.
        found: Vec<i64>,
    },
}
