//! `meta/info.json`: the codebase version, the frame rate, the path templates and the features.
//!
//! LeRobot writes one `info.json` per data set (`lerobot/datasets/utils.py`, `DatasetInfo`):
//! `codebase_version`, `fps`, `chunks_size`, `data_path` and `video_path` templates in Python
//! `str.format` syntax, and `features`, a map from a column name (`observation.state`,
//! `observation.images.top`, `action`, ...) to its `dtype`, `shape` and `names`.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use serde::Deserialize;

/// Path of `info.json` inside a data set folder.
pub const INFO_PATH: &str = "meta/info.json";

/// The LeRobot layouts this crate reads.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord)]
#[non_exhaustive]
pub enum Version {
    /// `v2.0`: one parquet file and one mp4 per episode, `meta/episodes.jsonl`, `meta/stats.json`.
    V2_0,
    /// `v2.1`: as v2.0 with per-episode statistics (`meta/episodes_stats.jsonl`).
    V2_1,
    /// `v3.0` (lerobot >= 0.4): many episodes per parquet and mp4 file, episode offsets in
    /// `meta/episodes/chunk-XXX/file-YYY.parquet`.
    V3_0,
}

impl Version {
    /// The `codebase_version` string.
    pub fn as_str(self) -> &'static str {
        match self {
            Version::V2_0 => "v2.0",
            Version::V2_1 => "v2.1",
            Version::V3_0 => "v3.0",
        }
    }
}

/// The versions read, as the error text lists them.
pub const SUPPORTED: &str = "v2.0, v2.1, v3.0";

/// One entry of `features`.
#[derive(Debug, Clone, PartialEq, Deserialize)]
pub struct Feature {
    /// `video`, `image`, `float32`, `float64`, `int64`, `bool`, `string`, ...
    pub dtype: String,
    /// Shape: `[n]` for a vector; for images height, width and channels in the order
    /// [`ImageLayout::of`] reads from `names` or the shape.
    #[serde(default)]
    pub shape: Vec<u64>,
    /// Names of the dimensions or of the vector's elements (free form; only read for image
    /// axis order).
    #[serde(default)]
    pub names: Option<serde_json::Value>,
    /// Video details (`video.height`, `video.codec`, ...), if any.
    #[serde(default)]
    pub info: Option<serde_json::Value>,
}

impl Feature {
    /// Whether this feature is a camera (an mp4 video or images in the parquet table).
    pub fn is_camera(&self) -> bool {
        self.dtype == "video" || self.dtype == "image"
    }

    /// (height, width) of a camera feature, from `shape` laid out as [`ImageLayout::of`] reads
    /// it.
    pub fn image_size(&self) -> Result<(u32, u32), LayoutError> {
        let layout = ImageLayout::of(&self.shape, self.names.as_ref())?;
        let side = |axis: usize| {
            u32::try_from(self.shape[axis]).map_err(|_| LayoutError::TooLarge { shape: self.shape.clone() })
        };
        Ok((side(layout.height)?, side(layout.width)?))
    }

    /// Elements of a numeric vector feature (`shape` `[n]`, or `[]` for a scalar).
    pub fn vector_len(&self) -> Option<usize> {
        match self.shape.as_slice() {
            [] => Some(1),
            [n] => usize::try_from(*n).ok(),
            _ => None,
        }
    }

    /// Whether the dtype is a number type the state and action can be read from.
    pub fn is_numeric(&self) -> bool {
        matches!(
            self.dtype.as_str(),
            "float32" | "float64" | "float16" | "int8" | "int16" | "int32" | "int64" | "uint8" | "uint16" | "uint32"
        )
    }
}

/// `meta/info.json`, the parts the import reads.
#[derive(Debug, Clone, PartialEq)]
pub struct Info {
    /// The file read.
    pub file: PathBuf,
    /// Layout version.
    pub version: Version,
    /// Frames per second of every table row and video.
    pub fps: f64,
    /// Files per chunk folder (v2.x: episodes per `chunk-XXX`).
    pub chunks_size: u64,
    /// Template of the parquet files (Python format syntax).
    pub data_path: String,
    /// Template of the videos, if the data set has any.
    pub video_path: Option<String>,
    /// Robot type, if given.
    pub robot_type: Option<String>,
    /// Episodes in the data set, if given.
    pub total_episodes: Option<u64>,
    /// Column name -> feature.
    pub features: BTreeMap<String, Feature>,
}

