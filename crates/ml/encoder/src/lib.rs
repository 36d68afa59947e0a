//! wmwatch's image encoder runtime: frozen ONNX image encoders run through ONNX Runtime.
//!
//! The paper compresses every camera frame with a frozen image tokenizer (NVIDIA's Cosmos
//! continuous image tokenizer, CI8x8 or CI16x16) before the world model sees it. This crate
//! runs any encoder that honours the same contract:
//!
//! - input `[B, 3, H, W]` float32 RGB in [-1, 1], H and W multiples of 16;
//! - output `[B, C, H/f, W/f]` float32 latents, f = 8 (the bundled encoder, Cosmos CI8x8) or
//!   16 (Cosmos CI16x16); C is the model's own, 1 to [`MAX_LATENT_CHANNELS`] (64, the latent
//!   layout's limit): 16 for Cosmos and the bundled encoder, 32 for the MobileNetV2 trunk.
//!   [`Encoder::latent_channels`] reports it and every latent shape carries it; a caller that
//!   needs a particular C says so in [`EncoderOptions::latent_channels`].
//!
//! [`Encoder::load`] checks a model against the contract (and [`EncoderOptions`]) before any
//! frame is encoded; [`InputBatch`] pre-processes 8-bit RGB views of any size straight into the
//! input tensor ([`preprocess`]); [`Encoder::encode_batch`] runs it into reusable [`Latents`].
//! ONNX Runtime is a shared library found and loaded at run time ([`runtime`]).
//!
//! The repository ships a bundled encoder, `models/bundled-dct8-128.onnx` (and `-96`): a fixed
//! 8x8 block DCT of YCbCr with the same contract, see `models/README.md`; and a pretrained one,
//! `models/mobilenetv2-s8-128.onnx` (and `-96`): the stride-8, 32-channel trunk of an ImageNet
//! MobileNetV2 ([`PRETRAINED_ENCODERS`], written by `scripts/make_mobilenet_encoder.py`). Real
//! Cosmos encoders are exported to ONNX with `scripts/export_cosmos_encoder.py`.
//!
//! Tools around it:
//! - `cargo run -p wmwatch-encoder --example check_encoder -- MODEL --height H --width W`
//!   loads any encoder through this loader, runs one batch and prints the latent shape;
//! - `cargo bench -p wmwatch-encoder --bench throughput` (criterion) and
//!   `cargo run --release -p wmwatch-encoder --example bench_compare` (Rust against Python
//!   `onnxruntime`, `benches/ort_python.py`, on the same model, batches and threads);
//! - `scripts/test_cosmos_export.sh`: the Cosmos export path end to end on a TorchScript
//!   stand-in (needs torch, so it is outside `cargo test`).
//!
//! ```no_run
//! use wmwatch_encoder::{Encoder, EncoderOptions};
//!
//! let mut encoder = Encoder::load("models/bundled-dct8-128.onnx", &EncoderOptions::default())?;
//! let frame = vec![128u8; 720 * 1280 * 3]; // one 1280x720 RGB camera view
//! let latents = encoder.encode(&[&frame], 720, 1280)?;
//! assert_eq!(latents.shape(), [1, 16, 16, 16]);
//! # Ok::<(), Box<dyn std::error::Error>>(())
//! ```

mod batch;
mod encoder;
mod error;
pub mod preprocess;
pub mod runtime;
mod validate;

pub use batch::{INPUT_CHANNELS, InputBatch, Latents};
pub use encoder::{DEFAULT_MAX_BATCH, Encoder, EncoderOptions, ExecutionProvider, fnv1a64};
pub use error::{EncodeError, EncoderLoadError, OptionsError};
pub use runtime::{Runtime, RuntimeError};
pub use validate::MAX_LATENT_CHANNELS;

/// Tensor element types, as load errors report them (ONNX Runtime's own enum).
pub use ort::value::TensorElementType;

/// The shipped encoders' files and the workspace root (they live in the ONNX-Runtime-free
/// `wmwatch-encoder-config`, which the scorer reads too).
pub use wmwatch_encoder_config::{BUNDLED_ENCODERS, PRETRAINED_ENCODERS, workspace_root};
