//! The source a stream's config names.

use wmwatch_proto::shm::FrameShape;

use super::{BoxError, FrameSource, PatternSource};
use crate::config::{SourceSpec, StreamConfig};

/// Builds the source a stream's config names.
pub fn build(stream: &StreamConfig) -> Result<Box<dyn FrameSource>, BoxError> {
    match &stream.source {
        SourceSpec::Wr1 {} => {
            Ok(Box::new(PatternSource::new(&stream.robot, FrameShape::WR1, stream.episode_steps).with_fps(60.0)))
        }
        SourceSpec::Pattern { .. } => {
            let shape = stream.source.shape().expect("a pattern's shape is in its config");
            Ok(Box::new(PatternSource::new(&stream.robot, shape, stream.episode_steps)))
        }
        SourceSpec::Sim(c) => {
            Ok(Box::new(crate::sim::SimSource::new(&stream.robot, c.clone(), stream.fps.unwrap_or(c.fps))?))
        }
        SourceSpec::Ros2(c) => Ok(Box::new(crate::ros2::Ros2Source::open(&stream.robot, c, stream.fps)?)),
        SourceSpec::Gstreamer(c) => Ok(Box::new(crate::gst::GstSource::open(&stream.robot, c, stream.fps)?)),
        SourceSpec::Replay { path, split, repeat } => {
            Ok(Box::new(crate::replay::ReplaySource::open(path, *split, *repeat)?))
        }
    }
}
