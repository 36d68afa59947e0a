//! The live view's metrics, registered under `wmwatch_view_` where the view is built.

use prometheus_client::encoding::EncodeLabelSet;
use prometheus_client::metrics::counter::Counter;
use prometheus_client::metrics::family::Family;
use prometheus_client::metrics::gauge::Gauge;
use prometheus_client::registry::Registry;

/// What the view reads and sends: `score`, `alarm`, `alive`, `frame`.
#[derive(Debug, Clone, Hash, PartialEq, Eq, EncodeLabelSet)]
pub(crate) struct KindLabels {
    pub(crate) kind: String,
}

use wmwatch_runtime::metrics::ReasonLabels;

/// The intake queue was full: its oldest message made room for the newest.
pub(crate) const QUEUE_FULL: &str = "queue_full";
/// A Zenoh payload that does not decode (the reason is the codec's, e.g. `bad_magic`).
pub(crate) const MALFORMED: &str = "malformed";
/// A message under another robot's key than its payload names.
pub(crate) const KEY_MISMATCH: &str = "key_mismatch";
/// A robot past `max_robots`.
pub(crate) const TOO_MANY_ROBOTS: &str = "too_many_robots";

/// Every view metric.
#[derive(Debug, Clone)]
pub struct ViewMetrics {
    pub(crate) received: Family<KindLabels, Counter>,
    pub(crate) sent: Family<KindLabels, Counter>,
    pub(crate) dropped: Family<ReasonLabels, Counter>,
    pub(crate) clients: Gauge,
    pub(crate) robots: Gauge,
}

impl ViewMetrics {
    /// Every `reason` of `wmwatch_view_dropped_total`.
    pub const DROP_REASONS: [&'static str; 4] = [QUEUE_FULL, MALFORMED, KEY_MISMATCH, TOO_MANY_ROBOTS];

    /// Registers the metrics (every drop reason at 0, so a rate over them exists from the start).
    pub fn register(registry: &mut Registry) -> Self {
        let m = Self {
            received: Family::default(),
            sent: Family::default(),
            dropped: Family::default(),
            clients: Gauge::default(),
            robots: Gauge::default(),
        };
        let r = registry.sub_registry_with_prefix("wmwatch_view");
        r.register(
            "received",
            "Messages read from Zenoh and shared memory, by kind (score, alarm, alive, frame)",
            m.received.clone(),
        );
        r.register(
            "sent",
            "Messages handed to the Foxglove server, by kind (score, alarm, alive, image); each client's own queue may still drop its oldest",
            m.sent.clone(),
        );
        r.register(
            "dropped",
            "Messages dropped before the server: queue_full (the view's intake queue was full, its oldest dropped), malformed (a Zenoh payload that does not decode), key_mismatch (under another robot's key), too_many_robots (past max_robots)",
            m.dropped.clone(),
        );
        r.register("clients", "Foxglove clients connected", m.clients.clone());
        r.register("robots", "Robots with channels", m.robots.clone());
        for reason in Self::DROP_REASONS {
            let _ = m.dropped.get_or_create(&ReasonLabels::of(reason));
        }
        m
    }

    /// Counts one drop of `reason`.
    pub(crate) fn drop_one(&self, reason: &str) {
        self.dropped.get_or_create(&ReasonLabels::of(reason)).inc();
    }

    /// The drops of `reason` so far.
    pub fn dropped(&self, reason: &str) -> u64 {
        self.dropped.get_or_create(&ReasonLabels::of(reason)).get()
    }

    /// Messages of `kind` read so far.
    pub fn received(&self, kind: &str) -> u64 {
        self.received.get_or_create(&KindLabels { kind: kind.into() }).get()
    }

    /// Messages of `kind` handed to the server so far.
    pub fn sent(&self, kind: &str) -> u64 {
        self.sent.get_or_create(&KindLabels { kind: kind.into() }).get()
    }

    pub(crate) fn count(family: &Family<KindLabels, Counter>, kind: &str) {
        family.get_or_create(&KindLabels { kind: kind.into() }).inc();
    }
}
