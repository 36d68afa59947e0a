//! The zero-copy frame path over iceoryx2.
//!
//! One iceoryx2 publish-subscribe service per fleet ([`keys::shm_frames_service`]) carries
//! every robot's frames: a [`FrameHeader`] user header plus a `[u8]` payload laid out as in
//! [`wmwatch_proto::shm`]. Each robot stream has its own publisher whose slots are exactly one
//! frame long; the source writes pixels straight into the loaned slot
//! ([`FramePublisher::publish_with`]) and subscribers read them in place
//! ([`FrameSubscriber::receive`]). The service uses safe overflow: a subscriber that falls
//! behind loses its oldest frames, never blocks the robot; the loss shows up as a gap in the
//! robot's sequence numbers, which the subscriber counts and logs.
//!
//! iceoryx2 ports are not `Send`: create publishers and subscribers on the thread that uses them.

use std::collections::HashMap;
use std::mem::MaybeUninit;
use std::time::Duration;

use iceoryx2::node::NodeCreationFailure;
use iceoryx2::port::LoanError;
use iceoryx2::port::SendError;
use iceoryx2::port::publisher::{Publisher, PublisherCreateError};
use iceoryx2::port::subscriber::{Subscriber, SubscriberCreateError};
use iceoryx2::prelude::*;
use iceoryx2::sample::Sample;
use iceoryx2::service::builder::publish_subscribe::PublishSubscribeOpenOrCreateError;
use iceoryx2::service::port_factory::publish_subscribe::PortFactory;
use prometheus_client::encoding::EncodeLabelSet;
use prometheus_client::metrics::counter::Counter;
use prometheus_client::metrics::family::Family;
use prometheus_client::registry::Registry;
use serde::{Deserialize, Serialize};
use wmwatch_proto::keys;
use wmwatch_proto::shm::{FrameError, FrameHeader, FrameShape, FrameView, FrameWriter, ShmId};
use wmwatch_proto::{EpisodeId, FleetId, RobotId};

/// Shape of the fleet's frame service. Every process that opens it must ask for no more than
/// the process that created it did, so keep these equal across a host.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ShmConfig {
    /// Most robot streams (publishers) on the service.
    pub max_publishers: usize,
    /// Most subscribers (tokenizers, inspectors, benches).
    pub max_subscribers: usize,
    /// Frames a subscriber may queue before the oldest is overwritten.
    pub subscriber_buffer: usize,
    /// Frames a subscriber may hold at once.
    pub subscriber_max_borrowed: usize,
    /// Most iceoryx2 nodes (processes/threads) attached to the service.
    pub max_nodes: usize,
}

impl Default for ShmConfig {
    fn default() -> Self {
        Self { max_publishers: 32, max_subscribers: 4, subscriber_buffer: 4, subscriber_max_borrowed: 2, max_nodes: 64 }
    }
}

impl ShmConfig {
    /// Checks the counts are usable.
    pub fn validate(&self) -> anyhow::Result<()> {
        for (field, v, max) in [
            ("shm.max_publishers", self.max_publishers, 1024),
            ("shm.max_subscribers", self.max_subscribers, 64),
            ("shm.subscriber_buffer", self.subscriber_buffer, 1024),
            ("shm.subscriber_max_borrowed", self.subscriber_max_borrowed, 64),
            ("shm.max_nodes", self.max_nodes, 4096),
        ] {
            anyhow::ensure!((1..=max).contains(&v), "{field} = {v} is out of range 1..={max}");
        }
        Ok(())
    }

    /// Shared memory one publisher of `shape` reserves, in bytes (an upper bound: every slot a
    /// publisher may need when all subscribers hold their maximum).
    pub fn publisher_segment_bytes(&self, shape: &FrameShape) -> u64 {
        let slots = 2 + self.max_subscribers * (self.subscriber_buffer + self.subscriber_max_borrowed);
        slots as u64 * shape.payload_len() as u64
    }
}

