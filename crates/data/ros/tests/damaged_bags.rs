//! Bags as users' machines leave them: cut short by a killed recorder (no footer, no summary),
//! with overwritten or flipped bytes, and with a camera that changes resolution mid-bag.
//!
//! Every bag here is a real MCAP file written with the `mcap` crate the way rosbag2 writes one
//! (schema = ROS type with encoding `ros2msg`, channels `cdr`), with one chunk per 100 ms of
//! recording so that a cut or a damaged chunk loses a known stretch of time. Where the chunks
//! are is read back from the complete file's own summary (the chunk indexes).

#![allow(clippy::unwrap_used)] // a test: a failed unwrap is a failed test

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::time::Duration;

use proptest::prelude::*;
use wmwatch_dataset::{EpisodeReader, Label};
use wmwatch_ros::AlignPolicy;
use wmwatch_ros::bag::Bag;
use wmwatch_ros::batch::summary;
use wmwatch_ros::image::ImageSize;
use wmwatch_ros::import::{EpisodeLabel, ImportError, ImportOptions, ImportReport, StampSource, import_bag};
use wmwatch_ros::msg::{Float64MultiArray, Header, Image, JointState, Time, encode_cdr};

const MS: u64 = 1_000_000;
const T0: u64 = 1_700_000_000_000_000_000;

/// Byte ranges of a written bag: its chunks and where the summary section starts.
#[derive(Debug, Clone)]
struct Layout {
    /// (start offset, length) of each chunk record, in file order.
    chunks: Vec<(u64, u64)>,
    /// Offset of the data end record (the summary follows it).
    data_end: u64,
    /// File length.
    len: u64,
}

fn header(t: u64) -> Header {
    Header { stamp: Time::from_ns(t), frame_id: String::new() }
}

fn image(t: u64, (w, h): (u32, u32), px: u8) -> Vec<u8> {
    encode_cdr(&Image {
        header: header(t),
        width: w,
        height: h,
        encoding: "rgb8".into(),
        step: 3 * w,
        data: vec![px; (3 * w * h) as usize],
        ..Default::default()
    })
}

/// Writes 2 s like `import/tests.rs`' bag: a camera at 10 Hz (rgb8 at `cam_size(ms)`, pixel
/// value ms / 10), `/joint_states` and header-less `/cmd` at 50 Hz (log time = stamp + 1 ms),
/// `/tf` nobody asks for; one chunk per 100 ms window.
fn write_bag(path: &Path, compression: Option<mcap::Compression>, cam_size: impl Fn(u64) -> (u32, u32)) -> Layout {
    let opts = mcap::WriteOptions::new().compression(compression).chunk_size(None);
    let summary = write_recording(path, opts, 2000, cam_size);
    let mut chunks: Vec<(u64, u64)> =
        summary.chunk_indexes.iter().map(|c| (c.chunk_start_offset, c.chunk_length)).collect();
    chunks.sort();
    let bytes = std::fs::read(path).unwrap();
    // The footer (opcode, length 20, summary_start, ...) sits before the closing magic; the
    // data end record (opcode, length 4, a CRC: 13 bytes) right before summary_start.
    let footer = bytes.len() - 8 - 29;
    let summary_start = u64::from_le_bytes(bytes[footer + 9..footer + 17].try_into().unwrap());
    let data_end = summary_start - 13;
    assert_eq!(bytes[data_end as usize], 0x0f);
    assert_eq!(chunks.len(), 20, "one chunk per 100 ms");
    Layout { chunks, data_end, len: bytes.len() as u64 }
}

