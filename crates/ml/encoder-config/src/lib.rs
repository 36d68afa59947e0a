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

/// The int8 copies of the pretrained encoders: the same network statically quantised by ONNX
/// Runtime's own tools (`scripts/quantize_encoder.py`: QDQ, int8 weights per output channel,
/// uint8 activations, MinMax ranges from nominal training frames of data set 1 at that size).
/// Their latents are not the float encoder's, so a model trained on one refuses the other's.
pub const INT8_ENCODERS: [(usize, &str); 2] =
    [(128, "models/mobilenetv2-s8-128-int8.onnx"), (96, "models/mobilenetv2-s8-96-int8.onnx")];

/// The shipped encoders by the name a config gives them, each with its files by input size.
const SHIPPED_ENCODERS: [(&str, &[(usize, &str)]); 3] =
    [("bundled", &BUNDLED_ENCODERS), ("mobilenet", &PRETRAINED_ENCODERS), ("mobilenet-int8", &INT8_ENCODERS)];

/// Which encoder to run.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct EncoderConfig {
    /// `bundled` (the shipped 8x8 DCT encoder at `input_size`), `mobilenet` (the pretrained
    /// MobileNetV2 trunk), `mobilenet-int8` (its int8 copy) or a path to an ONNX
    /// encoder (e.g. a Cosmos export).
    pub model: String,
    /// Input size of the bundled encoder (96 or 128); ignored for a model path with a fixed size.
    pub input_size: u32,
    /// ONNX Runtime intra-op threads (0: one per core).
    pub threads: usize,
    /// `cpu`, or `cuda` (needs the `cuda` build of wmwatch-encoder).
    pub provider: String,
    /// ONNX Runtime library; default: ORT_DYLIB_PATH, then the project's .local/onnxruntime.
    pub ort_library: Option<PathBuf>,
    /// Most frames per ONNX Runtime run inside one batch; absent: the whole batch in one run.
    /// MobileNetV2 alone runs faster per frame in runs of 1-4 than of 16-32 (the README's
    /// encoder bench), but in the live pipeline runs of 4 made the 40-robot load level worse
    /// (README, "Load"), so the default stays one run per batch.
    pub run_frames: Option<usize>,
}

impl Default for EncoderConfig {
    fn default() -> Self {
        Self {
            model: "bundled".into(),
            input_size: 128,
            threads: 0,
            provider: "cpu".into(),
            ort_library: None,
            run_frames: None,
        }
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

/// The file whose presence marks a folder as the shipped models.
const MODELS_MARKER: &str = "bundled-dct8-128.onnx";

/// No folder of the candidates holds the shipped encoders.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error(
    "no models folder with the shipped encoders ({MODELS_MARKER}): tried {}; set WMWATCH_MODELS to the folder",
    tried.iter().map(|p| p.display().to_string()).collect::<Vec<_>>().join(", ")
)]
pub struct NoModelsDir {
    /// The folders looked in, in order.
    pub tried: Vec<PathBuf>,
}

/// Where to look for the models, in order: `explicit` (`$WMWATCH_MODELS`) alone when given;
/// else `./models`, the executable's workspace (`<exe dir>/../../models`: `target/<profile>/`),
/// an installed layout (`<exe dir>/../share/wmwatch/models`: `/usr/local/bin/` and
/// `/usr/local/share/wmwatch/models`), and last the source tree this was built from.
fn models_candidates(explicit: Option<PathBuf>, exe: Option<&Path>, build_tree: PathBuf) -> Vec<PathBuf> {
    if let Some(d) = explicit {
        return vec![d];
    }
    let mut candidates = vec![PathBuf::from("models")];
    if let Some(dir) = exe.and_then(Path::parent) {
        if let Some(root) = dir.parent().and_then(Path::parent) {
            candidates.push(root.join("models"));
        }
        if let Some(prefix) = dir.parent() {
            candidates.push(prefix.join("share/wmwatch/models"));
        }
    }
    candidates.push(build_tree);
    candidates
}

/// The first of `candidates` that holds the shipped encoders.
fn first_models_dir(candidates: Vec<PathBuf>) -> Result<PathBuf, NoModelsDir> {
    match candidates.iter().position(|d| d.join(MODELS_MARKER).is_file()) {
        Some(i) => Ok(candidates.into_iter().nth(i).expect("found at i")),
        None => Err(NoModelsDir { tried: candidates }),
    }
}

/// Where the shipped models are: `$WMWATCH_MODELS` if set, else the first of `./models`, the
/// executable's workspace (`<exe dir>/../../models`), an installed layout (`<exe
/// dir>/../share/wmwatch/models`) and the source tree this was built from that holds them.
pub fn models_dir() -> Result<PathBuf, NoModelsDir> {
    let explicit = std::env::var_os("WMWATCH_MODELS").map(PathBuf::from);
    let exe = std::env::current_exe().ok();
    first_models_dir(models_candidates(explicit, exe.as_deref(), workspace_root().join("models")))
}

