//! Per-robot state: a robot's streaming states (the world model's and each baseline's), the
//! latent samples waiting for their batch, the frames kept for the baselines in pixel space.

use std::time::Instant;

use wmwatch_baselines::{Baseline, BaselineState, NonConformity};
use wmwatch_model::ScoreState;
use wmwatch_proto::messages::Score;
use wmwatch_proto::shm::ShmId;
use wmwatch_proto::{RobotId, RobotKey};
use wmwatch_runtime::log_limit::LogLimit;
use wmwatch_shm::RobotMetricLabels;

use crate::metrics::{DROP_REASONS, ScorerMetrics};

/// A robot the scorer has seen: its streaming states (the world model's and each baseline's),
/// and what its messages and metrics carry, built once.
#[derive(Debug)]
pub(crate) struct Robot {
    pub(crate) id: RobotId,
    pub(crate) labels: RobotMetricLabels,
    pub(crate) state: ScoreState,
    /// Each baseline's stream, in the order of the scorer's baselines; empty until the first step.
    baselines: Vec<BaselineState>,
    /// The episode and step the baseline streams last took: another episode, or a step that
    /// does not follow, starts them afresh (as the world model's window).
    last: Option<(ShmId, u64)>,
}

impl Robot {
    /// A robot first seen; its drop counters start at zero, so that the first drop shows in a
    /// `rate()`.
    pub(crate) fn new(key: RobotKey, metrics: &ScorerMetrics) -> Self {
        let mut labels = RobotMetricLabels::new(key);
        labels.zero_reasons(&metrics.latents_dropped, &DROP_REASONS);
        Self { id: key.to_robot_id(), labels, state: ScoreState::default(), baselines: Vec::new(), last: None }
    }

    /// Scores one step with every baseline, through this robot's streams; a failed method is
    /// counted and logged, and its score left out of this step's sample.
    pub(crate) fn score_baselines(
        &mut self,
        baselines: &[Baseline],
        p: &Pending,
        images: Option<&[Vec<u8>]>,
        metrics: &ScorerMetrics,
        log: &Logs,
    ) -> Vec<Score> {
        let fresh = !matches!(self.last, Some((e, s)) if e == p.episode_id && s + 1 == p.step);
        if fresh || self.baselines.len() != baselines.len() {
            self.baselines = baselines.iter().map(NonConformity::new_state).collect();
        }
        self.last = Some((p.episode_id, p.step));
        let input =
            wmwatch_baselines::StepInput { latents: &p.latents, state: &p.state, images: images.unwrap_or_default() };
        let mut out = Vec::new();
        for (b, state) in baselines.iter().zip(&mut self.baselines) {
            let name = b.method().score_name();
            let t = Instant::now();
            match b.step(state, &input) {
                Ok(Some(value)) => out.push(Score { name: name.to_string(), value }),
                Ok(None) => {}
                Err(e) => {
                    metrics.baseline_errors.get_or_create(self.labels.reason(name)).inc();
                    if let Some(suppressed) = log.per_robot.allow((p.robot, name)) {
                        tracing::warn!(robot = self.labels.name(), method = name, error = %e, suppressed, "baseline score failed; left out of this step");
                    }
                }
            }
            metrics.baseline_seconds.observe(t.elapsed().as_secs_f64());
        }
        out
    }
}

/// Frames kept per robot for the baselines in pixel space until their latents arrive.
pub(crate) const RECENT_FRAMES: usize = 64;

/// A robot's frame, kept until the latents of its step arrive.
#[derive(Debug)]
pub(crate) struct RecentFrame {
    pub(crate) episode: ShmId,
    pub(crate) step: u64,
    pub(crate) images: Vec<Vec<u8>>,
}

/// Per-sample warnings, each once per interval with the count held back.
#[derive(Debug)]
pub(crate) struct Logs {
    /// Per robot and reason.
    pub(crate) per_robot: LogLimit<(RobotKey, &'static str)>,
    /// Per failed batch.
    pub(crate) batch: LogLimit<()>,
}

/// One latent sample copied out of shared memory, waiting for its batch.
#[derive(Debug, Clone)]
pub(crate) struct Pending {
    pub(crate) robot: RobotKey,
    pub(crate) robot_id: ShmId,
    pub(crate) episode_id: ShmId,
    pub(crate) sequence: u64,
    pub(crate) step: u64,
    pub(crate) capture_time_ns: u64,
    pub(crate) latents: Vec<f32>,
    pub(crate) state: Vec<f32>,
    pub(crate) action: Vec<f32>,
}
