//! `deploy/foxglove/layout.json`, the Foxglove app layout for the live view, names only what
//! the view publishes: each panel's topic is one of the view's topics for robot pusht-0 (the
//! simulator's first robot), each message path a field of that topic's message, the plotted
//! rule one of the shipped thresholds file's, and every panel is placed in the layout tree.

#![allow(clippy::unwrap_used)] // a test: a failed unwrap is a failed test

use std::collections::BTreeSet;
use std::path::Path;

use serde_json::Value;
use wmwatch_proto::RobotId;
use wmwatch_view::{ALARMS_LOG_TOPIC, camera_topic, topic};

fn root() -> &'static Path {
    Path::new(concat!(env!("CARGO_MANIFEST_DIR"), "/../../.."))
}

fn read(path: &str) -> Value {
    let p = root().join(path);
    serde_json::from_str(&std::fs::read_to_string(&p).unwrap()).unwrap_or_else(|e| panic!("{}: {e}", p.display()))
}

/// The panel ids a layout tree places.
fn placed(node: &Value, out: &mut BTreeSet<String>) {
    match node {
        Value::String(id) => {
            out.insert(id.clone());
        }
        Value::Object(split) => {
            assert!(matches!(split["direction"].as_str(), Some("row" | "column")), "{split:?}");
            placed(&split["first"], out);
            placed(&split["second"], out);
        }
        other => panic!("not a layout node: {other}"),
    }
}

#[test]
fn the_layout_names_the_views_topics_and_fields() {
    let layout = read("deploy/foxglove/layout.json");
    let configs = layout["configById"].as_object().unwrap();
    let mut ids = BTreeSet::new();
    placed(&layout["layout"], &mut ids);
    assert_eq!(ids, configs.keys().cloned().collect::<BTreeSet<_>>(), "panels configured and placed differ");

    let r: RobotId = "pusht-0".parse().unwrap();
    let (scores, alive) = (topic(&r, "scores"), topic(&r, "alive"));
    let published: BTreeSet<String> =
        [scores.clone(), topic(&r, "alarm"), alive.clone(), camera_topic(&r, 0), ALARMS_LOG_TOPIC.into()].into();
    let thresholds = read("models/pusht-wm/thresholds.json");
    let rules: BTreeSet<&str> = thresholds["thresholds"]
        .as_array()
        .unwrap()
        .iter()
        .map(|t| t["score"].as_str().unwrap())
        .chain(thresholds["detectors"].as_array().unwrap().iter().map(|d| d["name"].as_str().unwrap()))
        .collect();

    let mut kinds = BTreeSet::new();
    for (id, config) in configs {
        let kind = id.split('!').next().unwrap();
        kinds.insert(kind);
        let mut paths: Vec<&str> =
            config["paths"].as_array().into_iter().flatten().map(|p| p["value"].as_str().unwrap()).collect();
        for key in ["topicToRender", "topicPath"] {
            paths.extend(config[key].as_str());
        }
        paths.extend(config["imageMode"]["imageTopic"].as_str());
        assert!(!paths.is_empty(), "panel {id} names no topic");
        for path in paths {
            let (t, fields) = path.split_once('.').unwrap_or((path, ""));
            assert!(published.contains(t), "panel {id}: {t} is not a topic of the view ({published:?})");
            let fields: Vec<&str> = fields.split('.').filter(|f| !f.is_empty()).collect();
            if t == scores {
                assert!(matches!(fields[0], "scores" | "filtered" | "threshold"), "panel {id}: {path}");
                if fields[0] != "scores" {
                    assert!(
                        rules.contains(fields[1]),
                        "panel {id}: {path}: no rule {} in the shipped thresholds",
                        fields[1]
                    );
                }
            } else if t == alive {
                assert!(matches!(fields[0], "stages" | "services"), "panel {id}: {path}");
            } else {
                assert!(fields.is_empty(), "panel {id}: {path}");
            }
        }
    }
    // What the issue asks the layout for: images, a plot of score and threshold, an alarm log.
    for kind in ["Image", "Plot", "RosOut"] {
        assert!(kinds.contains(kind), "no {kind} panel");
    }
}
