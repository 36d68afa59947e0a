//! Property tests: every message survives encode -> decode unchanged, every corruption of the
//! envelope is refused, and a decoded message re-encodes to the very same bytes.

#![allow(clippy::unwrap_used)] // a test: a failed unwrap is a failed test

use proptest::prelude::*;
use wmwatch_proto::codec::{ENVELOPE_LEN, MAGIC};
use wmwatch_proto::messages::{Alarm, AlarmKind, AlarmV1, Frame, Score, ScoreSample, StreamStatus};
use wmwatch_proto::shm::FrameShape;
use wmwatch_proto::{DecodeError, EpisodeId, RobotId, WIRE_VERSION, decode, encode};

fn id_string() -> impl Strategy<Value = String> {
    "[A-Za-z0-9_][A-Za-z0-9_.-]{0,47}"
}

fn finite_f32() -> impl Strategy<Value = f32> {
    any::<f32>().prop_filter("finite", |v| v.is_finite())
}

fn frame() -> impl Strategy<Value = Frame> {
    (1u32..=3, 1u32..=6, 1u32..=6, 0u32..=5, 0u32..=5)
        .prop_flat_map(|(views, height, width, state_dim, action_dim)| {
            let shape = FrameShape { views, height, width, state_dim, action_dim };
            (
                id_string(),
                id_string(),
                any::<(u64, u64, u64)>(),
                proptest::collection::vec(any::<u8>(), shape.images_len()),
                proptest::collection::vec(finite_f32(), state_dim as usize),
                proptest::collection::vec(finite_f32(), action_dim as usize),
                Just(shape),
            )
        })
        .prop_map(|(r, e, (sequence, step, capture_time_ns), images, state, action, shape)| Frame {
            robot: RobotId::new(r).unwrap(),
            episode: EpisodeId::new(e).unwrap(),
            sequence,
            step,
            capture_time_ns,
            shape,
            images,
            state,
            action,
        })
}

fn status() -> impl Strategy<Value = StreamStatus> {
    (id_string(), any::<(u64, u64, u64, u64)>(), 0.0f64..1e6, 0.0f64..1e3).prop_map(
        |(r, (time_ns, frames_published, bytes_published, frames_dropped), rate_hz, lag)| StreamStatus {
            robot: RobotId::new(r).unwrap(),
            time_ns,
            frames_published,
            bytes_published,
            frames_dropped,
            rate_hz,
            source_lag_seconds: lag,
        },
    )
}

fn score_name() -> impl Strategy<Value = String> {
    "[a-z0-9_]{1,64}"
}

fn score_sample() -> impl Strategy<Value = ScoreSample> {
    (
        id_string(),
        id_string(),
        any::<(u64, u64, u64, u64)>(),
        (any::<u64>(), 1u32..64),
        proptest::collection::vec((score_name(), -1e9f64..1e9), 0..5),
    )
        .prop_map(|(r, e, (sequence, step, capture_time_ns, scored_time_ns), (model, members), scores)| {
            ScoreSample {
                robot: RobotId::new(r).unwrap(),
                episode: EpisodeId::new(e).unwrap(),
                sequence,
                step,
                capture_time_ns,
                scored_time_ns,
                model,
                members,
                scores: scores.into_iter().map(|(name, value)| Score { name, value }).collect(),
            }
        })
}

fn alarm() -> impl Strategy<Value = Alarm> {
    (
        id_string(),
        id_string(),
        score_name(),
        any::<(u64, u64, u64, u64, bool, bool)>(),
        -1e6f64..1e6,
        -1e6f64..1e6,
        0.001f64..0.999,
    )
        .prop_map(
            |(r, e, score, (seq, step, capture_time_ns, time_ns, raised, journaled), filtered, threshold, alpha)| {
                Alarm {
                    seq,
                    kind: if raised { AlarmKind::Raised } else { AlarmKind::Cleared },
                    robot: RobotId::new(r).unwrap(),
                    episode: EpisodeId::new(e).unwrap(),
                    score,
                    filtered,
                    threshold,
                    alpha,
                    step,
                    capture_time_ns,
                    time_ns,
                    journaled,
                }
            },
        )
}

