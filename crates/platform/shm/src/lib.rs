//! The zero-copy path between co-located stages, over iceoryx2, for any [`ShmChannel`]:
//! frames (ingest -> tokenizer), latents (tokenizer -> scorer), scores.
//!
//! One iceoryx2 publish-subscribe service per fleet and channel (`wmwatch/<fleet>/<leaf>`)
//! carries every robot's samples: a fixed `#[repr(C)]` user header plus a slice payload. Each
//! publisher's slots are sized for its largest sample; the producer writes straight into the
//! loaned slot ([`ShmPublisher::publish_with`]) and subscribers read in place
//! ([`ShmSubscriber::receive`]). Safe overflow is on: a subscriber that falls behind loses its
//! oldest samples and never blocks the producer; the loss shows up as a gap in the robot's
//! sequence numbers, which the subscriber counts and logs.
//!
//! iceoryx2 ports are not `Send`: create publishers and subscribers on the thread that uses them.

//!
//! Modules: [`frames`] (ingest -> tokenizer), [`latents`] (tokenizer -> scorer), [`scores`]
//! (scorer -> a co-located alerter), each a [`ShmChannel`] over the generic publisher and
//! subscriber here; [`reclaim`]: the files of dead processes' nodes, removed at start.

pub mod frames;
pub mod latents;
pub mod reclaim;
pub mod scores;

use std::collections::HashMap;
use std::fmt::Debug;
use std::marker::PhantomData;
use std::mem::MaybeUninit;
use std::time::Duration;

use iceoryx2::node::NodeCreationFailure;
use iceoryx2::port::publisher::{Publisher, PublisherCreateError};
use iceoryx2::port::subscriber::{Subscriber, SubscriberCreateError};
use iceoryx2::port::{LoanError, ReceiveError, SendError};
use iceoryx2::prelude::*;
use iceoryx2::sample::Sample;
use iceoryx2::service::builder::publish_subscribe::PublishSubscribeOpenOrCreateError;
use iceoryx2::service::port_factory::publish_subscribe::PortFactory;
use prometheus_client::metrics::counter::Counter;
use prometheus_client::metrics::family::Family;
use prometheus_client::registry::Registry;
use serde::{Deserialize, Serialize};
use wmwatch_proto::shm::ShmId;
use wmwatch_proto::{FleetId, RobotKey};
use wmwatch_runtime::log_limit::{LogLimit, PER_SAMPLE_INTERVAL};
use wmwatch_runtime::metrics::{RobotLabels, RobotReasonLabels};

/// A kind of sample on the shared-memory path.
pub trait ShmChannel: 'static {
    /// The `#[repr(C)]` user header.
    type Header: Debug + Default + Copy + ZeroCopySend;
    /// The payload element (`u8` for frames, `f32` for latents).
    type Elem: Debug + Copy + ZeroCopySend;
    /// Why a received sample is refused.
    type Error: std::error::Error;
    /// Last segment of the service name, `wmwatch/<fleet>/<leaf>`.
    const LEAF: &'static str;
    /// What a complete check proves about a sample, kept with it so that reading it does not
    /// check again (e.g. [`wmwatch_proto::latent::CheckedLatents`]).
    type Checked: Debug + Copy;
    /// Checks a received sample completely (version, shape, size, ids, values).
    fn check(header: &Self::Header, payload: &[Self::Elem]) -> Result<Self::Checked, Self::Error>;
    /// A short metrics label for a refusal.
    fn reason(error: &Self::Error) -> &'static str;
    /// Whether one publisher carries many robots (latents, scores): its subscribers then
    /// queue [`ShmConfig::fan_in_buffer`] samples instead of [`ShmConfig::subscriber_buffer`].
    const FAN_IN: bool = false;
    /// The robot a header names.
    fn robot(header: &Self::Header) -> ShmId;
    /// The header's stream sequence number.
    fn sequence(header: &Self::Header) -> u64;
}

/// Limits of a fleet's shared-memory services. Every process that opens a service must ask
/// for no more than the process that created it did, so keep these equal across a host.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ShmConfig {
    /// Most publishers (robot streams, tokenizer instances).
    pub max_publishers: usize,
    /// Most subscribers.
    pub max_subscribers: usize,
    /// Samples a subscriber may queue before the oldest is overwritten.
    pub subscriber_buffer: usize,
    /// Samples a subscriber may hold at once.
    pub subscriber_max_borrowed: usize,
    /// Samples a subscriber queues on a channel where one publisher serves many robots
    /// (the tokenizer's latents, the scorer's scores): a batch for every robot at once.
    pub fan_in_buffer: usize,
    /// Most iceoryx2 nodes (processes/threads) attached to a service.
    pub max_nodes: usize,
}

