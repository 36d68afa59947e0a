//! What to import: the data set opened (info.json and the episode index), and the features
//! chosen as cameras, state and action, checked against `meta/info.json` before anything is
//! decoded.

use std::collections::BTreeSet;
use std::path::{Path, PathBuf};

use wmwatch_dataset::ImageEncoding;
use wmwatch_proto::CameraId;

use crate::episodes::{EpisodeRecord, EpisodesError, read_episodes};
use crate::info::{Info, InfoError};
use crate::labels::Labels;

/// Default state feature.
pub const DEFAULT_STATE: &str = "observation.state";
/// Default action feature.
pub const DEFAULT_ACTION: &str = "action";
/// The per-row success flag some data sets carry (Push-T: `next.success`).
pub const SUCCESS_KEY: &str = "next.success";
/// `--state none` / `--action none`: import without one (dimension 0).
pub const NONE: &str = "none";

/// A LeRobot data set folder, opened.
#[derive(Debug, Clone)]
pub struct LerobotDataset {
    /// The folder.
    pub root: PathBuf,
    /// `meta/info.json`.
    pub info: Info,
    /// The episode index, sorted by `episode_index`.
    pub episodes: Vec<EpisodeRecord>,
}

/// Why a data set could not be opened.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum OpenError {
    /// `meta/info.json`.
    #[error(transparent)]
    Info(#[from] InfoError),
    /// The episode index.
    #[error(transparent)]
    Episodes(#[from] EpisodesError),
}

impl LerobotDataset {
    /// Reads `root/meta/info.json` and the episode index.
    pub fn open(root: &Path) -> Result<Self, OpenError> {
        let info = Info::open(root)?;
        let episodes = read_episodes(root, &info)?;
        Ok(Self { root: root.to_path_buf(), info, episodes })
    }
}

/// How a camera's frames are stored.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum CameraKind {
    /// mp4 videos (`dtype: video`).
    Video,
    /// PNG bytes in the parquet table (`dtype: image`).
    Image,
}

/// One camera of the import.
#[derive(Debug, Clone, PartialEq)]
pub struct Camera {
    /// The LeRobot feature, e.g. `observation.images.top`.
    pub key: String,
    /// The wmwatch camera id, e.g. `top`.
    pub id: CameraId,
    /// Video or image.
    pub kind: CameraKind,
    /// Frame rate of its video (`info.video.fps`, else the data set's fps).
    pub fps: f64,
}

/// A vector feature of the import (state or action).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Vector {
    /// The feature, e.g. `observation.state`.
    pub key: String,
    /// Its length.
    pub len: usize,
}

/// What the user asked for (the flags of `wmwatch dataset import-lerobot`).
#[derive(Debug, Clone)]
pub struct ImportOptions {
    /// `KEY[=ID]` per camera; None: every video and image feature, id from the key.
    pub cameras: Option<Vec<(String, Option<CameraId>)>>,
    /// State feature (None: [`DEFAULT_STATE`]; [`NONE`]: no state).
    pub state: Option<String>,
    /// Action feature (None: [`DEFAULT_ACTION`]; [`NONE`]: no action).
    pub action: Option<String>,
    /// Frame size (width, height); None: the first camera's size in info.json.
    pub size: Option<(u32, u32)>,
    /// Episodes to import (None: all).
    pub episodes: Option<BTreeSet<u64>>,
    /// Labels.
    pub labels: Labels,
    /// Prefix of the wmwatch episode ids: `<prefix><episode_index:06>`.
    pub id_prefix: String,
    /// How the episodes store images.
    pub encoding: ImageEncoding,
}

/// Default episode id prefix (ids read `episode_000003`, like LeRobot's v2.x file names).
pub const DEFAULT_ID_PREFIX: &str = "episode_";

/// The checked choice of features.
#[derive(Debug, Clone, PartialEq)]
pub struct Plan {
    /// Cameras, in order.
    pub cameras: Vec<Camera>,
    /// State, if any.
    pub state: Option<Vector>,
    /// Action, if any.
    pub action: Option<Vector>,
    /// Frame width, pixels.
    pub width: u32,
    /// Frame height, pixels.
    pub height: u32,
    /// Steps per second.
    pub fps: f64,
    /// Whether the table has [`SUCCESS_KEY`].
    pub success_column: bool,
    /// The episodes to import, in index order.
    pub episodes: Vec<u64>,
}

/// Why the requested features do not fit the data set.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum PlanError {
    /// A named feature is not in info.json.
    #[error("{}: {flag} {key:?} is not a feature of this data set (features: {available})", file.display())]
    UnknownFeature {
        /// info.json.
        file: PathBuf,
        /// `--state`, `--action` or `--cameras`.
        flag: &'static str,
        /// The key.
        key: String,
        /// The features that would fit, comma-separated.
        available: String,
    },
    /// A feature has the wrong kind for its role.
    #[error("{}: features.{key}: {reason}", file.display())]
    WrongFeature {
        /// info.json.
        file: PathBuf,
        /// The key.
        key: String,
        /// What is wrong.
        reason: String,
    },
    /// The camera choice is unusable.
    #[error("{}: {reason}", file.display())]
    Cameras {
        /// info.json.
        file: PathBuf,
        /// What is wrong.
        reason: String,
    },
    /// Episodes asked for are not in the data set.
    #[error("{what} {missing:?} not in the data set (its episodes: {have})")]
    UnknownEpisodes {
        /// `--episodes` or the labels CSV.
        what: String,
        /// The indices.
        missing: Vec<u64>,
        /// A summary of the indices it has.
        have: String,
    },
}

