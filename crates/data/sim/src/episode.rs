//! One Push-T episode: the seeded start, the expert in the loop, the fault, and one recorded
//! frame per step.
//!
//! Step `k` (0-based) goes: the expert sees the observation after step `k - 1` (the reset
//! observation for `k = 0`) and commands a target; an action fault may change what the actuator
//! executes; physics advances `1 / fps` seconds; the resulting observation is reported (with any
//! proprioceptive drift) and its frame rendered (with any camera or colour fault). A fault acts
//! on every step `k >= onset_step`. The record keeps the commanded action, the policy's output,
//! not what a faulty actuator did with it.
//!
//! Everything random comes from the seed through fixed PRNG streams, one for the start and one
//! for the fault, so a configuration replays byte for byte and adding a fault does not move the
//! start.

use std::collections::VecDeque;

use serde::{Deserialize, Serialize};

use crate::expert::{Expert, Observation};
use crate::fault::{FaultMode, FaultSpec, FaultSpecError};
use crate::geometry::{AGENT_RADIUS, GOAL_POSE, Placement, WORKSPACE_SIZE, coverage, signed_distance_to_t};
use crate::render::{BLOCK_BLUE, FAULT_GREEN, FAULT_ORANGE, ImageSizeError, Renderer, Rgb, Scene};
use crate::rng::{self, SplitMix64};
use crate::world::World;

/// PRNG stream of the start pose.
const START_STREAM: u64 = 1;
/// PRNG stream of the fault (action noise, drift direction).
const FAULT_STREAM: u64 = 2;
/// PRNG stream of the nominal variation in time ([`TimeVariation`]).
const TIMING_STREAM: u64 = 3;

/// How to run one episode. `#[serde(default)]`: any field may be left out.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct SimConfig {
    /// Seeds the T's start pose, the agent's start and the fault's randomness.
    pub seed: u64,
    /// Side of the square camera frame in pixels (16..=512; Push-T uses 96).
    pub image_size: u32,
    /// Control and frame rate in Hz (the paper's Push-T data: 10; its world model: 25).
    pub fps: f64,
    /// Steps in an episode. Episodes do not stop at success; [`Episode::is_done`] reads this.
    pub steps: u32,
    /// The fault to inject, if any.
    pub fault: Option<FaultSpec>,
    /// Steps the robot stays idle at its start before the expert begins (nominal variation in
    /// time: a task that does not start at once). During them the agent holds its start.
    pub start_delay_steps: u32,
    /// The expert's speed relative to nominal (travel and push speeds scaled by it): nominal
    /// variation in pace. In `[MIN_PACE, MAX_PACE]`.
    pub pace: f32,
}

/// The slowest pace an episode may run at.
pub const MIN_PACE: f32 = 0.25;
/// The fastest pace an episode may run at.
pub const MAX_PACE: f32 = 4.0;

impl Default for SimConfig {
    fn default() -> Self {
        Self { seed: 0, image_size: 96, fps: 10.0, steps: 300, fault: None, start_delay_steps: 0, pace: 1.0 }
    }
}

/// Nominal variation in time, drawn per episode from its seed (a PRNG stream of its own, so it
/// moves neither the start nor the fault): an idle start of 0 to `max_start_delay_s` seconds
/// and a pace uniform in `pace`. Tasks in a fleet do not start alike or run at one pace; a
/// detector whose nominal data never shows that mistakes it for a fault.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TimeVariation {
    /// The longest idle start, in seconds (uniform in whole steps from 0).
    pub max_start_delay_s: f64,
    /// The range of the expert's pace, `[slowest, fastest]` (uniform).
    pub pace: [f32; 2],
}

impl Default for TimeVariation {
    /// [`TimeVariation::NONE`].
    fn default() -> Self {
        Self::NONE
    }
}

impl TimeVariation {
    /// No variation: every episode starts at once at the nominal pace.
    pub const NONE: Self = Self { max_start_delay_s: 0.0, pace: [1.0, 1.0] };