/// Failures of the shared-memory frame path.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum ShmError {
    /// The iceoryx2 node could not be created.
    #[error("cannot create the iceoryx2 node: {source}")]
    Node {
        /// The cause.
        source: NodeCreationFailure,
    },
    /// The service name is not valid for iceoryx2.
    #[error("invalid iceoryx2 service name {name:?}")]
    ServiceName {
        /// The name.
        name: String,
    },
    /// The service could not be opened or created (e.g. created elsewhere with smaller limits).
    #[error("cannot open or create iceoryx2 service {service:?}: {source}")]
    OpenService {
        /// The service.
        service: String,
        /// The cause.
        source: PublishSubscribeOpenOrCreateError,
    },
    /// The publisher could not be created.
    #[error("cannot create a publisher on {service:?}: {source}")]
    CreatePublisher {
        /// The service.
        service: String,
        /// The cause.
        source: PublisherCreateError,
    },
    /// The subscriber could not be created.
    #[error("cannot create a subscriber on {service:?}: {source}")]
    CreateSubscriber {
        /// The service.
        service: String,
        /// The cause.
        source: SubscriberCreateError,
    },
    /// Receiving failed.
    #[error("receive on {service:?} failed: {source}")]
    Receive {
        /// The service.
        service: String,
        /// The cause.
        source: iceoryx2::port::ReceiveError,
    },
    /// The node was told to stop (SIGINT/SIGTERM).
    #[error("interrupted by a termination signal")]
    Interrupted,
}

type FrameService = PortFactory<ipc::Service, [u8], FrameHeader>;

/// Creates an iceoryx2 node for this thread.
pub fn node(name: &str) -> Result<Node<ipc::Service>, ShmError> {
    crate::telemetry::quiet_iceoryx2();
    let mut b = NodeBuilder::new().signal_handling_mode(SignalHandlingMode::Disabled);
    if let Ok(n) = NodeName::new(name) {
        b = b.name(&n);
    }
    b.create::<ipc::Service>().map_err(|source| ShmError::Node { source })
}

