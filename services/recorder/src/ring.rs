//! The ring buffers: each robot's last seconds of frames and scores, in memory bounded for the
//! whole host, apart from any I/O.
//!
//! A robot's ring keeps what a clip may need: `keep` seconds of capture time behind its newest
//! frame (the clip's `pre_s + post_s` and some slack). All robots together hold at most
//! `limit_bytes` of frames; past it the host's oldest frame goes first, whichever robot's it
//! is, and the robot remembers up to when it lost frames (a clip reaching back there is marked
//! incomplete).

use std::collections::{HashMap, VecDeque};
use std::sync::Arc;

use wmwatch_clip::{ClipFrame, ClipScore};
use wmwatch_proto::shm::FrameShape;

/// One received frame, copied out of shared memory.
#[derive(Debug, Clone, PartialEq)]
pub struct StoredFrame {
    /// Episode.
    pub episode: String,
    /// The frame (step, capture time, views, state, action).
    pub frame: ClipFrame,
    /// Width, height, views, state and action dimensions.
    pub shape: FrameShape,
}

impl StoredFrame {
    /// Memory it holds, bytes (pixels, vectors and a fixed overhead).
    pub fn bytes(&self) -> u64 {
        let f = &self.frame;
        let pixels: usize = f.images.iter().map(Vec::len).sum();
        (pixels + 4 * (f.state.len() + f.action.len()) + self.episode.len() + 128) as u64
    }
}

/// One score sample with the rules' statistics, and its episode.
#[derive(Debug, Clone, PartialEq)]
pub struct StoredScore {
    /// Episode.
    pub episode: String,
    /// Model hash.
    pub model: u64,
    /// Scores and statistics.
    pub score: ClipScore,
}

#[derive(Debug, Default)]
struct RobotRing {
    frames: VecDeque<Arc<StoredFrame>>,
    scores: VecDeque<StoredScore>,
    /// Capture time of the first frame this ring ever held.
    first_ns: Option<u64>,
    /// Capture time of the newest frame no longer held (by age or by the memory bound).
    lost_until_ns: Option<u64>,
}

/// What was cut for a clip.
#[derive(Debug, Clone)]
pub struct Cut {
    /// The frames of the alarm's episode in the window, by capture time.
    pub frames: Vec<Arc<StoredFrame>>,
    /// The scores of that episode in the window.
    pub scores: Vec<StoredScore>,
    /// Whether nothing of the window before the alarm was missing (neither evicted for memory
    /// nor from before the ring started, unless the episode itself began inside the window).
    pub complete_before: bool,
    /// Whether frames reach `post` past the alarm.
    pub complete_after: bool,
}

/// Every robot's ring of one host.
#[derive(Debug)]
pub struct Rings {
    robots: HashMap<String, RobotRing>,
    bytes: u64,
    limit_bytes: u64,
    keep_ns: u64,
    evicted_memory: u64,
}

impl Rings {
    /// Rings keeping `keep_s` seconds per robot in at most `limit_bytes` in all.
    pub fn new(keep_s: f64, limit_bytes: u64) -> Self {
        Self { robots: HashMap::new(), bytes: 0, limit_bytes, keep_ns: (keep_s * 1e9) as u64, evicted_memory: 0 }
    }

    /// Bytes held.
    pub fn bytes(&self) -> u64 {
        self.bytes
    }

    /// Frames evicted by the memory bound so far.
    pub fn evicted_for_memory(&self) -> u64 {
        self.evicted_memory
    }

    /// Capture time of `robot`'s newest frame.
    pub fn newest_ns(&self, robot: &str) -> Option<u64> {
        self.robots.get(robot)?.frames.back().map(|f| f.frame.capture_time_ns)
    }

    /// Capture time of the frame of `robot`'s newest score.
    pub fn newest_score_ns(&self, robot: &str) -> Option<u64> {
        self.robots.get(robot)?.scores.back().map(|s| s.score.capture_time_ns)
    }

    /// Frames held for `robot`.
    pub fn frames_of(&self, robot: &str) -> usize {
        self.robots.get(robot).map_or(0, |r| r.frames.len())
    }