impl Default for ShmConfig {
    fn default() -> Self {
        Self {
            // Sized for 100 robots on a host: a publisher per robot stream, and room for a
            // batch of every robot's latents or scores at once (twice over) on a fan-in channel.
            max_publishers: 128,
            max_subscribers: 4,
            subscriber_buffer: 4,
            subscriber_max_borrowed: 2,
            fan_in_buffer: 256,
            max_nodes: 160,
        }
    }
}

/// Samples one publisher can loan at once.
const MAX_LOANS: usize = 2;

impl ShmConfig {
    /// Checks the counts are usable.
    pub fn validate(&self) -> anyhow::Result<()> {
        for (field, v, max) in [
            ("shm.max_publishers", self.max_publishers, 1024),
            ("shm.max_subscribers", self.max_subscribers, 64),
            ("shm.subscriber_buffer", self.subscriber_buffer, 1024),
            ("shm.subscriber_max_borrowed", self.subscriber_max_borrowed, 64),
            ("shm.fan_in_buffer", self.fan_in_buffer, 4096),
            ("shm.max_nodes", self.max_nodes, 4096),
        ] {
            anyhow::ensure!((1..=max).contains(&v), "{field} = {v} is out of range 1..={max}");
        }
        Ok(())
    }

    /// The queue length of a subscriber on channel `C`.
    pub fn buffer_for<C: ShmChannel>(&self) -> usize {
        if C::FAN_IN { self.fan_in_buffer } else { self.subscriber_buffer }
    }

    /// Slots one frame publisher reserves: enough for every subscriber to hold its maximum.
    pub fn slots_per_publisher(&self) -> usize {
        MAX_LOANS + self.max_subscribers * (self.subscriber_buffer + self.subscriber_max_borrowed)
    }

    /// Shared memory one publisher of `slot_bytes`-byte samples reserves.
    pub fn segment_bytes(&self, slot_bytes: usize) -> u64 {
        self.slots_per_publisher() as u64 * slot_bytes as u64
    }
}

/// Failures of the shared-memory path.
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
        source: ReceiveError,
    },
    /// The node was told to stop (SIGINT/SIGTERM).
    #[error("interrupted by a termination signal")]
    Interrupted,
}

/// Sets iceoryx2's log level to `Error` unless `IOX2_LOG_LEVEL` is set (it otherwise warns
/// about a missing config file in every process). [`node`] calls it; safe to call more than once.
pub fn quiet_iceoryx2() {
    iceoryx2::prelude::set_log_level_from_env_or(iceoryx2::prelude::LogLevel::Error);
}

/// Creates an iceoryx2 node for this thread. The first call in a process reclaims the files of
/// dead processes' nodes first ([`reclaim::reclaim_dead_nodes`]), so that a stage restarted
/// after a SIGKILL starts on a clean slate.
pub fn node(name: &str) -> Result<Node<ipc::Service>, ShmError> {
    quiet_iceoryx2();
    static RECLAIM: std::sync::Once = std::sync::Once::new();
    RECLAIM.call_once(log_reclaim);
    let mut b = NodeBuilder::new().signal_handling_mode(SignalHandlingMode::Disabled);
    if let Ok(n) = NodeName::new(name) {
        b = b.name(&n);
    }
    b.create::<ipc::Service>().map_err(|source| ShmError::Node { source })
}

/// Reclaims dead nodes and logs each one (they name the process that died) and each failure.
fn log_reclaim() {
    let r = reclaim::reclaim_dead_nodes();
    for n in &r.nodes {
        tracing::info!(
            node = n.name.as_deref().unwrap_or("?"),
            pid = n.pid,
            id = %n.id,
            left = n.left.as_str(),
            "reclaimed the shared memory of a dead process's iceoryx2 node"
        );
    }
    for error in &r.errors {
        tracing::warn!(%error, "could not reclaim a dead iceoryx2 node; the next process tries again");
    }
}

type Service<C> = PortFactory<ipc::Service, [<C as ShmChannel>::Elem], <C as ShmChannel>::Header>;

/// The service name of channel `C` for a fleet.
pub fn service_name<C: ShmChannel>(fleet: &FleetId) -> String {
    format!("{}/{fleet}/{}", wmwatch_proto::keys::ROOT, C::LEAF)
}

