//! The robot's clock seen from this host: how far message stamps are behind their receipt.
//!
//! Header stamps are the robot's clock (wall time on a real robot, possibly simulated time).
//! The step clock needs a watermark in that clock ("every message stamped up to here has
//! arrived") and header-less messages need a stamp in it; both come from the **transit**
//! `receive time - stamp` of recent messages. Its minimum over a sliding window is the
//! fastest path (clock offset plus the least latency), so `now - min transit` is the robot's
//! "now" as seen here, at the latest.

use std::collections::VecDeque;

/// How long a transit sample counts towards the minimum.
const WINDOW_NS: u64 = 10_000_000_000;

/// A transit this far from the window's minimum means one of the clocks jumped (a robot's
/// simulated time restarting, a clock being set): the step clock starts again.
pub(crate) const JUMP_NS: i128 = 10_000_000_000;

/// Sliding-window minimum of `receive - stamp`.
#[derive(Debug, Default)]
pub(crate) struct Transit {
    // (receive ns, transit ns), transits increasing from front to back (a monotonic queue).
    window: VecDeque<(u64, i128)>,
}

impl Transit {
    /// Notes one message; returns its transit.
    pub fn note(&mut self, recv_ns: u64, stamp_ns: u64) -> i128 {
        let d = recv_ns as i128 - stamp_ns as i128;
        while self.window.back().is_some_and(|&(_, b)| b >= d) {
            self.window.pop_back();
        }
        self.window.push_back((recv_ns, d));
        while self.window.front().is_some_and(|&(r, _)| r + WINDOW_NS < recv_ns) {
            self.window.pop_front();
        }
        d
    }

    /// The minimum transit of the window, once a message has been noted.
    pub fn min(&self) -> Option<i128> {
        self.window.front().map(|&(_, d)| d)
    }

    /// `t` (this host's clock) in the robot's clock, at the latest.
    pub fn to_robot(&self, t_ns: u64) -> Option<u64> {
        self.min().map(|d| (t_ns as i128 - d).clamp(0, u64::MAX as i128) as u64)
    }

    /// Whether a message of transit `d` says a clock jumped.
    pub fn is_jump(&self, d: i128) -> bool {
        self.min().is_some_and(|m| (d - m).abs() > JUMP_NS)
    }

    /// Forgets everything (after a jump).
    pub fn reset(&mut self) {
        self.window.clear();
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const MS: u64 = 1_000_000;

    #[test]
    fn the_minimum_follows_the_window() {
        let mut t = Transit::default();
        assert_eq!(t.to_robot(5), None);
        // Robot clock 1000 s behind this host, latencies 30, 10, 20 ms.
        let off = 1_000_000 * MS;
        assert_eq!(t.note(off + 100 * MS, 70 * MS), off as i128 + 30 * MS as i128);
        t.note(off + 200 * MS, 190 * MS);
        t.note(off + 300 * MS, 280 * MS);
        assert_eq!(t.min(), Some(off as i128 + 10 * MS as i128));
        assert_eq!(t.to_robot(off + 400 * MS), Some(390 * MS));
        // 10 s later the 10 ms sample has left the window: 25 ms is the new minimum.
        t.note(off + 10_301 * MS, 10_276 * MS);
        assert_eq!(t.min(), Some(off as i128 + 25 * MS as i128));
        assert!(!t.is_jump(off as i128 + 9_000 * MS as i128));
        assert!(t.is_jump(off as i128 + 11_000 * MS as i128), "11 s off");
        assert!(t.is_jump(-(5 * MS as i128)), "the robot's clock went back 1000 s");
        t.reset();
        assert_eq!(t.min(), None);
    }
}
