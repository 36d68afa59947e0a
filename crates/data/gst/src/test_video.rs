//! Writing short synthetic mp4 files (`videotestsrc` encoded with x264 or aom AV1), for tests
//! and examples that need a real video file without shipping one.

use std::path::Path;
use std::time::Duration;

use gstreamer as gst;
use gstreamer::prelude::*;

use crate::GstError;
use crate::error::one_line;

/// The encoder of a [`TestVideo`].
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Codec {
    /// H.264 with `x264enc` (Debian: gstreamer1.0-plugins-ugly).
    #[default]
    H264,
    /// AV1 with `av1enc`, libaom (Debian: gstreamer1.0-plugins-bad), the codec LeRobot v2+
    /// data sets use.
    Av1,
}

/// A synthetic mp4: `frames` frames of `videotestsrc pattern=<pattern>` at `fps`.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct TestVideo {
    /// Number of frames.
    pub frames: u32,
    /// Frames per second (the mp4's declared rate).
    pub fps: u32,
    /// Width in pixels.
    pub width: u32,
    /// Height in pixels.
    pub height: u32,
    /// Encoder.
    pub codec: Codec,
    /// A `videotestsrc` pattern, e.g. `ball` (moves every frame), `smpte`, `red`.
    pub pattern: String,
}

impl TestVideo {
    /// `frames` frames of a moving ball at `fps`, `width` x `height`, H.264.
    pub fn new(frames: u32, fps: u32, width: u32, height: u32) -> Self {
        Self { frames, fps, width, height, codec: Codec::H264, pattern: "ball".into() }
    }

    /// The same video with another codec.
    pub fn codec(mut self, codec: Codec) -> Self {
        self.codec = codec;
        self
    }

    /// Encodes it into `path` (overwritten), returning when the file is complete.
    pub fn write(&self, path: impl AsRef<Path>) -> Result<(), GstError> {
        crate::init()?;
        let path = path.as_ref();
        let origin = format!("file {}", path.display());
        let (encoder, hint, encode) = match self.codec {
            Codec::H264 => ("x264enc", "gstreamer1.0-plugins-ugly", "x264enc ! h264parse"),
            Codec::Av1 => ("av1enc", "gstreamer1.0-plugins-bad", "av1enc cpu-used=8 usage-profile=realtime ! av1parse"),
        };
        if gst::ElementFactory::find(encoder).is_none() {
            return Err(GstError::MissingElement { origin, element: encoder.into(), hint });
        }
        let description = format!(
            "videotestsrc num-buffers={} pattern={} ! video/x-raw,format=I420,width={},height={},framerate={}/1 \
             ! {encode} ! mp4mux ! filesink name=wmwatch_out",
            self.frames, self.pattern, self.width, self.height, self.fps
        );
        let parse_error = |message: String| GstError::Parse { origin: origin.clone(), message: one_line(&message) };
        let pipeline = gst::parse::launch_full(&description, None, gst::ParseFlags::FATAL_ERRORS)
            .map_err(|e| parse_error(e.message().to_string()))?
            .downcast::<gst::Pipeline>()
            .map_err(|_| parse_error("not a pipeline".into()))?;
        let sink = pipeline.by_name("wmwatch_out").ok_or_else(|| parse_error("no filesink".into()))?;
        sink.set_property("location", path.to_string_lossy().as_ref());
        let bus = pipeline.bus().ok_or_else(|| parse_error("no bus".into()))?;
        let result = (|| {
            pipeline.set_state(gst::State::Playing).map_err(|_| {
                GstError::element(&origin, "pipeline".into(), "could not start the encoder".into(), None)
            })?;
            let timeout = Duration::from_secs(120);
            let msg = bus
                .timed_pop_filtered(
                    gst::ClockTime::from_seconds(timeout.as_secs()),
                    &[gst::MessageType::Eos, gst::MessageType::Error],
                )
                .ok_or(GstError::Stalled { origin: origin.clone(), waited: timeout })?;
            match msg.view() {
                gst::MessageView::Error(e) => Err(GstError::posted(&origin, &msg, e)),
                _ => Ok(()),
            }
        })();
        let _ = pipeline.set_state(gst::State::Null);
        result
    }
}
