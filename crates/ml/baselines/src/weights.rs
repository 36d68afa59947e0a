//! `weights.safetensors`: a method's fitted arrays, f32 (network weights) or f64 (fitted
//! statistics), written atomically through `path.tmp` and a rename.

use std::collections::BTreeMap;
use std::path::Path;

use safetensors::{Dtype, SafeTensors, tensor::TensorView};

use crate::error::DirError;

/// One array's values.
#[derive(Debug, Clone, PartialEq)]
pub(crate) enum Values {
    /// Stored as F32.
    F32(Vec<f32>),
    /// Stored as F64.
    F64(Vec<f64>),
}

impl Values {
    fn bytes(&self) -> (Dtype, Vec<u8>) {
        match self {
            Self::F32(v) => (Dtype::F32, v.iter().flat_map(|x| x.to_le_bytes()).collect()),
            Self::F64(v) => (Dtype::F64, v.iter().flat_map(|x| x.to_le_bytes()).collect()),
        }
    }
}

/// Named arrays: shape and values.
pub(crate) type Arrays = BTreeMap<String, (Vec<usize>, Values)>;

/// Writes `arrays` to `path`.
pub(crate) fn write(path: &Path, arrays: &Arrays) -> Result<(), DirError> {
    let bad = |what: String| DirError::Weights { file: path.to_path_buf(), what };
    let bytes: Vec<(Dtype, Vec<u8>)> = arrays.values().map(|(_, v)| v.bytes()).collect();
    let views = arrays
        .iter()
        .zip(&bytes)
        .map(|((name, (shape, _)), (dtype, b))| Ok((name.as_str(), TensorView::new(*dtype, shape.clone(), b)?)))
        .collect::<Result<Vec<_>, safetensors::SafeTensorError>>()
        .map_err(|e| bad(e.to_string()))?;
    let out = safetensors::serialize(views, None).map_err(|e| bad(e.to_string()))?;
    let tmp = path.with_extension("safetensors.tmp");
    std::fs::write(&tmp, out).map_err(|source| DirError::Io { file: tmp.clone(), source })?;
    std::fs::rename(&tmp, path).map_err(|source| DirError::Io { file: path.to_path_buf(), source })
}

/// Reads every array of `path`; each must be F32 or F64.
pub(crate) fn read(path: &Path) -> Result<Arrays, DirError> {
    let buf = std::fs::read(path).map_err(|source| DirError::Io { file: path.to_path_buf(), source })?;
    let bad = |what: String| DirError::Weights { file: path.to_path_buf(), what };
    let st = SafeTensors::deserialize(&buf).map_err(|e| bad(e.to_string()))?;
    let mut out = Arrays::new();
    for (name, view) in st.iter() {
        let data = view.data();
        let values = match view.dtype() {
            Dtype::F32 => {
                Values::F32(data.chunks_exact(4).map(|c| f32::from_le_bytes(c.try_into().expect("4 bytes"))).collect())
            }
            Dtype::F64 => {
                Values::F64(data.chunks_exact(8).map(|c| f64::from_le_bytes(c.try_into().expect("8 bytes"))).collect())
            }
            other => return Err(bad(format!("tensor {name} is {other:?}, expected F32 or F64"))),
        };
        out.insert(name.to_string(), (view.shape().to_vec(), values));
    }
    Ok(out)
}

/// Takes array `name` out of `arrays`, checking its shape, as f64 values.
pub(crate) fn take_f64(arrays: &mut Arrays, file: &Path, name: &str, shape: &[usize]) -> Result<Vec<f64>, DirError> {
    match take(arrays, file, name, shape)? {
        Values::F64(v) => Ok(v),
        Values::F32(_) => {
            Err(DirError::Weights { file: file.to_path_buf(), what: format!("tensor {name} is F32, expected F64") })
        }
    }
}

/// Takes array `name` out of `arrays`, checking its shape, as f32 values.
pub(crate) fn take_f32(arrays: &mut Arrays, file: &Path, name: &str, shape: &[usize]) -> Result<Vec<f32>, DirError> {
    match take(arrays, file, name, shape)? {
        Values::F32(v) => Ok(v),
        Values::F64(_) => {
            Err(DirError::Weights { file: file.to_path_buf(), what: format!("tensor {name} is F64, expected F32") })
        }
    }
}

fn take(arrays: &mut Arrays, file: &Path, name: &str, shape: &[usize]) -> Result<Values, DirError> {
    let bad = |what: String| DirError::Weights { file: file.to_path_buf(), what };
    let (found, values) = arrays.remove(name).ok_or_else(|| bad(format!("tensor {name} is missing")))?;
    if found != shape {
        return Err(bad(format!("tensor {name} has shape {found:?}, expected {shape:?}")));
    }
    Ok(values)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn round_trip_keeps_both_dtypes_and_checks_shapes() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("w.safetensors");
        let mut a = Arrays::new();
        a.insert("a".into(), (vec![2], Values::F32(vec![1.5, -2.0])));
        a.insert("b".into(), (vec![1, 3], Values::F64(vec![0.1, 0.2, 1e300])));
        write(&p, &a).unwrap();
        let mut back = read(&p).unwrap();
        assert_eq!(back, a);
        assert_eq!(take_f32(&mut back, &p, "a", &[2]).unwrap(), [1.5, -2.0]);
        assert!(take_f32(&mut back, &p, "a", &[2]).is_err(), "taken already");
        let mut again = read(&p).unwrap();
        assert!(take_f64(&mut again, &p, "b", &[3]).is_err(), "wrong shape");
        assert!(take_f64(&mut again, &p, "a", &[2]).is_err(), "wrong dtype");
    }
}