    /// `cfg` with its idle start and pace drawn from its seed. With [`TimeVariation::NONE`],
    /// `cfg` unchanged.
    pub fn apply(&self, cfg: SimConfig) -> SimConfig {
        if *self == Self::NONE {
            return cfg;
        }
        let mut rng = rng::stream(cfg.seed, TIMING_STREAM);
        let max_steps = (self.max_start_delay_s.max(0.0) * cfg.fps).round() as u64;
        let start_delay_steps = (rng.next_u64() % (max_steps + 1)) as u32;
        let [lo, hi] = self.pace;
        let pace = rng.range(f64::from(lo), f64::from(hi)) as f32;
        SimConfig { start_delay_steps, pace, ..cfg }
    }
}

/// A [`SimConfig`] that cannot be run.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[non_exhaustive]
pub enum SimConfigError {
    /// The frame size is out of range.
    #[error(transparent)]
    ImageSize(#[from] ImageSizeError),
    /// The frame rate is not a positive number up to 1000 Hz.
    #[error("fps {fps} must be in (0, 1000]")]
    Fps {
        /// The rate given.
        fps: f64,
    },
    /// The fault's strength is unusable.
    #[error(transparent)]
    Fault(#[from] FaultSpecError),
    /// The pace is outside `[MIN_PACE, MAX_PACE]`.
    #[error("pace {pace} must be in [{MIN_PACE}, {MAX_PACE}]")]
    Pace {
        /// The pace given.
        pace: f32,
    },
}

/// What one step recorded. Angles are radians in `(-pi, pi]`; positions are workspace units.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct StepRecord {
    /// 0-based step index.
    pub step: u32,
    /// The reported proprioceptive state after the step: the agent's `(x, y)` (with drift under
    /// `proprio-drift`).
    pub state: [f32; 2],
    /// The commanded action this step: the agent's next target `(x, y)`.
    pub action: [f32; 2],
    /// The T's true pose `(x, y, angle)` after the step.
    pub t_pose: [f32; 3],
    /// Fraction of the goal covered by the T after the step; success is `> 0.95`.
    pub coverage: f32,
    /// Whether the agent touched the T during the step.
    pub contact: bool,
    /// Whether the episode's fault acted on this step (ground truth for detection).
    pub fault_active: bool,
}

/// A running episode. Build with [`Episode::new`], then call [`Episode::step`] once per frame.
pub struct Episode {
    cfg: SimConfig,
    world: World,
    expert: Expert,
    renderer: Renderer,
    step: u32,
    start_agent: [f32; 2],
    reported: [f32; 2],
    fault_rng: SplitMix64,
    drift_dir: [f32; 2],
    /// Recent commanded actions, newest last (kept only under `actuator-lag`).
    history: VecDeque<[f32; 2]>,
    /// The frame the camera delivered last (the reset frame before any step); under an active
    /// `camera-freeze` it stays the last frame before onset.
    frame: Vec<u8>,
    /// What that frame shows.
    shown: Shown,
}

/// What a delivered frame shows: a rendered scene, or nothing (a black frame).
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Shown {
    /// The scene drawn in the frame (for a frozen camera, the scene it froze on).
    Scene(Scene),
    /// A black frame.
    Black,
}

impl std::fmt::Debug for Episode {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Episode")
            .field("cfg", &self.cfg)
            .field("step", &self.step)
            .field("reported", &self.reported)
            .field("world", &self.world)
            .finish_non_exhaustive()
    }
}

