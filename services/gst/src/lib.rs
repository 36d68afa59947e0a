//! `wmwatch-gst`: GStreamer pipelines (`v4l2src`, `rtspsrc`, `filesrc ! decodebin`,
//! `videotestsrc`) ending in fixed-size RGB frames, for the ingest camera source and for
//! decoding data set videos.