/// Which axis of a camera feature's `shape` is the height, the width and the channels.
///
/// LeRobot itself writes `[height, width, channels]` named `["height", "width", "channels"]`
/// (`hw_to_dataset_features`), ported v2.0 data sets name the last axis `"channel"`, and
/// channels-first features (`[3, H, W]`, named `["channels", "height", "width"]` or
/// `["c", "h", "w"]`) are common in the wild. LeRobot's `dataset_to_policy_features` reads a
/// shape as `(h, w, c)` when its last name is `channel(s)` and as `(c, h, w)` otherwise, and its
/// writer accepts a frame either way round (`validate_feature_image_or_video`). So:
///
/// 1. **By names**, when `names` is a list of three strings: `height`/`h`, `width`/`w` and
///    `channel`/`channels`/`c`/`rgb` (any case) place their axes. Naming the height and the width
///    is enough (the third axis is the channels, whatever its name: LIBERO's ports say `rgb`);
///    naming only the channels, at either end, places the other two in order.
/// 2. **By shape** otherwise: the channel axis is the end (first or last) whose size is a
///    channel count, 1, 3 or 4, and the other two are height then width.
///
/// Anything else is refused: three axes are required, a name may not place two axes, the
/// channel axis must hold 1, 3 or 4 channels, and a shape with a channel count at both ends
/// and no names to choose (`[3, 64, 4]`) is ambiguous.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ImageLayout {
    /// The height's axis in `shape`.
    pub height: usize,
    /// The width's axis.
    pub width: usize,
    /// The channels' axis.
    pub channels: usize,
}

/// Why a camera feature's `shape` cannot be placed ([`ImageLayout::of`]).
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[non_exhaustive]
pub enum LayoutError {
    /// Not three axes.
    #[error("shape {shape:?} has {} axes; a camera has 3 (height, width, channels in some order)", shape.len())]
    Rank {
        /// The shape.
        shape: Vec<u64>,
    },
    /// The names do not give one axis each.
    #[error("shape {shape:?} with names {names:?}: {reason}")]
    Names {
        /// The shape.
        shape: Vec<u64>,
        /// The names, as given.
        names: Vec<String>,
        /// What is wrong with them.
        reason: &'static str,
    },
    /// The axis placed as the channels holds no channel count.
    #[error("shape {shape:?}{}: axis {axis} would hold {channels} channels; a camera has 1, 3 or 4", named(names))]
    Channels {
        /// The shape.
        shape: Vec<u64>,
        /// The names, if any placed the axis.
        names: Option<Vec<String>>,
        /// The axis.
        axis: usize,
        /// Its size.
        channels: u64,
    },
    /// Without names, the shape does not say which axis is the channels.
    #[error(
        "shape {shape:?} without height/width/channel names: neither names nor shape say which axis is the \
         channels ({reason})"
    )]
    Ambiguous {
        /// The shape.
        shape: Vec<u64>,
        /// Why the shape alone does not tell.
        reason: &'static str,
    },
    /// A side does not fit in 32 bits.
    #[error("shape {shape:?}: a side is too large")]
    TooLarge {
        /// The shape.
        shape: Vec<u64>,
    },
}

fn named(names: &Option<Vec<String>>) -> String {
    names.as_ref().map(|n| format!(" with names {n:?}")).unwrap_or_default()
}