    /// Score samples held for `robot`.
    pub fn scores_of(&self, robot: &str) -> usize {
        self.robots.get(robot).map_or(0, |r| r.scores.len())
    }

    /// Takes a frame; drops what is older than the window behind it, then, while the host is
    /// over its memory, its oldest frames. Returns whether `robot` is new here.
    pub fn push_frame(&mut self, robot: &str, frame: StoredFrame) -> bool {
        let new = !self.robots.contains_key(robot);
        let now = frame.frame.capture_time_ns;
        let ring = self.robots.entry(robot.to_string()).or_default();
        ring.first_ns.get_or_insert(now);
        let cutoff = now.saturating_sub(self.keep_ns);
        while ring.frames.front().is_some_and(|f| f.frame.capture_time_ns < cutoff) {
            let f = ring.frames.pop_front().expect("checked");
            ring.lost_until_ns = Some(f.frame.capture_time_ns);
            self.bytes -= f.bytes();
        }
        while ring.scores.front().is_some_and(|s| s.score.capture_time_ns < cutoff) {
            ring.scores.pop_front();
        }
        self.bytes += frame.bytes();
        ring.frames.push_back(Arc::new(frame));
        while self.bytes > self.limit_bytes {
            // The host's oldest frame, whichever robot's (a scan over robots: tens, not more).
            let Some(oldest) = self
                .robots
                .iter_mut()
                .filter(|(_, r)| !r.frames.is_empty())
                .min_by_key(|(_, r)| r.frames.front().map(|f| f.frame.capture_time_ns))
                .map(|(_, r)| r)
            else {
                break;
            };
            let f = oldest.frames.pop_front().expect("not empty");
            oldest.lost_until_ns = Some(f.frame.capture_time_ns);
            self.bytes -= f.bytes();
            self.evicted_memory += 1;
        }
        new
    }

    /// Takes a score sample of a robot of this host (others' are ignored: `false`).
    pub fn push_score(&mut self, robot: &str, score: StoredScore) -> bool {
        let Some(ring) = self.robots.get_mut(robot) else { return false };
        let newest = score.score.capture_time_ns;
        ring.scores.push_back(score);
        // The same window as the frames', behind the newest of either (a robot whose frames
        // stopped keeps no more than its window of scores either).
        let newest = ring.frames.back().map_or(newest, |f| f.frame.capture_time_ns.max(newest));
        let cutoff = newest.saturating_sub(self.keep_ns);
        while ring.scores.front().is_some_and(|s| s.score.capture_time_ns < cutoff) {
            ring.scores.pop_front();
        }
        true
    }

