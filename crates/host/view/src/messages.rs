//! The view's JSON messages and the JSON Schemas it advertises them with. Times are Foxglove's
//! `{sec, nsec}` (a JavaScript number cannot hold ns since the epoch exactly); maps are keyed
//! by score or rule name, so a plot path reads `/<robot>/scores.filtered.wm_uncertainty`.

use std::collections::BTreeMap;

use serde::Serialize;
use wmwatch_proto::messages::{Alarm, ScoreSample};

/// A time as Foxglove's JSON messages carry it.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
pub struct Time {
    /// Seconds since the Unix epoch.
    pub sec: u32,
    /// Nanoseconds within the second.
    pub nsec: u32,
}

impl Time {
    /// From ns since the Unix epoch (saturating past 2106).
    pub fn from_ns(ns: u64) -> Self {
        Self { sec: u32::try_from(ns / 1_000_000_000).unwrap_or(u32::MAX), nsec: (ns % 1_000_000_000) as u32 }
    }
}

/// `/<robot>/scores`: one score sample with, per rule of the thresholds file, its statistic
/// and threshold.
#[derive(Debug, Clone, Serialize)]
pub struct ScoresMessage<'a> {
    /// The frame's capture time.
    pub timestamp: Time,
    /// Robot.
    pub robot: &'a str,
    /// Episode.
    pub episode: &'a str,
    /// Step within the episode.
    pub step: u64,
    /// The frame's sequence number.
    pub sequence: u64,
    /// Every score of the sample, by name.
    pub scores: BTreeMap<&'a str, f64>,
    /// Each rule's statistic this step (the filtered score, or a detector's excess), by rule.
    pub filtered: BTreeMap<&'a str, f64>,
    /// Each rule's threshold, by rule.
    pub threshold: BTreeMap<&'a str, f64>,
}

impl<'a> ScoresMessage<'a> {
    /// The sample's scores, with no rule.
    pub fn new(s: &'a ScoreSample) -> Self {
        Self {
            timestamp: Time::from_ns(s.capture_time_ns),
            robot: s.robot.as_str(),
            episode: s.episode.as_str(),
            step: s.step,
            sequence: s.sequence,
            scores: s.scores.iter().map(|x| (x.name.as_str(), x.value)).collect(),
            filtered: BTreeMap::new(),
            threshold: BTreeMap::new(),
        }
    }
}

/// `/<robot>/alarm`: an alarm in its own serde form, with a Foxglove time.
#[derive(Debug, Clone, Serialize)]
pub struct AlarmMessage<'a> {
    /// The capture time of the frame at the crossing.
    pub timestamp: Time,
    /// The alarm.
    #[serde(flatten)]
    pub alarm: &'a Alarm,
}

/// `/<robot>/alive`: which of the robot's stages hold their liveliness token now (a stage seen
/// once and gone is `false`), and the fleet's services (the alerter's readiness).
#[derive(Debug, Clone, Serialize)]
pub struct AliveMessage<'a> {
    /// When the view sent it.
    pub timestamp: Time,
    /// Robot.
    pub robot: &'a str,
    /// The robot's stages (`ingest`, `tokenizer`, `scorer`, ...).
    pub stages: &'a BTreeMap<String, bool>,
    /// The fleet's services (`alerter`, ...).
    pub services: &'a BTreeMap<String, bool>,
}

fn time_schema() -> serde_json::Value {
    serde_json::json!({
        "type": "object",
        "properties": { "sec": { "type": "integer", "minimum": 0 }, "nsec": { "type": "integer", "minimum": 0 } }
    })
}

fn number_map(what: &str) -> serde_json::Value {
    serde_json::json!({ "type": "object", "description": what, "additionalProperties": { "type": "number" } })
}

/// The JSON Schema of [`ScoresMessage`].
pub fn scores_schema() -> Vec<u8> {
    serde_json::json!({
        "title": "wmwatch.Scores",
        "type": "object",
        "properties": {
            "timestamp": time_schema(),
            "robot": { "type": "string" },
            "episode": { "type": "string" },
            "step": { "type": "integer" },
            "sequence": { "type": "integer" },
            "scores": number_map("every non-conformity score of the step, by name"),
            "filtered": number_map("each rule's statistic (filtered score), by rule"),
            "threshold": number_map("each rule's conformal threshold, by rule")
        }
    })
    .to_string()
    .into_bytes()
}

