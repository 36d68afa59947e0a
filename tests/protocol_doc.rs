//! docs/protocol.md is the contract for clients in other languages: its worked examples are the
//! bytes wmwatch's encoder writes.

#![allow(clippy::unwrap_used)] // a test: a failed unwrap is a failed test

use std::path::Path;

use wmwatch_proto::messages::{Score, ScoreSample};

fn protocol_doc() -> String {
    std::fs::read_to_string(Path::new(env!("CARGO_MANIFEST_DIR")).join("../docs/protocol.md")).unwrap()
}

/// The bytes of the first plain code block (```` ``` ````, no language) in the section under
/// `heading`: each line's leading two-digit hex tokens, up to its first other word (the comment).
fn example_bytes(doc: &str, heading: &str) -> Vec<u8> {
    let section = &doc[doc.find(heading).unwrap_or_else(|| panic!("no {heading:?} in docs/protocol.md"))..];
    let section = &section[..section[1..].find("\n#").map_or(section.len(), |end| end + 1)];
    let start = section.find("\n```\n").unwrap_or_else(|| panic!("no example under {heading:?}")) + 5;
    let block = &section[start..start + section[start..].find("\n```").unwrap()];
    block
        .lines()
        .flat_map(|l| {
            l.split_whitespace().map_while(|t| (t.len() == 2).then(|| u8::from_str_radix(t, 16).ok()).flatten())
        })
        .collect()
}

#[test]
fn the_score_sample_example_is_what_the_encoder_writes() {
    let s = ScoreSample {
        robot: "r".parse().unwrap(),
        episode: "e".parse().unwrap(),
        sequence: 7,
        step: 6,
        capture_time_ns: 1000,
        scored_time_ns: 2000,
        model: 0xaa,
        members: 1,
        scores: vec![
            Score { name: "wm_uncertainty".into(), value: 0.5 },
            Score { name: "wm_surprise".into(), value: 2.0 },
        ],
    };
    assert_eq!(example_bytes(&protocol_doc(), "### ScoreSample"), wmwatch_proto::encode(&s).unwrap());
}
