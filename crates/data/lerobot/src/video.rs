//! Matching table rows to video frames.
//!
//! A row at `timestamp` t of an episode whose frames start at `from_timestamp` f in its video
//! (0 in v2.x, where each episode has its own file) wants the frame shown at video time
//! f + t. The cursor decodes a file forward once, keeping the two frames around the requested
//! time, and answers with the nearest one if it lies within a tolerance (half a frame period),
//! so a v3.0 file holding many episodes back to back is decoded once for all of them.
//!
//! Video time is measured from the file's first decoded frame: LeRobot's encoders start files
//! at 0, and an mp4 whose first frame is stamped later (B-frame delay without an edit list)
//! is thereby read as LeRobot meant it.

use std::path::{Path, PathBuf};

/// A decoded frame: its presentation time and its RGB8 pixels at the import size.
#[derive(Debug, Clone, PartialEq)]
pub struct DecodedFrame {
    /// Presentation time, nanoseconds, as the container stamps it.
    pub pts_ns: u64,
    /// `width * height * 3` bytes, row-major RGB.
    pub rgb: Vec<u8>,
}

/// A decoder's error, boxed (the decoder lives in `wmwatch-gst`).
pub type DecodeError = Box<dyn std::error::Error + Send + Sync + 'static>;

/// A source of decoded frames in presentation order.
pub type FrameStream = Box<dyn Iterator<Item = Result<DecodedFrame, DecodeError>> + Send>;

/// What the cursor found for a requested time.
#[derive(Debug, PartialEq)]
pub enum Match<'a> {
    /// The nearest frame, within the tolerance.
    Frame(&'a [u8]),
    /// No frame within the tolerance; the nearest decoded one is this far away, seconds.
    Missing {
        /// Video time of the nearest frame, seconds (None if the video has none).
        nearest_s: Option<f64>,
    },
    /// The video ended before the requested time.
    Ended {
        /// Video time of its last frame, seconds (None if it had no frame at all).
        last_s: Option<f64>,
    },
}

/// Decoding a video failed part-way.
#[derive(Debug, thiserror::Error)]
#[error("{}: decoding failed after {frames} frames: {source}", file.display())]
pub struct VideoError {
    /// The video.
    pub file: PathBuf,
    /// Frames decoded before the error.
    pub frames: u64,
    /// The decoder's error.
    pub source: DecodeError,
}

/// Reads one video forward, answering "the frame at time t" for increasing t.
pub struct VideoCursor {
    file: PathBuf,
    stream: FrameStream,
    origin_ns: Option<u64>,
    frames: u64,
    ended: bool,
    /// The last frame at or before the last requested time.
    prev: Option<(f64, Vec<u8>)>,
    /// The first frame after it.
    next: Option<(f64, Vec<u8>)>,
}

impl std::fmt::Debug for VideoCursor {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("VideoCursor").field("file", &self.file).field("frames", &self.frames).finish()
    }
}

impl VideoCursor {
    /// A cursor over `stream`, the frames of `file`.
    pub fn new(file: &Path, stream: FrameStream) -> Self {
        Self { file: file.to_path_buf(), stream, origin_ns: None, frames: 0, ended: false, prev: None, next: None }
    }

    /// The video.
    pub fn file(&self) -> &Path {
        &self.file
    }

    /// Whether a request for `t` would need frames already passed (the caller reopens).
    pub fn is_past(&self, t: f64, tolerance: f64) -> bool {
        self.prev.as_ref().is_some_and(|(pt, _)| *pt > t + tolerance)
    }

    fn pull(&mut self) -> Result<(), VideoError> {
        match self.stream.next() {
            None => {
                self.ended = true;
                self.next = None;
            }
            Some(Err(source)) => {
                self.ended = true;
                self.next = None;
                return Err(VideoError { file: self.file.clone(), frames: self.frames, source });
            }
            Some(Ok(f)) => {
                let origin = *self.origin_ns.get_or_insert(f.pts_ns);
                self.frames += 1;
                self.next = Some((f.pts_ns.saturating_sub(origin) as f64 / 1e9, f.rgb));
            }
        }
        Ok(())
    }

