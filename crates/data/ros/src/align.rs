//! The step clock: several timestamped streams (cameras at their rates, joint states, actions)
//! resampled onto one clock of `fps` steps per second.
//!
//! # The rule
//!
//! - **Step times**: `t_k = t0 + round(k × 1e9 / fps)` ns, `k = 0, 1, …`, where `t0` is the
//!   first time at which every stream has a message (the largest of the streams' first
//!   times).
//! - **Choice** per stream and step: [`AlignPolicy::Nearest`] takes the message whose time is
//!   nearest `t_k` (a tie goes to the earlier message); [`AlignPolicy::Last`] takes the last
//!   message at or before `t_k` (a zero-order hold).
//! - **Gaps**: if a stream's chosen message is more than `max_gap` from `t_k`, the step is not
//!   produced: [`StepClock::pop`] returns a [`Gap`] naming the step, its time and every such
//!   stream. Nothing is filled in.
//! - **End**: after [`StepClock::finish`], steps run while `t_k` is at most the earliest of
//!   the streams' last message times (the recording ends when its first stream ends).
//!
//! Worked example, `fps = 10`, `Nearest`, `max_gap = 60 ms`: a camera at 0, 66, 133, 200, 266
//! ms and joint states every 20 ms from 10 to 230 ms. `t0 = 10` ms (the camera has a message at
//! 0, the joints first at 10), so `t_1 = 110`, `t_2 = 210` ms, and the clock ends at 230 ms (the
//! joints' last message), so there are 3 steps. Step 0 takes camera 0 (10 ms away) and joints
//! 10; step 1 takes camera 133 (23 ms; 66 is 44 ms away) and joints 110; step 2 takes camera
//! 200 and joints 210. Under `Last`, step 1 takes camera 66 (44 ms old).
//!
//! # Latency
//!
//! A step is produced once it is decided: for each stream a message at or after `t_k` has
//! been pushed (under either policy: until then a message nearer `t_k`, or a later one still
//! at or before `t_k`, may come). Live, that is one message period of the slowest stream after
//! `t_k`. A live source can also call [`StepClock::watermark`] with "every message stamped up
//! to here has been pushed" (e.g. now minus the transport's latency bound): `Last` is then
//! decided at `t_k`, `Nearest` at `t_k` plus the distance to the last earlier message (at most
//! `max_gap`), and a stream that has gone silent produces gaps instead of stalling the clock.
//!
//! # Memory
//!
//! Each stream keeps the last message at or before the next step time and everything after;
//! older ones are dropped as steps are popped. Before `t0` (some stream has no message yet),
//! the started streams keep what they receive after the latest first time, unless a watermark
//! bounds `t0` from below. Values are cloned into each step that chooses
//! them (a slow camera's frame is chosen by several steps): wrap large values in an `Arc`.

use std::collections::VecDeque;
use std::time::Duration;

/// Which message a step takes from each stream.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum AlignPolicy {
    /// The message nearest the step time (ties: the earlier).
    #[default]
    Nearest,
    /// The last message at or before the step time.
    Last,
}

impl std::str::FromStr for AlignPolicy {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        match s {
            "nearest" => Ok(Self::Nearest),
            "last" => Ok(Self::Last),
            _ => Err(format!("alignment policy {s:?}: expected nearest or last")),
        }
    }
}

impl std::fmt::Display for AlignPolicy {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            Self::Nearest => "nearest",
            Self::Last => "last",
        })
    }
}

/// A step: one value per stream, in the order of the stream names.
#[derive(Debug, Clone, PartialEq)]
pub struct Step<T> {
    /// Step index `k` on the clock (gaps leave holes in the sequence).
    pub index: u64,
    /// `t_k` in ns.
    pub time_ns: u64,
    /// The chosen value of each stream.
    pub values: Vec<T>,
    /// The time of each chosen message, ns.
    pub stamps_ns: Vec<u64>,
}

/// A step that was skipped because a stream had no message within `max_gap`.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Gap {
    /// Step index `k`.
    pub index: u64,
    /// `t_k` in ns.
    pub time_ns: u64,
    /// The streams that had no message near enough (at least one).
    pub streams: Vec<GapStream>,
}

/// One stream's part of a [`Gap`].
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct GapStream {
    /// Index of the stream.
    pub stream: usize,
    /// Its name (the topic).
    pub name: String,
    /// Time of the message the policy chose, ns.
    pub message_ns: u64,
    /// `|message_ns - t_k|`, ns.
    pub distance_ns: u64,
}

