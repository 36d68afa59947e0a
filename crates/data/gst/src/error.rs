//! The one error type of this crate.

use std::time::Duration;

use gstreamer as gst;
use gstreamer::prelude::*;

/// Why a pipeline or a video file could not give a frame.
///
/// Every variant names `origin`: the video file (`file /data/ep0.mp4`) or the pipeline
/// description the user wrote (`pipeline "v4l2src device=/dev/video0"`), so a message read in a
/// log says which camera or file it is about.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum GstError {
    /// `gst_init` failed (no GStreamer libraries, or a broken plugin registry).
    #[error("GStreamer could not be initialised: {message}")]
    Init {
        /// GStreamer's message.
        message: String,
    },
    /// The pipeline description does not parse (gst-launch syntax, unknown element or
    /// property, elements that cannot be linked).
    #[error("{origin} does not parse: {message}")]
    Parse {
        /// The pipeline or file.
        origin: String,
        /// GStreamer's message, e.g. `no element "v4l2scr"`.
        message: String,
    },
    /// An element this crate needs is not installed.
    #[error("{origin}: GStreamer element {element} is not installed ({hint})")]
    MissingElement {
        /// The pipeline or file.
        origin: String,
        /// The element factory, e.g. `x264enc`.
        element: String,
        /// The Debian package that ships it.
        hint: &'static str,
    },
    /// An element of the pipeline posted an error, or the pipeline refused to start.
    #[error("{origin}: {element}: {message}{}", debug.as_deref().map(|d| format!(" ({d})")).unwrap_or_default())]
    Element {
        /// The pipeline or file.
        origin: String,
        /// The element's path, e.g. `/GstPipeline:pipeline0/GstFileSrc:filesrc0`, or `pipeline`
        /// when GStreamer said nothing more specific.
        element: String,
        /// GStreamer's message, e.g. `Resource not found.`.
        message: String,
        /// GStreamer's debug detail, on one line.
        debug: Option<String>,
    },
    /// Nothing came out of the pipeline for `waited`.
    #[error("{origin}: no frame for {waited:?}")]
    Stalled {
        /// The pipeline or file.
        origin: String,
        /// How long it waited.
        waited: Duration,
    },
    /// A frame did not have the negotiated RGB size (caps renegotiated, or a short buffer).
    #[error("{origin}: frame is {got}, expected RGB {width}x{height}")]
    WrongSize {
        /// The pipeline or file.
        origin: String,
        /// What the frame was.
        got: String,
        /// Expected width.
        width: u32,
        /// Expected height.
        height: u32,
    },
}

impl GstError {
    /// An element error from a bus message or a failed state change, on one line.
    pub(crate) fn element(origin: &str, element: String, message: String, debug: Option<String>) -> Self {
        GstError::Element {
            origin: origin.to_string(),
            element,
            message: one_line(&message),
            debug: debug.map(|d| one_line(&d)),
        }
    }

    /// The error an element posted on the bus (`msg` is the message `e` is the view of).
    pub(crate) fn posted(origin: &str, msg: &gst::Message, e: &gst::message::Error) -> Self {
        GstError::element(origin, source_path(msg), e.error().message().to_string(), e.debug().map(|d| d.to_string()))
    }
}

/// The path of the element that posted `msg`, or `pipeline` when it names none.
pub(crate) fn source_path(msg: &gst::Message) -> String {
    msg.src().map(|s| s.path_string().to_string()).unwrap_or_else(|| "pipeline".into())
}

/// GStreamer's messages can span lines; a log line should not.
pub(crate) fn one_line(s: &str) -> String {
    s.split_whitespace().collect::<Vec<_>>().join(" ")
}
