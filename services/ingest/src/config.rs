//! The ingest service's configuration.

use std::collections::HashSet;
use std::path::PathBuf;

use anyhow::Context;
use serde::{Deserialize, Serialize};
use wmwatch_proto::RobotId;
use wmwatch_proto::shm::FrameShape;
use wmwatch_runtime::config::{HasCommon, ServiceCommon};
use wmwatch_shm::frames::ShmConfig;

/// How a stream is paced.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default, clap::ValueEnum)]
#[serde(rename_all = "kebab-case")]
pub enum Pacing {
    /// One frame every 1/fps seconds, like a camera; frames whose time has passed are skipped
    /// and counted as `source_behind` drops.
    #[default]
    Realtime,
    /// One frame every 1/fps seconds, but a frame whose time has passed is sent late instead of
    /// skipped: every step arrives, at the cost of lag (`source_lag_seconds`). For replays whose
    /// every step matters, e.g. live scores compared with offline ones on a busy machine.
    Paced,
    /// As fast as the source and the transport allow.
    Fast,
}

/// Where a stream's frames come from.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "kebab-case", deny_unknown_fields)]
#[non_exhaustive]
pub enum SourceSpec {
    /// The synthetic WR1-shaped load source: 8 views of 1280x720, P = 52, A = 41, moving
    /// patterns that cost little to draw.
    Wr1 {},
    /// The live Push-T simulator (one 96 or 128 px camera), optionally with a scheduled fault.
    Sim(crate::sim::SimSourceConfig),
    /// Replay of a recorded episode (an `.mcap` file) or of a data set folder, in order.
    Replay {
        /// An episode file or a data set folder.
        path: PathBuf,
        /// Only this split of a data set (absent: every episode).
        #[serde(default)]
        split: Option<wmwatch_dataset::Split>,
        /// Start again from the first episode after the last.
        #[serde(default)]
        repeat: bool,
    },
    /// Live ROS 2 topics carried over Zenoh (rmw_zenoh or zenoh-bridge-ros2dds key layouts),
    /// resampled onto the stream's step clock.
    Ros2(Box<crate::ros2::Ros2SourceConfig>),
    /// A GStreamer pipeline (v4l2src, rtspsrc, filesrc ! decodebin, videotestsrc) ending in RGB
    /// frames of the declared size.
    Gstreamer(crate::gst::GstSourceConfig),
    /// The same moving patterns at any shape.
    Pattern {
        /// Camera views.
        views: u32,
        /// Image height.
        height: u32,
        /// Image width.
        width: u32,
        /// State dimension.
        state_dim: u32,
        /// Action dimension.
        action_dim: u32,
    },
}

impl SourceSpec {
    /// Moving patterns at `shape`.
    pub fn pattern(shape: FrameShape) -> Self {
        SourceSpec::Pattern {
            views: shape.views,
            height: shape.height,
            width: shape.width,
            state_dim: shape.state_dim,
            action_dim: shape.action_dim,
        }
    }

    /// The frame shape the source produces, when it is known without opening anything
    /// (a replay learns it from its first episode).
    pub fn shape(&self) -> Option<FrameShape> {
        match self {
            SourceSpec::Wr1 {} => Some(FrameShape::WR1),
            SourceSpec::Pattern { views, height, width, state_dim, action_dim } => Some(FrameShape {
                views: *views,
                height: *height,
                width: *width,
                state_dim: *state_dim,
                action_dim: *action_dim,
            }),
            SourceSpec::Sim(c) => Some(c.shape()),
            SourceSpec::Ros2(c) => Some(c.shape()),
            SourceSpec::Gstreamer(c) => Some(c.shape()),
            SourceSpec::Replay { .. } => None,
        }
    }
}

