//! A LeRobot v2.1 data set whose camera is declared channels-first (`shape` `[3, H, W]` with
//! `names` `["c", "h", "w"]`, as data sets in the wild write it) imports at `W x H`, not at
//! `H x 3`; a shape no layout places is refused with one line naming the feature.
//!
//! The data set is written here as LeRobot lays it out: `meta/info.json`, `meta/episodes.jsonl`
//! and one parquet table with the frames as PNG bytes (dtype `image`), written with the
//! `parquet` crate's own writer.

#![allow(clippy::unwrap_used)] // a test: a failed unwrap is a failed test

use std::fs::File;
use std::path::Path;
use std::sync::Arc;

use parquet::basic::{Repetition, Type as PhysicalType};
use parquet::data_type::{ByteArray, ByteArrayType, FloatType, Int64Type};
use parquet::file::properties::WriterProperties;
use parquet::file::writer::SerializedFileWriter;
use parquet::schema::types::Type;
use wmwatch_dataset::{EpisodeReader, ImageEncoding};
use wmwatch_lerobot::plan::NONE;
use wmwatch_lerobot::{ImportOptions, Labels, LerobotDataset, Plan, gst_opener, import};

const KEY: &str = "observation.image";

/// A `w x h` RGB8 PNG whose pixel (x, y) is (x * 20, y * 30, k).
fn frame(w: u32, h: u32, k: u8) -> (Vec<u8>, Vec<u8>) {
    let rgb: Vec<u8> = (0..h).flat_map(|y| (0..w).flat_map(move |x| [(x * 20) as u8, (y * 30) as u8, k])).collect();
    let mut png = Vec::new();
    let mut enc = png::Encoder::new(&mut png, w, h);
    enc.set_color(png::ColorType::Rgb);
    enc.set_depth(png::BitDepth::Eight);
    enc.write_header().unwrap().write_image_data(&rgb).unwrap();
    (rgb, png)
}

/// Writes a one-episode v2.1 data set at `root`: `frames` PNGs of `w x h`, the camera declared
/// with `shape` and `names` (JSON).
fn write_dataset(root: &Path, shape: &str, names: &str, (w, h): (u32, u32), frames: u8) -> Vec<Vec<u8>> {
    std::fs::create_dir_all(root.join("meta")).unwrap();
    std::fs::create_dir_all(root.join("data/chunk-000")).unwrap();
    let info = format!(
        r#"{{"codebase_version": "v2.1", "fps": 10, "chunks_size": 1000,
            "data_path": "data/chunk-{{episode_chunk:03d}}/episode_{{episode_index:06d}}.parquet",
            "features": {{
              "{KEY}": {{"dtype": "image", "shape": {shape}, "names": {names}}},
              "timestamp": {{"dtype": "float32", "shape": [1], "names": null}},
              "frame_index": {{"dtype": "int64", "shape": [1], "names": null}},
              "episode_index": {{"dtype": "int64", "shape": [1], "names": null}}}}}}"#
    );
    std::fs::write(root.join("meta/info.json"), info).unwrap();
    std::fs::write(root.join("meta/episodes.jsonl"), format!("{{\"episode_index\": 0, \"length\": {frames}}}\n"))
        .unwrap();

    let col = |name: &str, ty: PhysicalType| {
        Arc::new(Type::primitive_type_builder(name, ty).with_repetition(Repetition::REQUIRED).build().unwrap())
    };
    let schema = Type::group_type_builder("schema")
        .with_fields(vec![
            col("episode_index", PhysicalType::INT64),
            col("frame_index", PhysicalType::INT64),
            col("timestamp", PhysicalType::FLOAT),
            col(KEY, PhysicalType::BYTE_ARRAY),
        ])
        .build()
        .unwrap();
    let file = File::create(root.join("data/chunk-000/episode_000000.parquet")).unwrap();
    let mut writer = SerializedFileWriter::new(file, Arc::new(schema), Arc::new(WriterProperties::new())).unwrap();
    let (rgbs, pngs): (Vec<_>, Vec<_>) = (0..frames).map(|k| frame(w, h, k)).unzip();
    let mut group = writer.next_row_group().unwrap();
    let indices: Vec<i64> = (0..i64::from(frames)).collect();
    for column in 0..4 {
        let mut c = group.next_column().unwrap().unwrap();
        match column {
            0 => c.typed::<Int64Type>().write_batch(&vec![0; indices.len()], None, None).unwrap(),
            1 => c.typed::<Int64Type>().write_batch(&indices, None, None).unwrap(),
            2 => {
                let t: Vec<f32> = indices.iter().map(|&k| k as f32 / 10.0).collect();
                c.typed::<FloatType>().write_batch(&t, None, None).unwrap()
            }
            _ => {
                let b: Vec<ByteArray> = pngs.iter().map(|p| ByteArray::from(p.clone())).collect();
                c.typed::<ByteArrayType>().write_batch(&b, None, None).unwrap()
            }
        };
        c.close().unwrap();
    }
    group.close().unwrap();
    writer.close().unwrap();
    rgbs
}