fn open_service<C: ShmChannel>(
    node: &Node<ipc::Service>,
    fleet: &FleetId,
    cfg: &ShmConfig,
) -> Result<(Service<C>, String), ShmError> {
    let name = service_name::<C>(fleet);
    let service_name: ServiceName =
        name.as_str().try_into().map_err(|_| ShmError::ServiceName { name: name.clone() })?;
    let service = node
        .service_builder(&service_name)
        .publish_subscribe::<[C::Elem]>()
        .user_header::<C::Header>()
        .enable_safe_overflow(true)
        .history_size(0)
        .subscriber_max_buffer_size(cfg.buffer_for::<C>())
        .subscriber_max_borrowed_samples(cfg.subscriber_max_borrowed)
        .max_publishers(cfg.max_publishers)
        .max_subscribers(cfg.max_subscribers)
        .max_nodes(cfg.max_nodes)
        .open_or_create()
        .map_err(|source| ShmError::OpenService { service: name.clone(), source })?;
    Ok((service, name))
}

/// A sample that went out.
#[derive(Debug, Clone, Copy)]
pub struct Sent {
    /// Payload elements.
    pub len: usize,
    /// Subscribers it was delivered to.
    pub subscribers: usize,
    /// Address of the payload in this process's mapping of the shared segment.
    pub payload_addr: usize,
}

/// Why a sample could not be published.
#[derive(Debug, thiserror::Error)]
pub enum PublishError<E> {
    /// No free slot to loan (all in use), or a sample longer than the slots.
    #[error("no free shared-memory slot: {0}")]
    Loan(LoanError),
    /// The producer failed to write the sample.
    #[error("source failed: {0}")]
    Source(E),
    /// Delivery failed.
    #[error("send failed: {0}")]
    Send(SendError),
}

/// Publishes samples of channel `C` into a fleet's service.
#[derive(Debug)]
pub struct ShmPublisher<C: ShmChannel> {
    publisher: Publisher<ipc::Service, [C::Elem], C::Header>,
    _service: Service<C>,
    _node: Node<ipc::Service>,
    max_len: usize,
}

impl<C: ShmChannel> ShmPublisher<C> {
    /// Opens (or creates) the fleet's service of `C` and a publisher with slots of `max_len`
    /// elements, faulting the whole data segment in so that the first samples are on time.
    pub fn create(fleet: &FleetId, name: &str, max_len: usize, cfg: &ShmConfig) -> Result<Self, ShmError> {
        let node = node(name)?;
        let (service, service_name) = open_service::<C>(&node, fleet, cfg)?;
        let publisher = service
            .publisher_builder()
            .initial_max_slice_len(max_len)
            .allocation_strategy(AllocationStrategy::Static)
            .max_loaned_samples(MAX_LOANS)
            .create()
            .map_err(|source| ShmError::CreatePublisher { service: service_name, source })?;
        // First-touch page faults on a 22 MB slot cost about as long as a 60 fps frame period.
        if let Ok(sample) = publisher.loan_slice_uninit(max_len) {
            prefault_mapping(sample.payload().as_ptr() as usize);
        }
        Ok(Self { publisher, _service: service, _node: node, max_len })
    }

    /// The longest sample, in elements.
    pub fn max_len(&self) -> usize {
        self.max_len
    }

    /// Loans a slot of `len` elements and lets `fill` write the payload and the header in
    /// place, then sends it. `fill` returns `Ok(false)` to send nothing (the slot goes back).
    ///
    /// `fill` must write every element of the payload.
    pub fn publish_with<E>(
        &mut self,
        len: usize,
        fill: impl FnOnce(&mut [MaybeUninit<C::Elem>], &mut C::Header) -> Result<bool, E>,
    ) -> Result<Option<Sent>, PublishError<E>> {
        let mut sample = self.publisher.loan_slice_uninit(len).map_err(PublishError::Loan)?;
        let payload_addr = sample.payload().as_ptr() as usize;
        let mut header = C::Header::default();
        if !fill(sample.payload_mut(), &mut header).map_err(PublishError::Source)? {
            return Ok(None);
        }
        *sample.user_header_mut() = header;
        // SAFETY: `fill` wrote every element (its contract). The slot is in a memory-mapped
        // segment, so even a producer that broke the contract exposes stale bytes of the
        // mapping, never memory outside it.
        let sample = unsafe { sample.assume_init() };
        let subscribers = sample.send().map_err(PublishError::Send)?;
        Ok(Some(Sent { len, subscribers, payload_addr }))
    }

