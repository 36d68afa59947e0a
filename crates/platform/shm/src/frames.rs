//! The zero-copy frame path: the [`Frames`] channel of [`crate`].
//!
//! One iceoryx2 service per fleet (`wmwatch/<fleet>/frames`) carries every robot's frames: a
//! [`FrameHeader`] user header plus a `[u8]` payload laid out as in [`wmwatch_proto::shm`].
//! Each robot stream has its own publisher whose slots are exactly one frame long; the source
//! writes pixels straight into the loaned slot ([`FramePublisher::publish_with`]) and
//! subscribers read them in place ([`FrameSubscriber`]).

use wmwatch_proto::shm::{CheckedFrame, FrameError, FrameHeader, FrameShape, FrameView, FrameWriter, ShmId};
use wmwatch_proto::{EpisodeId, FleetId, RobotId};

pub use crate::{PublishError, Received, ShmConfig, ShmError, StreamCounts, SubscriberMetrics, fill_uninit, node};
use crate::{ShmChannel, ShmPublisher, ShmSubscriber};

/// Multi-view camera frames.
#[derive(Debug, Clone, Copy)]
pub struct Frames;

impl ShmChannel for Frames {
    type Header = FrameHeader;
    type Elem = u8;
    type Error = FrameError;
    const LEAF: &'static str = "frames";

    type Checked = CheckedFrame;

    fn check(header: &FrameHeader, payload: &[u8]) -> Result<CheckedFrame, FrameError> {
        FrameView::parse(header, payload).map(|v| v.checked())
    }

    fn reason(error: &FrameError) -> &'static str {
        error.reason()
    }

    fn robot(header: &FrameHeader) -> ShmId {
        header.robot
    }

    fn sequence(header: &FrameHeader) -> u64 {
        header.sequence
    }
}

/// Receives every robot's frames from the fleet's frame service.
pub type FrameSubscriber = ShmSubscriber<Frames>;

impl Received<Frames> {
    /// The view of the frame, in place, as checked on receive (not checked again).
    pub fn view(&self) -> FrameView<'_> {
        FrameView::from_checked(self.header(), self.payload(), self.checked)
    }
}

impl ShmConfig {
    /// Shared memory one frame publisher of `shape` reserves, in bytes.
    pub fn publisher_segment_bytes(&self, shape: &FrameShape) -> u64 {
        self.segment_bytes(shape.payload_len())
    }
}

/// What a source reports about the frame it just wrote.
#[derive(Debug, Clone)]
pub struct FrameMeta {
    /// Episode the frame belongs to.
    pub episode: EpisodeId,
    /// Step within the episode.
    pub step: u64,
    /// Capture time, ns since the Unix epoch.
    pub capture_time_ns: u64,
}

/// A frame that went out.
#[derive(Debug, Clone, Copy)]
pub struct SentFrame {
    /// Its sequence number.
    pub sequence: u64,
    /// Payload bytes.
    pub bytes: usize,
    /// Subscribers it was delivered to.
    pub subscribers: usize,
    /// Address of the payload in this process's mapping of the shared segment.
    pub payload_addr: usize,
}

/// Publishes one robot's frames into the fleet's frame service.
#[derive(Debug)]
pub struct FramePublisher {
    inner: ShmPublisher<Frames>,
    robot: RobotId,
    robot_shm: ShmId,
    shape: FrameShape,
    next_sequence: u64,
}

impl FramePublisher {
    /// Opens (or creates) the fleet's frame service and a publisher for `robot`'s stream,
    /// with slots of exactly `shape.payload_len()` bytes.
    pub fn create(fleet: &FleetId, robot: &RobotId, shape: FrameShape, cfg: &ShmConfig) -> Result<Self, ShmError> {
        let inner = ShmPublisher::create(fleet, &format!("wmwatch-pub-{robot}"), shape.payload_len(), cfg)?;
        Ok(Self { inner, robot: robot.clone(), robot_shm: ShmId::new(robot.as_str()), shape, next_sequence: 0 })
    }

    /// The stream's shape.
    pub fn shape(&self) -> FrameShape {
        self.shape
    }

    /// The robot.
    pub fn robot(&self) -> &RobotId {
        &self.robot
    }

    /// Loans a slot, lets `fill` write the frame into it in place, and sends it.
    /// `fill` returns `Ok(None)` when the source has no more frames (nothing is sent).
    ///
    /// `fill` must write every byte of every view through [`FrameWriter::view_mut`] and call
    /// [`FrameWriter::write_vectors`].
    pub fn publish_with<E>(
        &mut self,
        fill: impl FnOnce(&mut FrameWriter<'_>) -> Result<Option<FrameMeta>, E>,
    ) -> Result<Option<SentFrame>, PublishError<E>> {
        let (shape, sequence) = (self.shape, self.next_sequence);
        let (robot, robot_shm) = (&self.robot, self.robot_shm);
        let sent = self.inner.publish_with(shape.payload_len(), |payload, h| {
            let Some(meta) = fill(&mut FrameWriter::new(shape, payload))? else { return Ok(false) };
            *h = FrameHeader::new(robot, &meta.episode, sequence, meta.step, shape);
            h.robot = robot_shm;
            h.capture_time_ns = meta.capture_time_ns;
            h.publish_mono_ns = wmwatch_runtime::monotonic_ns();
            Ok(true)
        })?;
        Ok(sent.map(|s| {
            self.next_sequence += 1;
            SentFrame { sequence, bytes: s.len, subscribers: s.subscribers, payload_addr: s.payload_addr }
        }))
    }

    /// Sends a raw header and payload, bypassing all checks: only for tests of how
    /// subscribers treat malformed frames. `payload.len()` must not exceed the slot.
    #[cfg(feature = "test-support")]
    pub fn publish_raw_for_tests(
        &mut self,
        header: FrameHeader,
        payload: &[u8],
    ) -> Result<(), iceoryx2::port::LoanError> {
        self.inner.publish_raw_for_tests(header, payload)
    }
}