proptest! {
    #[test]
    fn score_sample_round_trips(s in score_sample()) {
        let bytes = encode(&s).unwrap();
        let back: ScoreSample = decode(&bytes).unwrap();
        prop_assert_eq!(&back, &s);
        prop_assert_eq!(encode(&back).unwrap(), bytes);
    }

    #[test]
    fn alarm_round_trips(a in alarm()) {
        let bytes = encode(&a).unwrap();
        let back: Alarm = decode(&bytes).unwrap();
        prop_assert_eq!(&back, &a);
        prop_assert_eq!(encode(&back).unwrap(), bytes);
    }

    #[test]
    fn frame_round_trips(f in frame()) {
        let bytes = encode(&f).unwrap();
        prop_assert_eq!(&bytes[..4], &MAGIC);
        prop_assert_eq!(bytes[4], WIRE_VERSION);
        let back: Frame = decode(&bytes).unwrap();
        prop_assert_eq!(&back, &f);
        prop_assert_eq!(encode(&back).unwrap(), bytes);
    }

    #[test]
    fn status_round_trips(s in status()) {
        let bytes = encode(&s).unwrap();
        let back: StreamStatus = decode(&bytes).unwrap();
        prop_assert_eq!(back, s);
    }

    #[test]
    fn trailing_bytes_are_refused(s in status(), extra in proptest::collection::vec(any::<u8>(), 1..8)) {
        let mut bytes = encode(&s).unwrap();
        bytes.extend_from_slice(&extra);
        let err = decode::<StreamStatus>(&bytes).unwrap_err();
        prop_assert!(matches!(err, DecodeError::TrailingBytes { .. }), "{err}");
    }

    #[test]
    fn truncation_is_refused(f in frame(), cut in 1usize..64) {
        let bytes = encode(&f).unwrap();
        let keep = bytes.len().saturating_sub(cut);
        prop_assert!(decode::<Frame>(&bytes[..keep]).is_err());
    }

    #[test]
    fn any_bytes_never_panic(bytes in proptest::collection::vec(any::<u8>(), 0..256)) {
        let _ = decode::<Frame>(&bytes);
        let _ = decode::<StreamStatus>(&bytes);
    }

    // Random bytes almost never pass the envelope, so the body decoder needs its own test: a
    // valid envelope with a corrupted body is refused by a body-level error, or decodes to a
    // valid message that re-encodes to the very same bytes. Never a panic, never an envelope
    // error for an envelope that is intact.
    #[test]
    fn corrupted_bodies_are_refused_or_round_trip(
        s in score_sample(),
        a in alarm(),
        edits in proptest::collection::vec((any::<prop::sample::Index>(), any::<u8>()), 1..6),
        cut in 0usize..3,
    ) {
        fn check<M>(bytes: &[u8]) -> Result<(), TestCaseError>
        where
            M: wmwatch_proto::messages::WireMessage + serde::Serialize + serde::de::DeserializeOwned + std::fmt::Debug,
        {
            match decode::<M>(bytes) {
                Ok(back) => {
                    prop_assert_eq!(encode(&back).unwrap(), bytes.to_vec());
                    Ok(())
                }
                Err(e) => {
                    prop_assert!(
                        matches!(e.reason(), "malformed_body" | "trailing_bytes" | "invalid"),
                        "an intact envelope refused as {}: {e}", e.reason()
                    );
                    Ok(())
                }
            }
        }
        let corrupt = |mut bytes: Vec<u8>| {
            let body = bytes.len() - ENVELOPE_LEN;
            for (i, v) in &edits {
                bytes[ENVELOPE_LEN + i.index(body)] = *v;
            }
            bytes.truncate(bytes.len() - cut.min(body));
            bytes
        };
        check::<ScoreSample>(&corrupt(encode(&s).unwrap()))?;
        check::<Alarm>(&corrupt(encode(&a).unwrap()))?;
    }
}

fn sample_status() -> StreamStatus {
    StreamStatus {
        robot: "r".parse().unwrap(),
        time_ns: 1,
        frames_published: 2,
        bytes_published: 3,
        frames_dropped: 0,
        rate_hz: 60.0,
        source_lag_seconds: 0.0,
    }
}

#[test]
fn envelope_errors_are_specific() {
    let good = encode(&sample_status()).unwrap();
    let mut b = good.clone();
    b[0] = b'X';
    assert_eq!(decode::<StreamStatus>(&b).unwrap_err().reason(), "bad_magic");
    let mut b = good.clone();
    b[4] = 2;
    assert!(matches!(decode::<StreamStatus>(&b), Err(DecodeError::UnsupportedVersion { found: 2 })));
    assert!(matches!(decode::<Frame>(&good), Err(DecodeError::WrongKind { found: 2, .. })));
    let mut b = good.clone();
    b[7] = 1;
    assert_eq!(decode::<StreamStatus>(&b).unwrap_err().reason(), "reserved");
    assert_eq!(decode::<StreamStatus>(&good[..ENVELOPE_LEN - 1]).unwrap_err().reason(), "too_short");
}

