//! The score path: the [`Scores`] channel of [`crate`], scorer to a co-located alerter.

use wmwatch_proto::latent::{LatentError, ScoreHeader, check_scores};
use wmwatch_proto::shm::ShmId;

use crate::{ShmChannel, ShmPublisher, ShmSubscriber};

/// Per-step non-conformity scores.
#[derive(Debug, Clone, Copy)]
pub struct Scores;

impl ShmChannel for Scores {
    type Header = ScoreHeader;
    type Elem = f64;
    type Error = LatentError;
    const LEAF: &'static str = "scores";
    const FAN_IN: bool = true;

    type Checked = ();

    fn check(header: &ScoreHeader, payload: &[f64]) -> Result<(), LatentError> {
        check_scores(header, payload)
    }

    fn reason(error: &LatentError) -> &'static str {
        error.reason()
    }

    fn robot(header: &ScoreHeader) -> ShmId {
        header.robot
    }

    fn sequence(header: &ScoreHeader) -> u64 {
        header.sequence
    }
}

/// Publishes scores.
pub type ScorePublisher = ShmPublisher<Scores>;
/// Receives scores.
pub type ScoreSubscriber = ShmSubscriber<Scores>;
