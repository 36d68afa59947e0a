//! A GStreamer pipeline that ends in fixed-size RGB frames, pulled from an `appsink`.
//!
//! The user writes the head (`v4l2src device=/dev/video0`, `rtspsrc location=... ! decodebin`);
//! [`RgbPipeline`] appends the tail that makes every frame the same size and format:
//!
//! ```text
//! HEAD ! queue ! videoconvert ! videoscale [! videorate ! ] capsfilter(RGB WxH[,framerate]) ! appsink
//! ```
//!
//! The `queue` is where frames wait for the puller. A live source does not wait, so with
//! [`RgbOptions::leaky`] the queue drops its oldest frame when full and every such drop is
//! counted ([`RgbPipeline::dropped`], from the queue's `overrun` signal, which fires once per
//! dropped frame when only the buffer count is limited). Without it (files) the queue blocks
//! and the decoder waits: nothing is lost.

use std::mem::MaybeUninit;
use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};
use std::time::Duration;

use gstreamer as gst;
use gstreamer::prelude::*;
use gstreamer_app::AppSink;
use gstreamer_video::prelude::*;
use gstreamer_video::{VideoFormat, VideoFrameRef, VideoInfo};

use crate::GstError;
use crate::error::{one_line, source_path};

/// Name of the appended queue, appsink and capsfilter (unlikely to clash with a user's names).
const QUEUE: &str = "wmwatch_queue";
const SINK: &str = "wmwatch_sink";

/// How the tail of an [`RgbPipeline`] behaves.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct RgbOptions {
    /// Frame width after scaling.
    pub width: u32,
    /// Frame height after scaling.
    pub height: u32,
    /// Frames the queue holds for the puller (at least 1).
    pub max_buffers: u32,
    /// Live sources: drop (and count) the oldest queued frame when the puller is behind.
    /// Off: the source waits for the puller (files; nothing is dropped).
    pub leaky: bool,
    /// Hand out each frame at its timestamp against the pipeline clock, so a file plays at its
    /// own rate. Off: as soon as it is decoded.
    pub sync: bool,
    /// Convert to this frame rate (numerator, denominator) with `videorate` (drops or
    /// duplicates frames); `None`: keep the source's rate.
    pub framerate: Option<(i32, i32)>,
}

impl RgbOptions {
    /// A live camera at `width` x `height`: leaky queue of 4, no clock sync, native rate.
    pub fn live(width: u32, height: u32) -> Self {
        Self { width, height, max_buffers: 4, leaky: true, sync: false, framerate: None }
    }

    /// A file decoded as fast as it is pulled, nothing dropped.
    pub fn file(width: u32, height: u32) -> Self {
        Self { width, height, max_buffers: 4, leaky: false, sync: false, framerate: None }
    }

    /// The tail appended to a user's pipeline head.
    fn tail(&self) -> String {
        let leaky = if self.leaky { "downstream" } else { "no" };
        let (rate, rate_caps) = match self.framerate {
            Some((n, d)) => ("videorate ! ", format!(",framerate={n}/{d}")),
            None => ("", String::new()),
        };
        format!(
            "queue name={QUEUE} leaky={leaky} max-size-buffers={} max-size-bytes=0 max-size-time=0 \
             ! videoconvert ! videoscale ! {rate}video/x-raw,format=RGB,width={},height={}{rate_caps} \
             ! appsink name={SINK} sync={} max-buffers=1 drop=false qos=false emit-signals=false",
            self.max_buffers.max(1),
            self.width,
            self.height,
            self.sync,
        )
    }
}

/// What [`RgbPipeline::pull`] got.
#[derive(Debug)]
pub enum Pulled {
    /// A frame.
    Frame(RgbSample),
    /// No frame within the timeout, and no error: try again.
    Timeout,
    /// The stream ended (end of file, `num-buffers` reached, a network source closed).
    Eos,
}

/// A parsed pipeline ending in an appsink of RGB frames; set to `NULL` when dropped.
#[derive(Debug)]
pub struct RgbPipeline {
    origin: Arc<str>,
    pipeline: gst::Pipeline,
    sink: AppSink,
    bus: gst::Bus,
    overruns: Arc<AtomicU64>,
    opts: RgbOptions,
}

impl RgbPipeline {
    /// Parses `head ! <tail>` without starting it. `head` is gst-launch syntax producing video.
    pub fn parse(head: &str, opts: RgbOptions) -> Result<Self, GstError> {
        Self::parse_named(head, &format!("pipeline {:?}", head.trim()), opts)
    }