/// [`write_bag`]'s messages for `duration_ms`, written with `opts` (chunks end every 100 ms
/// when chunking is on); returns the writer's summary.
fn write_recording(
    path: &Path,
    opts: mcap::WriteOptions,
    duration_ms: u64,
    cam_size: impl Fn(u64) -> (u32, u32),
) -> mcap::Summary {
    let mut w = opts.create(std::io::BufWriter::new(std::fs::File::create(path).unwrap())).unwrap();
    let mut channels: BTreeMap<&str, u16> = BTreeMap::new();
    for (topic, ty) in [
        ("/cam", "sensor_msgs/msg/Image"),
        ("/joint_states", "sensor_msgs/msg/JointState"),
        ("/cmd", "std_msgs/msg/Float64MultiArray"),
        ("/tf", "tf2_msgs/msg/TFMessage"),
    ] {
        let schema = w.add_schema(ty, "ros2msg", b"").unwrap();
        channels.insert(topic, w.add_channel(schema, topic, "cdr", &BTreeMap::new()).unwrap());
    }
    let mut seq = 0;
    let mut put = |w: &mut mcap::Writer<_>, topic: &str, t: u64, data: Vec<u8>| {
        let h =
            mcap::records::MessageHeader { channel_id: channels[topic], sequence: seq, log_time: t, publish_time: t };
        seq += 1;
        w.write_to_known_channel(&h, &data).unwrap();
    };
    for ms in (0..duration_ms).step_by(20) {
        let t = T0 + ms * MS;
        if ms % 100 == 0 {
            put(&mut w, "/cam", t + MS, image(t, cam_size(ms), (ms / 10) as u8));
        }
        let js = JointState {
            header: header(t),
            name: vec!["b".into(), "a".into()],
            position: vec![ms as f64, -(ms as f64)],
            ..Default::default()
        };
        put(&mut w, "/joint_states", t + MS, encode_cdr(&js));
        let cmd = Float64MultiArray { data: vec![ms as f64, 2.0 * ms as f64], ..Default::default() };
        put(&mut w, "/cmd", t + MS, encode_cdr(&cmd));
        put(&mut w, "/tf", t + MS, vec![0, 1, 0, 0]);
        if ms % 100 == 80 {
            w.flush().unwrap(); // ends the chunk: one per 100 ms
        }
    }
    w.finish().unwrap()
}

fn opts() -> ImportOptions {
    ImportOptions {
        cameras: vec!["/cam=top".parse().unwrap()],
        state: "/joint_states:position[a,b]".parse().unwrap(),
        action: "/cmd".parse().unwrap(),
        fps: 10.0,
        size: ImageSize { width: 2, height: 2 },
        policy: AlignPolicy::Nearest,
        max_gap: Duration::from_millis(150),
        stamp: StampSource::Header,
        max_bad_fraction: 0.1,
    }
}

fn import(bag_file: &Path, out_dir: &Path) -> Result<ImportReport, ImportError> {
    let bag = Bag::open(bag_file)?;
    let label =
        EpisodeLabel { label: Label::Nominal, fault_mode: "none".into(), fault_onset_step: None, success: None };
    let id = bag.name.parse().unwrap();
    let out = out_dir.join(format!("{}.mcap", bag.name));
    import_bag(&bag, &opts(), (id, None), &label, &out, &mut |_| {})
}

/// The files in an import's output folder.
fn leftovers(dir: &Path) -> Vec<PathBuf> {
    std::fs::read_dir(dir).unwrap().map(|e| e.unwrap().path()).collect()
}

fn cut(src: &Path, dst: &Path, at: u64) {
    let bytes = std::fs::read(src).unwrap();
    std::fs::write(dst, &bytes[..at as usize]).unwrap();
}

#[test]
fn a_bag_cut_short_imports_its_whole_steps() {
    for compression in [None, Some(mcap::Compression::Zstd), Some(mcap::Compression::Lz4)] {
        let dir = tempfile::tempdir().unwrap();
        let full = dir.path().join("full.mcap");
        let layout = write_bag(&full, compression, |_| (4, 4));
        let out = tempfile::tempdir().unwrap();
        // The whole bag: t0 = T0 + 1 ms (the header-less /cmd at its log time), steps at
        // 0.001 .. 1.801 s until the last camera message at 1.9 s: 19.
        let r = import(&full, out.path()).unwrap();
        assert_eq!((r.steps, r.cut_short.len()), (19, 0));

        // Cut in the summary section: every message is there, and the summary says so.
        let in_summary = dir.path().join("run-summary.mcap");
        cut(&full, &in_summary, layout.data_end + 20);
        let r = import(&in_summary, out.path()).unwrap();
        assert_eq!(r.steps, 19);
        assert!(r.cut_short[0].to_string().contains("after every message (nothing lost)"), "{}", r.cut_short[0]);

        // Cut before the first chunk: nothing to import, and the error says why.
        let early = dir.path().join("run-early.mcap");
        cut(&full, &early, layout.chunks[0].0 + 3);
        let e = import(&early, out.path()).unwrap_err().to_string();
        assert!(e.ends_with(&format!("has no footer: cut short at byte {})", layout.chunks[0].0)), "{e}");

        // Cut halfway through chunk 10 (1.0 .. 1.08 s): chunks 0..=9 are whole, so the camera
        // ends at 0.9 s and the steps at 0.001 .. 0.801 s are whole: 9.
        let (start, len) = layout.chunks[10];
        for at in [start + len / 2, start + 5, start] {
            let cut_bag = dir.path().join("run-cut.mcap");
            cut(&full, &cut_bag, at);
            let out = tempfile::tempdir().unwrap();
            let r = import(&cut_bag, out.path()).unwrap_or_else(|e| panic!("{compression:?} cut at {at}: {e}"));
            assert_eq!(r.steps, 9, "{compression:?} cut at {at}");
            assert_eq!(r.topics[0].messages, 10, "camera messages in chunks 0..=9");
            assert_eq!(r.cut_short.len(), 1);
            let c = &r.cut_short[0];
            assert_eq!((c.file.as_path(), c.file_len), (cut_bag.as_path(), at));
            // Where the cut record starts, and how much of the file is not read.
            assert_eq!((c.at, c.unread()), (start, at - start), "{c}");
            let text = summary(&r, out.path());
            assert!(text.contains("cut short") && text.contains("run-cut.mcap"), "{text}");
            assert_eq!(EpisodeReader::open(&r.file).unwrap().steps().count(), 9);
        }
    }
}