/// `observation.images.top` -> `top`: the last dot-separated part, made a valid id.
pub fn camera_id_from_key(key: &str) -> Option<CameraId> {
    let last = key.rsplit('.').next().unwrap_or(key);
    let cleaned: String =
        last.chars().map(|c| if c.is_ascii_alphanumeric() || c == '_' || c == '-' { c } else { '_' }).collect();
    CameraId::new(cleaned.trim_start_matches('-')).ok()
}

fn ranges(indices: &[u64]) -> String {
    let mut out: Vec<String> = Vec::new();
    let mut i = 0;
    while i < indices.len() {
        let mut j = i;
        while j + 1 < indices.len() && indices[j + 1] == indices[j] + 1 {
            j += 1;
        }
        out.push(if i == j { indices[i].to_string() } else { format!("{}-{}", indices[i], indices[j]) });
        i = j + 1;
    }
    out.join(",")
}

impl Plan {
    /// Checks `opts` against the data set.
    pub fn new(ds: &LerobotDataset, opts: &ImportOptions) -> Result<Self, PlanError> {
        let info = &ds.info;
        let file = || info.file.clone();
        let cameras = match &opts.cameras {
            None => info
                .cameras()
                .map(|(k, _)| {
                    camera_id_from_key(k).map(|id| (k.to_string(), id)).ok_or_else(|| PlanError::Cameras {
                        file: file(),
                        reason: format!("no camera id can be made from {k:?}; name it with --cameras {k}=ID"),
                    })
                })
                .collect::<Result<Vec<_>, _>>()?,
            Some(list) => list
                .iter()
                .map(|(k, id)| {
                    let id = match id {
                        Some(id) => id.clone(),
                        None => camera_id_from_key(k).ok_or_else(|| PlanError::Cameras {
                            file: file(),
                            reason: format!("no camera id can be made from {k:?}; give --cameras {k}=ID"),
                        })?,
                    };
                    Ok((k.clone(), id))
                })
                .collect::<Result<Vec<_>, PlanError>>()?,
        };
        let camera_keys = || info.cameras().map(|(k, _)| k).collect::<Vec<_>>().join(", ");
        if cameras.is_empty() {
            return Err(PlanError::Cameras {
                file: file(),
                reason: "the data set has no video or image features; wmwatch episodes need at least one camera".into(),
            });
        }
        if cameras.len() > wmwatch_proto::shm::MAX_VIEWS as usize {
            return Err(PlanError::Cameras {
                file: file(),
                reason: format!(
                    "{} cameras, wmwatch takes at most {}; choose some with --cameras",
                    cameras.len(),
                    wmwatch_proto::shm::MAX_VIEWS
                ),
            });
        }
        let mut ids = BTreeSet::new();
        let mut plan_cameras = Vec::new();
        for (key, id) in cameras {
            let Some(f) = info.features.get(&key) else {
                return Err(PlanError::UnknownFeature {
                    file: file(),
                    flag: "--cameras",
                    key,
                    available: camera_keys(),
                });
            };
            let kind = match f.dtype.as_str() {
                "video" => CameraKind::Video,
                "image" => CameraKind::Image,
                other => {
                    return Err(PlanError::WrongFeature {
                        file: file(),
                        key,
                        reason: format!("dtype {other:?} is not a camera (video or image)"),
                    });
                }
            };
            if !ids.insert(id.clone()) {
                return Err(PlanError::Cameras { file: file(), reason: format!("camera id {id} is used twice") });
            }
            let fps = f
                .info
                .as_ref()
                .and_then(|i| i.get("video.fps"))
                .and_then(serde_json::Value::as_f64)
                .filter(|f| f.is_finite() && *f > 0.0)
                .unwrap_or(info.fps);
            plan_cameras.push(Camera { key, id, kind, fps });
        }
        let (width, height) = match opts.size {
            Some(s) => s,
            None => {
                let first = &plan_cameras[0];
                let (h, w) = info.features[&first.key].image_size().map_err(|e| PlanError::WrongFeature {
                    file: file(),
                    key: first.key.clone(),
                    reason: format!("{e}; give --size WxH"),
                })?;
                (w, h)
            }
        };
        let side = wmwatch_proto::shm::MAX_SIDE;
        if !(1..=side).contains(&width) || !(1..=side).contains(&height) {
            return Err(PlanError::Cameras {
                file: file(),
                reason: format!("frame size {width}x{height} is outside 1..={side}; give --size WxH"),
            });
        }
        let vector = |flag: &'static str, chosen: &Option<String>, default: &str, max: u32| {
            let key = chosen.as_deref().unwrap_or(default);
            if key == NONE {
                return Ok(None);
            }
            let numeric = || {
                info.features
                    .iter()
                    .filter(|(_, f)| f.is_numeric() && f.vector_len().is_some())
                    .map(|(k, _)| k.as_str())
                    .collect::<Vec<_>>()
                    .join(", ")
            };
            let Some(f) = info.features.get(key) else {
                return Err(PlanError::UnknownFeature {
                    file: file(),
                    flag,
                    key: key.into(),
                    available: format!("{}; or {flag} none", numeric()),
                });
            };
            let len = f.vector_len().filter(|_| f.is_numeric()).ok_or_else(|| PlanError::WrongFeature {
                file: file(),
                key: key.into(),
                reason: format!("dtype {:?} shape {:?} is not a numeric vector", f.dtype, f.shape),
            })?;
            if len > max as usize {
                return Err(PlanError::WrongFeature {
                    file: file(),
                    key: key.into(),
                    reason: format!("{len} elements, wmwatch takes at most {max}"),
                });
            }
            Ok(Some(Vector { key: key.into(), len }))
        };
        let state = vector("--state", &opts.state, DEFAULT_STATE, wmwatch_proto::shm::MAX_STATE_DIM)?;
        let action = vector("--action", &opts.action, DEFAULT_ACTION, wmwatch_proto::shm::MAX_ACTION_DIM)?;