/// A channel count a camera frame can have: grey, RGB, RGBA.
fn is_channel_count(n: u64) -> bool {
    matches!(n, 1 | 3 | 4)
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Axis {
    Height,
    Width,
    Channels,
}

fn axis_of(name: &str) -> Option<Axis> {
    match name.trim().to_lowercase().as_str() {
        "height" | "h" => Some(Axis::Height),
        "width" | "w" => Some(Axis::Width),
        "channel" | "channels" | "c" | "rgb" => Some(Axis::Channels),
        _ => None,
    }
}

impl ImageLayout {
    /// Places the axes of a camera feature's `shape`, by its `names` where they say, else by the
    /// shape (see the type's docs).
    pub fn of(shape: &[u64], names: Option<&serde_json::Value>) -> Result<Self, LayoutError> {
        if shape.len() != 3 {
            return Err(LayoutError::Rank { shape: shape.to_vec() });
        }
        // Names count only as a list of strings; `null` (or any other form) is no names.
        let names: Option<Vec<String>> = match names {
            Some(serde_json::Value::Array(a)) if a.iter().all(serde_json::Value::is_string) => {
                Some(a.iter().filter_map(|v| v.as_str().map(str::to_string)).collect())
            }
            _ => None,
        };
        let names_err =
            |names: &[String], reason| LayoutError::Names { shape: shape.to_vec(), names: names.to_vec(), reason };
        let from_names = match &names {
            Some(n) if n.len() != 3 => return Err(names_err(n, "a camera's shape has 3 axes, so 3 names")),
            Some(n) => {
                let axes: Vec<Option<Axis>> = n.iter().map(|s| axis_of(s)).collect();
                let at = |a: Axis| {
                    let mut it = (0..3).filter(|&i| axes[i] == Some(a));
                    (it.next(), it.next())
                };
                let (h, w, c) = (at(Axis::Height), at(Axis::Width), at(Axis::Channels));
                if h.1.is_some() || w.1.is_some() || c.1.is_some() {
                    return Err(names_err(n, "the names place one axis twice"));
                }
                match (h.0, w.0, c.0) {
                    (Some(height), Some(width), _) => Some(Self { height, width, channels: 3 - height - width }),
                    (None, None, Some(0)) => Some(Self { channels: 0, height: 1, width: 2 }),
                    (None, None, Some(2)) => Some(Self { height: 0, width: 1, channels: 2 }),
                    (None, None, Some(_)) => {
                        return Err(names_err(n, "the names put the channels between the height and the width"));
                    }
                    (None, None, None) => None,
                    _ => return Err(names_err(n, "the names place some of height, width and channels but not all")),
                }
            }
            None => None,
        };
        let layout = match from_names {
            Some(l) => l,
            None => match (is_channel_count(shape[0]), is_channel_count(shape[2])) {
                (false, true) => Self { height: 0, width: 1, channels: 2 },
                (true, false) => Self { channels: 0, height: 1, width: 2 },
                (true, true) => {
                    return Err(LayoutError::Ambiguous {
                        shape: shape.to_vec(),
                        reason: "both ends are a channel count, 1, 3 or 4",
                    });
                }
                (false, false) => {
                    return Err(LayoutError::Ambiguous {
                        shape: shape.to_vec(),
                        reason: "neither end is a channel count, 1, 3 or 4",
                    });
                }
            },
        };
        let channels = shape[layout.channels];
        if !is_channel_count(channels) {
            return Err(LayoutError::Channels { shape: shape.to_vec(), names, axis: layout.channels, channels });
        }
        Ok(layout)
    }
}

/// Why `meta/info.json` could not be used.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum InfoError {
    /// There is no `meta/info.json`.
    #[error("{}: not found; a LeRobot data set folder holds meta/info.json (is the path the data set's root?)", file.display())]
    Missing {
        /// The file looked for.
        file: PathBuf,
    },
    /// The file could not be read.
    #[error("{}: {source}", file.display())]
    Io {
        /// The file.
        file: PathBuf,
        /// The cause.
        source: std::io::Error,
    },
    /// The file is not JSON of the expected shape.
    #[error("{}: {source}", file.display())]
    Json {
        /// The file.
        file: PathBuf,
        /// The cause.
        source: serde_json::Error,
    },
    /// `codebase_version` is not one this build reads.
    #[error(
        "{}: codebase_version {found:?} is not supported; this build reads {SUPPORTED} \
         (convert older data sets with lerobot's conversion scripts)",
        file.display()
    )]
    Version {
        /// The file.
        file: PathBuf,
        /// The version found.
        found: String,
    },
    /// A field is missing or has a bad value.
    #[error("{}: {field}: {reason}", file.display())]
    Field {
        /// The file.
        file: PathBuf,
        /// The field (`fps`, `data_path`, `features.observation.state.shape`, ...).
        field: String,
        /// What is wrong.
        reason: String,
    },
}