/// The documented byte layout, checked field by field so that a non-Rust client can rely on it.
#[test]
fn status_bytes_match_the_documented_layout() {
    let b = encode(&sample_status()).unwrap();
    let mut want = b"WMWT\x01\x02\x00\x00".to_vec();
    want.extend_from_slice(&1u64.to_le_bytes()); // robot: u64 length
    want.push(b'r');
    for v in [1u64, 2, 3, 0] {
        want.extend_from_slice(&v.to_le_bytes());
    }
    want.extend_from_slice(&60f64.to_le_bytes());
    want.extend_from_slice(&0f64.to_le_bytes());
    assert_eq!(b, want);
}

#[test]
fn out_of_range_sizes_are_refused_on_decode() {
    // A frame whose declared shape disagrees with its pixel count: build a valid one, then
    // patch the encoded `views` field (after robot, episode, three u64s).
    let f = Frame {
        robot: "r".parse().unwrap(),
        episode: "e".parse().unwrap(),
        sequence: 0,
        step: 0,
        capture_time_ns: 0,
        shape: FrameShape { views: 1, height: 1, width: 2, state_dim: 1, action_dim: 0 },
        images: vec![0; 6],
        state: vec![0.5],
        action: vec![],
    };
    let mut b = encode(&f).unwrap();
    let views_at = ENVELOPE_LEN + 9 + 9 + 24;
    assert_eq!(&b[views_at..views_at + 4], &1u32.to_le_bytes());
    b[views_at..views_at + 4].copy_from_slice(&2u32.to_le_bytes());
    let err = decode::<Frame>(&b).unwrap_err();
    assert!(matches!(err, DecodeError::Invalid { .. }), "{err}");
    b[views_at..views_at + 4].copy_from_slice(&9u32.to_le_bytes());
    assert!(err.to_string().contains("images"), "{err}");
    assert!(decode::<Frame>(&b).unwrap_err().to_string().contains("views"));
}

#[test]
fn nan_state_is_refused_both_ways() {
    let mut s = sample_status();
    s.rate_hz = f64::NAN;
    assert!(encode(&s).is_err());
    let mut b = encode(&sample_status()).unwrap();
    let at = b.len() - 16;
    b[at..at + 8].copy_from_slice(&f64::NAN.to_le_bytes());
    assert_eq!(decode::<StreamStatus>(&b).unwrap_err().reason(), "invalid");
}

/// The alarm's documented byte layout, field by field (docs/protocol.md).
#[test]
fn alarm_bytes_match_the_documented_layout() {
    let a = Alarm {
        seq: 7,
        kind: AlarmKind::Raised,
        robot: "r".parse().unwrap(),
        episode: "e".parse().unwrap(),
        score: "wm_uncertainty".into(),
        filtered: 1.5,
        threshold: 1.25,
        alpha: 0.15,
        step: 42,
        capture_time_ns: 1000,
        time_ns: 2000,
        journaled: true,
    };
    let b = encode(&a).unwrap();
    let mut want = b"WMWT\x01\x07\x00\x00".to_vec();
    want.extend_from_slice(&7u64.to_le_bytes());
    want.extend_from_slice(&0u32.to_le_bytes()); // kind: Raised = variant 0
    for s in ["r", "e", "wm_uncertainty"] {
        want.extend_from_slice(&(s.len() as u64).to_le_bytes());
        want.extend_from_slice(s.as_bytes());
    }
    for v in [1.5f64, 1.25, 0.15] {
        want.extend_from_slice(&v.to_le_bytes());
    }
    for v in [42u64, 1000, 2000] {
        want.extend_from_slice(&v.to_le_bytes());
    }
    want.push(1); // journaled
    assert_eq!(b, want);
    let bad = Alarm { score: "Bad Name".into(), ..a.clone() };
    assert!(encode(&bad).is_err());

    // Version 1 (kind 4, as old journals hold it): the same bytes without `journaled`. It
    // decodes as an `AlarmV1` and reads as a journalled alarm; the version-2 decoder refuses
    // it by its kind instead of misreading it, and the other way round.
    let mut v1 = want.clone();
    v1.pop();
    v1[5] = 4;
    let old: AlarmV1 = decode(&v1).unwrap();
    assert_eq!(Alarm::from(old), a);
    assert!(matches!(decode::<Alarm>(&v1), Err(DecodeError::WrongKind { found: 4, .. })));
    assert!(matches!(decode::<AlarmV1>(&want), Err(DecodeError::WrongKind { found: 7, .. })));
}

