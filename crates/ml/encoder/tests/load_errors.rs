//! The loader refuses models that break the encoder contract, each with its own error, and
//! encoding refuses malformed frames without panicking.

#![allow(clippy::unwrap_used)] // a test: a failed unwrap is a failed test

mod common;

use common::{bundled, fixture, workspace};
use wmwatch_encoder::{EncodeError, Encoder, EncoderLoadError, EncoderOptions, OptionsError};

fn load(path: impl AsRef<std::path::Path>) -> Result<Encoder, EncoderLoadError> {
    Encoder::load(path, &EncoderOptions::default())
}

/// A scratch file holding `bytes`, named `...-<name>` (the suffix keeps the extension), removed
/// when the returned guard drops.
fn scratch_file(name: &str, bytes: &[u8]) -> tempfile::NamedTempFile {
    let mut f = tempfile::Builder::new().prefix("wmwatch-encoder-").suffix(&format!("-{name}")).tempfile().unwrap();
    std::io::Write::write_all(&mut f, bytes).unwrap();
    f
}

#[test]
fn missing_file() {
    let err = load(workspace().join("models/no-such-encoder.onnx")).unwrap_err();
    assert!(matches!(err, EncoderLoadError::MissingFile { .. }), "{err:?}");
    assert!(err.to_string().contains("no-such-encoder.onnx"));
}

#[test]
fn a_file_that_is_not_onnx_is_an_error() {
    for (name, bytes) in [
        ("text.onnx", b"this is not an ONNX model\n".as_slice()),
        ("empty.onnx", b"".as_slice()),
        ("binary.onnx", &[0xff, 0x00, 0x13, 0x37, 0xde, 0xad, 0xbe, 0xef][..]),
    ] {
        let path = scratch_file(name, bytes);
        let err = load(&path).unwrap_err();
        assert!(matches!(err, EncoderLoadError::NotOnnx { .. }), "{name}: {err:?}");
    }
}

#[test]
fn a_truncated_model_is_an_error() {
    let bytes = std::fs::read(bundled(128)).unwrap();
    let path = scratch_file("truncated.onnx", &bytes[..bytes.len() / 2]);
    let err = load(&path).unwrap_err();
    assert!(matches!(err, EncoderLoadError::NotOnnx { .. }), "{err:?}");
    // A well-formed protobuf whose graph is garbage: ONNX Runtime refuses it.
    // ir_version 8, graph = one node (field 1) whose op_type (field 4) is "?" and no opset.
    let path = scratch_file("bad-graph.onnx", &[0x08, 0x08, 0x3a, 0x05, 0x0a, 0x03, 0x22, 0x01, b'?']);
    let err = load(&path).unwrap_err();
    assert!(matches!(err, EncoderLoadError::CorruptOnnx { .. }), "{err:?}");
}

#[test]
fn wrong_input_channels() {
    let err = load(fixture("wrong-input-channels.onnx")).unwrap_err();
    let EncoderLoadError::WrongInputChannels { found, .. } = &err else { panic!("{err:?}") };
    assert_eq!(found, &[-1, 1, 128, 128]);
}

#[test]
fn wrong_output_channels() {
    // The fixture has 8 latent channels: within the contract's 1..=64, so it loads and says so...
    let encoder = load(fixture("wrong-output-channels.onnx")).unwrap();
    assert_eq!((encoder.latent_channels(), encoder.latent_shape()), (8, (8, 16, 16)));
    // ...but not where 16 are asked for: a one-line error naming the file and both counts.
    let options = EncoderOptions { latent_channels: Some(16), ..EncoderOptions::default() };
    let err = Encoder::load(fixture("wrong-output-channels.onnx"), &options).unwrap_err();
    let EncoderLoadError::WrongOutputChannels { expected: Some(16), found, .. } = &err else { panic!("{err:?}") };
    assert_eq!(found, &[-1, 8, 16, 16]);
    let message = err.to_string();
    assert!(message.contains("wrong-output-channels.onnx"), "{message}");
    assert!(message.contains("8 channels, expected 16"), "{message}");
    assert!(!message.contains('\n'), "one line: {message}");
    // A configured count outside the layout's limit is refused before the model is read.
    for channels in [0, 65] {
        let options = EncoderOptions { latent_channels: Some(channels), ..EncoderOptions::default() };
        let err = Encoder::load(bundled(128), &options).unwrap_err();
        assert!(matches!(err, EncoderLoadError::Options(OptionsError::LatentChannels { .. })), "{err:?}");
    }
}