fn open_service(
    node: &Node<ipc::Service>,
    fleet: &FleetId,
    cfg: &ShmConfig,
) -> Result<(FrameService, String), ShmError> {
    let name = keys::shm_frames_service(fleet);
    let service_name: ServiceName =
        name.as_str().try_into().map_err(|_| ShmError::ServiceName { name: name.clone() })?;
    let service = node
        .service_builder(&service_name)
        .publish_subscribe::<[u8]>()
        .user_header::<FrameHeader>()
        .enable_safe_overflow(true)
        .history_size(0)
        .subscriber_max_buffer_size(cfg.subscriber_buffer)
        .subscriber_max_borrowed_samples(cfg.subscriber_max_borrowed)
        .max_publishers(cfg.max_publishers)
        .max_subscribers(cfg.max_subscribers)
        .max_nodes(cfg.max_nodes)
        .open_or_create()
        .map_err(|source| ShmError::OpenService { service: name.clone(), source })?;
    Ok((service, name))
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

/// Why a frame could not be published.
#[derive(Debug, thiserror::Error)]
pub enum PublishError<E> {
    /// No free slot to loan (all in use).
    #[error("no free shared-memory slot: {0}")]
    Loan(LoanError),
    /// The source failed to produce the frame.
    #[error("source failed: {0}")]
    Source(E),
    /// Delivery failed.
    #[error("send failed: {0}")]
    Send(SendError),
}

/// Publishes one robot's frames into the fleet's frame service.
#[derive(Debug)]
pub struct FramePublisher {
    publisher: Publisher<ipc::Service, [u8], FrameHeader>,
    _service: FrameService,
    _node: Node<ipc::Service>,
    robot: RobotId,
    robot_shm: ShmId,
    shape: FrameShape,
    next_sequence: u64,
}

impl FramePublisher {
    /// Opens (or creates) the fleet's frame service and a publisher for `robot`'s stream,
    /// with slots of exactly `shape.payload_len()` bytes.
    pub fn create(fleet: &FleetId, robot: &RobotId, shape: FrameShape, cfg: &ShmConfig) -> Result<Self, ShmError> {
        let node = node(&format!("wmwatch-pub-{robot}"))?;
        let (service, name) = open_service(&node, fleet, cfg)?;
        let publisher = service
            .publisher_builder()
            .initial_max_slice_len(shape.payload_len())
            .allocation_strategy(AllocationStrategy::Static)
            .max_loaned_samples(2)
            .create()
            .map_err(|source| ShmError::CreatePublisher { service: name, source })?;
        // Fault the data segment in now: first-touch page faults on a 22 MB slot cost about as
        // long as a 60 fps frame period, so the first frames would otherwise miss their time.
        if let Ok(sample) = publisher.loan_slice_uninit(shape.payload_len()) {
            prefault_mapping(sample.payload().as_ptr() as usize);
        }
        Ok(Self {
            publisher,
            _service: service,
            _node: node,
            robot: robot.clone(),
            robot_shm: ShmId::new(robot.as_str()),
            shape,
            next_sequence: 0,
        })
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
        let len = self.shape.payload_len();
        let mut sample = self.publisher.loan_slice_uninit(len).map_err(PublishError::Loan)?;
        let payload_addr = sample.payload().as_ptr() as usize;
        let meta = {
            let mut w = FrameWriter::new(self.shape, sample.payload_mut());
            match fill(&mut w).map_err(PublishError::Source)? {
                Some(m) => m,
                None => return Ok(None),
            }
        };
        let sequence = self.next_sequence;
        let h = sample.user_header_mut();
        *h = FrameHeader::new(&self.robot, &meta.episode, sequence, meta.step, self.shape);
        h.robot = self.robot_shm;
        h.capture_time_ns = meta.capture_time_ns;
        h.publish_mono_ns = crate::monotonic_ns();
        // SAFETY: the source wrote every view byte (the `fill` contract) and `write_vectors`
        // wrote the padding, state and action, so the whole slice is initialised. The slot is in
        // a memory-mapped segment, so even a source that broke the contract exposes stale
        // bytes of the mapping, never memory outside it.
        let sample = unsafe { sample.assume_init() };
        let subscribers = sample.send().map_err(PublishError::Send)?;
        self.next_sequence += 1;
        Ok(Some(SentFrame { sequence, bytes: len, subscribers, payload_addr }))
    }

    /// Sends a raw header and payload, bypassing all checks: only for tests of how
    /// subscribers treat malformed frames. `payload.len()` must not exceed the slot.
    #[doc(hidden)]
    pub fn publish_raw_for_tests(&mut self, header: FrameHeader, payload: &[u8]) -> Result<(), LoanError> {
        let mut sample = self.publisher.loan_slice_uninit(payload.len())?;
        *sample.user_header_mut() = header;
        let s = sample.write_from_slice(payload);
        s.send().map(|_| ()).map_err(|_| LoanError::InternalFailure)
    }
}

/// Labels of per-robot subscriber metrics.
#[derive(Debug, Clone, Hash, PartialEq, Eq, EncodeLabelSet)]
pub struct RobotReasonLabels {
    /// Robot (or `unknown` when the header's id is invalid).
    pub robot: String,
    /// Why the frame was dropped.
    pub reason: String,
}

/// Labels with only a robot.
#[derive(Debug, Clone, Hash, PartialEq, Eq, EncodeLabelSet)]
pub struct RobotLabels {
    /// Robot.
    pub robot: String,
}

/// Counters a frame subscriber keeps, registered under a service's prefix.
#[derive(Debug, Clone, Default)]
pub struct SubscriberMetrics {
    /// Valid frames received.
    pub received: Family<RobotLabels, Counter>,
    /// Frames lost or refused, by reason (`overflow` = overwritten before it was read).
    pub dropped: Family<RobotReasonLabels, Counter>,
}

impl SubscriberMetrics {
    /// Registers the counters as `<prefix>_frames_received_total` and `<prefix>_frames_dropped_total`.
    pub fn register(registry: &mut Registry, prefix: &str) -> Self {
        let m = Self::default();
        registry.register(
            format!("{prefix}_frames_received"),
            "Frames received from shared memory",
            m.received.clone(),
        );
        registry.register(
            format!("{prefix}_frames_dropped"),
            "Frames lost (overflow: overwritten before read) or refused (invalid header or size), by reason",
            m.dropped.clone(),
        );
        m
    }
}

#[derive(Debug, Default, Clone, Copy)]
struct Track {
    last_sequence: Option<u64>,
}

/// Per-robot counts kept by a subscriber.
#[derive(Debug, Default, Clone, PartialEq, Eq)]
pub struct StreamCounts {
    /// Valid frames received.
    pub received: u64,
    /// Frames overwritten before they were read (sequence gaps).
    pub overflow: u64,
    /// Frames refused as malformed, by reason.
    pub invalid: u64,
}

/// A received, validated frame, still in shared memory.
#[derive(Debug)]
pub struct Received {
    sample: Sample<ipc::Service, [u8], FrameHeader>,
    /// Frames of this robot's stream lost just before this one.
    pub gap: u64,
}

impl Received {
    /// The header.
    pub fn header(&self) -> &FrameHeader {
        self.sample.user_header()
    }

    /// The validated view of the frame, in place.
    pub fn view(&self) -> FrameView<'_> {
        FrameView::parse(self.sample.user_header(), self.sample.payload()).expect("validated on receive")
    }

    /// Address of the payload in this process's mapping of the shared segment.
    pub fn payload_addr(&self) -> usize {
        self.sample.payload().as_ptr() as usize
    }
}