impl std::fmt::Display for Gap {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "step {} at {:.3} s: ", self.index, self.time_ns as f64 / 1e9)?;
        for (i, s) in self.streams.iter().enumerate() {
            let sep = if i == 0 { "" } else { "; " };
            write!(
                f,
                "{sep}{} has no message within the max gap (nearest {:.3} s away)",
                s.name,
                s.distance_ns as f64 / 1e9
            )?;
        }
        Ok(())
    }
}

/// A clock that cannot be built.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[non_exhaustive]
pub enum ClockError {
    /// No streams.
    #[error("the step clock needs at least one stream")]
    NoStreams,
    /// `fps` is not a positive finite number.
    #[error("fps {fps} is not a positive number")]
    Fps {
        /// The rate given.
        fps: f64,
    },
}

/// A message the clock refuses.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[non_exhaustive]
pub enum PushError {
    /// No stream of this index.
    #[error("no stream {stream} (the clock has {streams})")]
    UnknownStream {
        /// The index given.
        stream: usize,
        /// How many there are.
        streams: usize,
    },
    /// Older than the stream's previous message (streams must be pushed in time order).
    #[error("{name}: message at {t_ns} ns is older than the previous one at {newest_ns} ns")]
    OutOfOrder {
        /// The stream.
        name: String,
        /// Its time.
        t_ns: u64,
        /// The stream's newest time.
        newest_ns: u64,
    },
    /// At or before a watermark already given, or after [`StepClock::finish`].
    #[error("{name}: message at {t_ns} ns arrived after the clock was told it was complete up to {until_ns} ns")]
    Late {
        /// The stream.
        name: String,
        /// Its time.
        t_ns: u64,
        /// The watermark (`u64::MAX` after finish).
        until_ns: u64,
    },
}

#[derive(Debug)]
struct Stream<T> {
    name: String,
    queue: VecDeque<(u64, T)>,
    first: Option<u64>,
}

impl<T> Stream<T> {
    fn newest(&self) -> Option<u64> {
        self.queue.back().map(|m| m.0)
    }

    /// Index of the last message at or before `t`.
    fn last_le(&self, t: u64) -> Option<usize> {
        self.queue.partition_point(|m| m.0 <= t).checked_sub(1)
    }

    /// Drops messages that no step at or after `t` can choose: all but the last one at or
    /// before `t`.
    fn prune(&mut self, t: u64) {
        while self.queue.len() >= 2 && self.queue[1].0 <= t {
            self.queue.pop_front();
        }
    }
}

/// Resamples streams onto one step clock (see the module docs for the rule).
#[derive(Debug)]
pub struct StepClock<T> {
    streams: Vec<Stream<T>>,
    fps: f64,
    policy: AlignPolicy,
    max_gap_ns: u64,
    t0: Option<u64>,
    next_k: u64,
    watermark: Option<u64>,
    end: Option<u64>,
    finished: bool,
}

impl<T: Clone> StepClock<T> {
    /// A clock over streams named `streams` (e.g. the topics), at `fps` steps per second.
    pub fn new(streams: Vec<String>, fps: f64, policy: AlignPolicy, max_gap: Duration) -> Result<Self, ClockError> {
        if streams.is_empty() {
            return Err(ClockError::NoStreams);
        }
        if !(fps.is_finite() && fps > 0.0) {
            return Err(ClockError::Fps { fps });
        }
        Ok(Self {
            streams: streams.into_iter().map(|name| Stream { name, queue: VecDeque::new(), first: None }).collect(),
            fps,
            policy,
            max_gap_ns: u64::try_from(max_gap.as_nanos()).unwrap_or(u64::MAX),
            t0: None,
            next_k: 0,
            watermark: None,
            end: None,
            finished: false,
        })
    }

    /// The stream names, in order.
    pub fn names(&self) -> impl Iterator<Item = &str> {
        self.streams.iter().map(|s| s.name.as_str())
    }

    /// `t0`, once every stream has a message.
    pub fn t0(&self) -> Option<u64> {
        self.t0
    }

    /// The policy.
    pub fn policy(&self) -> AlignPolicy {
        self.policy
    }

