//! A GStreamer pipeline as a frame source: USB (`v4l2src`), IP (`rtspsrc`) and file
//! (`filesrc ! decodebin`) cameras, one pipeline per view.
//!
//! Each view's pipeline head is the user's (gst-launch syntax, producing video); the tail that
//! scales to the stream's size and hands packed RGB to an appsink is [`wmwatch_gst::RgbPipeline`]'s.
//! `fill` pulls one frame per view and copies it, row by row, straight into the loaned
//! shared-memory slot.
//!
//! The camera paces itself: run these streams with `pacing = "fast"`, so `fill` simply waits
//! for the camera's next frame. Every frame not published is counted under a drop reason:
//!
//! - `camera_dropped`: the camera made a frame that wmwatch did not take in time (live mode: the
//!   queue before the appsink is leaky and counts each frame it discards);
//! - `wrong_size`: a frame that is not RGB of the configured size;
//! - `source_reconnect`: one per failure (an element error, a live end of stream, a stall), each
//!   of which tears the pipeline down and schedules a rebuild after the back-off;
//! - `source_down`: one per frame period (the camera's last negotiated rate, else the stream's)
//!   spent waiting for that rebuild: an estimate of the frames lost to the outage.
//!
//! See docs/cameras.md.

mod backoff;
mod camera;

use std::time::Duration;

use serde::{Deserialize, Serialize};
use wmwatch_gst::RgbOptions;
use wmwatch_proto::shm::{FrameShape, FrameWriter};
use wmwatch_proto::{EpisodeId, RobotId};
use wmwatch_shm::frames::FrameMeta;

use self::backoff::Backoff;
use self::camera::{Camera, Next, Policy};
use crate::source::{BoxError, FrameSource, SourceError};

/// What kind of source the pipelines are.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "kebab-case")]
pub enum CameraMode {
    /// A camera that does not wait (v4l2src, rtspsrc, `videotestsrc is-live=true`): a frame
    /// not taken in time is dropped and counted (`camera_dropped`); frames are taken as soon as
    /// they come; an end of stream is a failure, reconnected like an error.
    #[default]
    Live,
    /// A recording (`filesrc location=x.mp4 ! decodebin`): nothing is dropped (the decoder
    /// waits), frames are handed out at the file's own rate (appsink `sync`), and the end of
    /// the file ends the stream. An error restarts the file from its beginning.
    File,
}

/// A GStreamer stream's config: one pipeline per camera view. Cameras carry no
/// proprioception: frames have `state_dim = 0` and `action_dim = 0`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct GstSourceConfig {
    /// One pipeline head per view, in gst-launch syntax, producing raw or decodable video,
    /// e.g. `v4l2src device=/dev/video0`, `rtspsrc location=rtsp://cam/stream latency=100 !
    /// decodebin`, `filesrc location=x.mp4 ! decodebin`, `videotestsrc is-live=true`. The
    /// source appends `! queue ! videoconvert ! videoscale [! videorate] !
    /// video/x-raw,format=RGB,width=W,height=H ! appsink` (videorate only when the stream sets
    /// `fps`).
    pub pipelines: Vec<String>,
    /// Image width after scaling (the aspect ratio is not kept).
    pub width: u32,
    /// Image height after scaling.
    pub height: u32,
    /// `live` (cameras) or `file` (recordings played at their rate).
    #[serde(default)]
    pub mode: CameraMode,
    /// Frames held between the camera and wmwatch; when full, live mode drops the oldest.
    #[serde(default = "default_max_buffers")]
    pub max_buffers: u32,
    /// Hand frames out at their timestamps against the pipeline clock (absent: yes for
    /// `file`, so a file plays at its rate rather than as fast as it decodes; no for `live`,
    /// whose frames are due when they arrive).
    #[serde(default)]
    pub sync: Option<bool>,
    /// Wait before the first reconnect, in milliseconds; it doubles with each failure.
    #[serde(default = "default_reconnect_initial_ms")]
    pub reconnect_initial_ms: u64,
    /// Longest wait between reconnects, in milliseconds.
    #[serde(default = "default_reconnect_max_ms")]
    pub reconnect_max_ms: u64,
    /// A pipeline delivering frames this long (ms) resets the wait to `reconnect_initial_ms`.
    #[serde(default = "default_healthy_after_ms")]
    pub healthy_after_ms: u64,
    /// No frame for this long (ms) counts as a failure (a network camera that hangs without
    /// an error): the pipeline is rebuilt.
    #[serde(default = "default_stall_timeout_ms")]
    pub stall_timeout_ms: u64,
}

