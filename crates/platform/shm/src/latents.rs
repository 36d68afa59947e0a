//! The latent path: the [`Latents`] channel of [`crate`], tokenizer to scorer.

use wmwatch_proto::latent::{CheckedLatents, LatentError, LatentHeader, LatentView};
use wmwatch_proto::shm::ShmId;

use crate::{Received, ShmChannel, ShmPublisher, ShmSubscriber};

/// Per-frame latents with the state and action passed through.
#[derive(Debug, Clone, Copy)]
pub struct Latents;

impl ShmChannel for Latents {
    type Header = LatentHeader;
    type Elem = f32;
    type Error = LatentError;
    const LEAF: &'static str = "latents";
    const FAN_IN: bool = true;

    type Checked = CheckedLatents;

    fn check(header: &LatentHeader, payload: &[f32]) -> Result<CheckedLatents, LatentError> {
        LatentView::parse(header, payload).map(|v| v.checked())
    }

    fn reason(error: &LatentError) -> &'static str {
        error.reason()
    }

    fn robot(header: &LatentHeader) -> ShmId {
        header.robot
    }

    fn sequence(header: &LatentHeader) -> u64 {
        header.sequence
    }
}

/// Publishes latents.
pub type LatentPublisher = ShmPublisher<Latents>;
/// Receives latents.
pub type LatentSubscriber = ShmSubscriber<Latents>;

impl Received<Latents> {
    /// The view of the latents, in place, as checked on receive (not checked again).
    pub fn view(&self) -> LatentView<'_> {
        LatentView::from_checked(self.header(), self.payload(), self.checked)
    }
}
