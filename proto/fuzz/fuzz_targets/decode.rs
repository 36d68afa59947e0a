//! Fuzz the one decode entry point: arbitrary bytes never panic, and whatever decodes
//! re-encodes to exactly the same bytes (the encoding is canonical).
#![no_main]

use libfuzzer_sys::fuzz_target;
use wmwatch_proto::messages::{Alarm, Frame, LatentSample, ScoreSample, StreamStatus};
use wmwatch_proto::{decode, encode};

fuzz_target!(|data: &[u8]| {
    if let Ok(f) = decode::<Frame>(data) {
        assert_eq!(encode(&f).expect("a decoded frame is valid"), data);
    }
    if let Ok(s) = decode::<StreamStatus>(data) {
        assert_eq!(encode(&s).expect("a decoded status is valid"), data);
    }
    if let Ok(s) = decode::<ScoreSample>(data) {
        assert_eq!(encode(&s).expect("a decoded score sample is valid"), data);
    }
    if let Ok(a) = decode::<Alarm>(data) {
        assert_eq!(encode(&a).expect("a decoded alarm is valid"), data);
    }
    if let Ok(s) = decode::<LatentSample>(data) {
        assert_eq!(encode(&s).expect("a decoded latent sample is valid"), data);
    }
});
