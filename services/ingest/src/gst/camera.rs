//! One camera view: its pipeline's life (start, pull, fail, wait, rebuild) and its counts.

use std::time::{Duration, Instant};

use wmwatch_gst::{GstError, Pulled, RgbOptions, RgbPipeline, RgbSample};

use super::backoff::Backoff;
use crate::source::SourceError;

/// How long one pull waits before the bus and the stall clock are checked again.
const POLL: Duration = Duration::from_millis(100);

/// What a camera gave.
#[derive(Debug)]
pub(super) enum Next {
    /// A frame, and how long ago a live camera captured it (`None` for files, whose
    /// timestamps are the file's).
    Frame(RgbSample, Option<Duration>),
    /// The file ended (file mode only).
    Ended,
}

#[derive(Debug)]
enum State {
    /// Parsed, not started yet.
    Ready(RgbPipeline),
    /// Playing since `since`; the last frame (or the start) at `last_frame`.
    Up {
        pipeline: RgbPipeline,
        since: Instant,
        last_frame: Instant,
        /// Leaky-queue drops of this pipeline already turned into pending drops.
        dropped_seen: u64,
        /// This pipeline has delivered a frame.
        delivering: bool,
    },
    /// Torn down after a failure; rebuilt at `until`.
    Down { until: Instant },
    /// End of file.
    Ended,
}

/// What a failure means.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(super) struct Policy {
    /// End of stream ends the stream (files) rather than being a failure (live).
    pub eos_ends: bool,
    /// No frame for this long is a failure.
    pub stall: Duration,
    /// A connection delivering frames this long resets the back-off.
    pub healthy_after: Duration,
}

/// One view's pipeline and its reconnect state.
#[derive(Debug)]
pub(super) struct Camera {
    robot: String,
    view: usize,
    head: String,
    opts: RgbOptions,
    policy: Policy,
    backoff: Backoff,
    state: State,
    /// Drops not yet reported to the stream loop (one per `fill`).
    pending_dropped: u64,
    /// The negotiated frame rate of the last pipeline that delivered frames.
    fps: Option<f64>,
}

impl Camera {
    /// Parses `head` (a parse error is the config's fault: it is returned, not retried).
    pub fn new(
        robot: &str,
        view: usize,
        head: &str,
        opts: RgbOptions,
        policy: Policy,
        backoff: Backoff,
    ) -> Result<Self, GstError> {
        let pipeline = RgbPipeline::parse(head, opts)?;
        Ok(Self {
            robot: robot.into(),
            view,
            head: head.trim().into(),
            opts,
            policy,
            backoff,
            state: State::Ready(pipeline),
            pending_dropped: 0,
            fps: None,
        })
    }

    /// The camera's negotiated rate, once known.
    pub fn fps(&self) -> Option<f64> {
        self.fps
    }

    /// One drop the leaky queue made that the stream loop has not counted yet, if any.
    pub fn take_dropped(&mut self) -> Option<SourceError> {
        self.collect_dropped();
        if self.pending_dropped == 0 {
            return None;
        }
        self.pending_dropped -= 1;
        let source = format!(
            "view {}: the camera made a frame wmwatch did not take in time (queue of {} full); dropped",
            self.view, self.opts.max_buffers
        );
        Some(SourceError::BadInput { reason: "camera_dropped", source: source.into() })
    }

    fn collect_dropped(&mut self) {
        if let State::Up { pipeline, dropped_seen, .. } = &mut self.state {
            let now = pipeline.dropped();
            self.pending_dropped += now - *dropped_seen;
            *dropped_seen = now;
        }
    }

    /// The next frame, waiting for it. While the camera is down, waits at most `period` and
    /// returns a `source_down` drop (one per frame period the camera is missing); a failure
    /// returns one `source_reconnect` drop and schedules the rebuild.
    pub fn next(&mut self, period: Duration) -> Result<Next, SourceError> {
        loop {
            match &mut self.state {
                State::Ended => return Ok(Next::Ended),
                State::Ready(pipeline) => match pipeline.play() {
                    Ok(()) => {
                        let State::Ready(pipeline) = std::mem::replace(&mut self.state, State::Ended) else {
                            unreachable!("matched above")
                        };
                        let now = Instant::now();
                        self.state =
                            State::Up { pipeline, since: now, last_frame: now, dropped_seen: 0, delivering: false };
                    }
                    Err(e) => return Err(self.fail(e)),
                },
                State::Down { until } => {
                    let left = until.saturating_duration_since(Instant::now());
                    if left > period {
                        std::thread::sleep(period);
                        let source =
                            format!("view {}: camera down, reconnecting in {} ms", self.view, left.as_millis());
                        return Err(SourceError::BadInput { reason: "source_down", source: source.into() });
                    }
                    std::thread::sleep(left);
                    match RgbPipeline::parse(&self.head, self.opts) {
                        Ok(p) => self.state = State::Ready(p),
                        Err(e) => return Err(self.fail(e)),
                    }
                }
                State::Up { pipeline, since, last_frame, delivering, .. } => match pipeline.pull(POLL) {
                    Ok(Pulled::Frame(sample)) => {
                        let now = Instant::now();
                        *last_frame = now;
                        if now - *since >= self.policy.healthy_after {
                            self.backoff.reset();
                        }
                        if !*delivering {
                            *delivering = true;
                            self.fps = pipeline.framerate().or(self.fps);
                            tracing::info!(
                                robot = self.robot,
                                view = self.view,
                                pipeline = self.head,
                                fps = self.fps,
                                "camera delivering frames"
                            );
                        }
                        let age = if self.policy.eos_ends {
                            None
                        } else {
                            let (now, pts) = (pipeline.running_time_ns(), sample.pts_ns());
                            now.zip(pts).map(|(now, pts)| Duration::from_nanos(now.saturating_sub(pts)))
                        };
                        return Ok(Next::Frame(sample, age));
                    }
                    Ok(Pulled::Timeout) => {
                        let waited = last_frame.elapsed();
                        if waited >= self.policy.stall {
                            let e = GstError::Stalled { origin: pipeline.origin().to_string(), waited };
                            return Err(self.fail(e));
                        }
                    }
                    Ok(Pulled::Eos) if self.policy.eos_ends => {
                        tracing::info!(robot = self.robot, view = self.view, pipeline = self.head, "end of stream");
                        self.collect_dropped();
                        self.state = State::Ended;
                        return Ok(Next::Ended);
                    }
                    Ok(Pulled::Eos) => {
                        let e = GstError::Element {
                            origin: pipeline.origin().to_string(),
                            element: "pipeline".into(),
                            message: "end of stream from a live source".into(),
                            debug: None,
                        };
                        return Err(self.fail(e));
                    }
                    Err(e) => return Err(self.fail(e)),
                },
            }
        }
    }

    /// Tears the pipeline down (its counted drops kept), schedules the rebuild, logs it, and
    /// returns the `source_reconnect` drop for the stream loop to count.
    fn fail(&mut self, e: GstError) -> SourceError {
        self.collect_dropped();
        let wait = self.backoff.failed();
        // Dropping the pipeline sets it to NULL, closing the device or socket.
        self.state = State::Down { until: Instant::now() + wait };
        tracing::warn!(
            robot = self.robot,
            view = self.view,
            pipeline = self.head,
            error = %e,
            retry_in_ms = wait.as_millis() as u64,
            "camera failed; reconnecting"
        );
        let source = format!("view {}: {e}; reconnecting in {} ms", self.view, wait.as_millis());
        SourceError::BadInput { reason: "source_reconnect", source: source.into() }
    }
}
