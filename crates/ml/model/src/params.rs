//! Parameters: a seeded initialisation that does not depend on candle's (unseedable) CPU RNG,
//! and f32 safetensors files written atomically.

use std::collections::{BTreeMap, HashMap};
use std::path::Path;

use candle_core::{Device, Tensor};
use safetensors::{Dtype, SafeTensors, tensor::TensorView};
use wmwatch_rng::SplitMix64;

use crate::config::{Init, ParamSpec};
use crate::error::ModelError;

/// A stream seed mixed from a seed and a label, so that each parameter (or epoch) has its own
/// stream and adding one does not shift the others.
pub(crate) fn stream_seed(seed: u64, label: &str) -> u64 {
    seed ^ wmwatch_latents::fnv1a(label.as_bytes())
}

/// Initial values of one parameter.
pub(crate) fn init_values(spec: &ParamSpec, seed: u64) -> Vec<f32> {
    let mut rng = SplitMix64::new(stream_seed(seed, &spec.name));
    (0..spec.numel())
        .map(|_| match spec.init {
            Init::Uniform { fan_in, gain } => {
                let bound = gain as f64 / (fan_in as f64).sqrt();
                ((2.0 * rng.next_f64() - 1.0) * bound) as f32
            }
            Init::Normal(std) => (rng.normal() * std as f64) as f32,
            Init::Const(v) => v,
        })
        .collect()
}

/// Copies a tensor out as f32 values.
pub(crate) fn to_vec(t: &Tensor) -> Result<Vec<f32>, ModelError> {
    Ok(t.flatten_all()?.to_vec1::<f32>()?)
}

/// Writes named f32 tensors to a safetensors file, through `path.tmp` and a rename.
pub(crate) fn write_f32(
    path: &Path,
    tensors: &[(String, Vec<usize>, Vec<f32>)],
    metadata: HashMap<String, String>,
) -> Result<(), ModelError> {
    let bytes: Vec<Vec<u8>> =
        tensors.iter().map(|(_, _, v)| v.iter().flat_map(|x| x.to_le_bytes()).collect()).collect();
    let bad = |what: String| ModelError::Safetensors { file: path.to_path_buf(), what };
    let views = tensors
        .iter()
        .zip(&bytes)
        .map(|((name, shape, _), b)| Ok((name.as_str(), TensorView::new(Dtype::F32, shape.clone(), b)?)))
        .collect::<Result<Vec<_>, safetensors::SafeTensorError>>()
        .map_err(|e| bad(e.to_string()))?;
    let out = safetensors::serialize(views, Some(metadata)).map_err(|e| bad(e.to_string()))?;
    let tmp = path.with_extension("safetensors.tmp");
    std::fs::write(&tmp, out).map_err(|source| ModelError::Io { file: tmp.clone(), source })?;
    std::fs::rename(&tmp, path).map_err(|source| ModelError::Io { file: path.to_path_buf(), source })
}

/// Named f32 tensors (shape, values) and the metadata of a safetensors file.
pub(crate) type F32Tensors = (BTreeMap<String, (Vec<usize>, Vec<f32>)>, HashMap<String, String>);

/// Reads every tensor of a safetensors file; all must be f32.
pub(crate) fn read_f32(path: &Path) -> Result<F32Tensors, ModelError> {
    let buf = std::fs::read(path).map_err(|source| ModelError::Io { file: path.to_path_buf(), source })?;
    let bad = |what: String| ModelError::Safetensors { file: path.to_path_buf(), what };
    let st = SafeTensors::deserialize(&buf).map_err(|e| bad(e.to_string()))?;
    let (_, meta) = SafeTensors::read_metadata(&buf).map_err(|e| bad(e.to_string()))?;
    let mut out = BTreeMap::new();
    for (name, view) in st.iter() {
        if view.dtype() != Dtype::F32 {
            return Err(bad(format!("tensor {name} is {:?}, expected F32", view.dtype())));
        }
        let values = view.data().chunks_exact(4).map(|c| f32::from_le_bytes(c.try_into().expect("4 bytes"))).collect();
        out.insert(name.to_string(), (view.shape().to_vec(), values));
    }
    Ok((out, meta.metadata().clone().unwrap_or_default()))
}

/// Takes the tensors named by `specs` out of a file's contents, checking each shape.
pub(crate) fn tensors_for(
    file: &Path,
    specs: &[ParamSpec],
    prefix: &str,
    stored: &mut BTreeMap<String, (Vec<usize>, Vec<f32>)>,
    device: &Device,
) -> Result<Vec<Tensor>, ModelError> {
    specs
        .iter()
        .map(|s| {
            let name = format!("{prefix}{}", s.name);
            let (shape, values) = stored
                .remove(&name)
                .ok_or_else(|| ModelError::MissingTensor { file: file.to_path_buf(), name: name.clone() })?;
            if shape != s.shape {
                return Err(ModelError::ShapeMismatch {
                    what: format!("tensor {name}"),
                    expected: s.shape.clone(),
                    found: shape,
                });
            }
            Ok(Tensor::from_vec(values, shape, device)?)
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn uniform_init_matches_values_computed_by_hand() {
        // Computed in Python: FNV-1a 64 of the name xor the seed, SplitMix64 from there,
        // (2u - 1) / sqrt(16) for u = (x >> 11) / 2^53, rounded to f32.
        let spec = ParamSpec {
            name: "embed.patch.weight".into(),
            shape: vec![4],
            init: Init::Uniform { fan_in: 16, gain: 1.0 },
            decay: true,
            part: "embed",
            trainable: true,
        };
        assert_eq!(stream_seed(7, &spec.name), 0xc581_cf2f_1abb_30f7);
        assert_eq!(init_values(&spec, 7), [0.030932207, -0.044253945, 0.031225575, 0.07048139]);
    }

    #[test]
    fn safetensors_round_trip() {
        // Removed when the test ends.
        let scratch_dir = tempfile::Builder::new().prefix("wmwatch-model-st-").tempdir().unwrap();
        let dir = scratch_dir.path().to_path_buf();
        let p = dir.join("t.safetensors");
        let t = vec![("a".to_string(), vec![2, 2], vec![1.0, -2.0, 3.5, 0.25])];
        write_f32(&p, &t, HashMap::from([("k".to_string(), "v".to_string())])).unwrap();
        let (back, meta) = read_f32(&p).unwrap();
        assert_eq!(back["a"], (vec![2, 2], vec![1.0, -2.0, 3.5, 0.25]));
        assert_eq!(meta["k"], "v");
    }
}
