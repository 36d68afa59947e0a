use super::*;
use wmwatch_proto::messages::AlarmKind;

fn clip(frames: u64) -> Clip {
    let t0 = 1_700_000_000_000_000_000u64;
    let dt = 100_000_000u64;
    let (w, h) = (4u32, 3u32);
    let frames: Vec<ClipFrame> = (0..frames)
        .map(|i| ClipFrame {
            step: 10 + i,
            capture_time_ns: t0 + i * dt,
            images: (0..2).map(|v| (0..w * h * 3).map(|p| (p as u64 + i * 7 + v * 50) as u8).collect()).collect(),
            state: vec![i as f32, 0.5, -1.0],
            action: vec![0.25 * i as f32, 2.0],
        })
        .collect();
    let scores = frames
        .iter()
        .map(|f| ClipScore {
            step: f.step,
            capture_time_ns: f.capture_time_ns,
            scores: vec![("wm_uncertainty".into(), 0.1 * f.step as f64), ("wm_phase".into(), 1.5)],
            filtered: vec![Filtered { rule: "wm_uncertainty".into(), value: 0.05 * f.step as f64, threshold: 0.6 }],
        })
        .collect();
    let alarm = Alarm {
        seq: 7,
        kind: AlarmKind::Raised,
        robot: "pusht-1".parse().unwrap(),
        episode: "ep-1".parse().unwrap(),
        score: "wm_uncertainty".into(),
        filtered: 0.65,
        threshold: 0.6,
        alpha: 0.01,
        step: 13,
        capture_time_ns: t0 + 3 * dt,
        time_ns: t0 + 3 * dt + 5_000_000,
        journaled: true,
    };
    Clip {
        meta: ClipMeta {
            format_version: FORMAT_VERSION,
            fleet: "demo".into(),
            robot: "pusht-1".into(),
            episode: "ep-1".into(),
            alarm_seq: 7,
            rule: "wm_uncertainty".into(),
            alarm_step: 13,
            alarm_capture_ns: t0 + 3 * dt,
            filtered: 0.65,
            threshold: 0.6,
            pre_s: 10.0,
            post_s: 5.0,
            cameras: vec!["top".into(), "side".into()],
            width: w,
            height: h,
            state_dim: 3,
            action_dim: 2,
            frames: frames.len() as u64,
            scores: frames.len() as u64,
            complete: true,
            model: 42,
        },
        frames,
        scores,
        alarms: vec![alarm],
    }
}

#[test]
fn a_clip_reads_back_as_written_and_leaves_no_temporary_file() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("7.mcap");
    let c = clip(6);
    let bytes = write(&path, &c).unwrap();
    assert_eq!(bytes, std::fs::metadata(&path).unwrap().len());
    assert_eq!(std::fs::read_dir(dir.path()).unwrap().count(), 1, "the temporary file is gone");
    let back = Clip::read(&path).unwrap();
    assert_eq!(back.meta, c.meta);
    assert_eq!(back.frames, c.frames);
    assert_eq!(back.alarms, c.alarms);
    assert_eq!(back.scores, c.scores);
    let f = back.alarm_frame().expect("the alarm's frame is in the clip");
    assert_eq!(f.step, 13);
    assert_eq!(f.images, c.frames[3].images);
}

#[test]
fn a_frame_of_the_wrong_shape_is_refused_and_writes_nothing() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("7.mcap");
    let mut c = clip(3);
    c.frames[1].images[1].pop();
    let e = write(&path, &c).unwrap_err();
    assert!(e.to_string().contains("step 11: image bytes has 35 values, the clip declares 36"), "{e}");
    assert_eq!(std::fs::read_dir(dir.path()).unwrap().count(), 0);
}

#[test]
fn an_episode_file_is_not_a_clip() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("x.mcap");
    let mut w = mcap::Writer::new(std::io::BufWriter::new(File::create(&path).unwrap())).unwrap();
    w.finish().unwrap();
    drop(w);
    let e = Clip::read(&path).unwrap_err();
    assert!(e.to_string().contains("no wmwatch.clip metadata: not a clip"), "{e}");
    let e = Clip::read(&dir.path().join("missing.mcap")).unwrap_err();
    assert!(e.to_string().contains("missing.mcap"), "{e}");
}

#[test]
fn a_cut_clip_is_an_error_that_names_the_file() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("7.mcap");
    write(&path, &clip(4)).unwrap();
    let bytes = std::fs::read(&path).unwrap();
    let e = Clip::from_bytes(&path, &bytes[..bytes.len() / 2]).unwrap_err();
    assert!(e.to_string().starts_with(&path.display().to_string()), "{e}");
}
