//! The bounded queue between the readers (Zenoh callbacks, the shared-memory thread) and the
//! thread that hands messages to the Foxglove server. A reader never waits on it: when it is
//! full the oldest message goes, counted as `wmwatch_view_dropped_total{reason="queue_full"}`
//! and logged at most once per interval, so a view that falls behind drops its own messages and
//! never backs up Zenoh or shared memory. (Each client's queue inside the SDK drops its oldest
//! the same way, uncounted: the SDK exposes no count.)
//!
//! It has two lanes, each with its own bound: small messages (scores, alarms, liveliness) and
//! frames (a few MB each, so only a few may wait); the consumer takes from them in turn.

use std::collections::VecDeque;
use std::sync::{Arc, Condvar, Mutex};
use std::time::Duration;

use wmwatch_runtime::log_limit::{LogLimit, PER_SAMPLE_INTERVAL};

use crate::metrics::{QUEUE_FULL, ViewMetrics};

/// A lane of the queue.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum Lane {
    /// Scores, alarms, liveliness.
    Messages = 0,
    /// Camera frames.
    Frames = 1,
}

#[derive(Debug)]
struct State<T> {
    lanes: [VecDeque<T>; 2],
    /// The lane taken from last.
    last: usize,
    closed: bool,
}

#[derive(Debug)]
struct Shared<T> {
    state: Mutex<State<T>>,
    ready: Condvar,
    capacity: [usize; 2],
    metrics: ViewMetrics,
    log: LogLimit<()>,
}

/// The readers' end (cheap to clone).
#[derive(Debug)]
pub(crate) struct Intake<T>(Arc<Shared<T>>);

impl<T> Clone for Intake<T> {
    fn clone(&self) -> Self {
        Self(self.0.clone())
    }
}

/// The consumer's end.
#[derive(Debug)]
pub(crate) struct Outlet<T>(Arc<Shared<T>>);

/// A queue of `messages` small messages and `frames` frames whose drops count in `metrics`.
pub(crate) fn bounded<T>(messages: usize, frames: usize, metrics: ViewMetrics) -> (Intake<T>, Outlet<T>) {
    let shared = Arc::new(Shared {
        state: Mutex::new(State {
            lanes: [VecDeque::with_capacity(messages.min(4096)), VecDeque::with_capacity(frames.min(64))],
            last: 0,
            closed: false,
        }),
        ready: Condvar::new(),
        capacity: [messages.max(1), frames.max(1)],
        metrics,
        log: LogLimit::every(PER_SAMPLE_INTERVAL),
    });
    (Intake(shared.clone()), Outlet(shared))
}

impl<T> Intake<T> {
    /// Queues `item` on `lane`; when the lane is full, its oldest is dropped (and counted) to
    /// make room. Never blocks beyond the lock. Returns whether a message was dropped.
    pub(crate) fn offer(&self, lane: Lane, item: T) -> bool {
        let s = &self.0;
        let l = lane as usize;
        let dropped = {
            let mut st = s.state.lock().unwrap_or_else(|p| p.into_inner());
            if st.closed {
                return false;
            }
            let dropped = st.lanes[l].len() >= s.capacity[l] && st.lanes[l].pop_front().is_some();
            st.lanes[l].push_back(item);
            dropped
        };
        s.ready.notify_one();
        if dropped {
            s.metrics.drop_one(QUEUE_FULL);
            if let Some(suppressed) = s.log.allow(()) {
                tracing::warn!(
                    ?lane,
                    capacity = s.capacity[l],
                    suppressed,
                    "the view falls behind its inputs: dropping its oldest queued message"
                );
            }
        }
        dropped
    }
}

impl<T> Outlet<T> {
    /// The next message (from the lanes in turn), waiting up to `timeout`; `Err(())` once
    /// closed and empty.
    pub(crate) fn next(&self, timeout: Duration) -> Result<Option<T>, ()> {
        let s = &self.0;
        let st = s.state.lock().unwrap_or_else(|p| p.into_inner());
        let (mut st, _) = s
            .ready
            .wait_timeout_while(st, timeout, |st| st.lanes.iter().all(VecDeque::is_empty) && !st.closed)
            .unwrap_or_else(|p| p.into_inner());
        let first = 1 - st.last;
        for l in [first, 1 - first] {
            if let Some(item) = st.lanes[l].pop_front() {
                st.last = l;
                return Ok(Some(item));
            }
        }
        if st.closed { Err(()) } else { Ok(None) }
    }

    /// Closes the queue: offers are refused from now on, the consumer ends once it is empty.
    pub(crate) fn close(&self) {
        self.0.state.lock().unwrap_or_else(|p| p.into_inner()).closed = true;
        self.0.ready.notify_all();
    }
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]

    use super::*;

    fn metrics() -> ViewMetrics {
        ViewMetrics::register(&mut prometheus_client::registry::Registry::default())
    }

    #[test]
    fn a_full_queue_drops_its_oldest_and_counts_each_drop() {
        let m = metrics();
        let (tx, rx) = bounded::<u32>(3, 1, m.clone());
        // Nobody reads: the producer never waits, and keeps the newest three.
        let dropped: Vec<bool> = (0..10).map(|i| tx.offer(Lane::Messages, i)).collect();
        assert_eq!(dropped, [false, false, false, true, true, true, true, true, true, true]);
        assert_eq!(m.dropped(QUEUE_FULL), 7);
        // The frames' lane has its own bound: the second frame pushes out the first.
        assert!(!tx.offer(Lane::Frames, 100));
        assert!(tx.offer(Lane::Frames, 101));
        assert_eq!(m.dropped(QUEUE_FULL), 8);
        // Taken in turn from the lanes.
        let got: Vec<u32> = std::iter::from_fn(|| rx.next(Duration::ZERO).unwrap()).collect();
        assert_eq!(got, [101, 7, 8, 9]);
        // Drained: room again, nothing more dropped.
        assert!(!tx.offer(Lane::Messages, 10));
        assert_eq!(m.dropped(QUEUE_FULL), 8);
    }

    #[test]
    fn a_closed_queue_drains_then_ends_and_refuses_offers() {
        let (tx, rx) = bounded::<u32>(4, 1, metrics());
        tx.offer(Lane::Messages, 1);
        rx.close();
        assert!(!tx.offer(Lane::Messages, 2));
        assert_eq!(rx.next(Duration::ZERO), Ok(Some(1)));
        assert_eq!(rx.next(Duration::from_secs(5)), Err(()));
    }

    #[test]
    fn a_waiting_consumer_wakes_on_an_offer() {
        let (tx, rx) = bounded::<u32>(4, 1, metrics());
        let t = std::thread::spawn(move || rx.next(Duration::from_secs(30)));
        std::thread::sleep(Duration::from_millis(50));
        tx.offer(Lane::Frames, 5);
        assert_eq!(t.join().unwrap(), Ok(Some(5)));
    }
}
