//! Episode metadata: the MCAP metadata record `wmwatch.episode`, a map of strings.

use std::collections::BTreeMap;

use serde::{Deserialize, Serialize};
use wmwatch_proto::{CameraId, EpisodeId, RobotId};

use crate::format::FORMAT_VERSION;

/// Whether an episode is nominal (a successful, undisturbed run) or a failure.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Label {
    /// Nominal operation.
    Nominal,
    /// A failure (a fault was injected or the task failed).
    Failure,
}

impl Label {
    /// The metadata value.
    pub fn as_str(self) -> &'static str {
        match self {
            Label::Nominal => "nominal",
            Label::Failure => "failure",
        }
    }

    /// The label a metadata value names (`nominal` or `failure`), the inverse of
    /// [`Label::as_str`].
    pub fn parse(s: &str) -> Option<Self> {
        [Label::Nominal, Label::Failure].into_iter().find(|l| l.as_str() == s)
    }
}

/// A metadata value is missing or malformed.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("metadata key {key:?} = {value:?}: {reason}")]
pub struct MetaError {
    /// The key.
    pub key: &'static str,
    /// Its value (empty when missing).
    pub value: String,
    /// What is wrong.
    pub reason: &'static str,
}

/// What an episode is: label, fault, seed, rate, outcome.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct EpisodeMeta {
    /// Episode id (unique in its data set).
    pub episode_id: EpisodeId,
    /// Nominal or failure.
    pub label: Label,
    /// Fault mode name, `none` for nominal episodes.
    pub fault_mode: String,
    /// Step at which the fault starts (0 = from the start), if any.
    pub fault_onset_step: Option<u64>,
    /// Fault strength, if any.
    pub fault_strength: Option<f64>,
    /// The first step at which the fault can be seen in what a monitor receives (frames, state),
    /// if known: for the simulator, the first step at which the episode departs from its
    /// fault-free twin by a pixel (`wmwatch_sim::Twin`). A fault that never shows has none.
    pub first_evidence_step: Option<u64>,
    /// Steps the robot stayed idle before starting its task, if known (nominal variation in time).
    pub start_delay_steps: Option<u64>,
    /// The pace of the task relative to nominal, if known (nominal variation in time).
    pub pace: Option<f64>,
    /// Seed that generated the episode, if generated.
    pub seed: Option<u64>,
    /// Frames (steps) per second.
    pub fps: f64,
    /// Camera ids, in order; each has a channel `/camera/<id>`.
    pub cameras: Vec<CameraId>,
    /// Width of every image, pixels.
    pub image_width: u32,
    /// Height of every image, pixels.
    pub image_height: u32,
    /// Proprioceptive state dimension.
    pub state_dim: u32,
    /// Action dimension.
    pub action_dim: u32,
    /// Whether the task succeeded, if known.
    pub success: Option<bool>,
    /// Robot that recorded it, if known.
    pub robot: Option<RobotId>,
    /// Free text naming the producer, e.g. `wmwatch-sim 0.1.0`.
    pub source: Option<String>,
}

