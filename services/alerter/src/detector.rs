//! The alarm logic, apart from any I/O: per robot and score, the paper's causal triangular
//! filter over the score stream, an alarm the first time the filtered score exceeds the
//! conformal threshold, and a clear once it has stayed at or below it for `clear_after`.

use std::borrow::Borrow;
use std::collections::HashMap;

use wmwatch_conformal::thresholds::Threshold;
use wmwatch_conformal::{AlarmChange, AlarmState, FilterSpec, TriangularFilter};
use wmwatch_proto::EpisodeId;
use wmwatch_proto::RobotKey;
use wmwatch_proto::messages::{Alarm, AlarmKind, ScoreSample};

/// One score of one sample, through its rule's filter.
#[derive(Debug, Clone, PartialEq)]
pub struct Filtered<'a> {
    /// The threshold (score name, alpha, window) it was judged by.
    pub rule: &'a Threshold,
    /// The rule's index in the detector's rules (for per-rule state kept beside the detector).
    pub index: usize,
    /// The filtered score.
    pub value: f64,
    /// An alarm raised or cleared by this sample, if any.
    pub change: Option<AlarmKind>,
}

#[derive(Debug)]
struct Track {
    episode: String,
    last_step: u64,
    filter: TriangularFilter,
    alarm: AlarmState,
}

impl Track {
    /// A fresh track at the start of `episode`: an empty filter, no alarm.
    fn new(episode: &str, step: u64, filter: FilterSpec) -> Self {
        Self {
            episode: episode.to_string(),
            last_step: step,
            filter: TriangularFilter::new(filter),
            alarm: AlarmState::new(),
        }
    }
}

/// The detector for every robot of a fleet.
#[derive(Debug)]
pub struct Detector {
    rules: Vec<Threshold>,
    clear_after_ns: u64,
    /// Per robot, one track per rule (`None` until the robot sends that score).
    tracks: HashMap<RobotKey, Vec<Option<Track>>>,
}

impl Detector {
    /// A detector for `rules`; an alarm clears after `clear_after_s` below its threshold.
    pub fn new(rules: Vec<Threshold>, clear_after_s: f64) -> Self {
        Self { rules, clear_after_ns: (clear_after_s.max(0.0) * 1e9) as u64, tracks: HashMap::new() }
    }

    /// Reopens the alarms a journal leaves open (raised, with no clear after them), so that a
    /// restarted alerter neither raises them again nor leaves them open for good: each becomes
    /// its robot's alarmed track for that score and episode, with an empty filter, and clears
    /// as any alarm does once the filtered score has stayed at or below the threshold for
    /// `clear_after`. Alarms of scores without a rule here are left alone. `journal` is read
    /// once, in order (it may stream from disk). Returns how many were reopened.
    pub fn restore<A: Borrow<Alarm>>(&mut self, journal: impl IntoIterator<Item = A>) -> usize {
        // The last word on each (robot, score): the episode and step of an open alarm.
        let mut open: HashMap<(RobotKey, usize), (EpisodeId, u64)> = HashMap::new();
        for a in journal {
            let a = a.borrow();
            let Some(index) = self.rules.iter().position(|r| r.score == a.score) else { continue };
            let key = (RobotKey::new(&a.robot), index);
            match a.kind {
                AlarmKind::Raised => {
                    open.insert(key, (a.episode.clone(), a.step));
                }
                _ => {
                    if open.get(&key).is_some_and(|(episode, _)| *episode == a.episode) {
                        open.remove(&key);
                    }
                }
            }
        }
        let n = self.rules.len();
        for ((robot, index), (episode, step)) in &open {
            let tracks = self.tracks.entry(*robot).or_insert_with(|| (0..n).map(|_| None).collect());
            let mut track = Track::new(episode.as_str(), *step, self.rules[*index].filter());
            track.alarm = AlarmState::open();
            tracks[*index] = Some(track);
        }
        open.len()
    }

