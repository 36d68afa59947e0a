//! Rate-limited logging for per-sample problems: a stream of bad inputs (one per frame, 30 a
//! second per robot) must not flood the log, but the first of them must be seen at once and
//! none may vanish without a trace. Counting is the metrics' job; the log says what happened
//! and how many times since it last said so.
//!
//! ```
//! use wmwatch_runtime::log_limit::LogLimit;
//! let limit = LogLimit::every(std::time::Duration::from_secs(10));
//! for step in 0..100 {
//!     if let Some(suppressed) = limit.allow(("robot-1", "wrong_size")) {
//!         // Once per 10 s per key; `suppressed` says how many were held back before this one.
//!         eprintln!("dropping frame {step} (and {suppressed} more since the last line)");
//!     }
//! }
//! ```

use std::collections::HashMap;
use std::hash::Hash;
use std::sync::Mutex;
use std::time::{Duration, Instant};

/// The most keys kept; past it the table starts afresh (a key then logs at once again).
const MAX_KEYS: usize = 4096;

/// Lets one line per key through per interval, and counts the lines it holds back.
#[derive(Debug)]
pub struct LogLimit<K> {
    interval: Duration,
    // key -> (when it last logged, lines held back since)
    seen: Mutex<HashMap<K, (Instant, u64)>>,
}

impl<K: Hash + Eq> LogLimit<K> {
    /// One line per key per `interval`.
    pub fn every(interval: Duration) -> Self {
        Self { interval, seen: Mutex::new(HashMap::new()) }
    }

    /// `Some(held back since the last line of this key)` when a line may be logged now.
    pub fn allow(&self, key: K) -> Option<u64> {
        self.allow_at(key, Instant::now())
    }

    /// [`allow`](Self::allow) at a given time (for tests and callers that have the time).
    pub fn allow_at(&self, key: K, now: Instant) -> Option<u64> {
        let mut seen = self.seen.lock().unwrap_or_else(|p| p.into_inner());
        if seen.len() >= MAX_KEYS && !seen.contains_key(&key) {
            seen.clear();
        }
        match seen.get_mut(&key) {
            Some((last, held)) if now.saturating_duration_since(*last) < self.interval => {
                *held += 1;
                None
            }
            Some((last, held)) => {
                *last = now;
                Some(std::mem::take(held))
            }
            None => {
                seen.insert(key, (now, 0));
                Some(0)
            }
        }
    }
}

/// The interval the services use for per-sample warnings.
pub const PER_SAMPLE_INTERVAL: Duration = Duration::from_secs(10);

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn one_line_per_key_per_interval_with_the_count_held_back() {
        let limit = LogLimit::every(Duration::from_secs(10));
        let t0 = Instant::now();
        let at = |s: u64| t0 + Duration::from_secs(s);
        assert_eq!(limit.allow_at("a", at(0)), Some(0));
        // Another key is not held back by the first.
        assert_eq!(limit.allow_at("b", at(1)), Some(0));
        for s in 1..10 {
            assert_eq!(limit.allow_at("a", at(s)), None, "{s}");
        }
        // At the interval: through, with the nine held back.
        assert_eq!(limit.allow_at("a", at(10)), Some(9));
        assert_eq!(limit.allow_at("a", at(11)), None);
        assert_eq!(limit.allow_at("a", at(25)), Some(1));
        assert_eq!(limit.allow_at("b", at(25)), Some(0));
    }

    #[test]
    fn the_table_is_bounded() {
        let limit = LogLimit::every(Duration::from_secs(3600));
        let t = Instant::now();
        for k in 0..MAX_KEYS + 10 {
            assert_eq!(limit.allow_at(k, t), Some(0));
        }
        assert!(limit.seen.lock().unwrap().len() <= MAX_KEYS);
    }
}