#[derive(Deserialize)]
struct RawInfo {
    codebase_version: Option<String>,
    fps: Option<f64>,
    #[serde(default)]
    chunks_size: Option<u64>,
    data_path: Option<String>,
    #[serde(default)]
    video_path: Option<String>,
    #[serde(default)]
    robot_type: Option<String>,
    #[serde(default)]
    total_episodes: Option<u64>,
    features: Option<BTreeMap<String, Feature>>,
}

impl Info {
    /// Reads `dir/meta/info.json`.
    pub fn open(dir: &Path) -> Result<Self, InfoError> {
        let file = dir.join(INFO_PATH);
        let text = match std::fs::read_to_string(&file) {
            Ok(t) => t,
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Err(InfoError::Missing { file }),
            Err(source) => return Err(InfoError::Io { file, source }),
        };
        Self::parse(file, &text)
    }

    /// Parses the text of `file`.
    pub fn parse(file: PathBuf, text: &str) -> Result<Self, InfoError> {
        let raw: RawInfo = match serde_json::from_str(text) {
            Ok(r) => r,
            Err(source) => return Err(InfoError::Json { file, source }),
        };
        let field = |field: &str, reason: &str| InfoError::Field {
            file: file.clone(),
            field: field.into(),
            reason: reason.into(),
        };
        let version = match raw.codebase_version.as_deref() {
            Some("v2.0") => Version::V2_0,
            Some("v2.1") => Version::V2_1,
            Some("v3.0") => Version::V3_0,
            Some(other) => return Err(InfoError::Version { file, found: other.into() }),
            None => {
                return Err(field("codebase_version", "missing (LeRobot v1.x data sets have no info.json version)"));
            }
        };
        let fps = raw.fps.ok_or_else(|| field("fps", "missing"))?;
        if !(fps.is_finite() && fps > 0.0) {
            return Err(field("fps", "must be a positive number"));
        }
        let chunks_size = raw.chunks_size.unwrap_or(1000);
        if chunks_size == 0 {
            return Err(field("chunks_size", "must be positive"));
        }
        let data_path = raw.data_path.ok_or_else(|| field("data_path", "missing"))?;
        let features = raw.features.ok_or_else(|| field("features", "missing"))?;
        if features.values().any(|f| f.dtype == "video") && raw.video_path.is_none() {
            return Err(field("video_path", "missing, but features has video features"));
        }
        let info = Self {
            file: file.clone(),
            version,
            fps,
            chunks_size,
            data_path,
            video_path: raw.video_path,
            robot_type: raw.robot_type,
            total_episodes: raw.total_episodes,
            features,
        };
        // The templates must name only what this version fills in.
        info.data_file(0, 0, 0).map_err(|reason| field("data_path", &reason))?;
        if let Some(v) = &info.video_path {
            fill(v, &info.template_values(0, 0, 0, Some("k"))).map_err(|reason| field("video_path", &reason))?;
        }
        Ok(info)
    }

    /// Camera features (dtype `video` or `image`) sorted by key (the features are a sorted map, not info.json's order).
    pub fn cameras(&self) -> impl Iterator<Item = (&str, &Feature)> {
        self.features.iter().filter(|(_, f)| f.is_camera()).map(|(k, f)| (k.as_str(), f))
    }

    fn template_values<'a>(
        &self,
        episode: u64,
        chunk: u64,
        file: u64,
        video_key: Option<&'a str>,
    ) -> Vec<(&'static str, Value<'a>)> {
        let mut v = match self.version {
            Version::V2_0 | Version::V2_1 => {
                vec![("episode_chunk", Value::Int(episode / self.chunks_size)), ("episode_index", Value::Int(episode))]
            }
            Version::V3_0 => vec![("chunk_index", Value::Int(chunk)), ("file_index", Value::Int(file))],
        };
        if let Some(k) = video_key {
            v.push(("video_key", Value::Str(k)));
        }
        v
    }

    /// Relative path of a parquet file: v2.x from the episode index, v3.0 from chunk and file.
    pub fn data_file(&self, episode: u64, chunk: u64, file: u64) -> Result<PathBuf, String> {
        fill(&self.data_path, &self.template_values(episode, chunk, file, None)).map(PathBuf::from)
    }

    /// Relative path of a video file (None when info.json has no `video_path`).
    pub fn video_file(&self, key: &str, episode: u64, chunk: u64, file: u64) -> Option<Result<PathBuf, String>> {
        let t = self.video_path.as_ref()?;
        Some(fill(t, &self.template_values(episode, chunk, file, Some(key))).map(PathBuf::from))
    }
}