    /// Sends a raw header and payload, bypassing all checks: only for tests of how
    /// subscribers treat malformed samples.
    #[cfg(feature = "test-support")]
    pub fn publish_raw_for_tests(&mut self, header: C::Header, payload: &[C::Elem]) -> Result<(), LoanError> {
        let mut sample = self.publisher.loan_slice_uninit(payload.len())?;
        *sample.user_header_mut() = header;
        let s = sample.write_from_slice(payload);
        s.send().map(|_| ()).map_err(|_| LoanError::InternalFailure)
    }
}

/// Counters a subscriber keeps, registered under a service's prefix.
#[derive(Debug, Clone, Default)]
pub struct SubscriberMetrics {
    /// Valid samples received.
    pub received: Family<RobotLabels, Counter>,
    /// Samples lost or refused, by reason (`overflow` = overwritten before it was read).
    pub dropped: Family<RobotReasonLabels, Counter>,
}

impl SubscriberMetrics {
    /// Registers `<prefix>_<what>_received_total` and `<prefix>_<what>_dropped_total`.
    pub fn register(registry: &mut Registry, prefix: &str, what: &str) -> Self {
        let m = Self::default();
        registry.register(
            format!("{prefix}_{what}_received"),
            format!("{what} received from shared memory"),
            m.received.clone(),
        );
        registry.register(
            format!("{prefix}_{what}_dropped"),
            format!("{what} lost (overflow: overwritten before read) or refused (malformed), by reason"),
            m.dropped.clone(),
        );
        m
    }
}

/// Per-robot counts kept by a subscriber.
#[derive(Debug, Default, Clone, PartialEq, Eq)]
pub struct StreamCounts {
    /// Valid samples received.
    pub received: u64,
    /// Samples overwritten before they were read (sequence gaps).
    pub overflow: u64,
    /// Samples refused as malformed.
    pub invalid: u64,
}

/// A received, checked sample, still in shared memory.
#[derive(Debug)]
pub struct Received<C: ShmChannel> {
    sample: Sample<ipc::Service, [C::Elem], C::Header>,
    /// What [`ShmChannel::check`] proved about `sample` (iceoryx2 samples are immutable once sent).
    checked: C::Checked,
    /// Samples of this robot's stream lost just before this one.
    pub gap: u64,
}

impl<C: ShmChannel> Received<C> {
    /// The header.
    pub fn header(&self) -> &C::Header {
        self.sample.user_header()
    }

    /// The payload, in place.
    pub fn payload(&self) -> &[C::Elem] {
        self.sample.payload()
    }

    /// Address of the payload in this process's mapping of the shared segment.
    pub fn payload_addr(&self) -> usize {
        self.sample.payload().as_ptr() as usize
    }
}

pub use wmwatch_runtime::metrics::RobotMetricLabels;

/// Most robots a subscriber keeps a stream (and metric series) of; samples of further robots
/// are counted under `unknown`.
pub const MAX_STREAMS: usize = 1024;

/// One robot's stream as a subscriber sees it.
#[derive(Debug)]
struct Stream {
    labels: RobotMetricLabels,
    last_sequence: Option<u64>,
    counts: StreamCounts,
}

impl Stream {
    /// A robot's stream; its `overflow` counter starts at zero, so that the first loss shows in
    /// a `rate()`.
    fn new(robot: RobotKey, metrics: Option<&SubscriberMetrics>) -> Self {
        let mut labels = RobotMetricLabels::new(robot);
        if let Some(m) = metrics {
            labels.zero_reasons(&m.dropped, &["overflow"]);
        }
        Self { labels, last_sequence: None, counts: StreamCounts::default() }
    }

    fn robot(&self) -> &str {
        self.labels.name()
    }
}

/// Receives every robot's samples of channel `C` from a fleet's service.
#[derive(Debug)]
pub struct ShmSubscriber<C: ShmChannel> {
    subscriber: Subscriber<ipc::Service, [C::Elem], C::Header>,
    _service: Service<C>,
    node: Node<ipc::Service>,
    name: String,
    /// Per robot; samples whose robot id is invalid are counted under [`RobotKey::UNKNOWN`].
    streams: HashMap<RobotKey, Stream>,
    metrics: Option<SubscriberMetrics>,
    /// Per-sample warnings (malformed, overwritten), once per robot and reason per interval.
    log: LogLimit<(RobotKey, &'static str)>,
    _channel: PhantomData<C>,
}

impl<C: ShmChannel> ShmSubscriber<C> {
    /// Opens (or creates) the fleet's service of `C` and subscribes.
    pub fn open(fleet: &FleetId, cfg: &ShmConfig, metrics: Option<SubscriberMetrics>) -> Result<Self, ShmError> {
        let node = node(&format!("wmwatch-sub-{}", C::LEAF))?;
        let (service, name) = open_service::<C>(&node, fleet, cfg)?;
        let subscriber = service
            .subscriber_builder()
            .buffer_size(cfg.buffer_for::<C>())
            .create()
            .map_err(|source| ShmError::CreateSubscriber { service: name.clone(), source })?;
        Ok(Self {
            subscriber,
            _service: service,
            node,
            name,
            streams: HashMap::new(),
            metrics,
            log: LogLimit::every(PER_SAMPLE_INTERVAL),
            _channel: PhantomData,
        })
    }