/// One robot's stream.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct StreamConfig {
    /// Robot id; unique within the service.
    pub robot: RobotId,
    /// Frame source.
    pub source: SourceSpec,
    /// Frames per second; absent: the source's own rate (60 for wr1, 10 for pattern, the
    /// recording's for replay).
    pub fps: Option<f64>,
    /// Real-time or as fast as possible.
    pub pacing: Pacing,
    /// Stop after this many frames (absent: run until shut down or the source ends).
    pub max_frames: Option<u64>,
    /// Start a new episode every this many steps (0: one endless episode).
    pub episode_steps: u64,
    /// Where in its frame period this stream's schedule sits, as a fraction of the period in
    /// `[0, 1)`: its first frame is due `phase / fps` seconds after the stream starts. The
    /// cameras of a fleet are not triggered together; streams generated with `--phases random`
    /// or `even` get one each (`--phases aligned`, all 0, is every robot capturing at once).
    pub phase: f64,
}

impl Default for StreamConfig {
    fn default() -> Self {
        Self {
            robot: RobotId::new("wr1-0").expect("valid"),
            source: SourceSpec::Wr1 {},
            fps: None,
            pacing: Pacing::Realtime,
            max_frames: None,
            episode_steps: 0,
            phase: 0.0,
        }
    }
}

/// The ingest service.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct IngestConfig {
    /// Fleet, metrics endpoint, Zenoh.
    pub service: ServiceCommon,
    /// Shared-memory frame service limits.
    pub shm: ShmConfig,
    /// How often each stream's status is published on Zenoh, in milliseconds.
    pub status_interval_ms: u64,
    /// The robot streams.
    pub streams: Vec<StreamConfig>,
}

impl Default for IngestConfig {
    fn default() -> Self {
        Self {
            service: ServiceCommon::with_metrics_port(9101),
            shm: ShmConfig::default(),
            status_interval_ms: 1000,
            streams: vec![StreamConfig::default()],
        }
    }
}

impl HasCommon for IngestConfig {
    fn common_mut(&mut self) -> &mut ServiceCommon {
        &mut self.service
    }
}

/// Free bytes of the file system behind `/dev/shm`, where iceoryx2 segments live.
pub fn shm_free_bytes() -> Option<u64> {
    let s = rustix::fs::statvfs("/dev/shm").ok()?;
    Some(s.f_bavail * s.f_frsize)
}

impl IngestConfig {
    /// Checks everything that can be checked before a port or segment is opened.
    pub fn validate(&self) -> anyhow::Result<()> {
        self.service.zenoh.validate()?;
        self.shm.validate()?;
        anyhow::ensure!(!self.streams.is_empty(), "streams: at least one stream is needed");
        anyhow::ensure!(
            self.streams.len() <= self.shm.max_publishers,
            "streams: {} streams but shm.max_publishers = {}",
            self.streams.len(),
            self.shm.max_publishers
        );
        anyhow::ensure!(
            (10..=3_600_000).contains(&self.status_interval_ms),
            "status_interval_ms = {} is out of range 10..=3600000",
            self.status_interval_ms
        );
        let mut seen = HashSet::new();
        let mut shm_bytes = 0u64;
        for (i, s) in self.streams.iter().enumerate() {
            let at = format!("streams[{i}] (robot {})", s.robot);
            anyhow::ensure!(seen.insert(s.robot.clone()), "{at}: robot id is used by another stream");
            if let Some(fps) = s.fps {
                anyhow::ensure!(
                    fps.is_finite() && fps > 0.0 && fps <= 10_000.0,
                    "{at}: fps = {fps} is out of range (0, 10000]"
                );
            }
            anyhow::ensure!(
                s.phase.is_finite() && (0.0..1.0).contains(&s.phase),
                "{at}: phase = {} is out of range [0, 1)",
                s.phase
            );
            if let SourceSpec::Replay { path, .. } = &s.source {
                anyhow::ensure!(path.exists(), "{at}: replay path {} does not exist", path.display());
            }
            // The sources' own checks, here too, so that a bad file is a usage error before
            // anything starts (and `wmwatch run --ingest-config` refuses it up front).
            match &s.source {
                SourceSpec::Ros2(c) => {
                    c.validate().with_context(|| at.clone())?;
                    anyhow::ensure!(s.fps.is_some(), "{at}: {}", crate::ros2::Ros2OpenError::NoFps);
                }
                SourceSpec::Gstreamer(c) => c.validate().map_err(anyhow::Error::msg).with_context(|| at.clone())?,
                _ => {}
            }
            if let Some(shape) = s.source.shape() {
                shape.validate().with_context(|| at.clone())?;
                shm_bytes += self.shm.publisher_segment_bytes(&shape);
            }
        }
        self.check_shm_budget(shm_bytes)
    }

