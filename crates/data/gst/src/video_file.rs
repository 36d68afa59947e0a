//! Decoding a video file (H.264 or AV1 mp4, anything `decodebin` can open) into fixed-size RGB
//! frames with their timestamps, for data set importers.

use std::path::{Path, PathBuf};
use std::time::Duration;

use gstreamer::prelude::*;

use crate::GstError;
use crate::pipeline::{Pulled, RgbOptions, RgbPipeline};

/// How long opening may take to decode the first frame, and one frame may take after that.
const FRAME_TIMEOUT: Duration = Duration::from_secs(20);

/// One decoded frame.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct VideoFrame {
    /// Presentation timestamp in ns from the start of the file's stream (as the container
    /// says; the first frame is usually at 0).
    pub pts_ns: u64,
    /// Packed RGB, `width * height * 3` bytes, rows top to bottom, no padding.
    pub rgb: Vec<u8>,
}

/// A video file decoded to RGB frames of one size, in order, as an iterator.
///
/// The pipeline is `filesrc ! decodebin ! queue ! videoconvert ! videoscale !
/// video/x-raw,format=RGB,width=W,height=H ! appsink sync=false`: frames are decoded as fast
/// as they are taken, and each is scaled (aspect ratio not kept) to `width` x `height`.
/// The iterator ends at the end of the stream; after an error it yields that error once and
/// then ends.
///
/// ```no_run
/// # fn main() -> Result<(), wmwatch_gst::GstError> {
/// let mut video = wmwatch_gst::VideoFile::open("episode_000000.mp4", 96, 96)?;
/// println!("{:?} fps, {:?} ns", video.native_fps(), video.duration_ns());
/// for frame in &mut video {
///     let frame = frame?;
///     assert_eq!(frame.rgb.len(), 96 * 96 * 3);
/// }
/// # Ok(()) }
/// ```
#[derive(Debug)]
pub struct VideoFile {
    path: PathBuf,
    pipeline: RgbPipeline,
    fps: Option<f64>,
    duration_ns: Option<u64>,
    index: u64,
    last_pts: Option<u64>,
    done: bool,
}

impl VideoFile {
    /// Opens `path` and decodes its first frame (so a file that is missing, is not a video, or
    /// needs a decoder that is not installed fails here, naming the file and the element).
    pub fn open(path: impl AsRef<Path>, width: u32, height: u32) -> Result<Self, GstError> {
        let path = path.as_ref().to_path_buf();
        let origin = format!("file {}", path.display());
        let pipeline = RgbPipeline::parse_named(
            "filesrc name=wmwatch_file ! decodebin",
            &origin,
            RgbOptions::file(width, height),
        )?;
        let filesrc = pipeline
            .pipeline()
            .by_name("wmwatch_file")
            .ok_or_else(|| GstError::Parse { origin: origin.clone(), message: "no filesrc".into() })?;
        filesrc.set_property("location", path.to_string_lossy().as_ref());
        pipeline.preroll(FRAME_TIMEOUT)?;
        let (fps, duration_ns) = (pipeline.framerate(), pipeline.duration_ns());
        pipeline.play()?;
        Ok(Self { path, pipeline, fps, duration_ns, index: 0, last_pts: None, done: false })
    }

    /// The file.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// The frame rate the stream declares (`None` for variable-rate streams).
    pub fn native_fps(&self) -> Option<f64> {
        self.fps
    }

    /// The duration the container declares, in ns.
    pub fn duration_ns(&self) -> Option<u64> {
        self.duration_ns
    }

    /// Frames handed out so far.
    pub fn frames_read(&self) -> u64 {
        self.index
    }

    fn next_frame(&mut self) -> Result<Option<VideoFrame>, GstError> {
        match self.pipeline.pull(FRAME_TIMEOUT)? {
            Pulled::Eos => Ok(None),
            Pulled::Timeout => {
                Err(GstError::Stalled { origin: self.pipeline.origin().to_string(), waited: FRAME_TIMEOUT })
            }
            Pulled::Frame(sample) => {
                let rgb = sample.to_vec()?;
                // A buffer without a timestamp (rare in mp4): one frame period after the last.
                let period = self.fps.map_or(0, |f| (1e9 / f) as u64);
                let pts_ns =
                    sample.pts_ns().unwrap_or_else(|| self.last_pts.map_or(self.index * period, |p| p + period));
                self.last_pts = Some(pts_ns);
                self.index += 1;
                Ok(Some(VideoFrame { pts_ns, rgb }))
            }
        }
    }
}

impl Iterator for VideoFile {
    type Item = Result<VideoFrame, GstError>;

    fn next(&mut self) -> Option<Self::Item> {
        if self.done {
            return None;
        }
        let next = self.next_frame().transpose();
        if !matches!(next, Some(Ok(_))) {
            self.done = true;
            self.pipeline.stop();
        }
        next
    }
}

impl std::iter::FusedIterator for VideoFile {}