#[test]
fn a_corrupt_chunk_header_fails_the_bag_and_the_next_bag_imports() {
    let dir = tempfile::tempdir().unwrap();
    let good = dir.path().join("good.mcap");
    let layout = write_bag(&good, None, |_| (4, 4));
    let bytes = std::fs::read(&good).unwrap();
    let (start, _) = layout.chunks[3];
    // 16 bytes of 0xff: on the record's opcode and length; on the chunk's uncompressed size,
    // CRC and compression string length; on the CRC, that length and the records' size.
    for at in [start, start + 1, start + 25, start + 33] {
        let bad = dir.path().join("bad.mcap");
        let mut b = bytes.clone();
        b[at as usize..at as usize + 16].fill(0xff);
        std::fs::write(&bad, &b).unwrap();
        let out = tempfile::tempdir().unwrap();
        let e = import(&bad, out.path()).unwrap_err().to_string();
        assert!(!e.contains('\n') && e.starts_with(&bad.display().to_string()) && e.contains("corrupt"), "{e}");
        assert!(leftovers(out.path()).is_empty(), "{:?}", leftovers(out.path()));
        // The next bag of the same command imports.
        assert_eq!(import(&good, out.path()).unwrap().steps, 19);
    }
    // A chunk's opcode turned into a message index's: the chunk would be skipped unread, and
    // the summary's message counts tell.
    let mut b = bytes.clone();
    b[start as usize] = 0x07;
    let skipped = dir.path().join("skipped.mcap");
    std::fs::write(&skipped, &b).unwrap();
    let out = tempfile::tempdir().unwrap();
    let e = import(&skipped, out.path()).unwrap_err().to_string();
    assert!(e.contains("topic /cam: 19 messages read, but the MCAP summary counts 20: the bag is damaged"), "{e}");
    assert!(leftovers(out.path()).is_empty());
    // The chunk's start and end times are an index, not read: overwritten, the bag still reads.
    let mut b = bytes.clone();
    b[start as usize + 9..start as usize + 25].fill(0xff);
    let times = dir.path().join("times.mcap");
    std::fs::write(&times, &b).unwrap();
    let out = tempfile::tempdir().unwrap();
    assert_eq!(import(&times, out.path()).unwrap().steps, 19);
}

#[test]
fn a_camera_changing_resolution_is_counted_and_reported() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("zoom.mcap");
    // 4x4 up to 0.9 s, then 6x2 (a driver restarted at another mode).
    write_bag(&path, None, |ms| if ms < 1000 { (4, 4) } else { (6, 2) });
    let out = tempfile::tempdir().unwrap();
    let r = import(&path, out.path()).unwrap();
    // The resize to --size stays: every step is written.
    assert_eq!(r.steps, 19);
    let c = r.topics[0].resolution_change.as_ref().unwrap();
    assert_eq!((c.first, c.index, c.to, c.messages), ((4, 4), 10, (6, 2), 10));
    assert!(r.topics[1].resolution_change.is_none());
    let text = summary(&r, out.path());
    assert!(text.contains("/cam: resolution changed at message 10 from 4x4 to 6x2 (10 of 20 messages"), "{text}");
}

/// Where a damage lands.
#[derive(Debug, Clone, Copy)]
enum Place {
    /// In the magic and header record.
    Header,
    /// On a record's opcode or length (a chunk's).
    RecordFrame,
    /// Inside a chunk's records (compressed or not).
    ChunkBody,
    /// In the summary section or the footer.
    Summary,
}