/// Receives every robot's frames from the fleet's frame service.
#[derive(Debug)]
pub struct FrameSubscriber {
    subscriber: Subscriber<ipc::Service, [u8], FrameHeader>,
    _service: FrameService,
    node: Node<ipc::Service>,
    name: String,
    tracks: HashMap<ShmId, Track>,
    counts: HashMap<String, StreamCounts>,
    metrics: Option<SubscriberMetrics>,
}

impl FrameSubscriber {
    /// Opens (or creates) the fleet's frame service and subscribes.
    pub fn open(fleet: &FleetId, cfg: &ShmConfig, metrics: Option<SubscriberMetrics>) -> Result<Self, ShmError> {
        let node = node("wmwatch-sub")?;
        let (service, name) = open_service(&node, fleet, cfg)?;
        let subscriber = service
            .subscriber_builder()
            .buffer_size(cfg.subscriber_buffer)
            .create()
            .map_err(|source| ShmError::CreateSubscriber { service: name.clone(), source })?;
        Ok(Self { subscriber, _service: service, node, name, tracks: HashMap::new(), counts: HashMap::new(), metrics })
    }

    /// Counts per robot so far.
    pub fn counts(&self) -> &HashMap<String, StreamCounts> {
        &self.counts
    }

    /// Takes the next valid frame, if one is waiting. Malformed frames are counted, logged
    /// and skipped; sequence gaps (frames overwritten because this subscriber fell behind)
    /// are counted, logged and reported in [`Received::gap`].
    pub fn receive(&mut self) -> Result<Option<Received>, ShmError> {
        loop {
            let sample = match self.subscriber.receive() {
                Ok(Some(s)) => s,
                Ok(None) => return Ok(None),
                Err(source) => return Err(ShmError::Receive { service: self.name.clone(), source }),
            };
            let header = *sample.user_header();
            let robot = header.robot().map(|r| r.to_string()).unwrap_or_else(|_| "unknown".into());
            if let Err(e) = FrameView::parse(sample.user_header(), sample.payload()) {
                self.refuse(&robot, &header, &e);
                continue;
            }
            let track = self.tracks.entry(header.robot).or_default();
            let gap = match track.last_sequence {
                Some(last) if header.sequence > last + 1 => header.sequence - last - 1,
                Some(last) if header.sequence <= last => {
                    tracing::info!(robot, last, now = header.sequence, "stream restarted (sequence went back)");
                    0
                }
                _ => 0,
            };
            track.last_sequence = Some(header.sequence);
            let counts = self.counts.entry(robot.clone()).or_default();
            counts.received += 1;
            if gap > 0 {
                counts.overflow += gap;
                if counts.overflow == gap || counts.overflow.is_power_of_two() {
                    tracing::warn!(
                        robot,
                        lost = gap,
                        total_lost = counts.overflow,
                        "subscriber fell behind: frames overwritten before read"
                    );
                }
            }
            if let Some(m) = &self.metrics {
                m.received.get_or_create(&RobotLabels { robot: robot.clone() }).inc();
                if gap > 0 {
                    m.dropped.get_or_create(&RobotReasonLabels { robot, reason: "overflow".into() }).inc_by(gap);
                }
            }
            return Ok(Some(Received { sample, gap }));
        }
    }

