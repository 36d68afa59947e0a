//! `wmwatch-gst`: GStreamer pipelines (`v4l2src`, `rtspsrc`, `filesrc ! decodebin`,
//! `videotestsrc`) ending in fixed-size RGB frames, for the ingest camera source and for
//! decoding data set videos.
//!
//! - [`VideoFile`]: decode a video file (H.264 or AV1 mp4, as LeRobot data sets store them;
//!   anything `decodebin` opens) into [`VideoFrame`]s of one size with their timestamps, plus
//!   the file's declared frame rate and duration.
//! - [`RgbPipeline`]: any gst-launch description producing video, with the tail that makes
//!   every frame packed RGB of one size appended, pulled frame by frame ([`Pulled`]) and copied
//!   straight into a caller's buffer ([`RgbSample::copy_to`], honouring row padding); a leaky
//!   queue for live cameras counts the frames it drops ([`RgbPipeline::dropped`]).
//! - [`TestVideo`]: write a short synthetic mp4 (x264 or AV1), for tests.
//!
//! Every error is a [`GstError`] naming the file or pipeline and, for GStreamer's own errors,
//! the element that raised it. GStreamer is initialised on first use ([`init`]).
//!
//! Debian packages: `gstreamer1.0-tools gstreamer1.0-plugins-base gstreamer1.0-plugins-good
//! gstreamer1.0-plugins-bad gstreamer1.0-plugins-ugly gstreamer1.0-libav` and, to build,
//! `libgstreamer1.0-dev libgstreamer-plugins-base1.0-dev` (`scripts/setup` installs them).
//!
//! ```no_run
//! # fn main() -> Result<(), wmwatch_gst::GstError> {
//! use wmwatch_gst::{TestVideo, VideoFile};
//! TestVideo::new(30, 10, 64, 48).write("/tmp/ball.mp4")?;
//! let frames = VideoFile::open("/tmp/ball.mp4", 32, 32)?.collect::<Result<Vec<_>, _>>()?;
//! assert_eq!(frames.len(), 30);
//! # Ok(()) }
//! ```

mod error;
mod pipeline;
mod test_video;
mod video_file;

use std::sync::OnceLock;

pub use error::GstError;
pub use pipeline::{Pulled, RgbOptions, RgbPipeline, RgbSample};
pub use test_video::{Codec, TestVideo};
pub use video_file::{VideoFile, VideoFrame};