fn default_max_buffers() -> u32 {
    4
}
fn default_reconnect_initial_ms() -> u64 {
    500
}
fn default_reconnect_max_ms() -> u64 {
    10_000
}
fn default_healthy_after_ms() -> u64 {
    10_000
}
fn default_stall_timeout_ms() -> u64 {
    5_000
}

impl GstSourceConfig {
    /// A live camera of one view.
    pub fn live(pipeline: impl Into<String>, width: u32, height: u32) -> Self {
        Self {
            pipelines: vec![pipeline.into()],
            width,
            height,
            mode: CameraMode::Live,
            max_buffers: default_max_buffers(),
            sync: None,
            reconnect_initial_ms: default_reconnect_initial_ms(),
            reconnect_max_ms: default_reconnect_max_ms(),
            healthy_after_ms: default_healthy_after_ms(),
            stall_timeout_ms: default_stall_timeout_ms(),
        }
    }

    /// The frame shape (known from the config alone): one view per pipeline, no state, no
    /// action.
    pub fn shape(&self) -> FrameShape {
        FrameShape {
            views: self.pipelines.len() as u32,
            height: self.height,
            width: self.width,
            state_dim: 0,
            action_dim: 0,
        }
    }

    /// Checks the numbers (the pipelines are checked by parsing them, when the source opens).
    pub fn validate(&self) -> Result<(), String> {
        if self.pipelines.is_empty() {
            return Err("pipelines: at least one pipeline (one per view) is needed".into());
        }
        if let Some(i) = self.pipelines.iter().position(|p| p.trim().trim_end_matches('!').trim().is_empty()) {
            return Err(format!("pipelines[{i}] is empty"));
        }
        if !(1..=1000).contains(&self.max_buffers) {
            return Err(format!("max_buffers = {} is out of range 1..=1000", self.max_buffers));
        }
        if self.reconnect_initial_ms == 0 || self.reconnect_max_ms < self.reconnect_initial_ms {
            return Err(format!(
                "reconnect_initial_ms = {} must be > 0 and at most reconnect_max_ms = {}",
                self.reconnect_initial_ms, self.reconnect_max_ms
            ));
        }
        if self.stall_timeout_ms < 100 {
            return Err(format!("stall_timeout_ms = {} is under 100", self.stall_timeout_ms));
        }
        Ok(())
    }
}

/// Frames from one GStreamer pipeline per view.
#[derive(Debug)]
pub struct GstSource {
    robot: RobotId,
    shape: FrameShape,
    cameras: Vec<Camera>,
    fps: f64,
    episode_index: u64,
    episode: EpisodeId,
    step: u64,
    /// A camera reconnected: the next frame starts a new episode (frames on either side of an
    /// outage are not consecutive).
    new_episode: bool,
}

/// The rate assumed when neither the stream nor the camera has said one.
const FALLBACK_FPS: f64 = 30.0;