    fn refuse(&mut self, robot: &str, header: &FrameHeader, e: &FrameError) {
        let counts = self.counts.entry(robot.to_string()).or_default();
        counts.invalid += 1;
        if counts.invalid.is_power_of_two() {
            tracing::warn!(robot, sequence = header.sequence, reason = e.reason(), error = %e, total = counts.invalid, "dropping malformed frame");
        }
        if let Some(m) = &self.metrics {
            m.dropped.get_or_create(&RobotReasonLabels { robot: robot.to_string(), reason: e.reason().into() }).inc();
        }
    }

    /// Waits up to `timeout` for the next valid frame, polling every `poll` (sleeping between
    /// polls; use [`FrameSubscriber::receive`] in a spin loop for the lowest latency).
    pub fn receive_timeout(&mut self, timeout: Duration, poll: Duration) -> Result<Option<Received>, ShmError> {
        let deadline = std::time::Instant::now() + timeout;
        loop {
            if let Some(r) = self.receive()? {
                return Ok(Some(r));
            }
            if std::time::Instant::now() >= deadline {
                return Ok(None);
            }
            if self.node.wait(poll).is_err() {
                return Err(ShmError::Interrupted);
            }
        }
    }
}

/// Populates (write-faults) every page of the memory mapping that contains `addr`, so that
/// later writes into it take no page faults. Best effort: does nothing where unsupported.
fn prefault_mapping(addr: usize) {
    let Ok(maps) = std::fs::read_to_string("/proc/self/maps") else { return };
    let range = maps.lines().find_map(|l| {
        let (a, b) = l.split_whitespace().next()?.split_once('-')?;
        let (a, b) = (usize::from_str_radix(a, 16).ok()?, usize::from_str_radix(b, 16).ok()?);
        (a..b).contains(&addr).then_some((a, b))
    });
    if let Some((a, b)) = range {
        const MADV_POPULATE_WRITE: libc::c_int = 23; // Linux 5.14+
        // SAFETY: [a, b) is a whole mapping of this process, as listed by the kernel; populating
        // it changes no contents (pages of a shared mapping are zero or keep their data).
        let rc = unsafe { libc::madvise(a as *mut libc::c_void, b - a, MADV_POPULATE_WRITE) };
        if rc != 0 {
            tracing::debug!(error = %std::io::Error::last_os_error(), "could not prefault the frame segment");
        }
    }
}

/// Writes a repeating byte into an uninitialised slice (a memset).
pub fn fill_uninit(dst: &mut [MaybeUninit<u8>], value: u8) {
    dst.fill(MaybeUninit::new(value));
}