fn options() -> ImportOptions {
    ImportOptions {
        cameras: None,
        state: Some(NONE.into()),
        action: Some(NONE.into()),
        size: None,
        episodes: None,
        labels: Labels::from_flags(None, None).unwrap(),
        id_prefix: "episode_".into(),
        encoding: ImageEncoding::Png,
    }
}

#[test]
fn a_channels_first_camera_imports_at_its_width_and_height() {
    let dir = tempfile::tempdir().unwrap();
    let root = dir.path().join("lerobot");
    // 8 wide, 6 high, declared channels-first with LeRobot's short names.
    let rgbs = write_dataset(&root, "[3, 6, 8]", r#"["c", "h", "w"]"#, (8, 6), 3);
    let ds = LerobotDataset::open(&root).unwrap();
    let plan = Plan::new(&ds, &options()).unwrap();
    assert_eq!((plan.width, plan.height), (8, 6));

    let out = dir.path().join("out");
    let summary = import(&ds, &plan, &options(), &out, gst_opener(), |_| {}).unwrap();
    assert!(summary.refused.is_empty(), "{:?}", summary.refused);
    let ep = EpisodeReader::open(&summary.imported[0].file).unwrap();
    assert_eq!((ep.meta().image_width, ep.meta().image_height), (8, 6));
    let steps: Vec<_> = ep.steps().map(Result::unwrap).collect();
    assert_eq!(steps.len(), 3);
    for (step, rgb) in steps.iter().zip(&rgbs) {
        // Stored at its own size, so every pixel is the PNG's.
        assert_eq!(&step.images[0], rgb);
    }
}

#[test]
fn every_name_form_lerobot_writes_places_the_axes() {
    for (shape, names) in [
        ("[3, 6, 8]", r#"["channels", "height", "width"]"#),
        ("[3, 6, 8]", r#"["channel", "height", "width"]"#),
        ("[6, 8, 3]", r#"["height", "width", "channels"]"#),
        ("[6, 8, 3]", r#"["height", "width", "channel"]"#),
        ("[6, 8, 3]", r#"["h", "w", "c"]"#),
        // LIBERO's ports name the channel axis "rgb".
        ("[6, 8, 3]", r#"["height", "width", "rgb"]"#),
        // Without names: the channel axis is the end of size 1, 3 or 4.
        ("[6, 8, 3]", "null"),
        ("[3, 6, 8]", "null"),
    ] {
        let dir = tempfile::tempdir().unwrap();
        write_dataset(dir.path(), shape, names, (8, 6), 1);
        let ds = LerobotDataset::open(dir.path()).unwrap();
        let plan = Plan::new(&ds, &options()).unwrap();
        assert_eq!((plan.width, plan.height), (8, 6), "shape {shape} names {names}");
    }
}

#[test]
fn a_shape_no_layout_places_is_refused_in_one_line() {
    for (shape, names, want) in [
        // Both ends could be the channels, and nothing says which.
        ("[3, 6, 4]", "null", "neither names nor shape say which axis is the channels"),
        // Names that put 96 channels on an axis (a CHW shape named HWC).
        ("[3, 6, 96]", r#"["height", "width", "channel"]"#, "96 channels"),
        ("[6, 8]", r#"["height", "width"]"#, "2 axes"),
        ("[6, 8, 3]", r#"["height", "height", "channels"]"#, "names"),
    ] {
        let dir = tempfile::tempdir().unwrap();
        write_dataset(dir.path(), shape, names, (8, 6), 1);
        let ds = LerobotDataset::open(dir.path()).unwrap();
        let e = Plan::new(&ds, &options()).unwrap_err().to_string();
        assert!(!e.contains('\n'), "{e}");
        assert!(
            e.contains("features.observation.image") && e.contains(want) && e.contains("--size"),
            "{shape} {names}: {e}"
        );
    }
}