impl Episode {
    /// A fresh episode at the seed's start, at rest.
    pub fn new(cfg: SimConfig) -> Result<Self, SimConfigError> {
        if !(cfg.fps > 0.0 && cfg.fps <= 1000.0) {
            return Err(SimConfigError::Fps { fps: cfg.fps });
        }
        if let Some(f) = &cfg.fault {
            f.validate()?;
        }
        if !(MIN_PACE..=MAX_PACE).contains(&cfg.pace) {
            return Err(SimConfigError::Pace { pace: cfg.pace });
        }
        let renderer = Renderer::new(cfg.image_size)?;
        let (t_pose, agent) = start_state(cfg.seed);
        let mut fault_rng = rng::stream(cfg.seed, FAULT_STREAM);
        let angle = fault_rng.range(-std::f64::consts::PI, std::f64::consts::PI);
        let drift_dir = [angle.cos() as f32, angle.sin() as f32];
        let world = World::new(t_pose, agent, 1.0 / cfg.fps);
        let start_agent = world.agent();
        let mut ep = Self {
            expert: Expert::with_pace(cfg.fps, cfg.pace),
            world,
            renderer,
            step: 0,
            start_agent,
            reported: start_agent,
            fault_rng,
            drift_dir,
            history: VecDeque::new(),
            frame: Vec::new(),
            shown: Shown::Black,
            cfg,
        };
        ep.frame = vec![0; ep.frame_len()];
        let scene = ep.scene(BLOCK_BLUE);
        ep.renderer.render(&scene, &mut ep.frame);
        ep.shown = Shown::Scene(scene);
        Ok(ep)
    }

    /// The configuration this episode runs.
    pub fn config(&self) -> &SimConfig {
        &self.cfg
    }

    /// Steps taken so far.
    pub fn steps_taken(&self) -> u32 {
        self.step
    }

    /// Whether [`SimConfig::steps`] steps have been taken. Stepping further still works.
    pub fn is_done(&self) -> bool {
        self.step >= self.cfg.steps
    }

    /// Bytes in one frame: `image_size * image_size * 3`.
    pub fn frame_len(&self) -> usize {
        self.renderer.frame_len()
    }

    /// What the policy sees now: the reported agent state and the T's pose.
    pub fn observation(&self) -> Observation {
        Observation { agent: self.reported, t_pose: self.world.t_pose() }
    }

    /// The reported proprioceptive state `(x, y)` (drifted under `proprio-drift`).
    pub fn state(&self) -> [f32; 2] {
        self.reported
    }

    /// The agent's true position, whatever is reported.
    pub fn true_agent(&self) -> [f32; 2] {
        self.world.agent()
    }

    /// The T's pose `(x, y, angle)`.
    pub fn t_pose(&self) -> [f32; 3] {
        self.world.t_pose()
    }

    /// Fraction of the goal T's area the block covers now.
    pub fn coverage(&self) -> f32 {
        coverage(self.world.t_pose(), GOAL_POSE)
    }

    /// What the last delivered frame shows (the reset frame's scene before any step).
    pub fn shown(&self) -> Shown {
        self.shown
    }

    /// Write the current observation's frame, as the camera delivered it, into `out` (RGB HWC,
    /// every byte written): the frame of the last step, faults included, or the reset frame
    /// before any step. A copy, not a second rendering.
    ///
    /// # Panics
    /// If `out.len()` is not [`Episode::frame_len`].
    pub fn render_into(&self, out: &mut [u8]) {
        assert_eq!(out.len(), self.frame_len(), "frame buffer must be image_size^2 * 3 bytes");
        out.copy_from_slice(&self.frame);
    }