#[derive(Debug, Clone, Copy)]
enum Damage {
    /// The file ends there.
    Truncate,
    /// One byte XORed with a non-zero mask.
    Flip(u8),
    /// 16 bytes overwritten with one value.
    Overwrite(u8),
}

fn place() -> impl Strategy<Value = Place> {
    prop_oneof![Just(Place::Header), Just(Place::RecordFrame), Just(Place::ChunkBody), Just(Place::Summary)]
}

fn damage() -> impl Strategy<Value = Damage> {
    prop_oneof![Just(Damage::Truncate), (1u8..=255).prop_map(Damage::Flip), any::<u8>().prop_map(Damage::Overwrite)]
}

/// The two bags every case damages (uncompressed and zstd), written once.
fn originals() -> &'static [(Vec<u8>, Layout)] {
    static BAGS: std::sync::OnceLock<Vec<(Vec<u8>, Layout)>> = std::sync::OnceLock::new();
    BAGS.get_or_init(|| {
        let dir = tempfile::tempdir().unwrap();
        [None, Some(mcap::Compression::Zstd)]
            .into_iter()
            .map(|c| {
                let p = dir.path().join("b.mcap");
                let layout = write_bag(&p, c, |_| (4, 4));
                (std::fs::read(&p).unwrap(), layout)
            })
            .collect()
    })
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 96, ..ProptestConfig::default() })]

    /// No damage panics the import; a bag that fails leaves no file behind; a cut keeps at most
    /// the whole bag's steps, and a cut in the data section after the first chunks keeps some.
    #[test]
    fn damaged_bags_never_panic(which in 0usize..2, place in place(), pick in any::<u64>(), damage in damage()) {
        let (bytes, layout) = &originals()[which];
        let (lo, hi) = match place {
            Place::Header => (0, layout.chunks[0].0),
            Place::RecordFrame => {
                let (start, _) = layout.chunks[(pick % 20) as usize];
                (start, start + 9)
            }
            Place::ChunkBody => {
                let (start, len) = layout.chunks[(pick % 20) as usize];
                (start + 9, start + len)
            }
            Place::Summary => (layout.data_end, layout.len),
        };
        let at = (lo + (pick >> 8) % (hi - lo)) as usize;
        let mut b = bytes.clone();
        match damage {
            Damage::Truncate => b.truncate(at),
            Damage::Flip(mask) => b[at] ^= mask,
            Damage::Overwrite(v) => {
                let end = (at + 16).min(b.len());
                b[at..end].fill(v)
            }
        }
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("run.mcap");
        std::fs::write(&path, &b).unwrap();
        let out = tempfile::tempdir().unwrap();
        match import(&path, out.path()) {
            Ok(r) => {
                prop_assert!(r.steps <= 19);
                prop_assert_eq!(leftovers(out.path()), vec![r.file.clone()]);
            }
            Err(e) => {
                let text = e.to_string();
                prop_assert!(!text.contains('\n'), "{}", text);
                prop_assert!(leftovers(out.path()).is_empty(), "{:?}", leftovers(out.path()));
                // A cut after chunk 2 keeps the steps before it.
                let after_chunk_2 = layout.chunks[3].0 as usize;
                prop_assert!(!(matches!(damage, Damage::Truncate) && at >= after_chunk_2), "cut at {}: {}", at, text);
            }
        }
    }
}

/// Seeds for the fuzz target `crates/data/ros/fuzz` (`read_bag`): short recordings in each
/// storage form a bag may have, whole and cut short, written to its `corpus/read_bag`.
#[test]
#[ignore = "writes the fuzz corpus; run by hand before fuzzing"]
fn write_fuzz_seeds() {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("fuzz/corpus/read_bag");
    std::fs::create_dir_all(&dir).unwrap();
    let base = || mcap::WriteOptions::new().chunk_size(None);
    for (name, opts) in [
        ("chunks-none", base().compression(None)),
        ("chunks-zstd", base().compression(Some(mcap::Compression::Zstd))),
        ("chunks-lz4", base().compression(Some(mcap::Compression::Lz4))),
        ("no-chunks", base().use_chunks(false)),
        ("no-summary", base().compression(None).emit_summary_records(false).emit_statistics(false)),
    ] {
        let path = dir.join(format!("{name}.mcap"));
        write_recording(&path, opts, 300, |ms| if ms < 200 { (2, 2) } else { (3, 1) });
        let bytes = std::fs::read(&path).unwrap();
        std::fs::write(dir.join(format!("{name}-cut.mcap")), &bytes[..bytes.len() * 2 / 3]).unwrap();
    }
}
