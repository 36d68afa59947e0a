//! Live ROS 2 topics over Zenoh as a frame source (being written).

use serde::{Deserialize, Serialize};
use wmwatch_proto::RobotId;
use wmwatch_proto::shm::{FrameShape, FrameWriter};
use wmwatch_shm::frames::FrameMeta;

use crate::source::{BoxError, FrameSource, SourceError};

/// A ROS 2 stream's config.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Ros2SourceConfig {
    /// Image width after resizing.
    pub width: u32,
    /// Image height after resizing.
    pub height: u32,
}

impl Ros2SourceConfig {
    /// The frame shape.
    pub fn shape(&self) -> FrameShape {
        FrameShape { views: 1, height: self.height, width: self.width, state_dim: 0, action_dim: 0 }
    }
}

/// The source.
#[derive(Debug)]
pub struct Ros2Source {
    shape: FrameShape,
}

impl Ros2Source {
    /// Opens the source.
    pub fn open(_robot: &RobotId, cfg: &Ros2SourceConfig, _fps: Option<f64>) -> Result<Self, BoxError> {
        let _ = cfg.shape();
        Err("the ros2 source is not built yet".into())
    }
}

impl FrameSource for Ros2Source {
    fn shape(&self) -> FrameShape {
        self.shape
    }
    fn native_fps(&self) -> f64 {
        10.0
    }
    fn fill(&mut self, _out: &mut FrameWriter<'_>) -> Result<Option<FrameMeta>, SourceError> {
        Ok(None)
    }
}
