//! The first evidence of a fault: the first step at which what a monitor receives (the camera
//! frame and the reported state) departs from what the same episode would have given without the
//! fault.
//!
//! A fault's onset is when it starts acting, not when it can be seen: a recoloured block shows in
//! the first faulty frame, but halved friction shows only once the agent has pushed the block
//! and it slides further than it would have, and a frozen camera only once something in front of
//! it moves. Detection delays that count from the onset blame a monitor for time in which there
//! was nothing to see. [`Twin`] runs the fault-free twin of an episode (same seed, start, pace
//! and idle start; the fault removed) in lockstep and compares, every step from the onset:
//!
//! - the frames' content: a different block colour or a black frame against a drawn one is
//!   evidence at once; otherwise the largest displacement between the two drawn scenes of the
//!   agent's centre or any corner of the T's outline, in pixels of the frame;
//! - the reported states' distance, in the same pixels (workspace units times the frame's scale).
//!
//! The first step at which either reaches [`EVIDENCE_PIXELS`] is the first evidence. A frozen
//! camera's frame is compared as the scene it froze on, so its evidence comes when the twin's
//! scene has moved a pixel away from it; a fault that never shows (friction changed after the
//! block came to rest and was never pushed again) has none.

use crate::episode::{Episode, Shown, SimConfig, SimConfigError, StepRecord};
use crate::geometry::{Placement, T_OUTLINE, WORKSPACE_SIZE};

/// How far (in pixels of the frame) the faulty episode's frame content or reported state must be
/// from the fault-free twin's to count as evidence: one pixel, the least a camera can show.
pub const EVIDENCE_PIXELS: f32 = 1.0;

/// An episode's fault-free twin, stepped beside it to find the first evidence of its fault.
#[derive(Debug)]
pub struct Twin {
    twin: Episode,
    scratch: Vec<u8>,
    onset: Option<u32>,
    pixels_per_unit: f32,
    first: Option<u32>,
}

impl Twin {
    /// The twin of an episode run with `cfg` (the same configuration without its fault).
    pub fn new(cfg: &SimConfig) -> Result<Self, SimConfigError> {
        let twin = Episode::new(SimConfig { fault: None, ..cfg.clone() })?;
        let scratch = vec![0; twin.frame_len()];
        Ok(Self {
            twin,
            scratch,
            onset: cfg.fault.map(|f| f.onset_step),
            pixels_per_unit: cfg.image_size as f32 / WORKSPACE_SIZE,
            first: None,
        })
    }

    /// Steps the twin once, after `faulty` took the step of `record`, and compares the two.
    /// Returns the first evidence found so far.
    pub fn observe(&mut self, faulty: &Episode, record: &StepRecord) -> Option<u32> {
        let twin = self.twin.step(&mut self.scratch);
        debug_assert_eq!(twin.step, record.step, "the twin must be stepped with its episode");
        let onset = self.onset?;
        if self.first.is_none() && record.step >= onset {
            // Units to pixels; a content change (infinite departure) stays infinite.
            let frame = shown_departure(faulty.shown(), self.twin.shown()) * self.pixels_per_unit;
            let state = distance(record.state, twin.state) * self.pixels_per_unit;
            if frame.max(state) >= EVIDENCE_PIXELS {
                self.first = Some(record.step);
            }
        }
        self.first
    }

    /// The first evidence found so far (`None` before it, and for an episode without a fault).
    pub fn first_evidence(&self) -> Option<u32> {
        self.first
    }
}

/// The first evidence of `cfg`'s fault over the whole episode (`None` if it never shows or
/// there is no fault): the episode and its twin run to the end.
pub fn first_evidence(cfg: &SimConfig) -> Result<Option<u32>, SimConfigError> {
    let mut ep = Episode::new(cfg.clone())?;
    let mut twin = Twin::new(cfg)?;
    let mut frame = vec![0; ep.frame_len()];
    while !ep.is_done() {
        let r = ep.step(&mut frame);
        if twin.observe(&ep, &r).is_some() {
            break;
        }
    }
    Ok(twin.first_evidence())
}

/// The departure between two frames' contents, in workspace units (infinite where the colour or
/// the blackness differs).
fn shown_departure(a: Shown, b: Shown) -> f32 {
    match (a, b) {
        (Shown::Black, Shown::Black) => 0.0,
        (Shown::Scene(a), Shown::Scene(b)) if a.block_color == b.block_color => {
            let (pa, pb) = (Placement::new(a.t_pose), Placement::new(b.t_pose));
            T_OUTLINE.iter().map(|&c| (pa.point(c) - pb.point(c)).length()).fold(distance(a.agent, b.agent), f32::max)
        }
        _ => f32::INFINITY,
    }
}

fn distance(a: [f32; 2], b: [f32; 2]) -> f32 {
    ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2)).sqrt()
}