#[test]
fn wrong_input_type() {
    let err = load(fixture("wrong-input-type.onnx")).unwrap_err();
    assert!(
        matches!(err, EncoderLoadError::WrongInputType { found: wmwatch_encoder::TensorElementType::Float64, .. }),
        "{err:?}"
    );
}

#[test]
fn wrong_input_rank() {
    let err = load(fixture("wrong-input-rank.onnx")).unwrap_err();
    let EncoderLoadError::WrongInputRank { found, .. } = &err else { panic!("{err:?}") };
    assert_eq!(found, &[3, 128, 128]);
}

#[test]
fn extra_input() {
    let err = load(fixture("two-inputs.onnx")).unwrap_err();
    let EncoderLoadError::WrongInputCount { names, .. } = &err else { panic!("{err:?}") };
    assert_eq!(names, &["image", "offset"]);
}

#[test]
fn wrong_downsample() {
    let err = load(fixture("wrong-downsample.onnx")).unwrap_err();
    let EncoderLoadError::WrongDownsample { input, output, expected, .. } = &err else { panic!("{err:?}") };
    assert_eq!((*input, *output, *expected), ((128, 128), (32, 32), None));
    // The same model is accepted when 4x is what the caller asked for.
    let options = EncoderOptions { downsample: Some(4), ..EncoderOptions::default() };
    assert_eq!(Encoder::load(fixture("wrong-downsample.onnx"), &options).unwrap().downsample(), 4);
}

#[test]
fn input_size_must_match_a_fixed_model() {
    let options = EncoderOptions { input_size: Some((128, 128)), ..EncoderOptions::default() };
    let err = Encoder::load(bundled(96), &options).unwrap_err();
    let EncoderLoadError::WrongInputShape { expected, found, .. } = &err else { panic!("{err:?}") };
    assert_eq!((*expected, found.as_slice()), ((128, 128), &[-1, 3, 96, 96][..]));
    let options = EncoderOptions { input_size: Some((96, 96)), ..EncoderOptions::default() };
    assert_eq!(Encoder::load(bundled(96), &options).unwrap().latent_shape(), (16, 12, 12));
}

#[test]
fn dynamic_size_models_need_a_size_and_are_probed() {
    let err = load(fixture("dynamic-size-pool8.onnx")).unwrap_err();
    assert!(matches!(err, EncoderLoadError::InputSizeUnknown { .. }), "{err:?}");
    let options = EncoderOptions { input_size: Some((64, 96)), ..EncoderOptions::default() };
    let mut encoder = Encoder::load(fixture("dynamic-size-pool8.onnx"), &options).unwrap();
    assert_eq!((encoder.input_size(), encoder.latent_shape(), encoder.downsample()), ((64, 96), (16, 8, 12), 8));
    let frame = vec![255u8; 64 * 96 * 3];
    let latents = encoder.encode(&[&frame, &frame], 64, 96).unwrap();
    assert_eq!(latents.shape(), [2, 16, 8, 12]);
    assert!(latents.as_slice().iter().all(|&v| (v - 1.0).abs() < 1e-6));
    let options = EncoderOptions { input_size: Some((64, 90)), ..EncoderOptions::default() };
    let err = Encoder::load(fixture("dynamic-size-pool8.onnx"), &options).unwrap_err();
    assert!(matches!(err, EncoderLoadError::InputSizeNotMultipleOf16 { height: 64, width: 90, .. }), "{err:?}");
}

#[test]
fn bad_options() {
    let options = EncoderOptions { batch: Some(0), ..EncoderOptions::default() };
    let err = Encoder::load(bundled(128), &options).unwrap_err();
    assert!(matches!(err, EncoderLoadError::Options(OptionsError::ZeroBatch)), "{err:?}");
    #[cfg(not(feature = "cuda"))]
    {
        let options = EncoderOptions {
            provider: wmwatch_encoder::ExecutionProvider::Cuda { device: 0 },
            ..EncoderOptions::default()
        };
        let err = Encoder::load(bundled(128), &options).unwrap_err();
        assert!(matches!(err, EncoderLoadError::Options(OptionsError::CudaNotBuilt)), "{err:?}");
    }
}