/// A value substituted into a path template.
#[derive(Debug, Clone, Copy)]
enum Value<'a> {
    Int(u64),
    Str(&'a str),
}

/// Fills a Python `str.format` template with named values: `{name}`, and for integers
/// `{name:d}` and `{name:0Nd}` (zero-padded to N digits), the forms LeRobot's templates use.
fn fill(template: &str, values: &[(&str, Value<'_>)]) -> Result<String, String> {
    let mut out = String::with_capacity(template.len() + 16);
    let mut rest = template;
    while let Some(open) = rest.find(['{', '}']) {
        out.push_str(&rest[..open]);
        let tail = &rest[open..];
        if let Some(t) = tail.strip_prefix("{{") {
            out.push('{');
            rest = t;
            continue;
        }
        if let Some(t) = tail.strip_prefix("}}") {
            out.push('}');
            rest = t;
            continue;
        }
        if tail.starts_with('}') {
            return Err(format!("unmatched '}}' in {template:?}"));
        }
        let close = tail.find('}').ok_or_else(|| format!("unclosed '{{' in {template:?}"))?;
        let inner = &tail[1..close];
        let (name, spec) = inner.split_once(':').unwrap_or((inner, ""));
        let value = values
            .iter()
            .find(|(n, _)| *n == name)
            .map(|(_, v)| *v)
            .ok_or_else(|| format!("{template:?} names {{{name}}}, which this version's templates do not have"))?;
        match (value, spec) {
            (Value::Str(s), "") => out.push_str(s),
            (Value::Int(i), "" | "d") => out.push_str(&i.to_string()),
            (Value::Int(i), spec) => {
                let width = spec
                    .strip_prefix('0')
                    .and_then(|s| s.strip_suffix('d'))
                    .and_then(|s| s.parse::<usize>().ok())
                    .ok_or_else(|| format!("format spec {spec:?} of {{{name}}} in {template:?} is not supported"))?;
                out.push_str(&format!("{i:0width$}"));
            }
            (Value::Str(_), spec) => return Err(format!("format spec {spec:?} on the text field {{{name}}}")),
        }
        rest = &tail[close + 1..];
    }
    out.push_str(rest);
    Ok(out)
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)] // a test: a failed unwrap is a failed test
    use super::*;

    const V21: &str = r#"{
        "codebase_version": "v2.1", "robot_type": "so100", "total_episodes": 3, "fps": 30,
        "chunks_size": 2,
        "data_path": "data/chunk-{episode_chunk:03d}/episode_{episode_index:06d}.parquet",
        "video_path": "videos/chunk-{episode_chunk:03d}/{video_key}/episode_{episode_index:06d}.mp4",
        "features": {
            "observation.images.laptop": {"dtype": "video", "shape": [480, 640, 3],
                "names": ["height", "width", "channels"], "info": {"video.codec": "av1"}},
            "observation.state": {"dtype": "float32", "shape": [6], "names": ["a","b","c","d","e","f"]},
            "action": {"dtype": "float32", "shape": [6], "names": null},
            "timestamp": {"dtype": "float32", "shape": [1], "names": null}
        }
    }"#;

    #[test]
    fn v21_paths_follow_the_templates() {
        let info = Info::parse("meta/info.json".into(), V21).unwrap();
        assert_eq!(info.version, Version::V2_1);
        assert_eq!(info.fps, 30.0);
        // Episode 3 with chunks of 2 is in chunk 1.
        assert_eq!(info.data_file(3, 0, 0).unwrap(), PathBuf::from("data/chunk-001/episode_000003.parquet"));
        assert_eq!(
            info.video_file("observation.images.laptop", 3, 0, 0).unwrap().unwrap(),
            PathBuf::from("videos/chunk-001/observation.images.laptop/episode_000003.mp4")
        );
        let (key, cam) = info.cameras().next().unwrap();
        assert_eq!((key, cam.image_size()), ("observation.images.laptop", Ok((480, 640))));
        assert_eq!(info.features["observation.state"].vector_len(), Some(6));
    }

    #[test]
    fn v30_paths_follow_the_templates() {
        let text = V21
            .replace("v2.1", "v3.0")
            .replace(
                "data/chunk-{episode_chunk:03d}/episode_{episode_index:06d}.parquet",
                "data/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet",
            )
            .replace(
                "videos/chunk-{episode_chunk:03d}/{video_key}/episode_{episode_index:06d}.mp4",
                "videos/{video_key}/chunk-{chunk_index:03d}/file-{file_index:03d}.mp4",
            );
        let info = Info::parse("meta/info.json".into(), &text).unwrap();
        assert_eq!(info.data_file(0, 1, 12).unwrap(), PathBuf::from("data/chunk-001/file-012.parquet"));
        assert_eq!(
            info.video_file("cam", 0, 0, 7).unwrap().unwrap(),
            PathBuf::from("videos/cam/chunk-000/file-007.mp4")
        );
    }

    #[test]
    fn errors_name_the_file_and_field() {
        let e = Info::parse("x/meta/info.json".into(), &V21.replace("v2.1", "v1.6")).unwrap_err();
        let text = e.to_string();
        assert!(text.starts_with("x/meta/info.json: codebase_version \"v1.6\" is not supported"), "{text}");
        assert!(text.contains("v2.0, v2.1, v3.0"), "{text}");
        // A v3.0 info.json with v2.1 templates names a field v3.0 does not fill.
        let e = Info::parse("i".into(), &V21.replace("v2.1", "v3.0")).unwrap_err();
        assert!(e.to_string().contains("data_path") && e.to_string().contains("episode_chunk"), "{e}");
        let e = Info::parse("i".into(), &V21.replace("\"fps\": 30", "\"fps\": 0")).unwrap_err();
        assert!(e.to_string().starts_with("i: fps: must be a positive number"), "{e}");
        let dir = tempfile::tempdir().unwrap();
        let e = Info::open(dir.path()).unwrap_err();
        assert!(matches!(e, InfoError::Missing { .. }) && e.to_string().contains("meta/info.json: not found"), "{e}");
    }

    #[test]
    fn templates_fill_like_python_format() {
        let v = [("a", Value::Int(7)), ("k", Value::Str("x.y"))];
        assert_eq!(fill("p/{a:03d}/{k}/{a}-{a:d}{{}}", &v).unwrap(), "p/007/x.y/7-7{}");
        assert!(fill("{b}", &v).unwrap_err().contains("{b}"));
        assert!(fill("{a:>3}", &v).unwrap_err().contains("not supported"));
        assert!(fill("{a", &v).unwrap_err().contains("unclosed"));
    }

    #[test]
    fn image_axes_follow_the_names() {
        let f = Feature {
            dtype: "image".into(),
            shape: vec![3, 96, 128],
            names: Some(serde_json::json!(["channels", "height", "width"])),
            info: None,
        };
        assert_eq!(f.image_size(), Ok((96, 128)));
        // The issue's data set: a video feature [3, 96, 128] named c, h, w is 128 wide, 96 high.
        let chw = ImageLayout { channels: 0, height: 1, width: 2 };
        assert_eq!(ImageLayout::of(&[3, 96, 128], Some(&serde_json::json!(["c", "h", "w"]))), Ok(chw));
        assert_eq!(ImageLayout::of(&[3, 96, 128], None), Ok(chw));
        assert_eq!(ImageLayout::of(&[3, 96, 128], Some(&serde_json::json!(["C", "height", "W"]))), Ok(chw));
        // Only the channels named, first: the other two in order.
        assert_eq!(ImageLayout::of(&[3, 96, 128], Some(&serde_json::json!(["channels", "y", "x"]))), Ok(chw));
        let e = ImageLayout::of(&[96, 3, 128], Some(&serde_json::json!(["h", "c", "w"])));
        assert_eq!(e, Ok(ImageLayout { height: 0, channels: 1, width: 2 }));
        let e = ImageLayout::of(&[96, 3, 128], Some(&serde_json::json!(["x", "channels", "y"]))).unwrap_err();
        assert!(e.to_string().contains("between the height and the width"), "{e}");
        let e = ImageLayout::of(&[96, 128, 3], Some(&serde_json::json!(["height", "width"]))).unwrap_err();
        assert!(e.to_string().contains("so 3 names"), "{e}");
    }
}