    /// As [`RgbPipeline::parse`], with `origin` naming it in errors.
    pub(crate) fn parse_named(head: &str, origin: &str, opts: RgbOptions) -> Result<Self, GstError> {
        crate::init()?;
        let parse_error = |message: String| GstError::Parse { origin: origin.to_string(), message: one_line(&message) };
        let head = head.trim().trim_end_matches('!').trim_end();
        if head.is_empty() {
            return Err(parse_error("the pipeline is empty".into()));
        }
        let description = format!("{head} ! {}", opts.tail());
        let element = gst::parse::launch_full(&description, None, gst::ParseFlags::FATAL_ERRORS)
            .map_err(|e| parse_error(e.message().to_string()))?;
        let pipeline =
            element.downcast::<gst::Pipeline>().map_err(|_| parse_error("the description is not a pipeline".into()))?;
        let sink = pipeline
            .by_name(SINK)
            .and_then(|e| e.downcast::<AppSink>().ok())
            .ok_or_else(|| parse_error(format!("no appsink named {SINK} (is the name taken?)")))?;
        let queue = pipeline.by_name(QUEUE).ok_or_else(|| parse_error(format!("no queue named {QUEUE}")))?;
        let overruns = Arc::new(AtomicU64::new(0));
        if opts.leaky {
            let count = overruns.clone();
            queue.connect("overrun", false, move |_| {
                count.fetch_add(1, Ordering::Relaxed);
                None
            });
        }
        let bus = pipeline.bus().ok_or_else(|| parse_error("the pipeline has no bus".into()))?;
        Ok(Self { origin: origin.into(), pipeline, sink, bus, overruns, opts })
    }

    /// What errors call it: `pipeline "<head>"` or `file <path>`.
    pub fn origin(&self) -> &str {
        &self.origin
    }

    /// The options it was built with.
    pub fn options(&self) -> RgbOptions {
        self.opts
    }

    /// The GStreamer pipeline, e.g. to set a property of a named element before it starts.
    pub fn pipeline(&self) -> &gst::Pipeline {
        &self.pipeline
    }

    /// Starts it. A source that cannot open (no device, connection refused) fails here with
    /// its element's message; most other failures arrive later, from [`RgbPipeline::pull`].
    pub fn play(&self) -> Result<(), GstError> {
        self.set_state(gst::State::Playing)
    }

    /// Prerolls it (`PAUSED`, waiting up to `timeout`): the first frame is decoded, caps and
    /// duration become known. Live sources do not preroll and return at once.
    pub fn preroll(&self, timeout: Duration) -> Result<(), GstError> {
        self.set_state(gst::State::Paused)?;
        let (result, _, _) = self.pipeline.state(gst::ClockTime::from_nseconds(timeout.as_nanos() as u64));
        match result {
            Ok(gst::StateChangeSuccess::Async) => {
                Err(GstError::Stalled { origin: self.origin.to_string(), waited: timeout })
            }
            Ok(_) => self.check_bus(),
            Err(_) => Err(self.bus_error().unwrap_or_else(|| self.state_error(gst::State::Paused))),
        }
    }

    fn set_state(&self, state: gst::State) -> Result<(), GstError> {
        match self.pipeline.set_state(state) {
            Ok(_) => Ok(()),
            Err(_) => Err(self.bus_error().unwrap_or_else(|| self.state_error(state))),
        }
    }

    fn state_error(&self, state: gst::State) -> GstError {
        GstError::element(&self.origin, "pipeline".into(), format!("could not go to {state:?}"), None)
    }

    /// Stops it (`NULL`), releasing devices and sockets. It can be played again.
    pub fn stop(&self) {
        let _ = self.pipeline.set_state(gst::State::Null);
    }

    /// The first error on the bus, if any (other messages are discarded; warnings are logged
    /// at debug level).
    fn bus_error(&self) -> Option<GstError> {
        while let Some(msg) = self.bus.pop_filtered(&[gst::MessageType::Error, gst::MessageType::Warning]) {
            match msg.view() {
                gst::MessageView::Error(e) => return Some(GstError::posted(&self.origin, &msg, e)),
                gst::MessageView::Warning(w) => {
                    let element = source_path(&msg);
                    tracing::debug!(origin = %self.origin, element, warning = %w.error(), "GStreamer warning");
                }
                _ => {}
            }
        }
        None
    }

    fn check_bus(&self) -> Result<(), GstError> {
        self.bus_error().map_or(Ok(()), Err)
    }

    /// Waits up to `timeout` for the next frame. An element's error is returned as
    /// [`GstError::Element`] (at the latest one `timeout` after it happened).
    pub fn pull(&self, timeout: Duration) -> Result<Pulled, GstError> {
        self.check_bus()?;
        let t = gst::ClockTime::from_nseconds(timeout.as_nanos() as u64);
        match self.sink.try_pull_sample(t) {
            Some(sample) => Ok(Pulled::Frame(RgbSample {
                sample,
                origin: self.origin.clone(),
                width: self.opts.width,
                height: self.opts.height,
            })),
            None => {
                self.check_bus()?;
                if self.sink.is_eos() { Ok(Pulled::Eos) } else { Ok(Pulled::Timeout) }
            }
        }
    }

    /// Frames the leaky queue dropped since the pipeline was built (0 unless
    /// [`RgbOptions::leaky`]).
    pub fn dropped(&self) -> u64 {
        self.overruns.load(Ordering::Relaxed)
    }

