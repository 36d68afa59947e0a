//! The alarm logic, apart from any I/O. Per robot and rule: the paper's rule (the causal
//! triangular filter over one score, an alarm the first time the filtered score exceeds its
//! conformal threshold) or a deployment detector (channels standardised in the robot's motion
//! context, [`wmwatch_conformal::detector`]); either way a clear once the statistic has stayed
//! at or below the threshold for `clear_after`, by the same [`AlarmState`] `wmwatch eval`
//! replays offline.

use std::borrow::Borrow;
use std::collections::HashMap;

use wmwatch_conformal::detector::{Detector as EventDetector, DetectorState};
use wmwatch_conformal::thresholds::{Threshold, ThresholdsFile};
use wmwatch_conformal::{AlarmChange, AlarmState, TriangularFilter};
use wmwatch_proto::EpisodeId;
use wmwatch_proto::RobotKey;
use wmwatch_proto::messages::{Alarm, AlarmKind, ScoreSample};

/// One alarm rule of a thresholds file.
#[derive(Debug, Clone, PartialEq)]
pub enum Rule {
    /// The paper's rule: a threshold on one filtered score.
    Score(Threshold),
    /// A deployment detector.
    Detector(EventDetector),
}

impl Rule {
    /// Every rule of a thresholds file: its thresholds (the paper's rule), then its detectors.
    pub fn all_of(file: &ThresholdsFile) -> Vec<Rule> {
        file.thresholds
            .iter()
            .cloned()
            .map(Rule::Score)
            .chain(file.detectors.iter().cloned().map(Rule::Detector))
            .collect()
    }

    /// The name alarms of the rule carry as their score.
    pub fn name(&self) -> &str {
        match self {
            Rule::Score(t) => &t.score,
            Rule::Detector(d) => &d.name,
        }
    }

    /// The alpha it was calibrated at.
    pub fn alpha(&self) -> f64 {
        match self {
            Rule::Score(t) => t.alpha,
            Rule::Detector(d) => d.alpha,
        }
    }

    /// What its statistic is compared with.
    pub fn threshold(&self) -> f64 {
        match self {
            Rule::Score(t) => t.threshold,
            Rule::Detector(_) => EventDetector::THRESHOLD,
        }
    }

    /// The rule's statistic this sample, if the sample carries what the rule reads.
    fn step(&self, state: &mut RuleState, s: &ScoreSample) -> Option<f64> {
        match (self, state) {
            (Rule::Score(t), RuleState::Filter(f)) => s.get(&t.score).map(|v| f.push(v)),
            (Rule::Detector(d), RuleState::Detector(st)) => {
                let v = st.push(d, &|name| s.get(name));
                (!v.is_nan()).then_some(v)
            }
            _ => unreachable!("a track's state is made for its rule"),
        }
    }

    fn fresh_state(&self) -> RuleState {
        match self {
            Rule::Score(t) => RuleState::Filter(TriangularFilter::new(t.filter())),
            Rule::Detector(_) => RuleState::Detector(DetectorState::new()),
        }
    }
}

/// A rule's running state over one episode.
#[derive(Debug)]
enum RuleState {
    Filter(TriangularFilter),
    Detector(DetectorState),
}

/// One rule's statistic for one sample.
#[derive(Debug, Clone, PartialEq)]
pub struct Filtered<'a> {
    /// The rule it was judged by.
    pub rule: &'a Rule,
    /// The rule's index in the detector's rules (for per-rule state kept beside the detector).
    pub index: usize,
    /// The statistic: the filtered score, or the detector's excess over its thresholds.
    pub value: f64,
    /// An alarm raised or cleared by this sample, if any.
    pub change: Option<AlarmKind>,
}

#[derive(Debug)]
struct Track {
    episode: String,
    last_step: u64,
    state: RuleState,
    alarm: AlarmState,
}

impl Track {
    /// A fresh track at the start of `episode`: an empty filter or detector, no alarm.
    fn new(episode: &str, step: u64, rule: &Rule) -> Self {
        Self { episode: episode.to_string(), last_step: step, state: rule.fresh_state(), alarm: AlarmState::new() }
    }
}

/// The detector for every robot of a fleet.
#[derive(Debug)]
pub struct Detector {
    rules: Vec<Rule>,
    clear_after_ns: u64,
    /// Per robot, one track per rule (`None` until the robot sends what that rule reads).
    tracks: HashMap<RobotKey, Vec<Option<Track>>>,
}

impl Detector {
    /// A detector for `rules`; an alarm clears after `clear_after_s` below its threshold.
    pub fn new(rules: Vec<Rule>, clear_after_s: f64) -> Self {
        Self { rules, clear_after_ns: (clear_after_s.max(0.0) * 1e9) as u64, tracks: HashMap::new() }
    }

    /// The rules of the paper's kind only (for tests and callers that hold plain thresholds).
    pub fn of_thresholds(rules: Vec<Threshold>, clear_after_s: f64) -> Self {
        Self::new(rules.into_iter().map(Rule::Score).collect(), clear_after_s)
    }