    /// The frames and scores of `episode` with capture times in `[at - pre, at + post]`.
    pub fn cut(&self, robot: &str, episode: &str, at_ns: u64, pre_ns: u64, post_ns: u64) -> Cut {
        let (from, to) = (at_ns.saturating_sub(pre_ns), at_ns.saturating_add(post_ns));
        let Some(ring) = self.robots.get(robot) else {
            return Cut { frames: Vec::new(), scores: Vec::new(), complete_before: false, complete_after: false };
        };
        let inside = |t: u64| (from..=to).contains(&t);
        let frames: Vec<Arc<StoredFrame>> =
            ring.frames.iter().filter(|f| f.episode == episode && inside(f.frame.capture_time_ns)).cloned().collect();
        let scores =
            ring.scores.iter().filter(|s| s.episode == episode && inside(s.score.capture_time_ns)).cloned().collect();
        let episode_began_inside = frames.first().is_some_and(|f| f.frame.step == 0);
        let lost = ring.lost_until_ns.is_some_and(|t| t >= from);
        let started_late = ring.first_ns.is_some_and(|t| t > from);
        let complete_before = !frames.is_empty() && (episode_began_inside || (!lost && !started_late));
        let complete_after = ring.frames.back().is_some_and(|f| f.frame.capture_time_ns >= to);
        Cut { frames, scores, complete_before, complete_after }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const MS: u64 = 1_000_000;

    fn frame(episode: &str, step: u64, t_ms: u64, pixels: usize) -> StoredFrame {
        StoredFrame {
            episode: episode.into(),
            frame: ClipFrame {
                step,
                capture_time_ns: t_ms * MS,
                images: vec![vec![step as u8; pixels]],
                state: vec![0.0; 2],
                action: vec![0.0; 2],
            },
            shape: FrameShape { width: 1, height: 1, views: 1, state_dim: 2, action_dim: 2 },
        }
    }

    fn score(episode: &str, step: u64, t_ms: u64) -> StoredScore {
        StoredScore {
            episode: episode.into(),
            model: 1,
            score: ClipScore {
                step,
                capture_time_ns: t_ms * MS,
                scores: vec![("s".into(), step as f64)],
                filtered: vec![],
            },
        }
    }

    #[test]
    fn a_robot_keeps_its_window_and_the_cut_takes_the_alarms_episode() {
        let mut r = Rings::new(2.0, 1 << 30);
        assert!(r.push_frame("a", frame("e1", 0, 1000, 10)));
        for step in 1..50u64 {
            assert!(!r.push_frame("a", frame("e1", step, 1000 + step * 100, 10)));
            r.push_score("a", score("e1", step, 1000 + step * 100));
        }
        // 2 s at 10 fps behind the newest (5.9 s): 3.9 s .. 5.9 s.
        assert_eq!(r.frames_of("a"), 21);
        assert!(!r.push_score("b", score("e1", 1, 1000)), "not a robot of this host");
        assert_eq!(r.scores_of("a"), 21, "scores keep the frames' window");
        assert_eq!(r.newest_score_ns("a"), Some(5_900 * MS));
        // Scores go on after the frames stopped: still no more than the window's.
        for step in 50..200u64 {
            r.push_score("a", score("e1", step, 1000 + step * 100));
        }
        assert_eq!(r.scores_of("a"), 21);
        // The same ring as before the extra scores, for the cuts.
        let mut r = {
            let mut fresh = Rings::new(2.0, 1 << 30);
            fresh.push_frame("a", frame("e1", 0, 1000, 10));
            for step in 1..50u64 {
                fresh.push_frame("a", frame("e1", step, 1000 + step * 100, 10));
                fresh.push_score("a", score("e1", step, 1000 + step * 100));
            }
            fresh
        };
        let c = r.cut("a", "e1", 5_000 * MS, 1_000 * MS, 500 * MS);
        assert_eq!(c.frames.first().unwrap().frame.step, 30);
        assert_eq!(c.frames.last().unwrap().frame.step, 45);
        assert_eq!(c.scores.len(), 16);
        assert!(c.complete_before && c.complete_after);
        // Asking further back than the window: incomplete before.
        let c = r.cut("a", "e1", 5_000 * MS, 3_000 * MS, 500 * MS);
        assert!(!c.complete_before, "frames before 3.9 s are gone");
        // Not yet 2 s after: incomplete after.
        assert!(!r.cut("a", "e1", 5_000 * MS, 1_000 * MS, 2_000 * MS).complete_after);
        // Another episode's frames are not in the cut.
        r.push_frame("a", frame("e2", 0, 6_000, 10));
        let c = r.cut("a", "e2", 6_000 * MS, 3_000 * MS, 0);
        assert_eq!(c.frames.len(), 1);
        assert!(c.complete_before, "the episode began inside the window");
    }

    #[test]
    fn the_memory_bound_holds_and_the_hosts_oldest_frames_go_first() {
        let one = frame("e", 0, 0, 1000).bytes();
        let mut r = Rings::new(1000.0, 10 * one);
        for step in 0..100u64 {
            // Robot b lags robot a by 50 ms: b's frames are the newer ones at each instant.
            r.push_frame("a", frame("e", step, step * 100, 1000));
            r.push_frame("b", frame("e", step, step * 100 + 50, 1000));
            assert!(r.bytes() <= 10 * one, "{} > {}", r.bytes(), 10 * one);
        }
        assert_eq!(r.frames_of("a") + r.frames_of("b"), 10);
        assert_eq!(r.frames_of("a"), 5);
        assert_eq!(r.evicted_for_memory(), 190);
        let c = r.cut("a", "e", 9_900 * MS, 2_000 * MS, 0);
        assert_eq!(c.frames.len(), 5);
        assert!(!c.complete_before, "evicted for memory within the window");
    }
}