impl EpisodeMeta {
    /// The metadata record's map.
    pub fn to_map(&self) -> BTreeMap<String, String> {
        let mut m = BTreeMap::new();
        m.insert("format_version".into(), FORMAT_VERSION.into());
        m.insert("episode_id".into(), self.episode_id.to_string());
        m.insert("label".into(), self.label.as_str().into());
        m.insert("fault_mode".into(), self.fault_mode.clone());
        m.insert("fps".into(), format_f64(self.fps));
        let cams: Vec<&str> = self.cameras.iter().map(CameraId::as_str).collect();
        m.insert("cameras".into(), cams.join(","));
        m.insert("image_width".into(), self.image_width.to_string());
        m.insert("image_height".into(), self.image_height.to_string());
        m.insert("state_dim".into(), self.state_dim.to_string());
        m.insert("action_dim".into(), self.action_dim.to_string());
        if let Some(v) = self.fault_onset_step {
            m.insert("fault_onset_step".into(), v.to_string());
        }
        if let Some(v) = self.fault_strength {
            m.insert("fault_strength".into(), format_f64(v));
        }
        if let Some(v) = self.first_evidence_step {
            m.insert("first_evidence_step".into(), v.to_string());
        }
        if let Some(v) = self.start_delay_steps {
            m.insert("start_delay_steps".into(), v.to_string());
        }
        if let Some(v) = self.pace {
            m.insert("pace".into(), format_f64(v));
        }
        if let Some(v) = self.seed {
            m.insert("seed".into(), v.to_string());
        }
        if let Some(v) = self.success {
            m.insert("success".into(), v.to_string());
        }
        if let Some(v) = &self.robot {
            m.insert("robot".into(), v.to_string());
        }
        if let Some(v) = &self.source {
            m.insert("source".into(), v.clone());
        }
        m
    }

    /// Parses the metadata record's map; unknown keys are ignored (forward compatible).
    pub fn from_map(m: &BTreeMap<String, String>) -> Result<Self, MetaError> {
        let get = |key: &'static str| m.get(key).map(|s| s.trim());
        let bad = |key: &'static str, value: &str, reason: &'static str| MetaError { key, value: value.into(), reason };
        let required = |key: &'static str| get(key).ok_or_else(|| bad(key, "", "required key is missing"));
        let version = required("format_version")?;
        if version != FORMAT_VERSION {
            return Err(bad("format_version", version, "unsupported format version (this build reads 1)"));
        }
        let id = required("episode_id")?;
        let episode_id = EpisodeId::new(id).map_err(|_| bad("episode_id", id, "not a valid id (A-Z a-z 0-9 _ . -)"))?;
        let label_s = required("label")?;
        let label = Label::parse(label_s).ok_or_else(|| bad("label", label_s, "must be \"nominal\" or \"failure\""))?;
        let fps_s = required("fps")?;
        let fps: f64 = fps_s.parse().map_err(|_| bad("fps", fps_s, "not a number"))?;
        if !(fps.is_finite() && fps > 0.0) {
            return Err(bad("fps", fps_s, "must be a positive number"));
        }
        let parse_u64 = |key: &'static str| -> Result<Option<u64>, MetaError> {
            get(key).map(|v| v.parse().map_err(|_| bad(key, v, "not a non-negative integer"))).transpose()
        };
        let dim = |key: &'static str, min: u32, max: u32| -> Result<u32, MetaError> {
            let v = required(key)?;
            v.parse::<u32>()
                .ok()
                .filter(|x| (min..=max).contains(x))
                .ok_or_else(|| bad(key, v, "not an integer in range"))
        };
        let cams = required("cameras")?;
        let cameras = cams
            .split(',')
            .map(|c| {
                CameraId::new(c.trim())
                    .map_err(|_| bad("cameras", cams, "comma-separated camera ids (A-Z a-z 0-9 _ . -)"))
            })
            .collect::<Result<Vec<_>, _>>()?;
        if cameras.is_empty() || cameras.len() > wmwatch_proto::shm::MAX_VIEWS as usize {
            return Err(bad("cameras", cams, "between 1 and 8 cameras"));
        }
        let side = wmwatch_proto::shm::MAX_SIDE;
        let (image_width, image_height) = (dim("image_width", 1, side)?, dim("image_height", 1, side)?);
        let state_dim = dim("state_dim", 0, wmwatch_proto::shm::MAX_STATE_DIM)?;
        let action_dim = dim("action_dim", 0, wmwatch_proto::shm::MAX_ACTION_DIM)?;
        let finite = |key: &'static str| -> Result<Option<f64>, MetaError> {
            get(key)
                .map(|v| {
                    v.parse::<f64>().ok().filter(|x| x.is_finite()).ok_or_else(|| bad(key, v, "not a finite number"))
                })
                .transpose()
        };
        let fault_strength = finite("fault_strength")?;
        let pace = finite("pace")?;
        if pace.is_some_and(|p| p <= 0.0) {
            return Err(bad("pace", get("pace").unwrap_or_default(), "must be a positive number"));
        }
        let success = get("success")
            .map(|v| match v {
                "true" => Ok(true),
                "false" => Ok(false),
                _ => Err(bad("success", v, "must be \"true\" or \"false\"")),
            })
            .transpose()?;
        let robot = get("robot").map(|v| RobotId::new(v).map_err(|_| bad("robot", v, "not a valid id"))).transpose()?;
        let fault_mode = get("fault_mode").unwrap_or("none").to_string();
        if label == Label::Nominal && fault_mode != "none" {
            return Err(bad("fault_mode", &fault_mode, "a nominal episode must have fault_mode \"none\""));
        }
        Ok(Self {
            episode_id,
            label,
            fault_mode,
            fault_onset_step: parse_u64("fault_onset_step")?,
            fault_strength,
            first_evidence_step: parse_u64("first_evidence_step")?,
            start_delay_steps: parse_u64("start_delay_steps")?,
            pace,
            seed: parse_u64("seed")?,
            fps,
            cameras,
            image_width,
            image_height,
            state_dim,
            action_dim,
            success,
            robot,
            source: get("source").map(str::to_string),
        })
    }
}