    /// `t_k` for this clock, once `t0` is known.
    pub fn step_time(&self, k: u64) -> Option<u64> {
        self.t0.map(|t0| t0 + (k as f64 * 1e9 / self.fps).round() as u64)
    }

    /// Messages held, over all streams.
    pub fn queued(&self) -> usize {
        self.streams.iter().map(|s| s.queue.len()).sum()
    }

    /// Adds stream `stream`'s message at `t_ns`. Each stream's messages must come in time
    /// order (equal times are kept, the later pushed counting as later).
    pub fn push(&mut self, stream: usize, t_ns: u64, value: T) -> Result<(), PushError> {
        let streams = self.streams.len();
        let until = if self.finished { Some(u64::MAX) } else { self.watermark };
        let s = self.streams.get_mut(stream).ok_or(PushError::UnknownStream { stream, streams })?;
        if let Some(until_ns) = until.filter(|&w| t_ns <= w) {
            return Err(PushError::Late { name: s.name.clone(), t_ns, until_ns });
        }
        if let Some(newest_ns) = s.newest().filter(|&n| t_ns < n) {
            return Err(PushError::OutOfOrder { name: s.name.clone(), t_ns, newest_ns });
        }
        s.queue.push_back((t_ns, value));
        s.first.get_or_insert(t_ns);
        self.before_t0();
        Ok(())
    }

    /// Until `t0` is known: sets it once every stream has a message, else drops what no step
    /// can choose (t0 is at least every first time seen, and after the watermark).
    fn before_t0(&mut self) {
        if self.t0.is_some() {
            return;
        }
        let latest_first = self.streams.iter().filter_map(|s| s.first).max();
        let bound = if self.streams.iter().all(|s| s.first.is_some()) {
            self.t0 = latest_first;
            latest_first
        } else {
            latest_first.max(self.watermark)
        };
        if let Some(bound) = bound {
            for s in &mut self.streams {
                s.prune(bound);
            }
        }
    }

    /// Promises that every message stamped at or before `t_ns` has been pushed (live sources;
    /// see the module docs). Later pushes at or before it are refused as [`PushError::Late`].
    pub fn watermark(&mut self, t_ns: u64) {
        self.watermark = Some(self.watermark.map_or(t_ns, |w| w.max(t_ns)));
        self.before_t0();
    }

    /// No more messages: the remaining steps up to the earliest of the streams' last message
    /// times become ready.
    pub fn finish(&mut self) {
        self.finished = true;
        self.end =
            self.streams.iter().map(Stream::newest).collect::<Option<Vec<u64>>>().and_then(|v| v.into_iter().min());
    }

    /// Whether stream `s`'s choice for `t` can no longer change.
    fn decided(&self, s: &Stream<T>, t: u64) -> bool {
        if self.finished || s.newest().is_some_and(|n| n >= t) {
            return true;
        }
        let Some(w) = self.watermark else { return false };
        match self.policy {
            AlignPolicy::Last => w >= t,
            AlignPolicy::Nearest => {
                let back = s.last_le(t).map_or(u64::MAX, |i| t - s.queue[i].0);
                w >= t.saturating_add(back.min(self.max_gap_ns))
            }
        }
    }

    /// Index of the message the policy chooses for `t` (`t >= t0`, so one at or before `t`
    /// exists).
    fn choose(&self, s: &Stream<T>, t: u64) -> usize {
        let le = s.last_le(t).expect("every stream has a message at or before t0");
        match self.policy {
            AlignPolicy::Last => le,
            AlignPolicy::Nearest => match s.queue.get(le + 1) {
                Some(next) if next.0 - t < t - s.queue[le].0 => le + 1,
                _ => le,
            },
        }
    }

