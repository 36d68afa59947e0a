//! Writing an episode as MCAP.

use std::collections::BTreeMap;
use std::fs::File;
use std::io::BufWriter;
use std::path::{Path, PathBuf};

use base64::Engine;
use base64::engine::general_purpose::STANDARD as B64;

use crate::format::*;
use crate::meta::EpisodeMeta;

/// How camera images are stored.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum ImageEncoding {
    /// `foxglove.CompressedImage` with PNG data (compact; the default).
    #[default]
    Png,
    /// `foxglove.RawImage` with `rgb8` data.
    Raw,
}

/// Why an episode could not be written.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum WriteError {
    /// The file could not be created, written or renamed.
    #[error("{}: {source}", file.display())]
    Io {
        /// The file.
        file: PathBuf,
        /// The cause.
        source: std::io::Error,
    },
    /// The MCAP writer failed.
    #[error("{}: {source}", file.display())]
    Mcap {
        /// The file.
        file: PathBuf,
        /// The cause.
        source: mcap::McapError,
    },
    /// PNG encoding failed.
    #[error("{}: PNG encoding failed: {source}", file.display())]
    Png {
        /// The file.
        file: PathBuf,
        /// The cause.
        source: png::EncodingError,
    },
    /// A step does not match the episode's declared shape.
    #[error("{}: step {step}: {field} has {found} elements, the episode declares {expected}", file.display())]
    Shape {
        /// The file.
        file: PathBuf,
        /// Step index.
        step: u64,
        /// `images`, `image bytes`, `state` or `action`.
        field: &'static str,
        /// Declared.
        expected: usize,
        /// Given.
        found: usize,
    },
}

/// Uncompressed bytes per MCAP chunk.
pub const CHUNK_SIZE: u64 = 256 * 1024;

/// Writes one episode; the file appears under its final name only after [`EpisodeWriter::finish`].
pub struct EpisodeWriter {
    writer: mcap::Writer<BufWriter<File>>,
    meta: EpisodeMeta,
    encoding: ImageEncoding,
    cameras: Vec<u16>,
    state_channel: u16,
    action_channel: u16,
    step: u64,
    tmp: PathBuf,
    path: PathBuf,
    png_buf: Vec<u8>,
}

impl std::fmt::Debug for EpisodeWriter {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("EpisodeWriter").field("path", &self.path).field("step", &self.step).finish()
    }
}

/// Writes one JSON message on a known channel of `file`, stamped `time_ns`.
fn put(
    writer: &mut mcap::Writer<BufWriter<File>>,
    file: &Path,
    (channel, sequence, time_ns): (u16, u32, u64),
    msg: &serde_json::Value,
) -> Result<(), WriteError> {
    let header =
        mcap::records::MessageHeader { channel_id: channel, sequence, log_time: time_ns, publish_time: time_ns };
    writer
        .write_to_known_channel(&header, msg.to_string().as_bytes())
        .map_err(|source| WriteError::Mcap { file: file.to_path_buf(), source })
}

impl EpisodeWriter {
    /// Creates `path` (via `path.tmp`), writing the header, the metadata record and the channels.
    pub fn create(path: &Path, meta: &EpisodeMeta, encoding: ImageEncoding) -> Result<Self, WriteError> {
        let tmp = path.with_extension("mcap.tmp");
        let mc = |source| WriteError::Mcap { file: path.to_path_buf(), source };
        let file = File::create(&tmp).map_err(|source| WriteError::Io { file: tmp.clone(), source })?;
        let mut writer = mcap::WriteOptions::new()
            .profile(PROFILE)
            .library("wmwatch-dataset")
            .compression(Some(mcap::Compression::Zstd))
            // Small chunks: a recording cut short keeps all but its last few steps.
            .chunk_size(Some(CHUNK_SIZE))
            .create(BufWriter::new(file))
            .map_err(mc)?;
        // Metadata first, so that even a truncated file says what it is.
        writer
            .write_metadata(&mcap::records::Metadata { name: METADATA_NAME.into(), metadata: meta.to_map() })
            .map_err(mc)?;
        let (image_schema, schema_text) = match encoding {
            ImageEncoding::Png => (COMPRESSED_IMAGE, compressed_image_schema()),
            ImageEncoding::Raw => (RAW_IMAGE, raw_image_schema()),
        };
        let image_schema = writer.add_schema(image_schema, SCHEMA_ENCODING, schema_text.as_bytes()).map_err(mc)?;
        let mut cameras = Vec::new();
        for cam in &meta.cameras {
            let topic = format!("{CAMERA_PREFIX}{cam}");
            cameras.push(writer.add_channel(image_schema, &topic, MESSAGE_ENCODING, &BTreeMap::new()).map_err(mc)?);
        }
        let s = writer.add_schema(STATE_SCHEMA, SCHEMA_ENCODING, vector_schema(STATE_SCHEMA).as_bytes()).map_err(mc)?;
        let state_channel = writer.add_channel(s, STATE_TOPIC, MESSAGE_ENCODING, &BTreeMap::new()).map_err(mc)?;
        let a =
            writer.add_schema(ACTION_SCHEMA, SCHEMA_ENCODING, vector_schema(ACTION_SCHEMA).as_bytes()).map_err(mc)?;
        let action_channel = writer.add_channel(a, ACTION_TOPIC, MESSAGE_ENCODING, &BTreeMap::new()).map_err(mc)?;
        Ok(Self {
            writer,
            meta: meta.clone(),
            encoding,
            cameras,
            state_channel,
            action_channel,
            step: 0,
            tmp,
            path: path.to_path_buf(),
            png_buf: Vec::new(),
        })
    }