impl GstSource {
    /// Parses every view's pipeline (nothing starts until the first `fill`). `fps`, when the
    /// stream sets it, converts the cameras to that rate with `videorate`.
    pub fn open(robot: &RobotId, cfg: &GstSourceConfig, fps: Option<f64>) -> Result<Self, BoxError> {
        cfg.validate()?;
        let sync = cfg.sync.unwrap_or(cfg.mode == CameraMode::File);
        let opts = RgbOptions {
            width: cfg.width,
            height: cfg.height,
            max_buffers: cfg.max_buffers,
            leaky: cfg.mode == CameraMode::Live,
            sync,
            framerate: fps.map(fraction),
        };
        let policy = Policy {
            eos_ends: cfg.mode == CameraMode::File,
            stall: Duration::from_millis(cfg.stall_timeout_ms),
            healthy_after: Duration::from_millis(cfg.healthy_after_ms),
        };
        let backoff =
            Backoff::new(Duration::from_millis(cfg.reconnect_initial_ms), Duration::from_millis(cfg.reconnect_max_ms));
        let cameras = cfg
            .pipelines
            .iter()
            .enumerate()
            .map(|(v, head)| {
                Camera::new(robot.as_str(), v, head, opts, policy, backoff.clone())
                    .map_err(|e| format!("view {v}: {e}"))
            })
            .collect::<Result<Vec<_>, _>>()?;
        tracing::debug!(%robot, views = cameras.len(), ?opts, "gstreamer source parsed");
        Ok(Self {
            robot: robot.clone(),
            shape: cfg.shape(),
            cameras,
            fps: fps.unwrap_or(FALLBACK_FPS),
            episode_index: 0,
            episode: episode_id(robot, 0),
            step: 0,
            new_episode: false,
        })
    }

    /// One frame period of view `v`'s camera (its negotiated rate, else the stream's).
    fn period(&self, v: usize) -> Duration {
        Duration::from_secs_f64(1.0 / self.cameras[v].fps().unwrap_or(self.fps))
    }
}

/// `fps` as a fraction GStreamer accepts (millihertz precision for non-integer rates).
fn fraction(fps: f64) -> (i32, i32) {
    if fps.fract() == 0.0 && fps <= i32::MAX as f64 { (fps as i32, 1) } else { ((fps * 1000.0).round() as i32, 1000) }
}

/// `<robot>-cam<index>`, the robot part shortened to fit an id.
fn episode_id(robot: &RobotId, index: u64) -> EpisodeId {
    EpisodeId::suffixed(robot.as_str(), &format!("-cam{index:04}")).expect("a robot id and a suffix make an episode id")
}

impl FrameSource for GstSource {
    fn shape(&self) -> FrameShape {
        self.shape
    }

    /// The stream's `fps`, else 30: only used by `realtime`/`paced` pacing; with `fast` the
    /// camera's own rate rules.
    fn native_fps(&self) -> f64 {
        self.fps
    }

    fn fill(&mut self, out: &mut FrameWriter<'_>) -> Result<Option<FrameMeta>, SourceError> {
        // Drops the cameras made since the last call are counted first, one per call.
        if let Some(dropped) = self.cameras.iter_mut().find_map(|c| c.take_dropped()) {
            return Err(dropped);
        }
        let mut capture_age = None;
        for v in 0..self.cameras.len() {
            let period = self.period(v);
            let sample = match self.cameras[v].next(period) {
                Ok(Next::Frame(sample, age)) => {
                    if v == 0 {
                        capture_age = age;
                    }
                    sample
                }
                Ok(Next::Ended) => return Ok(None),
                Err(e) => {
                    if matches!(e, SourceError::BadInput { reason: "source_reconnect", .. }) {
                        self.new_episode = true;
                    }
                    return Err(e);
                }
            };
            sample
                .copy_to(out.view_mut(v))
                .map_err(|e| SourceError::BadInput { reason: "wrong_size", source: format!("view {v}: {e}").into() })?;
        }
        out.write_vectors(&[], &[]);
        if self.new_episode {
            self.new_episode = false;
            self.episode_index += 1;
            self.episode = episode_id(&self.robot, self.episode_index);
            self.step = 0;
        }
        let now = wmwatch_runtime::unix_time_ns();
        // Only a live camera knows the age of its frames; a file's are due now.
        let capture_time_ns = capture_age.map_or(now, |age| now.saturating_sub(age.as_nanos() as u64));
        let meta = FrameMeta { episode: self.episode.clone(), step: self.step, capture_time_ns };
        self.step += 1;
        Ok(Some(meta))
    }
}

#[cfg(test)]
mod tests;