    /// The frame nearest to video time `t` (seconds) within `tolerance`. Requests must not go
    /// backwards by more than the tolerance (see [`VideoCursor::is_past`]).
    pub fn frame_at(&mut self, t: f64, tolerance: f64) -> Result<Match<'_>, VideoError> {
        if self.next.is_none() && !self.ended {
            self.pull()?;
        }
        while self.next.as_ref().is_some_and(|(nt, _)| *nt <= t) {
            self.prev = self.next.take();
            self.pull()?;
        }
        let dist = |f: &Option<(f64, Vec<u8>)>| f.as_ref().map(|(ft, _)| (ft - t).abs());
        let (dp, dn) = (dist(&self.prev), dist(&self.next));
        let use_next = match (dp, dn) {
            (Some(p), Some(n)) => n < p,
            (None, Some(_)) => true,
            _ => false,
        };
        let best = if use_next { &self.next } else { &self.prev };
        // A little slack for timestamps stored as float32 seconds.
        let slack = tolerance + 1e-6;
        match best {
            Some((ft, rgb)) if (ft - t).abs() <= slack => Ok(Match::Frame(rgb)),
            Some((ft, _)) if self.ended && self.next.is_none() && *ft < t => Ok(Match::Ended { last_s: Some(*ft) }),
            None if self.ended => Ok(Match::Ended { last_s: None }),
            best => Ok(Match::Missing { nearest_s: best.as_ref().map(|(ft, _)| *ft) }),
        }
    }
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)] // a test: a failed unwrap is a failed test
    use super::*;

    /// Frames stamped at `times_ms` (plus `offset_ms`), each one byte holding its position.
    fn stream(times_ms: &[u64], offset_ms: u64) -> FrameStream {
        let frames: Vec<_> = times_ms
            .iter()
            .enumerate()
            .map(|(i, t)| Ok(DecodedFrame { pts_ns: (t + offset_ms) * 1_000_000, rgb: vec![i as u8] }))
            .collect();
        Box::new(frames.into_iter())
    }

    fn at(c: &mut VideoCursor, t: f64) -> Result<u8, String> {
        match c.frame_at(t, 0.05).unwrap() {
            Match::Frame(f) => Ok(f[0]),
            other => Err(format!("{other:?}")),
        }
    }

    #[test]
    fn nearest_frame_within_half_a_period() {
        // 10 fps with the frame at 300 ms missing, and the file's first frame stamped 200 ms
        // late (read as time 0).
        let mut c = VideoCursor::new(Path::new("v.mp4"), stream(&[0, 100, 200, 400, 500], 200));
        assert_eq!(at(&mut c, 0.0), Ok(0));
        assert_eq!(at(&mut c, 0.1), Ok(1));
        // Float32 timestamps are a little off: still the same frame.
        assert_eq!(at(&mut c, 0.200_000_003), Ok(2));
        assert_eq!(at(&mut c, 0.3), Err("Missing { nearest_s: Some(0.2) }".into()));
        assert_eq!(at(&mut c, 0.44), Ok(3));
        assert!(!c.is_past(0.4, 0.05));
        assert_eq!(at(&mut c, 0.5), Ok(4));
        assert_eq!(at(&mut c, 0.6), Err("Ended { last_s: Some(0.5) }".into()));
        assert!(c.is_past(0.1, 0.05));
    }

    #[test]
    fn an_empty_video_has_ended() {
        let mut c = VideoCursor::new(Path::new("v.mp4"), stream(&[], 0));
        assert_eq!(at(&mut c, 0.0), Err("Ended { last_s: None }".into()));
    }

    #[test]
    fn decoder_errors_name_the_file() {
        let frames: Vec<Result<DecodedFrame, DecodeError>> =
            vec![Ok(DecodedFrame { pts_ns: 0, rgb: vec![0] }), Err("bad NAL".into())];
        let mut c = VideoCursor::new(Path::new("v.mp4"), Box::new(frames.into_iter()));
        let e = c.frame_at(0.5, 0.05).unwrap_err();
        assert_eq!(e.to_string(), "v.mp4: decoding failed after 1 frames: bad NAL");
    }
}