    /// The caps negotiated at the appsink, once the first frame has come.
    pub fn negotiated(&self) -> Option<VideoInfo> {
        let caps = self.sink.static_pad("sink")?.current_caps()?;
        VideoInfo::from_caps(&caps).ok()
    }

    /// The negotiated frame rate in frames per second (`None` before the first frame, or for a
    /// variable-rate source, whose caps say `0/1`).
    pub fn framerate(&self) -> Option<f64> {
        fps_of(&self.negotiated()?)
    }

    /// The pipeline's running time now, in ns (its clock's time less its base time), on the
    /// scale of a live source's timestamps: `running_time_ns() - pts_ns()` is how long ago a live
    /// frame was captured. `None` before it plays.
    pub fn running_time_ns(&self) -> Option<u64> {
        let clock = self.pipeline.clock()?;
        let now = clock.time();
        Some(now.nseconds().saturating_sub(self.pipeline.base_time()?.nseconds()))
    }

    /// The duration the pipeline reports (files, once prerolled).
    pub fn duration_ns(&self) -> Option<u64> {
        self.pipeline.query_duration::<gst::ClockTime>().map(|d| d.nseconds())
    }
}

pub(crate) fn fps_of(info: &VideoInfo) -> Option<f64> {
    let f = info.fps();
    (f.numer() > 0 && f.denom() > 0).then(|| f.numer() as f64 / f.denom() as f64)
}

/// `dst.write_copy_of_slice(src)` (stable only since Rust 1.93, above this workspace's MSRV): a
/// memcpy even in debug builds, where a per-byte loop over a 1280x720 image costs milliseconds.
fn copy_row(dst: &mut [MaybeUninit<u8>], src: &[u8]) {
    assert_eq!(dst.len(), src.len(), "copy_row: length mismatch");
    // SAFETY: both slices are valid for `len` bytes and do not overlap (one is borrowed
    // mutably); MaybeUninit<u8> has the size and alignment of u8.
    unsafe { std::ptr::copy_nonoverlapping(src.as_ptr(), dst.as_mut_ptr().cast::<u8>(), src.len()) };
}

impl Drop for RgbPipeline {
    fn drop(&mut self) {
        self.stop();
    }
}

/// One RGB frame pulled from an [`RgbPipeline`], not yet copied out of GStreamer's buffer.
#[derive(Debug)]
pub struct RgbSample {
    sample: gst::Sample,
    origin: Arc<str>,
    width: u32,
    height: u32,
}

impl RgbSample {
    /// Presentation timestamp in ns (stream time of a file; running time of a live source).
    pub fn pts_ns(&self) -> Option<u64> {
        self.sample.buffer()?.pts().map(|t| t.nseconds())
    }

    /// Bytes of the packed RGB image: width * height * 3.
    pub fn len(&self) -> usize {
        self.width as usize * self.height as usize * 3
    }

    /// Never true (a frame has at least one pixel); here because `len` is.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// Copies the image, row by row, into `dst` (exactly [`RgbSample::len`] bytes), dropping
    /// any row padding GStreamer added (RGB rows are padded to 4 bytes, e.g. width 30 gives 92
    /// byte rows for 90 bytes of pixels).
    pub fn copy_to(&self, dst: &mut [MaybeUninit<u8>]) -> Result<(), GstError> {
        let wrong = |got: String| GstError::WrongSize {
            origin: self.origin.to_string(),
            got,
            width: self.width,
            height: self.height,
        };
        let caps = self.sample.caps().ok_or_else(|| wrong("a frame without caps".into()))?;
        let info = VideoInfo::from_caps(caps).map_err(|_| wrong(format!("{caps}")))?;
        if info.format() != VideoFormat::Rgb || info.width() != self.width || info.height() != self.height {
            return Err(wrong(format!("{:?} {}x{}", info.format(), info.width(), info.height())));
        }
        let buffer = self.sample.buffer().ok_or_else(|| wrong("a sample without a buffer".into()))?;
        let frame = VideoFrameRef::from_buffer_ref_readable(buffer, &info)
            .map_err(|_| wrong(format!("a buffer of {} bytes", buffer.size())))?;
        let row = self.width as usize * 3;
        let stride = frame.plane_stride()[0] as usize;
        let data = frame.plane_data(0).map_err(|_| wrong("an unreadable plane".into()))?;
        let rows = self.height as usize;
        if dst.len() != row * rows || stride < row || data.len() < stride * (rows - 1) + row {
            return Err(wrong(format!("{} bytes with stride {stride} for a {} byte slot", data.len(), dst.len())));
        }
        for (y, out) in dst.chunks_exact_mut(row).enumerate() {
            copy_row(out, &data[y * stride..y * stride + row]);
        }
        Ok(())
    }

    /// The image as packed RGB bytes.
    pub fn to_vec(&self) -> Result<Vec<u8>, GstError> {
        let mut out = Vec::with_capacity(self.len());
        self.copy_to(&mut out.spare_capacity_mut()[..self.len()])?;
        // SAFETY: copy_to initialised all len() bytes of the spare capacity.
        unsafe { out.set_len(self.len()) };
        Ok(out)
    }
}