        let have: Vec<u64> = ds.episodes.iter().map(|e| e.index).collect();
        let unknown = |what: String, wanted: &mut dyn Iterator<Item = u64>| {
            let missing: Vec<u64> = wanted.filter(|i| have.binary_search(i).is_err()).collect();
            if missing.is_empty() {
                Ok(())
            } else {
                Err(PlanError::UnknownEpisodes { what, missing, have: ranges(&have) })
            }
        };
        let episodes = match &opts.episodes {
            None => have.clone(),
            Some(sel) => {
                unknown("--episodes".into(), &mut sel.iter().copied())?;
                sel.iter().copied().collect()
            }
        };
        if let Some(csv) = &opts.labels.csv {
            unknown(format!("{}: episode_index", csv.display()), &mut opts.labels.per_episode.keys().copied())?;
        }
        Ok(Self {
            cameras: plan_cameras,
            state,
            action,
            width,
            height,
            fps: info.fps,
            success_column: info.features.get(SUCCESS_KEY).is_some_and(|f| f.dtype == "bool"),
            episodes,
        })
    }
}

/// Why a `WxH` frame size does not parse.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[non_exhaustive]
pub enum FrameSizeError {
    /// No `x` between two numbers.
    #[error("expected WxH, e.g. 96x96")]
    Form,
    /// A side that is not a positive integer.
    #[error("width and height must be positive integers")]
    Sides,
}

/// `WxH` (or `WXH`) as `(width, height)`, both positive: [`ImportOptions::size`].
pub fn parse_size(s: &str) -> Result<(u32, u32), FrameSizeError> {
    let (w, h) = s.split_once(['x', 'X']).ok_or(FrameSizeError::Form)?;
    let side = |v: &str| v.trim().parse::<u32>().ok().filter(|v| *v > 0);
    side(w).zip(side(h)).ok_or(FrameSizeError::Sides)
}

/// `KEY[=ID]`: a camera feature and the camera id it becomes (default: from the key, as
/// [`ImportOptions::cameras`] says).
pub fn parse_camera(s: &str) -> Result<(String, Option<CameraId>), wmwatch_proto::IdError> {
    match s.split_once('=') {
        None => Ok((s.trim().to_string(), None)),
        Some((k, id)) => Ok((k.trim().to_string(), Some(CameraId::new(id.trim())?))),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sizes_and_cameras_parse_or_say_why() {
        assert_eq!(parse_size("96x64"), Ok((96, 64)));
        assert_eq!(parse_size(" 8 X 4 "), Ok((8, 4)));
        assert_eq!(parse_size("96"), Err(FrameSizeError::Form));
        assert_eq!(parse_size("0x5"), Err(FrameSizeError::Sides));
        assert_eq!(parse_size("ax5"), Err(FrameSizeError::Sides));
        let (k, id) = parse_camera("observation.images.top=front").unwrap();
        assert_eq!((k.as_str(), id.unwrap().as_str()), ("observation.images.top", "front"));
        assert_eq!(parse_camera(" observation.images.side ").unwrap(), ("observation.images.side".into(), None));
        assert!(parse_camera("k=bad id").is_err());
    }

    #[test]
    fn camera_ids_come_from_the_last_part_of_the_key() {
        assert_eq!(camera_id_from_key("observation.images.top").map(String::from), Some("top".into()));
        assert_eq!(camera_id_from_key("observation.images.cam high").map(String::from), Some("cam_high".into()));
        assert_eq!(camera_id_from_key("laptop").map(String::from), Some("laptop".into()));
    }

    #[test]
    fn index_ranges_are_summarised() {
        assert_eq!(ranges(&[0, 1, 2, 5, 7, 8]), "0-2,5,7-8");
    }
}