    /// Steps written so far.
    pub fn steps(&self) -> u64 {
        self.step
    }

    /// Writes one step at `time_ns` (ns since the Unix epoch): one RGB image (H*W*3, HWC) per
    /// camera in the metadata's order, the state and the action.
    pub fn write_step(
        &mut self,
        time_ns: u64,
        images: &[&[u8]],
        state: &[f32],
        action: &[f32],
    ) -> Result<(), WriteError> {
        let (w, h) = (self.meta.image_width, self.meta.image_height);
        let shape = |field, expected: usize, found: usize| {
            if expected == found {
                Ok(())
            } else {
                Err(WriteError::Shape { file: self.path.clone(), step: self.step, field, expected, found })
            }
        };
        shape("images", self.cameras.len(), images.len())?;
        for img in images {
            shape("image bytes", (w * h * 3) as usize, img.len())?;
        }
        shape("state", self.meta.state_dim as usize, state.len())?;
        shape("action", self.meta.action_dim as usize, action.len())?;
        let mut sequence = (self.step * (self.cameras.len() as u64 + 2)) as u32;
        for (cam, (img, &channel)) in self.meta.cameras.iter().zip(images.iter().zip(&self.cameras)) {
            let msg = match self.encoding {
                ImageEncoding::Png => {
                    self.png_buf.clear();
                    encode_png(&mut self.png_buf, w, h, img)
                        .map_err(|source| WriteError::Png { file: self.path.clone(), source })?;
                    serde_json::json!({
                        "timestamp": stamp(time_ns), "frame_id": cam.as_str(),
                        "data": B64.encode(&self.png_buf), "format": "png",
                    })
                }
                ImageEncoding::Raw => serde_json::json!({
                    "timestamp": stamp(time_ns), "frame_id": cam.as_str(), "width": w, "height": h,
                    "encoding": "rgb8", "step": w * 3, "data": B64.encode(img),
                }),
            };
            put(&mut self.writer, &self.path, (channel, sequence, time_ns), &msg)?;
            sequence += 1;
        }
        for (channel, values) in [(self.state_channel, state), (self.action_channel, action)] {
            let msg = serde_json::json!({ "timestamp": stamp(time_ns), "values": values });
            put(&mut self.writer, &self.path, (channel, sequence, time_ns), &msg)?;
            sequence += 1;
        }
        self.step += 1;
        Ok(())
    }

    /// Writes the summary and moves the file to its final name.
    pub fn finish(mut self) -> Result<PathBuf, WriteError> {
        self.writer.finish().map_err(|source| WriteError::Mcap { file: self.path.clone(), source })?;
        drop(self.writer);
        std::fs::rename(&self.tmp, &self.path).map_err(|source| WriteError::Io { file: self.path.clone(), source })?;
        Ok(self.path)
    }
}

/// Encodes RGB8 pixels as PNG (deterministic: fixed filter and compression).
pub fn encode_png(out: &mut Vec<u8>, width: u32, height: u32, rgb: &[u8]) -> Result<(), png::EncodingError> {
    let mut enc = png::Encoder::new(&mut *out, width, height);
    enc.set_color(png::ColorType::Rgb);
    enc.set_depth(png::BitDepth::Eight);
    enc.set_compression(png::Compression::Fast);
    let mut w = enc.write_header()?;
    w.write_image_data(rgb)?;
    w.finish()
}