    /// Counts per robot so far (a copy, keyed by robot id; `unknown` for invalid ids).
    pub fn counts(&self) -> HashMap<String, StreamCounts> {
        self.streams.values().map(|s| (s.robot().to_string(), s.counts.clone())).collect()
    }

    /// Takes the next valid sample, if one is waiting. Malformed samples are counted, logged
    /// and skipped; sequence gaps are counted, logged and reported in [`Received::gap`].
    pub fn receive(&mut self) -> Result<Option<Received<C>>, ShmError> {
        loop {
            let sample = match self.subscriber.receive() {
                Ok(Some(s)) => s,
                Ok(None) => return Ok(None),
                Err(source) => return Err(ShmError::Receive { service: self.name.clone(), source }),
            };
            let header = *sample.user_header();
            let mut key = C::robot(&header).robot_key().unwrap_or(RobotKey::UNKNOWN);
            if self.streams.len() >= MAX_STREAMS && !self.streams.contains_key(&key) {
                // Past the bound, every further robot counts as `unknown`: a flood of ids
                // grows neither this map nor the metric series.
                key = RobotKey::UNKNOWN;
            }
            let seq = C::sequence(&header);
            let checked = C::check(sample.user_header(), sample.payload());
            let stream = self.streams.entry(key).or_insert_with(|| Stream::new(key, self.metrics.as_ref()));
            let checked = match checked {
                Ok(checked) => checked,
                Err(e) => {
                    stream.counts.invalid += 1;
                    let reason = C::reason(&e);
                    if let Some(suppressed) = self.log.allow((key, reason)) {
                        tracing::warn!(robot = stream.robot(), sequence = seq, reason, error = %e, total = stream.counts.invalid, suppressed, service = self.name, "dropping malformed sample");
                    }
                    if let Some(m) = &self.metrics {
                        m.dropped.get_or_create(stream.labels.reason(reason)).inc();
                    }
                    continue;
                }
            };
            let gap = match stream.last_sequence.replace(seq) {
                Some(last) if seq > last + 1 => seq - last - 1,
                Some(last) if seq <= last => {
                    tracing::info!(
                        robot = stream.robot(),
                        last,
                        now = seq,
                        service = self.name,
                        "stream restarted (sequence went back)"
                    );
                    0
                }
                _ => 0,
            };
            stream.counts.received += 1;
            if gap > 0 {
                stream.counts.overflow += gap;
                if let Some(suppressed) = self.log.allow((key, "overflow")) {
                    tracing::warn!(
                        robot = stream.robot(),
                        lost = gap,
                        total_lost = stream.counts.overflow,
                        suppressed,
                        service = self.name,
                        "subscriber fell behind: samples overwritten before read"
                    );
                }
            }
            if let Some(m) = &self.metrics {
                m.received.get_or_create(stream.labels.robot()).inc();
                if gap > 0 {
                    m.dropped.get_or_create(stream.labels.reason("overflow")).inc_by(gap);
                }
            }
            return Ok(Some(Received { sample, checked, gap }));
        }
    }

    /// Waits up to `timeout` for the next valid sample, polling every `poll` (sleeping between
    /// polls; use [`ShmSubscriber::receive`] in a spin loop for the lowest latency).
    pub fn receive_timeout(&mut self, timeout: Duration, poll: Duration) -> Result<Option<Received<C>>, ShmError> {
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
        // MADV_POPULATE_WRITE: Linux 5.14+; older kernels refuse it, which is fine.
        // SAFETY: [a, b) is a whole mapping of this process, as listed by the kernel; populating
        // it changes no contents (pages of a shared mapping are zero or keep their data).
        let r =
            unsafe { rustix::mm::madvise(a as *mut std::ffi::c_void, b - a, rustix::mm::Advice::LinuxPopulateWrite) };
        if let Err(error) = r {
            tracing::debug!(%error, "could not prefault the segment");
        }
    }
}

/// Writes a repeating value into an uninitialised slice (a memset for bytes).
pub fn fill_uninit<T: Copy>(dst: &mut [MaybeUninit<T>], value: T) {
    dst.fill(MaybeUninit::new(value));
}