    /// The next step if it is decided: `Some(Ok(step))`, `Some(Err(gap))` for a skipped step,
    /// `None` until more messages come (or, after [`StepClock::finish`], at the end).
    pub fn pop(&mut self) -> Option<Result<Step<T>, Gap>> {
        let k = self.next_k;
        let t = self.step_time(k)?;
        if self.finished && self.end.is_none_or(|end| t > end) {
            return None;
        }
        if !self.streams.iter().all(|s| self.decided(s, t)) {
            return None;
        }
        let mut gaps = Vec::new();
        let mut picks = Vec::with_capacity(self.streams.len());
        for (i, s) in self.streams.iter().enumerate() {
            let at = self.choose(s, t);
            let message_ns = s.queue[at].0;
            let distance_ns = message_ns.abs_diff(t);
            if distance_ns > self.max_gap_ns {
                gaps.push(GapStream { stream: i, name: s.name.clone(), message_ns, distance_ns });
            }
            picks.push(at);
        }
        let out = if gaps.is_empty() {
            Ok(Step {
                index: k,
                time_ns: t,
                values: self.streams.iter().zip(&picks).map(|(s, &at)| s.queue[at].1.clone()).collect(),
                stamps_ns: self.streams.iter().zip(&picks).map(|(s, &at)| s.queue[at].0).collect(),
            })
        } else {
            Err(Gap { index: k, time_ns: t, streams: gaps })
        };
        self.next_k += 1;
        if let Some(next) = self.step_time(self.next_k) {
            for s in &mut self.streams {
                s.prune(next);
            }
        }
        Some(out)
    }
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)] // tests fail loudly
    use super::*;

    const MS: u64 = 1_000_000;

    fn clock(n: usize, fps: f64, policy: AlignPolicy, gap_ms: u64) -> StepClock<u64> {
        let names = (0..n).map(|i| format!("/s{i}")).collect();
        StepClock::new(names, fps, policy, Duration::from_millis(gap_ms)).unwrap()
    }

    fn drain(c: &mut StepClock<u64>) -> Vec<Result<Step<u64>, Gap>> {
        std::iter::from_fn(|| c.pop()).collect()
    }

    /// The worked example of the module docs, value = message time in ms.
    fn worked_example(policy: AlignPolicy) -> Vec<Vec<u64>> {
        let mut c = clock(2, 10.0, policy, 60);
        let mut cam = vec![0, 66, 133, 200, 266];
        let mut joints: Vec<u64> = (0..12).map(|i| 10 + 20 * i).collect();
        // Interleave by time, as a bag or a live feed would.
        let mut all: Vec<(usize, u64)> =
            cam.drain(..).map(|t| (0, t)).chain(joints.drain(..).map(|t| (1, t))).collect();
        all.sort_by_key(|m| m.1);
        let mut steps = Vec::new();
        for (s, t) in all {
            c.push(s, t * MS, t).unwrap();
            while let Some(step) = c.pop() {
                steps.push(step.unwrap().values);
            }
        }
        c.finish();
        steps.extend(drain(&mut c).into_iter().map(|s| s.unwrap().values));
        assert_eq!(c.t0(), Some(10 * MS));
        steps
    }

    #[test]
    fn the_worked_example_by_hand() {
        assert_eq!(worked_example(AlignPolicy::Nearest), [[0, 10], [133, 110], [200, 210]]);
        assert_eq!(worked_example(AlignPolicy::Last), [[0, 10], [66, 110], [200, 210]]);
    }

    #[test]
    fn nearest_waits_for_a_message_past_the_step() {
        let mut c = clock(1, 10.0, AlignPolicy::Nearest, 1000);
        c.push(0, 0, 0).unwrap();
        assert_eq!(c.pop().unwrap().unwrap().time_ns, 0);
        c.push(0, 90 * MS, 90).unwrap();
        assert!(c.pop().is_none(), "100 ms is not decided before a message at or after it");
        c.push(0, 120 * MS, 120).unwrap();
        let s = c.pop().unwrap().unwrap();
        assert_eq!((s.index, s.time_ns, s.values[0]), (1, 100 * MS, 90));
        // A tie goes to the earlier message: 190 and 210 around 200.
        c.push(0, 190 * MS, 190).unwrap();
        c.push(0, 210 * MS, 210).unwrap();
        assert_eq!(c.pop().unwrap().unwrap().values, [190]);
    }

    #[test]
    fn a_silent_stream_gives_gaps_naming_it() {
        // /s0 at 100 Hz for 0..2 s; /s1 at 50 Hz but silent in [0.5, 1.5) s.
        let run = |policy| {
            let mut c = clock(2, 10.0, policy, 100);
            for i in 0..200u64 {
                c.push(0, i * 10 * MS, i).unwrap();
                if i % 2 == 0 && !(50..150).contains(&i) {
                    c.push(1, i * 10 * MS, i).unwrap();
                }
            }
            c.finish();
            drain(&mut c)
        };
        let out = run(AlignPolicy::Nearest);
        // Steps at 0.0, 0.1, ..., 1.9 s (ends at s1's last message, 1.98 s): 20 steps. Nearest
        // s1 message to t: 0.48 or 1.5; more than 100 ms away for t in (0.58, 1.4) -> 0.6 .. 1.3
        // (8 steps).
        assert_eq!(out.len(), 20);
        let gaps: Vec<&Gap> = out.iter().filter_map(|r| r.as_ref().err()).collect();
        assert_eq!(gaps.iter().map(|g| g.index).collect::<Vec<_>>(), (6..=13).collect::<Vec<_>>());
        assert!(gaps.iter().all(|g| g.streams.len() == 1 && g.streams[0].name == "/s1"));
        assert_eq!(gaps[0].streams[0].message_ns, 480 * MS);
        assert!(gaps[0].to_string().contains("/s1 has no message within the max gap"), "{}", gaps[0]);
        // Under Last the hold grows from 0.48 s: gaps for t - 0.48 > 0.1, t in 0.6 .. 1.4.
        let gaps: Vec<u64> = run(AlignPolicy::Last).into_iter().filter_map(|r| r.err()).map(|g| g.index).collect();
        assert_eq!(gaps, (6..=14).collect::<Vec<_>>());
    }

    #[test]
    fn t0_is_when_every_stream_has_a_message_and_memory_stays_bounded() {
        let mut c = clock(2, 20.0, AlignPolicy::Last, 1000);
        for i in 0..1000u64 {
            c.push(0, i * MS, i).unwrap();
        }
        assert!(c.pop().is_none());
        assert_eq!(c.queued(), 1000, "without a watermark t0 could still be 0");
        c.watermark(999 * MS);
        assert_eq!(c.queued(), 1, "t0 is after 999 ms: only the newest message can matter");
        c.push(1, 1000 * MS, 7).unwrap();
        assert_eq!(c.t0(), Some(1000 * MS));
        for i in 0..10_000u64 {
            c.push(1, (1001 + i) * MS, i).unwrap();
            c.push(0, (1000 + i) * MS, i).unwrap();
            while c.pop().is_some() {}
            assert!(c.queued() < 200, "{}", c.queued());
        }
    }

    #[test]
    fn watermark_decides_steps_without_later_messages() {
        let mut c = clock(2, 10.0, AlignPolicy::Last, 150);
        c.push(0, 0, 0).unwrap();
        c.push(1, 0, 0).unwrap();
        assert!(c.pop().unwrap().is_ok());
        c.push(0, 100 * MS, 1).unwrap();
        c.push(1, 50 * MS, 1).unwrap();
        assert!(c.pop().is_none(), "/s1 might still send something before 100 ms");
        c.watermark(100 * MS);
        assert_eq!(c.pop().unwrap().unwrap().values, [1, 1]);
        // /s1 goes silent; the watermark moves on: 200 ms is a hold of 150 ms (allowed), 300
        // ms a gap naming /s1.
        c.push(0, 200 * MS, 2).unwrap();
        c.push(0, 300 * MS, 3).unwrap();
        c.watermark(300 * MS);
        assert_eq!(c.pop().unwrap().unwrap().values, [2, 1]);
        let g = c.pop().unwrap().unwrap_err();
        assert_eq!((g.index, g.streams[0].name.as_str()), (3, "/s1"));
        assert!(matches!(c.push(1, 250 * MS, 9), Err(PushError::Late { .. })));
    }

    #[test]
    fn bad_input_is_refused() {
        let mut c = clock(1, 10.0, AlignPolicy::Nearest, 10);
        c.push(0, 5, 0).unwrap();
        assert!(matches!(c.push(0, 4, 0), Err(PushError::OutOfOrder { newest_ns: 5, .. })));
        assert!(matches!(c.push(3, 9, 0), Err(PushError::UnknownStream { stream: 3, streams: 1 })));
        c.push(0, 5, 1).unwrap();
        assert_eq!(c.pop().unwrap().unwrap().values, [1], "equal times: the later pushed is the later");
        assert!(StepClock::<u8>::new(vec![], 1.0, AlignPolicy::Last, Duration::ZERO).is_err());
        assert!(StepClock::<u8>::new(vec!["a".into()], 0.0, AlignPolicy::Last, Duration::ZERO).is_err());
        assert!("nearest".parse::<AlignPolicy>().is_ok() && "next".parse::<AlignPolicy>().is_err());
    }
}
