//! Load-time checks of a model's inputs and outputs against the encoder contract:
//! one input `[B,3,H,W]` f32, one output `[B,C,H/f,W/f]` f32 with C in 1..=[`MAX_LATENT_CHANNELS`].
//!
//! Dynamic (symbolic) dimensions are `-1` here. The batch may be dynamic; H and W may be
//! dynamic or equal to the configured input size; the output's channels, height and width may
//! be dynamic, in which case the caller learns them from a trial run and checks them with
//! [`check_latent`].

use std::path::Path;

use ort::session::Session;
use ort::value::{TensorElementType, ValueType};

use crate::batch::INPUT_CHANNELS;
use crate::error::EncoderLoadError;

/// Checks that `bytes` are a protobuf message with a length-delimited field 7 (the graph of an
/// ONNX `ModelProto`), walking the top-level wire format only. Returns the byte offset where
/// the walk fails (the length, if the graph is missing). This tells a file that is not ONNX at
/// all from a model ONNX Runtime refuses, whatever error code ONNX Runtime picks.
pub(crate) fn check_model_proto(bytes: &[u8]) -> Result<(), usize> {
    fn varint(bytes: &[u8], pos: &mut usize) -> Option<u64> {
        let mut value = 0u64;
        for shift in (0..64).step_by(7) {
            let b = *bytes.get(*pos)?;
            *pos += 1;
            value |= u64::from(b & 0x7f) << shift;
            if b & 0x80 == 0 {
                return Some(value);
            }
        }
        None
    }
    const GRAPH_FIELD: u64 = 7;
    let mut pos = 0;
    let mut has_graph = false;
    while pos < bytes.len() {
        let start = pos;
        let key = varint(bytes, &mut pos).ok_or(start)?;
        let skip = match (key >> 3, key & 7) {
            (0, _) => return Err(start),
            (_, 0) => varint(bytes, &mut pos).map(|_| 0).ok_or(start)?,
            (_, 1) => 8,
            (field, 2) => {
                has_graph |= field == GRAPH_FIELD;
                varint(bytes, &mut pos).ok_or(start)?
            }
            (_, 5) => 4,
            _ => return Err(start),
        };
        pos = usize::try_from(skip)
            .ok()
            .and_then(|s| pos.checked_add(s))
            .filter(|&end| end <= bytes.len())
            .ok_or(start)?;
    }
    if has_graph { Ok(()) } else { Err(bytes.len()) }
}

/// Most latent channels an encoder may have: the latent layout's limit
/// (`wmwatch_proto::latent::MAX_CHANNELS`; the tokenizer checks the two agree at compile time).
/// Cosmos CI8x8 and the bundled DCT encoder have 16, the MobileNetV2 trunk 32.
pub const MAX_LATENT_CHANNELS: usize = 64;

/// What the declared input and output say, once checked.
#[derive(Debug, Clone, PartialEq)]
pub(crate) struct Declared {
    pub input_name: String,
    pub output_name: String,
    /// The model's fixed batch, or `None` when dynamic.
    pub batch: Option<usize>,
    /// The encoder's input `(height, width)`.
    pub input_size: (usize, usize),
    /// The declared output shape (may hold `-1`s).
    pub output: Vec<i64>,
}

/// The checked latent geometry.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) struct LatentGeometry {
    pub channels: usize,
    pub height: usize,
    pub width: usize,
    pub downsample: usize,
}

fn tensor<'a>(
    file: &Path,
    name: &str,
    dtype: &'a ValueType,
) -> Result<(TensorElementType, &'a [i64]), EncoderLoadError> {
    match dtype {
        ValueType::Tensor { ty, shape, .. } => Ok((*ty, shape)),
        _ => Err(EncoderLoadError::NotATensor { file: file.to_path_buf(), name: name.to_string() }),
    }
}