    /// Takes one score sample; returns, for each rule whose score it carries, the filtered
    /// value and the alarm it raises or clears. A new episode resets the robot's filters and
    /// alarm state; a step that goes back (the episode's stream starting over) its filters.
    pub fn push(&mut self, s: &ScoreSample) -> Vec<Filtered<'_>> {
        let n = self.rules.len();
        let tracks = self.tracks.entry(RobotKey::new(&s.robot)).or_insert_with(|| (0..n).map(|_| None).collect());
        let mut out = Vec::new();
        for (index, (rule, slot)) in self.rules.iter().zip(tracks.iter_mut()).enumerate() {
            let Some(value) = s.get(&rule.score) else { continue };
            let track = slot.get_or_insert_with(|| Track::new(s.episode.as_str(), s.step, rule.filter()));
            if track.episode != s.episode.as_str() || s.step < track.last_step {
                // An episode whose stream starts over (its ingest restarted, e.g. after a
                // SIGKILL: the simulator replays it from step 0 under the same id) gets a fresh
                // filter, but an alarm open on it stays open: raised once, cleared as usual.
                let open = track.alarm.is_alarmed() && track.episode == s.episode.as_str();
                *track = Track::new(s.episode.as_str(), s.step, rule.filter());
                if open {
                    track.alarm = AlarmState::open();
                }
            }
            track.last_step = s.step;
            let f = track.filter.push(value);
            let exceeded = wmwatch_conformal::flagged(f, rule.threshold);
            let change = track.alarm.update(exceeded, s.capture_time_ns, self.clear_after_ns).map(|c| match c {
                AlarmChange::Raised => AlarmKind::Raised,
                AlarmChange::Cleared => AlarmKind::Cleared,
            });
            out.push(Filtered { rule, index, value: f, change });
        }
        out
    }
}

#[cfg(test)]
mod tests {
    use wmwatch_proto::messages::Score;

    use super::*;

    fn sample(episode: &str, step: u64, value: f64) -> ScoreSample {
        sample_of("r", episode, step, value)
    }

    fn sample_of(robot: &str, episode: &str, step: u64, value: f64) -> ScoreSample {
        ScoreSample {
            robot: robot.parse().unwrap(),
            episode: episode.parse().unwrap(),
            sequence: step,
            step,
            capture_time_ns: step * 100_000_000,
            scored_time_ns: 0,
            model: 0,
            members: 1,
            scores: vec![Score { name: "s".into(), value }],
        }
    }

    /// One rule on the score `s`, zero-padded filter of `window` steps.
    fn rule(threshold: f64, window: usize) -> Vec<Threshold> {
        vec![Threshold {
            score: "s".into(),
            threshold,
            alpha: 0.15,
            n: 0,
            window,
            start: wmwatch_conformal::FilterStart::ZeroPadded,
        }]
    }

    #[test]
    fn raises_once_clears_after_the_hold_and_resets_per_episode() {
        // Window 1 (no smoothing) to make the arithmetic plain; clear after 0.3 s.
        let rules = rule(1.0, 1);
        let mut d = Detector::new(rules, 0.3);
        let kinds = |d: &mut Detector, ep: &str, vals: &[(u64, f64)]| -> Vec<(u64, AlarmKind)> {
            let mut out = Vec::new();
            for &(t, v) in vals {
                out.extend(d.push(&sample(ep, t, v)).into_iter().filter_map(|x| x.change).map(|k| (t, k)));
            }
            out
        };
        let got = kinds(&mut d, "a", &[(0, 0.5), (1, 2.0), (2, 3.0), (3, 0.5), (4, 0.5), (5, 0.5), (6, 0.5), (7, 2.0)]);
        // Raised at 1; below from 3 (t = 0.3 s); cleared at 6 (0.3 s later); raised again at 7.
        assert_eq!(got, vec![(1, AlarmKind::Raised), (6, AlarmKind::Cleared), (7, AlarmKind::Raised)]);
        // A new episode starts clean: the same high score raises again at once.
        assert_eq!(kinds(&mut d, "b", &[(0, 2.0)]), vec![(0, AlarmKind::Raised)]);
    }

    #[test]
    fn an_episode_whose_stream_starts_over_keeps_its_open_alarm() {
        let mut d = Detector::new(rule(1.0, 1), 0.3);
        let kinds = |d: &mut Detector, vals: &[(u64, f64)]| -> Vec<(u64, AlarmKind)> {
            let mut out = Vec::new();
            for &(t, v) in vals {
                out.extend(d.push(&sample("a", t, v)).into_iter().filter_map(|x| x.change).map(|k| (t, k)));
            }
            out
        };
        assert_eq!(kinds(&mut d, &[(0, 0.5), (1, 2.0), (2, 3.0)]), vec![(1, AlarmKind::Raised)]);
        // Episode "a" again from step 0, high: the alarm is open already, not raised again;
        // low for 0.3 s: cleared; high: raised.
        assert_eq!(
            kinds(&mut d, &[(0, 2.0), (1, 0.5), (2, 0.5), (3, 0.5), (4, 0.5), (5, 2.0)]),
            vec![(4, AlarmKind::Cleared), (5, AlarmKind::Raised)]
        );
    }