    /// Take one step: the expert acts, physics advances `1 / fps` s, and the resulting frame is
    /// rendered into `image_out` (RGB HWC, every byte written).
    ///
    /// # Panics
    /// If `image_out.len()` is not [`Episode::frame_len`].
    pub fn step(&mut self, image_out: &mut [u8]) -> StepRecord {
        assert_eq!(image_out.len(), self.frame_len(), "frame buffer must be image_size^2 * 3 bytes");
        let k = self.step;
        let active = self.active(k);
        let mode = self.fault_mode();

        // An idle start holds the agent where it is; the expert starts after it, fresh.
        let action =
            if k < self.cfg.start_delay_steps { self.start_agent } else { self.expert.act(&self.observation()) };
        let executed = self.execute(action, k, active);
        self.world.set_damping_scale(match self.cfg.fault {
            Some(f) if active => f.damping_scale(),
            _ => 1.0,
        });
        let contact = self.world.step(executed);

        let agent = self.world.agent();
        self.reported = match self.cfg.fault {
            Some(f) if active && f.mode == FaultMode::ProprioDrift => {
                let d = f.strength * (k - f.onset_step + 1) as f32;
                [agent[0] + d * self.drift_dir[0], agent[1] + d * self.drift_dir[1]]
            }
            _ => agent,
        };

        match mode {
            // The camera keeps delivering the last frame it had.
            Some(FaultMode::CameraFreeze) if active => image_out.copy_from_slice(&self.frame),
            Some(FaultMode::CameraBlackout) if active => {
                image_out.fill(0);
                self.frame.fill(0);
                self.shown = Shown::Black;
            }
            _ => {
                let scene = self.scene(self.block_colour(k));
                self.renderer.render(&scene, image_out);
                self.frame.copy_from_slice(image_out);
                self.shown = Shown::Scene(scene);
            }
        }
        self.step += 1;
        let t_pose = self.world.t_pose();
        StepRecord {
            step: k,
            state: self.reported,
            action,
            t_pose,
            coverage: coverage(t_pose, GOAL_POSE),
            contact,
            fault_active: active,
        }
    }

    fn fault_mode(&self) -> Option<FaultMode> {
        self.cfg.fault.map(|f| f.mode)
    }

    fn active(&self, k: u32) -> bool {
        self.cfg.fault.is_some_and(|f| f.is_active(k))
    }

    /// What the actuator executes for the commanded `action` at step `k`.
    fn execute(&mut self, action: [f32; 2], k: u32, active: bool) -> [f32; 2] {
        let Some(f) = self.cfg.fault else { return action };
        match f.mode {
            FaultMode::ActionNoise if active => {
                let (nx, ny) = (self.fault_rng.normal() as f32, self.fault_rng.normal() as f32);
                [action[0] + f.strength * nx, action[1] + f.strength * ny]
            }
            FaultMode::ActuatorLag => {
                let lag = f.strength.round() as usize;
                self.history.push_back(action);
                while self.history.len() > lag + 1 {
                    self.history.pop_front();
                }
                if !active {
                    action
                } else if (k as usize) < lag {
                    self.start_agent
                } else {
                    self.history[self.history.len() - 1 - lag]
                }
            }
            _ => action,
        }
    }

    /// The block's colour on step `k`.
    fn block_colour(&self, k: u32) -> Rgb {
        match self.cfg.fault {
            Some(f) if f.is_active(k) => match f.mode {
                FaultMode::RecolorOrange => blend(BLOCK_BLUE, FAULT_ORANGE, f.strength),
                FaultMode::RecolorGreen => blend(BLOCK_BLUE, FAULT_GREEN, f.strength),
                _ => BLOCK_BLUE,
            },
            _ => BLOCK_BLUE,
        }
    }

    fn scene(&self, block_color: Rgb) -> Scene {
        Scene { agent: self.world.agent(), t_pose: self.world.t_pose(), block_color }
    }
}

/// `from` moved a fraction `t` (clamped to `[0, 1]`) of the way to `to`, per channel.
fn blend(from: Rgb, to: Rgb, t: f32) -> Rgb {
    let t = t.clamp(0.0, 1.0);
    std::array::from_fn(|i| (f32::from(from[i]) + (f32::from(to[i]) - f32::from(from[i])) * t).round() as u8)
}

