//! The live Push-T simulator as a camera stream, with a fault that can be scheduled into the
//! running stream.
//!
//! Episodes follow one another (seed, seed + 1, ...), each `steps` long. Every frame is step k
//! of the current episode as the recorder stores it: the camera image and agent position
//! before the step, and the action the expert commands at them. A scheduled fault starts at
//! stream frame `round(at_seconds * fps)` inside whichever episode is running then, and, with
//! `persist`, stays on in every later episode from its first step.

use serde::{Deserialize, Serialize};
use wmwatch_proto::shm::{FrameShape, FrameWriter, zeroed};
use wmwatch_proto::{EpisodeId, RobotId};
use wmwatch_shm::frames::FrameMeta;
use wmwatch_sim::{Episode, FaultMode, FaultSpec, SimConfig, TimeVariation};

use crate::source::{BoxError, FrameSource, SourceError};

/// A fault to inject into a running simulator stream.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ScheduledFault {
    /// Which fault.
    pub mode: FaultMode,
    /// Seconds after the stream starts (converted to a frame number with the stream's fps).
    #[serde(default)]
    pub at_seconds: f64,
    /// Strength (default: the mode's).
    #[serde(default)]
    pub strength: Option<f32>,
    /// Keep the fault in every later episode.
    #[serde(default = "yes")]
    pub persist: bool,
}

fn yes() -> bool {
    true
}

/// Settings of a simulator stream.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct SimSourceConfig {
    /// Seed of the first episode; episode i uses seed + i.
    pub seed: u64,
    /// Camera frame side in pixels.
    pub image_size: u32,
    /// Steps per episode.
    pub steps: u32,
    /// Simulation rate (also the stream's default fps).
    pub fps: f64,
    /// A fault to inject, if any.
    pub fault: Option<ScheduledFault>,
    /// Nominal variation in time: each episode's idle start and pace, drawn from its seed.
    pub timing: TimeVariation,
}

impl Default for SimSourceConfig {
    fn default() -> Self {
        Self { seed: 0, image_size: 96, steps: 300, fps: 10.0, fault: None, timing: TimeVariation::NONE }
    }
}

impl SimSourceConfig {
    /// The frame shape: one square view, the agent's (x, y), the target (x, y).
    pub fn shape(&self) -> FrameShape {
        FrameShape { views: 1, height: self.image_size, width: self.image_size, state_dim: 2, action_dim: 2 }
    }
}

/// Frames from the live simulator.
#[derive(Debug)]
pub struct SimSource {
    cfg: SimSourceConfig,
    robot: RobotId,
    episode: Episode,
    episode_id: EpisodeId,
    episode_index: u64,
    /// Stream frame at which the current episode started.
    episode_start: u64,
    /// Stream frames produced.
    frame: u64,
    fault_frame: Option<u64>,
    scratch: Vec<u8>,
}

impl SimSource {
    /// A simulator stream for `robot`; `fps` is the stream's rate (for the fault's time).
    pub fn new(robot: &RobotId, cfg: SimSourceConfig, stream_fps: f64) -> Result<Self, BoxError> {
        let fault_frame = cfg.fault.as_ref().map(|f| (f.at_seconds.max(0.0) * stream_fps).round() as u64);
        let mut me = Self {
            episode: Episode::new(SimConfig {
                seed: cfg.seed,
                image_size: cfg.image_size,
                fps: cfg.fps,
                steps: cfg.steps,
                ..SimConfig::default()
            })?,
            episode_id: episode_id(robot, cfg.seed, 0),
            cfg,
            robot: robot.clone(),
            episode_index: 0,
            episode_start: 0,
            frame: 0,
            fault_frame,
            scratch: Vec::new(),
        };
        me.start_episode(0)?;
        Ok(me)
    }

    fn start_episode(&mut self, index: u64) -> Result<(), BoxError> {
        let seed = self.cfg.seed + index;
        let start = self.frame;
        let end = start + u64::from(self.cfg.steps);
        let fault = match (&self.cfg.fault, self.fault_frame) {
            (Some(f), Some(at)) if at < end && (at >= start || f.persist) => {
                let onset = at.saturating_sub(start) as u32;
                let spec = FaultSpec::new(f.mode, onset);
                Some(match f.strength {
                    Some(s) => spec.with_strength(s),
                    None => spec,
                })
            }
            _ => None,
        };
        if let Some(f) = &fault {
            tracing::info!(robot = %self.robot, episode = index, mode = %f.mode, onset_step = f.onset_step, "fault scheduled in this episode");
        }
        let cfg = self.cfg.timing.apply(SimConfig {
            seed,
            image_size: self.cfg.image_size,
            fps: self.cfg.fps,
            steps: self.cfg.steps,
            fault,
            ..SimConfig::default()
        });
        self.episode = Episode::new(cfg)?;
        self.episode_id = episode_id(&self.robot, self.cfg.seed, index);
        self.episode_index = index;
        self.episode_start = start;
        self.scratch = vec![0; self.episode.frame_len()];
        Ok(())
    }
}

fn episode_id(robot: &RobotId, seed: u64, index: u64) -> EpisodeId {
    let mut s = format!("{robot}-s{seed}-e{index:05}");
    s.truncate(wmwatch_proto::ids::MAX_ID_LEN);
    EpisodeId::new(s).expect("valid characters")
}

impl FrameSource for SimSource {
    fn shape(&self) -> FrameShape {
        self.cfg.shape()
    }

    fn native_fps(&self) -> f64 {
        self.cfg.fps
    }

    fn fill(&mut self, out: &mut FrameWriter<'_>) -> Result<Option<FrameMeta>, SourceError> {
        if self.episode.is_done() {
            let next = self.episode_index + 1;
            self.start_episode(next).map_err(|source| SourceError::Fatal { source })?;
        }
        let step = u64::from(self.episode.steps_taken());
        let state = self.episode.state();
        // The observation before the step goes out; the step then advances the world.
        self.episode.render_into(zeroed(out.view_mut(0)));
        let record = self.episode.step(&mut self.scratch);
        out.write_vectors(&state, &record.action);
        self.frame += 1;
        Ok(Some(FrameMeta { episode: self.episode_id.clone(), step, capture_time_ns: wmwatch_runtime::unix_time_ns() }))
    }
}