    /// Refuses streams that would need more shared memory than `/dev/shm` has free.
    pub fn check_shm_budget(&self, shm_bytes: u64) -> anyhow::Result<()> {
        if let Some(free) = shm_free_bytes() {
            anyhow::ensure!(
                shm_bytes <= free,
                "streams need up to {:.2} GiB of shared memory but /dev/shm has {:.2} GiB free; \
                 reduce streams, views or resolution, or shm.max_subscribers / shm.subscriber_buffer",
                shm_bytes as f64 / (1u64 << 30) as f64,
                free as f64 / (1u64 << 30) as f64
            );
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn parses_a_documented_example() {
        let text = r#"
            status_interval_ms = 500
            [service]
            fleet = "site-a"
            metrics_listen = "127.0.0.1:9301"
            [[streams]]
            robot = "wr1-0"
            source = { kind = "wr1" }
            [[streams]]
            robot = "pusht-1"
            fps = 10
            pacing = "fast"
            max_frames = 100
            source = { kind = "pattern", views = 1, height = 128, width = 128, state_dim = 2, action_dim = 2 }
            [[streams]]
            robot = "pusht-0"
            source = { kind = "sim", image_size = 128, fault = { mode = "friction-zero", at_seconds = 30 } }
        "#;
        let c: IngestConfig = wmwatch_runtime::config::parse_toml(text, "example").unwrap();
        c.validate().unwrap();
        assert_eq!(c.streams[1].source.shape(), Some(FrameShape::PUSH_T));
        assert_eq!(c.streams[0].source.shape(), Some(FrameShape::WR1));
        assert_eq!(c.streams[1].pacing, Pacing::Fast);
        let SourceSpec::Sim(sim) = &c.streams[2].source else { panic!("{:?}", c.streams[2].source) };
        assert_eq!((sim.image_size, sim.steps, sim.fault.as_ref().unwrap().at_seconds), (128, 300, 30.0));
        assert!(sim.fault.as_ref().unwrap().persist);
    }

    #[test]
    fn impossible_sizes_are_refused_with_the_stream_named() {
        let mut c = IngestConfig::default();
        c.streams[0].source =
            SourceSpec::pattern(FrameShape { views: 1, height: 100_000, width: 10, state_dim: 2, action_dim: 2 });
        let e = format!("{:#}", c.validate().unwrap_err());
        assert!(e.starts_with("streams[0] (robot wr1-0): frame height = 100000 is out of range"), "{e}");

        let streams = (0..20)
            .map(|i| StreamConfig { robot: RobotId::new(format!("r{i}")).unwrap(), ..Default::default() })
            .collect();
        let mut c = IngestConfig { streams, ..IngestConfig::default() };
        c.shm.max_subscribers = 64;
        c.shm.subscriber_buffer = 64;
        let e = c.validate().unwrap_err().to_string();
        assert!(e.contains("GiB of shared memory"), "{e}");

        let mut c = IngestConfig::default();
        c.streams.push(StreamConfig::default());
        assert!(c.validate().unwrap_err().to_string().contains("used by another stream"));

        let mut c = IngestConfig::default();
        c.streams[0].fps = Some(0.0);
        assert!(c.validate().unwrap_err().to_string().contains("fps = 0"));

        for phase in [1.0, -0.1, f64::NAN] {
            let mut c = IngestConfig::default();
            c.streams[0].phase = phase;
            let e = c.validate().unwrap_err().to_string();
            assert!(e.starts_with(&format!("streams[0] (robot wr1-0): phase = {phase} is out of range [0, 1)")), "{e}");
        }

        let e =
            wmwatch_runtime::config::parse_toml::<IngestConfig>("[[streams]]\nsource = { kind = \"cam\" }\n", "f.toml")
                .unwrap_err()
                .to_string();
        assert!(e.starts_with("f.toml:2:"), "{e}");
    }
}