/// The JSON Schema of [`AlarmMessage`].
pub fn alarm_schema() -> Vec<u8> {
    serde_json::json!({
        "title": "wmwatch.Alarm",
        "type": "object",
        "properties": {
            "timestamp": time_schema(),
            "seq": { "type": "integer" },
            "kind": { "type": "string", "enum": ["raised", "cleared"] },
            "robot": { "type": "string" },
            "episode": { "type": "string" },
            "score": { "type": "string" },
            "filtered": { "type": "number" },
            "threshold": { "type": "number" },
            "alpha": { "type": "number" },
            "step": { "type": "integer" },
            "capture_time_ns": { "type": "integer" },
            "time_ns": { "type": "integer" },
            "journaled": { "type": "boolean" }
        }
    })
    .to_string()
    .into_bytes()
}

/// The JSON Schema of [`AliveMessage`].
pub fn alive_schema() -> Vec<u8> {
    let flags = |what: &str| serde_json::json!({ "type": "object", "description": what, "additionalProperties": { "type": "boolean" } });
    serde_json::json!({
        "title": "wmwatch.Alive",
        "type": "object",
        "properties": {
            "timestamp": time_schema(),
            "robot": { "type": "string" },
            "stages": flags("the robot's stages: whether each holds its liveliness token"),
            "services": flags("the fleet's services: whether each holds its readiness token")
        }
    })
    .to_string()
    .into_bytes()
}

/// The text of an alarm's log line.
pub fn alarm_line(a: &Alarm) -> String {
    format!(
        "#{} {} robot {} episode {} step {}: {} filtered {:.5} vs threshold {:.5} (alpha {})",
        a.seq,
        a.kind.as_str(),
        a.robot,
        a.episode,
        a.step,
        a.score,
        a.filtered,
        a.threshold,
        a.alpha
    )
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]

    use super::*;
    use wmwatch_proto::messages::{AlarmKind, Score};

    #[test]
    fn times_split_ns_exactly() {
        assert_eq!(Time::from_ns(1_797_000_000_123_456_789), Time { sec: 1_797_000_000, nsec: 123_456_789 });
    }

    #[test]
    fn scores_are_keyed_by_name_and_schemas_are_json() {
        let s = ScoreSample {
            robot: "r1".parse().unwrap(),
            episode: "e1".parse().unwrap(),
            sequence: 4,
            step: 3,
            capture_time_ns: 2_000_000_001,
            scored_time_ns: 0,
            model: 7,
            members: 1,
            scores: vec![Score { name: "wm_uncertainty".into(), value: 0.25 }],
        };
        let mut m = ScoresMessage::new(&s);
        m.filtered.insert("wm_uncertainty", 0.125);
        let v: serde_json::Value = serde_json::to_value(&m).unwrap();
        assert_eq!(v["scores"]["wm_uncertainty"], 0.25);
        assert_eq!(v["filtered"]["wm_uncertainty"], 0.125);
        assert_eq!(v["timestamp"], serde_json::json!({ "sec": 2, "nsec": 1 }));
        for schema in [scores_schema(), alarm_schema(), alive_schema()] {
            let v: serde_json::Value = serde_json::from_slice(&schema).unwrap();
            assert_eq!(v["type"], "object");
        }
        let a = Alarm {
            seq: 9,
            kind: AlarmKind::Raised,
            robot: "r1".parse().unwrap(),
            episode: "e1".parse().unwrap(),
            score: "wm_uncertainty".into(),
            filtered: 0.75,
            threshold: 0.5,
            alpha: 0.15,
            step: 3,
            capture_time_ns: 2_000_000_001,
            time_ns: 3,
            journaled: true,
        };
        let v = serde_json::to_value(AlarmMessage { timestamp: Time::from_ns(a.capture_time_ns), alarm: &a }).unwrap();
        assert_eq!(
            (v["seq"].as_u64(), v["kind"].as_str(), v["timestamp"]["nsec"].as_u64()),
            (Some(9), Some("raised"), Some(1))
        );
        assert!(alarm_line(&a).starts_with("#9 raised robot r1"), "{}", alarm_line(&a));
    }
}