/// Why [`model_path`] has no file for a config.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[non_exhaustive]
pub enum ModelPathError {
    /// A shipped encoder at an input size it does not come in.
    #[error(transparent)]
    InputSize(#[from] UnknownInputSize),
    /// The shipped encoders are nowhere to be found.
    #[error(transparent)]
    NoModelsDir(#[from] NoModelsDir),
}

/// The config name (`bundled`, `mobilenet`, `mobilenet-int8`) of the shipped encoder whose file is called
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

/// The model file an encoder config names: a shipped encoder's in [`models_dir`], or the path
/// the config gives.
pub fn model_path(cfg: &EncoderConfig) -> Result<PathBuf, ModelPathError> {
    let Some(table) = shipped_encoder(&cfg.model) else {
        return Ok(PathBuf::from(&cfg.model));
    };
    let (_, rel) = table
        .iter()
        .find(|(s, _)| *s as u32 == cfg.input_size)
        .ok_or_else(|| UnknownInputSize { model: cfg.model.clone(), input_size: cfg.input_size })?;
    let file = Path::new(rel).file_name().map(PathBuf::from).expect("a file name");
    Ok(models_dir()?.join(file))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_card_s_encoder_file_maps_back_to_its_config_name() {
        assert_eq!(shipped_encoder_name("mobilenetv2-s8-128.onnx"), Some("mobilenet"));
        assert_eq!(shipped_encoder_name("bundled-dct8-96.onnx"), Some("bundled"));
        assert_eq!(shipped_encoder_name("mobilenetv2-s8-128-int8.onnx"), Some("mobilenet-int8"));
        assert_eq!(shipped_encoder_name("cosmos-ci8x8.onnx"), None);
    }

    #[test]
    fn a_config_names_a_shipped_file_or_a_path() {
        let cfg = EncoderConfig { model: "mobilenet".into(), input_size: 96, ..EncoderConfig::default() };
        assert_eq!(model_path(&cfg).unwrap().file_name().unwrap(), "mobilenetv2-s8-96.onnx");
        let cfg = EncoderConfig { model: "mobilenet-int8".into(), input_size: 128, ..EncoderConfig::default() };
        assert_eq!(model_path(&cfg).unwrap().file_name().unwrap(), "mobilenetv2-s8-128-int8.onnx");
        let cfg = EncoderConfig { model: "/m/cosmos.onnx".into(), input_size: 7, ..EncoderConfig::default() };
        assert_eq!(model_path(&cfg).unwrap(), PathBuf::from("/m/cosmos.onnx"));
        let cfg = EncoderConfig { input_size: 64, ..EncoderConfig::default() };
        assert_eq!(
            model_path(&cfg).unwrap_err(),
            ModelPathError::InputSize(UnknownInputSize { model: "bundled".into(), input_size: 64 })
        );
    }

    #[test]
    fn the_models_folder_is_looked_for_in_order_with_the_build_tree_last() {
        let exe = Path::new("/opt/wm/bin/wmwatch");
        let tree = PathBuf::from("/src/wmwatch/models");
        assert_eq!(
            models_candidates(None, Some(exe), tree.clone()),
            [
                PathBuf::from("models"),
                PathBuf::from("/opt/models"),
                PathBuf::from("/opt/wm/share/wmwatch/models"),
                tree.clone(),
            ]
        );
        // An explicit folder is the only one.
        assert_eq!(models_candidates(Some("/m".into()), Some(exe), tree.clone()), [PathBuf::from("/m")]);
        assert_eq!(models_candidates(None, None, tree.clone()), [PathBuf::from("models"), tree]);
    }

    #[test]
    fn the_first_folder_with_the_encoders_wins_and_none_is_an_error_naming_each() {
        let dir = std::env::temp_dir().join(format!("wmwatch-models-{}", std::process::id()));
        let (empty, full, later) = (dir.join("empty"), dir.join("full"), dir.join("later"));
        for d in [&empty, &full, &later] {
            std::fs::create_dir_all(d).unwrap();
        }
        std::fs::write(full.join(MODELS_MARKER), b"").unwrap();
        std::fs::write(later.join(MODELS_MARKER), b"").unwrap();
        assert_eq!(first_models_dir(vec![empty.clone(), full.clone(), later]).unwrap(), full);
        let err = first_models_dir(vec![empty.clone(), dir.join("absent")]).unwrap_err();
        assert_eq!(err.tried, [empty.clone(), dir.join("absent")]);
        let text = err.to_string();
        assert!(text.contains(&empty.display().to_string()) && text.contains("absent"), "{text}");
        assert!(text.contains("WMWATCH_MODELS"), "{text}");
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn the_build_tree_holds_the_shipped_models() {
        let dir = first_models_dir(models_candidates(None, None, workspace_root().join("models"))).unwrap();
        assert!(dir.join(MODELS_MARKER).is_file(), "{}", dir.display());
        for (name, table) in SHIPPED_ENCODERS {
            for (_, rel) in table {
                assert!(workspace_root().join(rel).is_file(), "{name}: {rel} is not in the source tree");
            }
        }
    }

    #[test]
    fn a_config_file_rejects_unknown_keys() {
        let cfg: EncoderConfig = toml::from_str("model = \"mobilenet\"\ninput_size = 96").unwrap();
        assert_eq!(cfg, EncoderConfig { model: "mobilenet".into(), input_size: 96, ..EncoderConfig::default() });
        assert!(toml::from_str::<EncoderConfig>("modle = \"x\"").is_err());
    }
}
