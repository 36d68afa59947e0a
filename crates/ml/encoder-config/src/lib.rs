//! Which image encoder a wmwatch config names, and where the shipped encoders' files are.
//!
//! The tokenizer runs the encoder; the scorer only checks that a model was trained on the
//! encoder the tokenizer runs (by the hash of its file). Both read the same [`EncoderConfig`]
//! and [`model_path`], which live here, apart from `wmwatch-encoder`, so that a scoring process
//! does not link ONNX Runtime.

use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

/// The bundled encoders shipped in `models/`, by input size, relative to the workspace root.
pub const BUNDLED_ENCODERS: [(usize, &str); 2] =
    [(128, "models/bundled-dct8-128.onnx"), (96, "models/bundled-dct8-96.onnx")];

/// The pretrained encoders shipped in `models/` (ImageNet MobileNetV2, features[0..7]: 32
/// latent channels at 1/8 resolution), by input size, relative to the workspace root.
pub const PRETRAINED_ENCODERS: [(usize, &str); 2] =
    [(128, "models/mobilenetv2-s8-128.onnx"), (96, "models/mobilenetv2-s8-96.onnx")];

/// The shipped encoders by the name a config gives them, each with its files by input size.
const SHIPPED_ENCODERS: [(&str, &[(usize, &str)]); 2] =
    [("bundled", &BUNDLED_ENCODERS), ("mobilenet", &PRETRAINED_ENCODERS)];

/// Which encoder to run.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct EncoderConfig {
    /// `bundled` (the shipped 8x8 DCT encoder at `input_size`) or a path to an ONNX encoder
    /// (e.g. a Cosmos export).
    pub model: String,
    /// Input size of the bundled encoder (96 or 128); ignored for a model path with a fixed size.
    pub input_size: u32,
    /// ONNX Runtime intra-op threads (0: one per core).
    pub threads: usize,
    /// `cpu`, or `cuda` (needs the `cuda` build of wmwatch-encoder).
    pub provider: String,
    /// ONNX Runtime library; default: ORT_DYLIB_PATH, then the project's .local/onnxruntime.
    pub ort_library: Option<PathBuf>,
}

impl Default for EncoderConfig {
    fn default() -> Self {
        Self { model: "bundled".into(), input_size: 128, threads: 0, provider: "cpu".into(), ort_library: None }
    }
}

/// A shipped encoder named at an input size it does not come in.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("no {model} encoder for input size {input_size} (96 or 128)")]
pub struct UnknownInputSize {
    /// The shipped encoder's config name.
    pub model: String,
    /// The input size asked for.
    pub input_size: u32,
}

/// The workspace root this crate was built in (for tests, examples and benches that load the
/// bundled encoders).
pub fn workspace_root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../../..")
}

/// Where the bundled models are: `$WMWATCH_MODELS`, `./models`, next to the executable's
/// workspace (`<exe>/../../models`), or the source tree this was built from.
pub fn models_dir() -> PathBuf {
    if let Ok(d) = std::env::var("WMWATCH_MODELS") {
        return PathBuf::from(d);
    }
    let mut candidates = vec![PathBuf::from("models")];
    let exe = std::env::current_exe().ok();
    if let Some(root) = exe.as_deref().and_then(|e| e.parent()).and_then(|d| d.parent()).and_then(|d| d.parent()) {
        candidates.push(root.join("models"));
    }
    candidates.push(workspace_root().join("models"));
    candidates.into_iter().find(|d| d.join("bundled-dct8-128.onnx").exists()).unwrap_or_else(|| PathBuf::from("models"))
}

/// The config name (`bundled`, `mobilenet`) of the shipped encoder whose file is called
/// `file_name` (as a model card records it), if it is one.
pub fn shipped_encoder_name(file_name: &str) -> Option<&'static str> {
    SHIPPED_ENCODERS.iter().find_map(|(name, table)| {
        table.iter().any(|(_, rel)| Path::new(rel).file_name().is_some_and(|f| f == file_name)).then_some(*name)
    })
}

/// The files by input size of the shipped encoder a config calls `name`, if it is one.
pub fn shipped_encoder(name: &str) -> Option<&'static [(usize, &'static str)]> {
    SHIPPED_ENCODERS.iter().find(|(n, _)| *n == name).map(|(_, table)| *table)
}

/// The model file an encoder config names.
pub fn model_path(cfg: &EncoderConfig) -> Result<PathBuf, UnknownInputSize> {
    let Some(table) = shipped_encoder(&cfg.model) else {
        return Ok(PathBuf::from(&cfg.model));
    };
    let (_, rel) = table
        .iter()
        .find(|(s, _)| *s as u32 == cfg.input_size)
        .ok_or_else(|| UnknownInputSize { model: cfg.model.clone(), input_size: cfg.input_size })?;
    let file = Path::new(rel).file_name().map(PathBuf::from).expect("a file name");
    Ok(models_dir().join(file))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_card_s_encoder_file_maps_back_to_its_config_name() {
        assert_eq!(shipped_encoder_name("mobilenetv2-s8-128.onnx"), Some("mobilenet"));
        assert_eq!(shipped_encoder_name("bundled-dct8-96.onnx"), Some("bundled"));
        assert_eq!(shipped_encoder_name("cosmos-ci8x8.onnx"), None);
    }

    #[test]
    fn a_config_names_a_shipped_file_or_a_path() {
        let cfg = EncoderConfig { model: "mobilenet".into(), input_size: 96, ..EncoderConfig::default() };
        assert_eq!(model_path(&cfg).unwrap().file_name().unwrap(), "mobilenetv2-s8-96.onnx");
        let cfg = EncoderConfig { model: "/m/cosmos.onnx".into(), input_size: 7, ..EncoderConfig::default() };
        assert_eq!(model_path(&cfg).unwrap(), PathBuf::from("/m/cosmos.onnx"));
        let cfg = EncoderConfig { input_size: 64, ..EncoderConfig::default() };
        assert_eq!(model_path(&cfg).unwrap_err(), UnknownInputSize { model: "bundled".into(), input_size: 64 });
    }

    #[test]
    fn a_config_file_rejects_unknown_keys() {
        let cfg: EncoderConfig = toml::from_str("model = \"mobilenet\"\ninput_size = 96").unwrap();
        assert_eq!(cfg, EncoderConfig { model: "mobilenet".into(), input_size: 96, ..EncoderConfig::default() });
        assert!(toml::from_str::<EncoderConfig>("modle = \"x\"").is_err());
    }
}
