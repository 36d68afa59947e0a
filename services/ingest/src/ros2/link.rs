//! The source's own Zenoh session into the ROS 2 graph, and its subscribers.
//!
//! Samples are handed from Zenoh's callback threads to the stream thread through a bounded
//! queue with their receive time; decoding happens on the stream thread. A full queue drops
//! the new sample and counts it, so a slow stream never holds up Zenoh.

use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::mpsc::{Receiver, SyncSender, TrySendError, sync_channel};

use zenoh::Wait;
use zenoh::key_expr::OwnedKeyExpr;
use zenoh::pubsub::Subscriber;
use zenoh::sample::Sample;
use zenoh::session::Session;

use wmwatch_runtime::zenoh_session::ZenohConfig;

/// One received sample.
#[derive(Debug)]
pub(crate) struct Incoming {
    /// Index of the input topic it came for.
    pub input: usize,
    /// The sample (key, payload, attachment).
    pub sample: Sample,
    /// When the callback ran, ns since the UNIX epoch.
    pub recv_ns: u64,
}

/// Why the link into the ROS graph cannot be opened.
#[derive(Debug, thiserror::Error)]
pub enum LinkError {
    /// The Zenoh session did not open.
    #[error("the ROS 2 side's Zenoh session (connect {connect:?}): {source}")]
    Session {
        /// Where it was to connect.
        connect: Vec<String>,
        /// Zenoh's error.
        source: anyhow::Error,
    },
    /// A subscriber could not be declared.
    #[error("cannot subscribe to {key}: {source}")]
    Subscribe {
        /// The key expression.
        key: String,
        /// Zenoh's error.
        source: zenoh::Error,
    },
}

/// An open session with one subscriber per input topic.
pub(crate) struct Link {
    /// Samples, in arrival order.
    pub rx: Receiver<Incoming>,
    /// Samples dropped because the queue was full, not yet reported.
    pub overflow: Arc<AtomicU64>,
    // Declared for as long as the source lives; dropped before the session.
    subscribers: Vec<Subscriber<()>>,
    session: Session,
}

impl std::fmt::Debug for Link {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Link").field("zid", &self.session.zid()).field("subscribers", &self.subscribers.len()).finish()
    }
}

impl Link {
    /// Opens a session with `zenoh` and subscribes to `keys` (input `i` is `keys[i]`).
    ///
    /// Runs on a thread of its own: Zenoh's blocking calls must not run on an async runtime's
    /// thread, and the ingest service builds its sources inside one.
    pub fn open(zenoh: &ZenohConfig, keys: Vec<OwnedKeyExpr>, queue: usize) -> Result<Self, LinkError> {
        let zenoh = zenoh.clone();
        std::thread::scope(|s| {
            s.spawn(move || {
                let connect = zenoh.connect_endpoints();
                let session = zenoh
                    .to_zenoh()
                    .and_then(|c| zenoh::open(c).wait().map_err(anyhow::Error::from_boxed))
                    .map_err(|source| LinkError::Session { connect, source })?;
                let (tx, rx) = sync_channel(queue);
                let overflow = Arc::new(AtomicU64::new(0));
                let mut subscribers = Vec::with_capacity(keys.len());
                for (input, key) in keys.into_iter().enumerate() {
                    let (tx, overflow): (SyncSender<Incoming>, _) = (tx.clone(), overflow.clone());
                    let sub = session
                        .declare_subscriber(key.clone())
                        .callback(move |sample| {
                            let m = Incoming { input, sample, recv_ns: wmwatch_runtime::unix_time_ns() };
                            if let Err(TrySendError::Full(_)) = tx.try_send(m) {
                                overflow.fetch_add(1, Ordering::Relaxed);
                            }
                        })
                        .wait()
                        .map_err(|source| LinkError::Subscribe { key: key.to_string(), source })?;
                    subscribers.push(sub);
                }
                Ok(Link { rx, overflow, subscribers, session })
            })
            .join()
            .unwrap_or_else(|p| std::panic::resume_unwind(p))
        })
    }
}

impl Drop for Link {
    fn drop(&mut self) {
        for s in self.subscribers.drain(..) {
            if let Err(e) = s.undeclare().wait() {
                tracing::debug!(error = %e, "undeclaring a ROS 2 subscriber");
            }
        }
        if let Err(e) = self.session.close().wait() {
            tracing::debug!(error = %e, "closing the ROS 2 side's Zenoh session");
        }
    }
}
