//! Episode files: round trip, determinism, and every kind of bad input named precisely.

#![allow(clippy::unwrap_used)] // a test: a failed unwrap is a failed test

use std::collections::BTreeMap;
use std::path::Path;

use wmwatch_dataset::reader::MessageProblem;
use wmwatch_dataset::{EpisodeError, EpisodeMeta, EpisodeReader, EpisodeWriter, ImageEncoding, Label};

/// A fresh scratch folder, removed when the returned guard drops.
fn tmpdir(tag: &str) -> tempfile::TempDir {
    tempfile::Builder::new().prefix(&format!("wmwatch-ds-{tag}-")).tempdir().unwrap()
}

fn meta(cameras: &[&str]) -> EpisodeMeta {
    EpisodeMeta {
        episode_id: "ep-7".parse().unwrap(),
        label: Label::Failure,
        fault_mode: "recolor-orange".into(),
        fault_onset_step: Some(2),
        fault_strength: Some(1.0),
        first_evidence_step: None,
        start_delay_steps: None,
        pace: None,
        seed: Some(7),
        fps: 10.0,
        cameras: cameras.iter().map(|c| c.parse().unwrap()).collect(),
        image_width: 8,
        image_height: 6,
        state_dim: 2,
        action_dim: 2,
        success: Some(false),
        robot: None,
        source: Some("test".into()),
    }
}

fn image(step: u64, cam: usize) -> Vec<u8> {
    (0..8 * 6 * 3).map(|i| (i as u64 * 3 + step * 11 + cam as u64 * 50) as u8).collect()
}

fn write(path: &Path, encoding: ImageEncoding, steps: u64, state_at: impl Fn(u64) -> [f32; 2]) {
    let m = meta(&["top", "wrist"]);
    let mut w = EpisodeWriter::create(path, &m, encoding).unwrap();
    for s in 0..steps {
        let (a, b) = (image(s, 0), image(s, 1));
        w.write_step(1_000_000_000 + s * 100_000_000, &[&a, &b], &state_at(s), &[s as f32, -1.5]).unwrap();
    }
    assert!(!path.exists(), "the final name appears only at finish");
    w.finish().unwrap();
}

#[test]
fn round_trip_png_and_raw_and_determinism() {
    let scratch_dir = tmpdir("rt");
    let dir = scratch_dir.path().to_path_buf();
    for enc in [ImageEncoding::Png, ImageEncoding::Raw] {
        let p = dir.join(format!("{enc:?}.mcap"));
        write(&p, enc, 5, |s| [s as f32 * 0.25, 100.0]);
        let r = EpisodeReader::open(&p).unwrap();
        assert_eq!(r.meta(), &meta(&["top", "wrist"]));
        let (steps, errs) = r.read_all();
        assert!(errs.is_empty(), "{errs:?}");
        assert_eq!(steps.len(), 5);
        for (s, step) in steps.iter().enumerate() {
            assert_eq!(step.images, vec![image(s as u64, 0), image(s as u64, 1)]);
            assert_eq!(step.state, vec![s as f32 * 0.25, 100.0]);
            assert_eq!(step.time_ns, 1_000_000_000 + s as u64 * 100_000_000);
        }
        let again = dir.join(format!("{enc:?}-again.mcap"));
        write(&again, enc, 5, |s| [s as f32 * 0.25, 100.0]);
        assert_eq!(std::fs::read(&p).unwrap(), std::fs::read(&again).unwrap(), "byte-identical");
    }
}

#[test]
fn nan_in_state_names_file_channel_and_message_and_later_steps_survive() {
    let scratch_dir = tmpdir("nan");
    let dir = scratch_dir.path().to_path_buf();
    let p = dir.join("nan.mcap");
    write(&p, ImageEncoding::Png, 5, |s| if s == 2 { [f32::NAN, 0.0] } else { [0.0, 0.0] });
    let r = EpisodeReader::open(&p).unwrap();
    let (steps, errs) = r.read_all();
    assert_eq!(steps.iter().map(|s| s.index).collect::<Vec<_>>(), vec![0, 1, 3, 4]);
    assert_eq!(errs.len(), 1);
    let e = &errs[0];
    assert_eq!(e.reason(), "non_finite");
    // Messages per step: 2 images, state, action -> step 2's state is message 2*4 + 2.
    let text = e.to_string();
    assert!(
        text.contains("nan.mcap") && text.contains("\"/proprio\" message 10") && text.contains("[0] is not finite"),
        "{text}"
    );
}