#[test]
fn a_version_1_score_sample_is_refused_by_its_kind() {
    // Version 1 of ScoreSample travelled as kind 3 (a hex-string model hash, no members): a
    // reader of version 2 says so instead of misreading its body, and the other way round.
    let s = ScoreSample {
        robot: "r".parse().unwrap(),
        episode: "e".parse().unwrap(),
        sequence: 1,
        step: 1,
        capture_time_ns: 0,
        scored_time_ns: 0,
        model: 0xab,
        members: 5,
        scores: vec![Score { name: "wm_uncertainty".into(), value: 0.5 }],
    };
    let mut bytes = encode(&s).unwrap();
    assert_eq!(bytes[5], 5, "version 2 is kind 5");
    bytes[5] = 3;
    match decode::<ScoreSample>(&bytes) {
        Err(DecodeError::WrongKind { found: 3, .. }) => {}
        other => panic!("expected a wrong-kind error, got {other:?}"),
    }
    let zero = ScoreSample { members: 0, ..s };
    assert!(encode(&zero).is_err(), "members must be at least 1");
}

#[test]
fn latent_sample_round_trips_and_gives_back_its_shared_memory_layout() {
    use wmwatch_proto::latent::{LatentShape, LatentView};
    use wmwatch_proto::messages::LatentSample;
    let shape = LatentShape { views: 2, channels: 3, height: 2, width: 2, state_dim: 2, action_dim: 1 };
    let s = LatentSample {
        robot: RobotId::new("pusht-3").unwrap(),
        episode: EpisodeId::new("pusht-3-000002").unwrap(),
        sequence: 41,
        step: 7,
        capture_time_ns: 1_700_000_000_000_000_000,
        encoder_hash: 0xfeed_beef,
        flags: 1,
        shape,
        latents: (0..shape.latents_len()).map(|i| i as f32 * 0.5).collect(),
        state: vec![1.0, -2.0],
        action: vec![3.5],
    };
    let bytes = encode(&s).unwrap();
    let back: LatentSample = decode(&bytes).unwrap();
    assert_eq!(back, s);
    assert_eq!(encode(&back).unwrap(), bytes, "canonical");
    // Version 2 (kind 8): the latents are one byte string, a u64 byte count then the floats'
    // little-endian bytes, right after the shape's six u32s.
    assert_eq!(bytes[5], 8, "version 2 is kind 8");
    let n = shape.latents_len();
    let at = bytes.len() - (8 + 4 * n) - (8 + 4 * 2) - (8 + 4);
    assert_eq!(bytes[at..at + 8], ((4 * n) as u64).to_le_bytes(), "byte count");
    assert_eq!(bytes[at + 8 + 4..at + 8 + 8], 0.5f32.to_le_bytes(), "latents[1]");
    // A byte count that is not a multiple of four is a malformed body, not a short vector.
    let mut odd = bytes.clone();
    odd[at..at + 8].copy_from_slice(&((4 * n - 1) as u64).to_le_bytes());
    odd.remove(at + 8);
    assert!(
        matches!(decode::<LatentSample>(&odd), Err(DecodeError::Body { .. })),
        "{:?}",
        decode::<LatentSample>(&odd)
    );
    // Version 1 travelled as kind 6 (the latents as a Vec<f32>): refused by its kind.
    let mut v1 = bytes.clone();
    v1[5] = 6;
    assert!(matches!(decode::<LatentSample>(&v1), Err(DecodeError::WrongKind { found: 6, .. })));
    // The shared-memory form parses as a checked view with the same content.
    let (h, payload) = s.to_shm();
    let v = LatentView::parse(&h, &payload).unwrap();
    assert_eq!(LatentSample::from_view(&v), s);
    // NaN latents are refused by the codec on both sides.
    let mut bad = s.clone();
    bad.latents[5] = f32::NAN;
    assert!(encode(&bad).unwrap_err().to_string().contains("latents[5]"), "{}", encode(&bad).unwrap_err());
    let mut short = s;
    short.latents.pop();
    assert!(encode(&short).is_err());
}