/// Initialises GStreamer once per process (later calls return the first call's result).
pub fn init() -> Result<(), GstError> {
    static INIT: OnceLock<Result<(), String>> = OnceLock::new();
    INIT.get_or_init(|| gstreamer::init().map_err(|e| e.message().to_string()))
        .clone()
        .map_err(|message| GstError::Init { message })
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)] // tests: a failed unwrap is a failed test

    use std::time::{Duration, Instant};

    use gstreamer::prelude::*;

    use super::*;

    #[test]
    fn an_h264_mp4_decodes_to_every_frame_with_increasing_timestamps() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("ball.mp4");
        TestVideo::new(12, 20, 64, 48).write(&path).unwrap();
        let mut video = VideoFile::open(&path, 30, 20).unwrap();
        assert_eq!(video.native_fps(), Some(20.0));
        let duration = video.duration_ns().unwrap();
        assert!((duration as i64 - 600_000_000).abs() < 2_000_000, "{duration}");
        let frames: Vec<VideoFrame> = (&mut video).collect::<Result<_, _>>().unwrap();
        assert_eq!(frames.len(), 12);
        assert_eq!(video.frames_read(), 12);
        assert!(video.next().is_none(), "ended for good");
        // Width 30 pads RGB rows to 92 bytes in GStreamer; the copies are packed.
        assert!(frames.iter().all(|f| f.rgb.len() == 30 * 20 * 3));
        for (i, pair) in frames.windows(2).enumerate() {
            assert_eq!(pair[1].pts_ns - pair[0].pts_ns, 50_000_000, "frame {i} to {}", i + 1);
        }
        // The ball moves: consecutive frames differ.
        assert!(frames.windows(2).all(|p| p[0].rgb != p[1].rgb));
    }

    #[test]
    fn an_av1_mp4_decodes_too() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("ball-av1.mp4");
        TestVideo::new(6, 10, 64, 48).codec(Codec::Av1).write(&path).unwrap();
        let video = VideoFile::open(&path, 16, 16).unwrap();
        assert_eq!(video.native_fps(), Some(10.0));
        let frames: Vec<VideoFrame> = video.collect::<Result<_, _>>().unwrap();
        assert_eq!(frames.len(), 6);
        assert!(frames.windows(2).all(|p| p[1].pts_ns > p[0].pts_ns));
    }

    #[test]
    fn a_packed_frame_has_the_colours_of_the_source() {
        // A solid colour at an odd width (row padding in GStreamer) comes out packed and exact.
        let p = RgbPipeline::parse(
            "videotestsrc num-buffers=2 pattern=solid-color foreground-color=0xff1020f0",
            RgbOptions::file(30, 7),
        )
        .unwrap();
        p.play().unwrap();
        let Pulled::Frame(s) = p.pull(Duration::from_secs(10)).unwrap() else { panic!("no frame") };
        let rgb = s.to_vec().unwrap();
        assert_eq!(rgb.len(), 30 * 7 * 3);
        assert!(rgb.chunks(3).all(|px| px == [0x10, 0x20, 0xf0]), "{:?}", &rgb[..12]);
        assert!(matches!(p.pull(Duration::from_secs(10)).unwrap(), Pulled::Frame(_)));
        assert!(matches!(p.pull(Duration::from_secs(10)).unwrap(), Pulled::Eos));
    }

    #[test]
    fn missing_files_and_bad_pipelines_are_named_in_the_error() {
        let e = VideoFile::open("/nonexistent/ep.mp4", 8, 8).unwrap_err().to_string();
        assert!(e.starts_with("file /nonexistent/ep.mp4: /GstPipeline:"), "{e}");
        assert!(e.contains("filesrc") && !e.contains('\n'), "{e}");

        let e = RgbPipeline::parse("videotestsrc ! nosuchelement", RgbOptions::live(8, 8)).unwrap_err();
        assert!(matches!(e, GstError::Parse { .. }), "{e:?}");
        let e = e.to_string();
        assert!(e.starts_with(r#"pipeline "videotestsrc ! nosuchelement" does not parse: "#), "{e}");
        assert!(e.contains("nosuchelement"), "{e}");
    }

    #[test]
    fn a_slow_puller_of_a_live_source_loses_frames_and_each_is_counted() {
        // 100 fps live; we take one frame every 50 ms for ~1 s. Every frame the camera made is
        // either pulled, dropped by the leaky queue (counted), or still queued.
        let opts = RgbOptions { max_buffers: 3, ..RgbOptions::live(16, 16) };
        let p = RgbPipeline::parse("videotestsrc is-live=true ! video/x-raw,framerate=100/1", opts).unwrap();
        p.play().unwrap();
        let (mut pulled, mut first, mut last) = (0u64, None, 0u64);
        let mut take = |s: RgbSample| {
            let pts = s.pts_ns().unwrap();
            first.get_or_insert(pts);
            last = pts;
            pulled += 1;
        };
        let start = Instant::now();
        while start.elapsed() < Duration::from_millis(1000) {
            if let Pulled::Frame(s) = p.pull(Duration::from_secs(5)).unwrap() {
                take(s);
            }
            std::thread::sleep(Duration::from_millis(50));
        }
        // Stop the camera and drain what is queued: then every frame it made was either
        // pulled or dropped.
        assert!(p.pipeline().send_event(gstreamer::event::Eos::new()));
        while let Pulled::Frame(s) = p.pull(Duration::from_secs(5)).unwrap() {
            take(s);
        }
        let dropped = p.dropped();
        let made = (last - first.unwrap()) / 10_000_000 + 1;
        assert!(dropped > made / 2, "pulled {pulled}, dropped {dropped}, made {made}");
        // One more is allowed: the overrun signal can race a dequeue that made room after all.
        assert!((made..=made + 1).contains(&(pulled + dropped)), "pulled {pulled} + dropped {dropped} vs made {made}");
        assert_eq!(RgbPipeline::parse("videotestsrc", RgbOptions::file(8, 8)).unwrap().dropped(), 0);
    }
}