/// The seed's start: the T somewhere on the table, whole and clear of the walls by more than a
/// disc, at least 100 units from the goal, at any angle; the agent somewhere clear of the T.
fn start_state(seed: u64) -> ([f32; 3], [f32; 2]) {
    let mut rng = rng::stream(seed, START_STREAM);
    let goal_com = Placement::new(GOAL_POSE).com();
    let margin = 2.0 * AGENT_RADIUS + 10.0;
    let t_pose = loop {
        let pose = [
            rng.range(80.0, 432.0) as f32,
            rng.range(80.0, 432.0) as f32,
            rng.range(-std::f64::consts::PI, std::f64::consts::PI) as f32,
        ];
        let pl = Placement::new(pose);
        let inside =
            pl.outline().iter().all(|p| p.min_element() >= margin && p.max_element() <= WORKSPACE_SIZE - margin);
        if inside && (pl.com() - goal_com).length() >= 100.0 {
            break pose;
        }
    };
    let outline = Placement::new(t_pose).outline();
    let agent = loop {
        let p = [rng.range(50.0, 462.0) as f32, rng.range(50.0, 462.0) as f32];
        if signed_distance_to_t(rapier2d::math::Vector::new(p[0], p[1]), &outline) >= AGENT_RADIUS + 20.0 {
            break p;
        }
    };
    (t_pose, agent)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn blend_goes_from_one_colour_to_the_other() {
        assert_eq!(blend([0, 100, 200], [200, 100, 0], 0.0), [0, 100, 200]);
        assert_eq!(blend([0, 100, 200], [200, 100, 0], 0.5), [100, 100, 100]);
        assert_eq!(blend([0, 100, 200], [200, 100, 0], 2.0), [200, 100, 0]);
    }

    #[test]
    fn starts_differ_by_seed_and_keep_away_from_the_goal() {
        let goal = Placement::new(GOAL_POSE).com();
        let mut seen = Vec::new();
        for seed in 0..50 {
            let (t, a) = start_state(seed);
            assert!((Placement::new(t).com() - goal).length() >= 100.0);
            assert!(coverage(t, GOAL_POSE) < 0.5);
            assert!(a.iter().all(|v| (50.0..462.0).contains(v)));
            assert!(!seen.contains(&t));
            seen.push(t);
        }
    }

    #[test]
    fn actuator_lag_executes_the_command_of_lag_steps_before() {
        let cfg = SimConfig {
            fault: Some(FaultSpec::new(FaultMode::ActuatorLag, 2).with_strength(3.0)),
            ..SimConfig::default()
        };
        let mut ep = Episode::new(cfg).unwrap();
        let start = ep.true_agent();
        let executed: Vec<[f32; 2]> = (0..7u32).map(|k| ep.execute([k as f32, 0.0], k, k >= 2)).collect();
        // Before onset the command goes through; from onset, the one 3 steps older (none yet: hold).
        assert_eq!(executed, vec![[0.0, 0.0], [1.0, 0.0], start, [0.0, 0.0], [1.0, 0.0], [2.0, 0.0], [3.0, 0.0]]);
    }

    #[test]
    fn action_noise_has_the_strength_as_its_spread() {
        let cfg = SimConfig {
            fault: Some(FaultSpec::new(FaultMode::ActionNoise, 0).with_strength(5.0)),
            ..SimConfig::default()
        };
        let mut ep = Episode::new(cfg).unwrap();
        let n = 4000;
        let var = (0..n).map(|k| ep.execute([100.0, 100.0], k, true)[0] - 100.0).map(|d| d * d).sum::<f32>() / n as f32;
        assert!((var.sqrt() - 5.0).abs() < 0.25, "{}", var.sqrt());
    }

    #[test]
    fn bad_configs_are_refused() {
        let bad_fps = SimConfig { fps: 0.0, ..SimConfig::default() };
        assert!(matches!(Episode::new(bad_fps), Err(SimConfigError::Fps { .. })));
        let bad_size = SimConfig { image_size: 4, ..SimConfig::default() };
        assert!(matches!(Episode::new(bad_size), Err(SimConfigError::ImageSize(_))));
        let bad_fault = SimConfig {
            fault: Some(FaultSpec::new(FaultMode::FrictionHalf, 0).with_strength(-1.0)),
            ..SimConfig::default()
        };
        assert!(matches!(Episode::new(bad_fault), Err(SimConfigError::Fault(_))));
    }
}