    #[test]
    fn alarms_left_open_in_the_journal_stay_open_and_clear_normally() {
        let alarm = |seq: u64, robot: &str, episode: &str, kind: AlarmKind| wmwatch_proto::messages::Alarm {
            seq,
            kind,
            robot: robot.parse().unwrap(),
            episode: episode.parse().unwrap(),
            score: "s".into(),
            filtered: 2.0,
            threshold: 1.0,
            alpha: 0.15,
            step: 1,
            capture_time_ns: 0,
            time_ns: 0,
            journaled: true,
        };
        let journal = [
            alarm(1, "r1", "a", AlarmKind::Raised),
            alarm(2, "r2", "a", AlarmKind::Raised),
            alarm(3, "r2", "a", AlarmKind::Cleared),
        ];
        let mut d = Detector::new(rule(1.0, 1), 0.3);
        assert_eq!(d.restore(&journal), 1, "only r1's alarm is open");
        let kinds = |d: &mut Detector, robot: &str, vals: &[(u64, f64)]| -> Vec<(u64, AlarmKind)> {
            let mut out = Vec::new();
            for &(t, v) in vals {
                out.extend(d.push(&sample_of(robot, "a", t, v)).into_iter().filter_map(|x| x.change).map(|k| (t, k)));
            }
            out
        };
        // r1, same episode, still high: not raised a second time; then low for 0.3 s: cleared.
        assert_eq!(
            kinds(&mut d, "r1", &[(2, 3.0), (3, 0.5), (4, 0.5), (5, 0.5), (6, 0.5)]),
            vec![(6, AlarmKind::Cleared)]
        );
        // r2's alarm was cleared before the restart: a high score raises anew.
        assert_eq!(kinds(&mut d, "r2", &[(2, 3.0)]), vec![(2, AlarmKind::Raised)]);
    }

    #[test]
    fn the_live_filter_is_the_offline_filter() {
        let rules = rule(f64::INFINITY, 50);
        let mut d = Detector::new(rules, 1.0);
        let vals: Vec<f64> = (0..120).map(|i| ((i * 37) % 11) as f64 / 10.0).collect();
        // The paper's filter written out here, not through TriangularFilter: with W = 50,
        // F[t] = sum_{k=0}^{W-1} (W - k) S[t-k] / (W (W + 1) / 2), S = 0 before the episode.
        let w = 50usize;
        let by_formula = |s: &[f64], t: usize| -> f64 {
            (0..w.min(t + 1)).map(|k| (w - k) as f64 * s[t - k]).sum::<f64>() / (w * (w + 1) / 2) as f64
        };
        let offline = TriangularFilter::apply(FilterSpec::window(w), &vals);
        for (t, v) in vals.iter().enumerate() {
            let filtered = d.push(&sample("a", t as u64, *v)).first().map(|f| f.value).unwrap();
            let want = by_formula(&vals, t);
            assert!((filtered - want).abs() < 1e-12, "step {t}: live {filtered}, formula {want}");
            // And bit for bit what `wmwatch eval` computes offline.
            assert_eq!(filtered, offline[t]);
        }
        // A new episode restarts the filter: its first value is S[0] W / (W (W + 1) / 2).
        let first = d.push(&sample("b", 0, 1.0)).first().map(|f| f.value).unwrap();
        assert!((first - 2.0 / 51.0).abs() < 1e-12, "{first}");
    }

    #[test]
    fn robots_whose_ids_share_a_prefix_keep_their_own_alarms() {
        let rules = rule(1.0, 1);
        let mut d = Detector::new(rules, 10.0);
        let longest = "r".repeat(wmwatch_proto::ids::MAX_ID_LEN);
        let robots = ["r", "r1", "r10", longest.as_str()];
        let change = |d: &mut Detector, robot: &str, step: u64, v: f64| {
            let out = d.push(&sample_of(robot, "a", step, v));
            assert_eq!(out.len(), 1);
            assert_eq!(out[0].index, 0);
            out[0].change
        };
        // Robot i raises at step i; each raises once, whatever the others did.
        for step in 0..4u64 {
            for (i, robot) in robots.iter().enumerate() {
                let v = if step >= i as u64 { 2.0 } else { 0.5 };
                let want = (step == i as u64).then_some(AlarmKind::Raised);
                assert_eq!(change(&mut d, robot, step, v), want, "{robot} at {step}");
            }
        }
        assert_eq!(d.tracks.len(), 4);
    }
}
