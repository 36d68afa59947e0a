//! A deterministic Push-T simulator with a scripted expert and injectable faults.
//!
//! Push-T is the paper's manipulation benchmark: a round agent pushes a T-shaped block into a
//! T-shaped goal on a table, seen from above by one camera. This crate makes such episodes
//! offline, for training the world model on nominal runs and for testing failure detection on
//! faulty ones: each [`Episode::step`] lets the [`Expert`] (the nominal policy) act, advances a
//! rapier2d physics world by one frame period, and renders the camera frame. [`FaultSpec`]
//! injects the paper's faults (block recoloured, table friction halved or removed) and others on
//! the camera, the actuator and the proprioceptive state, from a chosen step.
//!
//! The simulator is pure: no files, sockets or threads, and no clock or hash-map order anywhere,
//! so one [`SimConfig`] always gives byte-identical frames and identical numbers. Only
//! [`record`] writes: it records episodes into a data set (`wmwatch sim record`).
//!
//! ```
//! use wmwatch_sim::{Episode, FaultMode, FaultSpec, SimConfig};
//!
//! let cfg = SimConfig { seed: 7, fault: Some(FaultSpec::new(FaultMode::FrictionZero, 100)), ..SimConfig::default() };
//! let mut episode = Episode::new(cfg).unwrap();
//! let mut frame = vec![0u8; episode.frame_len()];
//! let record = episode.step(&mut frame);
//! assert_eq!(record.step, 0);
//! assert!(!record.fault_active);
//! ```

mod effects;
mod episode;
mod evidence;
mod expert;
mod fault;
mod geometry;
mod plan;
pub mod record;
mod render;
mod rng;
mod world;

pub use effects::{
    FaultEffect, SUCCESS_COVERAGE, all_faults, effects_table, fault_effects, fault_effects_parallel, first_success,
    post_contact_travel, run_episode,
};
pub use episode::{Episode, MAX_PACE, MIN_PACE, Shown, SimConfig, SimConfigError, StepRecord, TimeVariation};
pub use evidence::{EVIDENCE_PIXELS, Twin, first_evidence};
pub use expert::{Expert, Observation};
pub use fault::{FaultMode, FaultSpec, FaultSpecError, ParseFaultModeError, ParseFaultSpecError};
pub use geometry::{AGENT_RADIUS, GOAL_POSE, T_AREA, WORKSPACE_SIZE, coverage, t_corners, wrap_angle};
pub use render::{
    AGENT_BLUE, BACKGROUND, BLOCK_BLUE, FAULT_GREEN, FAULT_ORANGE, GOAL_GREEN, ImageSizeError, MAX_IMAGE_SIZE,
    MIN_IMAGE_SIZE, Renderer, Rgb, Scene, frame_len,
};
pub use world::{NOMINAL_ANGULAR_DAMPING, NOMINAL_LINEAR_DAMPING, PHYSICS_HZ};