#[test]
fn wrong_frame_sizes_are_errors_not_panics() {
    let mut encoder = load(bundled(128)).unwrap();
    let good = vec![0u8; 100 * 200 * 3];
    let short = vec![0u8; 100 * 200 * 3 - 1];
    let err = encoder.encode(&[&good, &good, &short], 100, 200).unwrap_err();
    let EncodeError::WrongFrameSize { index, expected, found } = err else { panic!("{err:?}") };
    assert_eq!((index, expected, found), (2, 60_000, 59_999));
    assert!(matches!(encoder.encode(&[&good], 0, 200), Err(EncodeError::EmptySource { .. })));
    // No views: no run, no latents.
    assert_eq!(encoder.encode(&[], 100, 200).unwrap().shape(), [0, 16, 16, 16]);
    // The encoder still works afterwards.
    assert_eq!(encoder.encode(&[&good], 100, 200).unwrap().shape(), [1, 16, 16, 16]);
    // An input batch of another size is refused.
    let mut other = wmwatch_encoder::InputBatch::new(1, 96, 96);
    let mut out = encoder.latents();
    assert!(matches!(encoder.encode_batch(&mut other, &mut out), Err(EncodeError::BatchShape { .. })));
}

#[test]
fn identity_names_the_file_and_its_content() {
    let a = load(bundled(128)).unwrap();
    let b = load(bundled(128)).unwrap();
    let c = load(bundled(96)).unwrap();
    assert_eq!(a.identity(), b.identity());
    assert_ne!(a.identity(), c.identity());
    assert!(a.identity().starts_with("bundled-dct8-128.onnx@fnv1a64:"), "{}", a.identity());
    let bytes = std::fs::read(bundled(128)).unwrap();
    assert_eq!(a.content_hash(), wmwatch_encoder::fnv1a64(&bytes));
    // Same name, other bytes: another identity.
    // Removed when the test ends.
    let scratch_dir = tempfile::Builder::new().prefix("wmwatch-encoder-").tempdir().unwrap();
    let copy = scratch_dir.path().to_path_buf();
    let copy = copy.join("bundled-dct8-128.onnx");
    std::fs::write(&copy, std::fs::read(bundled(96)).unwrap()).unwrap();
    let d = Encoder::load(&copy, &EncoderOptions { input_size: None, ..EncoderOptions::default() }).unwrap();
    assert_ne!(a.identity(), d.identity());
}

#[test]
fn wrong_output_type() {
    let err = load(fixture("wrong-output-type.onnx")).unwrap_err();
    assert!(
        matches!(err, EncoderLoadError::WrongOutputType { found: wmwatch_encoder::TensorElementType::Float64, .. }),
        "{err:?}"
    );
}

#[test]
fn fixed_batch_models_run_full_batches_with_padding() {
    let options = EncoderOptions { batch: Some(4), ..EncoderOptions::default() };
    let err = Encoder::load(fixture("fixed-batch-2-pool8.onnx"), &options).unwrap_err();
    assert!(matches!(err, EncoderLoadError::BatchMismatch { model: 2, requested: 4, .. }), "{err:?}");
    let mut encoder = load(fixture("fixed-batch-2-pool8.onnx")).unwrap();
    assert_eq!((encoder.fixed_batch(), encoder.max_batch()), (Some(2), 2));
    // Three frames: one full run and one padded run; every frame's latent is its own mean.
    let frames: Vec<Vec<u8>> = [0u8, 255, 51].iter().map(|&v| vec![v; 128 * 128 * 3]).collect();
    let views: Vec<&[u8]> = frames.iter().map(Vec::as_slice).collect();
    let latents = encoder.encode(&views, 128, 128).unwrap();
    assert_eq!(latents.shape(), [3, 16, 16, 16]);
    for (i, expected) in [-1.0f32, 1.0, -0.6].into_iter().enumerate() {
        assert!(latents.frame(i).iter().all(|v| (v - expected).abs() < 1e-5), "frame {i}");
    }
}
