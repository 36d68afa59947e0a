//! The latent path: the [`Latents`] channel of [`crate`], tokenizer to scorer.

use wmwatch_proto::latent::{LatentError, LatentHeader, LatentView};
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

    fn check(header: &LatentHeader, payload: &[f32]) -> Result<(), LatentError> {
        LatentView::parse(header, payload).map(|_| ())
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
    /// The validated view of the latents, in place.
    pub fn view(&self) -> LatentView<'_> {
        LatentView::parse(self.header(), self.payload()).expect("validated on receive")
    }
}