/// Checks the session's declared inputs and outputs; `input_size` and `batch` are the
/// configured ones, if any.
pub(crate) fn check_declared(
    file: &Path,
    session: &Session,
    input_size: Option<(usize, usize)>,
    batch: Option<usize>,
) -> Result<Declared, EncoderLoadError> {
    let file_buf = || file.to_path_buf();
    let names = |outlets: &[ort::value::Outlet]| outlets.iter().map(|o| o.name().to_string()).collect();
    if session.inputs().len() != 1 {
        return Err(EncoderLoadError::WrongInputCount { file: file_buf(), names: names(session.inputs()) });
    }
    if session.outputs().len() != 1 {
        return Err(EncoderLoadError::WrongOutputCount { file: file_buf(), names: names(session.outputs()) });
    }
    let (input, output) = (&session.inputs()[0], &session.outputs()[0]);

    let (ty, shape) = tensor(file, input.name(), input.dtype())?;
    if ty != TensorElementType::Float32 {
        return Err(EncoderLoadError::WrongInputType { file: file_buf(), name: input.name().to_string(), found: ty });
    }
    let found = shape.to_vec();
    if shape.len() != 4 {
        return Err(EncoderLoadError::WrongInputRank { file: file_buf(), found });
    }
    if !dim_matches(shape[1], INPUT_CHANNELS) {
        return Err(EncoderLoadError::WrongInputChannels { file: file_buf(), found });
    }
    let input_size = match input_size {
        Some((h, w)) if dim_matches(shape[2], h) && dim_matches(shape[3], w) => (h, w),
        Some(expected) => {
            return Err(EncoderLoadError::WrongInputShape { file: file_buf(), expected, found });
        }
        None if shape[2] > 0 && shape[3] > 0 => (shape[2] as usize, shape[3] as usize),
        None => return Err(EncoderLoadError::InputSizeUnknown { file: file_buf(), found }),
    };
    if input_size.0 == 0 || input_size.1 == 0 || input_size.0 % 16 != 0 || input_size.1 % 16 != 0 {
        return Err(EncoderLoadError::InputSizeNotMultipleOf16 {
            file: file_buf(),
            height: input_size.0,
            width: input_size.1,
        });
    }
    let model_batch = (shape[0] > 0).then_some(shape[0] as usize);
    if let (Some(model), Some(requested)) = (model_batch, batch)
        && model != requested
    {
        return Err(EncoderLoadError::BatchMismatch { file: file_buf(), model, requested });
    }

    let (ty, out_shape) = tensor(file, output.name(), output.dtype())?;
    if ty != TensorElementType::Float32 {
        return Err(EncoderLoadError::WrongOutputType { file: file_buf(), name: output.name().to_string(), found: ty });
    }
    if out_shape.len() != 4 {
        return Err(EncoderLoadError::WrongOutputRank { file: file_buf(), found: out_shape.to_vec() });
    }
    if shape[0] > 0 && out_shape[0] > 0 && shape[0] != out_shape[0] {
        return Err(EncoderLoadError::WrongOutputBatch { file: file_buf(), input: shape[0], output: out_shape[0] });
    }
    Ok(Declared {
        input_name: input.name().to_string(),
        output_name: output.name().to_string(),
        batch: model_batch,
        input_size,
        output: out_shape.to_vec(),
    })
}

/// Whether a declared dimension is dynamic or equals `value`.
fn dim_matches(dim: i64, value: usize) -> bool {
    dim < 0 || dim == value as i64
}

/// Whether every dimension of a declared shape is fixed.
pub(crate) fn is_static(shape: &[i64]) -> bool {
    shape.iter().all(|&d| d >= 0)
}