#[test]
fn truncated_file_gives_its_complete_steps_then_an_error() {
    let scratch_dir = tmpdir("trunc");
    let dir = scratch_dir.path().to_path_buf();
    let p = dir.join("full.mcap");
    write(&p, ImageEncoding::Raw, 600, |_| [0.0, 0.0]);
    let bytes = std::fs::read(&p).unwrap();
    let cut = dir.join("cut.mcap");
    std::fs::write(&cut, &bytes[..bytes.len() * 2 / 3]).unwrap();
    let r = EpisodeReader::open(&cut).unwrap();
    let (steps, errs) = r.read_all();
    assert!(steps.len() > 100 && steps.len() < 600, "{} steps", steps.len());
    assert!(steps.iter().enumerate().all(|(i, s)| s.index == i as u64));
    assert_eq!(errs.len(), 1, "{errs:?}");
    assert_eq!(errs[0].reason(), "truncated");
    assert!(errs[0].to_string().contains("cut.mcap"));

    // Not MCAP at all.
    let junk = dir.join("junk.mcap");
    std::fs::write(&junk, b"definitely not an mcap file").unwrap();
    let e = EpisodeReader::open(&junk).unwrap_err();
    assert!(matches!(e, EpisodeError::NotMcap { .. }), "{e}");
    assert!(e.to_string().contains("junk.mcap"));
}

/// Writes an MCAP by hand with the mcap crate, as an outside tool would, to break the format
/// in ways our own writer never does.
fn hand_written(path: &Path, meta_map: BTreeMap<String, String>, topics: &[&str], image_json: &str) {
    let mut w = mcap::Writer::new(std::io::BufWriter::new(std::fs::File::create(path).unwrap())).unwrap();
    w.write_metadata(&mcap::records::Metadata { name: "wmwatch.episode".into(), metadata: meta_map }).unwrap();
    let mut channels = vec![];
    for t in topics {
        channels.push(w.add_channel(0, t, "json", &BTreeMap::new()).unwrap());
    }
    for step in 0..3u64 {
        for (t, &c) in topics.iter().zip(&channels) {
            let data =
                if t.starts_with("/camera/") { image_json.to_string() } else { r#"{"values":[1.0,2.0]}"#.to_string() };
            let h = mcap::records::MessageHeader { channel_id: c, sequence: 0, log_time: step, publish_time: step };
            w.write_to_known_channel(&h, data.as_bytes()).unwrap();
        }
    }
    w.finish().unwrap();
}

#[test]
fn missing_channel_and_wrong_image_size_are_named() {
    let scratch_dir = tmpdir("bad");
    let dir = scratch_dir.path().to_path_buf();
    let mut m = meta(&["top"]).to_map();
    m.insert("label".into(), "nominal".into());
    m.insert("fault_mode".into(), "none".into());
    let p = dir.join("nocam.mcap");
    hand_written(&p, m.clone(), &["/proprio", "/action"], "");
    let e = EpisodeReader::open(&p).unwrap_err();
    assert_eq!(e.to_string(), format!("{}: missing channel \"/camera/top\"", p.display()));

    // A raw image of 4x4 where 8x6 is declared.
    use base64::Engine;
    let data = base64::engine::general_purpose::STANDARD.encode(vec![0u8; 4 * 4 * 3]);
    let img = format!(r#"{{"width":4,"height":4,"encoding":"rgb8","step":12,"data":"{data}"}}"#);
    let p = dir.join("small.mcap");
    hand_written(&p, m.clone(), &["/camera/top", "/proprio", "/action"], &img);
    let r = EpisodeReader::open(&p).unwrap();
    let (steps, errs) = r.read_all();
    assert!(steps.is_empty());
    assert_eq!(errs.len(), 3);
    assert!(
        matches!(&errs[1], EpisodeError::BadMessage { topic, message_index: 3, problem: MessageProblem::ImageSize { width: 4, .. }, .. } if topic == "/camera/top"),
        "{:?}",
        errs[1]
    );
    assert_eq!(errs[0].reason(), "wrong_size");

    // No metadata record at all.
    let p = dir.join("nometa.mcap");
    let mut w = mcap::Writer::new(std::io::BufWriter::new(std::fs::File::create(&p).unwrap())).unwrap();
    w.finish().unwrap();
    drop(w);
    assert!(matches!(EpisodeReader::open(&p), Err(EpisodeError::NoMetadata { .. })));
}