    /// Reopens the alarms a journal leaves open (raised, with no clear after them), so that a
    /// restarted alerter neither raises them again nor leaves them open for good: each becomes
    /// its robot's alarmed track for that rule and episode, with an empty filter, and clears
    /// as any alarm does once the statistic has stayed at or below the threshold for
    /// `clear_after`. Alarms of rules not here are left alone. `journal` is read once, in order
    /// (it may stream from disk). Returns how many were reopened.
    pub fn restore<A: Borrow<Alarm>>(&mut self, journal: impl IntoIterator<Item = A>) -> usize {
        // The last word on each (robot, rule): the episode and step of an open alarm.
        let mut open: HashMap<(RobotKey, usize), (EpisodeId, u64)> = HashMap::new();
        for a in journal {
            let a = a.borrow();
            let Some(index) = self.rules.iter().position(|r| r.name() == a.score) else { continue };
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
            let mut track = Track::new(episode.as_str(), *step, &self.rules[*index]);
            track.alarm = AlarmState::open();
            tracks[*index] = Some(track);
        }
        open.len()
    }

    /// Takes one score sample; returns, for each rule whose inputs it carries, the statistic
    /// and the alarm it raises or clears. A new episode resets the robot's filters, detector
    /// states and alarm state; a step that goes back (the episode's stream starting over) its
    /// filters and detector states.
    pub fn push(&mut self, s: &ScoreSample) -> Vec<Filtered<'_>> {
        let n = self.rules.len();
        let tracks = self.tracks.entry(RobotKey::new(&s.robot)).or_insert_with(|| (0..n).map(|_| None).collect());
        let mut out = Vec::new();
        for (index, (rule, slot)) in self.rules.iter().zip(tracks.iter_mut()).enumerate() {
            let reads = match rule {
                Rule::Score(t) => s.get(&t.score).is_some(),
                Rule::Detector(d) => d.channels.iter().any(|c| s.get(c.input.reads()).is_some()),
            };
            if !reads {
                continue;
            }
            let track = slot.get_or_insert_with(|| Track::new(s.episode.as_str(), s.step, rule));
            if track.episode != s.episode.as_str() || s.step < track.last_step {
                // An episode whose stream starts over (its ingest restarted, e.g. after a
                // SIGKILL: the simulator replays it from step 0 under the same id) gets a fresh
                // statistic, but an alarm open on it stays open: raised once, cleared as usual.
                let open = track.alarm.is_alarmed() && track.episode == s.episode.as_str();
                *track = Track::new(s.episode.as_str(), s.step, rule);
                if open {
                    track.alarm = AlarmState::open();
                }
            }
            track.last_step = s.step;
            let Some(f) = rule.step(&mut track.state, s) else { continue };
            let exceeded = wmwatch_conformal::flagged(f, rule.threshold());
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

    use wmwatch_conformal::FilterSpec;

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
        let mut d = Detector::of_thresholds(rules, 0.3);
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
        let mut d = Detector::of_thresholds(rule(1.0, 1), 0.3);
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
        let mut d = Detector::of_thresholds(rule(1.0, 1), 0.3);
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
        let mut d = Detector::of_thresholds(rules, 1.0);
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
        let mut d = Detector::of_thresholds(rules, 10.0);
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

    #[test]
    fn a_deployment_detector_runs_live_as_offline() {
        use wmwatch_conformal::detector::{Accumulate, Channel, ChannelInput, MotionContext};
        let d = EventDetector {
            name: "wm_event".into(),
            alpha: 0.01,
            n: 10,
            confidence: None,
            reference: 10,
            context: MotionContext { measurement: "agent_motion".into(), edges: vec![0.0], waiting: false },
            channels: vec![Channel {
                name: "s:cusum1".into(),
                input: ChannelInput::Score { score: "s".into(), center: vec![0.0, 1.0], scale: vec![1.0, 2.0] },
                accumulate: Accumulate::Cusum { drift: 1.0 },
                alpha: 0.01,
                threshold: 1.0,
            }],
        };
        let mut live = Detector::new(vec![Rule::Detector(d.clone())], 0.5);
        let vals: Vec<f64> = (0..40).map(|i| ((i * 37) % 11) as f64 / 3.0).collect();
        let motion: Vec<f64> = (0..40).map(|i| f64::from(i % 3)).collect();
        let series: std::collections::BTreeMap<&str, Vec<Option<f64>>> = [
            ("s", vals.iter().map(|&v| Some(v)).collect()),
            ("agent_motion", motion.iter().map(|&v| Some(v)).collect()),
        ]
        .into_iter()
        .collect();
        let offline = d.statistic(40, &|n| series.get(n).map(Vec::as_slice));
        let mut raised = Vec::new();
        for t in 0..40 {
            let mut sample = sample("a", t as u64, vals[t]);
            sample.scores.push(Score { name: "agent_motion".into(), value: motion[t] });
            let out = live.push(&sample);
            assert_eq!(out.len(), 1);
            assert_eq!(out[0].value, offline[t], "step {t}");
            if out[0].change == Some(AlarmKind::Raised) {
                raised.push(t);
            }
        }
        // The offline alarms, by the evaluation's replay of the same statistic.
        assert_eq!(raised, wmwatch_conformal::raised_at(&offline, EventDetector::THRESHOLD, 10.0, 0.5));
        assert!(!raised.is_empty());
        // A sample without the detector's scores is skipped.
        assert!(live.push(&sample_of("r", "b", 0, 0.0)).iter().all(|f| f.index != 0 || f.value.is_finite()));
    }
}