/// Checks a (declared or produced) rank-4 latent shape for channels and downsampling; the
/// batch dimension is not looked at. `channels` is the configured channel count, if any;
/// without one, any count in 1..=[`MAX_LATENT_CHANNELS`] is taken from the model.
/// `downsample` is the configured factor, if any; without one, the factor must be 8 or 16.
pub(crate) fn check_latent(
    file: &Path,
    latent: &[i64],
    input_size: (usize, usize),
    channels: Option<usize>,
    downsample: Option<usize>,
) -> Result<LatentGeometry, EncoderLoadError> {
    if latent.len() != 4 {
        return Err(EncoderLoadError::WrongOutputRank { file: file.to_path_buf(), found: latent.to_vec() });
    }
    let c = latent[1];
    let channels_ok = match channels {
        Some(expected) => c == expected as i64,
        None => (1..=MAX_LATENT_CHANNELS as i64).contains(&c),
    };
    if !channels_ok {
        return Err(EncoderLoadError::WrongOutputChannels {
            file: file.to_path_buf(),
            expected: channels,
            found: latent.to_vec(),
        });
    }
    let (h, w) = (latent[2], latent[3]);
    let (ih, iw) = (input_size.0 as i64, input_size.1 as i64);
    let factor = (h > 0 && w > 0 && ih % h == 0 && iw % w == 0 && ih / h == iw / w).then(|| (ih / h) as usize);
    let ok = match (factor, downsample) {
        (Some(f), Some(expected)) => f == expected,
        (Some(f), None) => f == 8 || f == 16,
        (None, _) => false,
    };
    match factor {
        Some(f) if ok => {
            Ok(LatentGeometry { channels: c as usize, height: h as usize, width: w as usize, downsample: f })
        }
        _ => Err(EncoderLoadError::WrongDownsample {
            file: file.to_path_buf(),
            input: input_size,
            output: (h, w),
            expected: downsample,
        }),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn geometry(latent: [i64; 4], input: (usize, usize), f: Option<usize>) -> Result<LatentGeometry, EncoderLoadError> {
        check_latent(Path::new("m.onnx"), &latent, input, None, f)
    }

    #[test]
    fn model_proto_walk_accepts_a_graph_and_rejects_the_rest() {
        // ir_version = 8 (field 1, varint), graph = 2 bytes (field 7, length-delimited).
        assert_eq!(check_model_proto(&[0x08, 0x08, 0x3a, 0x02, 0x0a, 0x00]), Ok(()));
        assert_eq!(check_model_proto(&[0x08, 0x08]), Err(2), "no graph");
        assert_eq!(check_model_proto(&[0x08, 0x08, 0x3a, 0x05, 0x0a]), Err(2), "graph overruns");
        assert_eq!(check_model_proto(b"not onnx"), Err(0), "wire type 6");
        assert_eq!(check_model_proto(&[]), Err(0));
    }

    #[test]
    fn latent_factor_is_inferred_and_checked() {
        let g = geometry([-1, 16, 16, 16], (128, 128), None).unwrap();
        assert_eq!((g.height, g.width, g.downsample), (16, 16, 8));
        let g = geometry([1, 16, 8, 6], (128, 96), None).unwrap();
        assert_eq!(g.downsample, 16);
        assert!(geometry([1, 16, 8, 6], (128, 96), Some(16)).is_ok());
        assert!(matches!(
            geometry([1, 16, 16, 16], (128, 128), Some(16)),
            Err(EncoderLoadError::WrongDownsample { expected: Some(16), .. })
        ));
        // 4x is not a contract factor unless configured; unequal factors never are.
        assert!(geometry([1, 16, 32, 32], (128, 128), None).is_err());
        assert!(geometry([1, 16, 32, 32], (128, 128), Some(4)).is_ok());
        assert!(geometry([1, 16, 16, 8], (128, 128), None).is_err());
        assert!(geometry([1, 16, -1, 16], (128, 128), None).is_err());
    }

    #[test]
    fn latent_channels_come_from_the_model_within_the_layout_limit() {
        for c in [1, 8, 16, 32, 64] {
            let g = geometry([-1, c, 16, 16], (128, 128), None).unwrap();
            assert_eq!((g.channels, g.height, g.width), (c as usize, 16, 16));
        }
        for c in [0, 65, 1024, -1] {
            let err = geometry([-1, c, 16, 16], (128, 128), None).unwrap_err();
            assert!(matches!(err, EncoderLoadError::WrongOutputChannels { expected: None, .. }), "{c}: {err:?}");
            let message = err.to_string();
            assert!(message.contains("m.onnx") && message.contains("1 to 64"), "{message}");
        }
        // A configured count must be met exactly.
        let check = |c: i64, expected: usize| {
            check_latent(Path::new("m.onnx"), &[1, c, 16, 16], (128, 128), Some(expected), None)
        };
        assert_eq!(check(32, 32).unwrap().channels, 32);
        let err = check(32, 16).unwrap_err();
        assert!(matches!(err, EncoderLoadError::WrongOutputChannels { expected: Some(16), .. }), "{err:?}");
        assert_eq!(
            err.to_string(),
            "output of encoder m.onnx has shape [1, 32, 16, 16]: 32 channels, expected 16 (configured)"
        );
    }
}