fn format_f64(v: f64) -> String {
    // Shortest text that parses back to the same value.
    format!("{v:?}")
}

#[cfg(test)]
mod tests {
    use super::*;

    fn meta() -> EpisodeMeta {
        EpisodeMeta {
            episode_id: "ep-1".parse().unwrap(),
            label: Label::Failure,
            fault_mode: "friction-zero".into(),
            fault_onset_step: Some(40),
            fault_strength: Some(1.0),
            first_evidence_step: Some(52),
            start_delay_steps: Some(12),
            pace: Some(0.9),
            seed: Some(7),
            fps: 10.0,
            cameras: vec!["top".parse().unwrap()],
            image_width: 96,
            image_height: 96,
            state_dim: 2,
            action_dim: 2,
            success: Some(false),
            robot: None,
            source: Some("test".into()),
        }
    }

    #[test]
    fn a_label_parses_back_from_its_metadata_value() {
        for l in [Label::Nominal, Label::Failure] {
            assert_eq!(Label::parse(l.as_str()), Some(l));
        }
        assert_eq!(Label::parse("Nominal"), None);
    }

    #[test]
    fn round_trips_through_the_map() {
        let m = meta();
        assert_eq!(EpisodeMeta::from_map(&m.to_map()).unwrap(), m);
        assert_eq!(m.to_map()["fps"], "10.0");
    }

    #[test]
    fn errors_name_the_key() {
        let mut map = meta().to_map();
        map.insert("label".into(), "ok".into());
        assert_eq!(EpisodeMeta::from_map(&map).unwrap_err().key, "label");
        let mut map = meta().to_map();
        map.remove("fps");
        let e = EpisodeMeta::from_map(&map).unwrap_err();
        assert_eq!((e.key, e.reason), ("fps", "required key is missing"));
        let mut map = meta().to_map();
        map.insert("label".into(), "nominal".into());
        assert_eq!(EpisodeMeta::from_map(&map).unwrap_err().key, "fault_mode");
        let mut map = meta().to_map();
        map.insert("format_version".into(), "2".into());
        assert_eq!(EpisodeMeta::from_map(&map).unwrap_err().key, "format_version");
        let mut map = meta().to_map();
        map.insert("pace".into(), "-1".into());
        assert_eq!(EpisodeMeta::from_map(&map).unwrap_err().key, "pace");
        let mut map = meta().to_map();
        map.insert("first_evidence_step".into(), "soon".into());
        assert_eq!(EpisodeMeta::from_map(&map).unwrap_err().key, "first_evidence_step");
    }
}
