//! Live ROS 2 topics over Zenoh as a frame source.
//!
//! A ROS 2 robot whose nodes use `rmw_zenoh`, or whose DDS graph is bridged by
//! `zenoh-bridge-ros2dds`, already puts every topic on Zenoh as CDR: this source opens a Zenoh
//! session of its own into that graph (not the fleet's), subscribes to the configured camera,
//! state and action topics ([`keys`] has both key layouts), decodes each sample with
//! [`wmwatch_ros::topic::TopicDecoder`] (the rosbag import's decoder: images converted to RGB
//! and resized, joints picked by name), and resamples the topics onto the stream's step clock
//! with [`wmwatch_ros::align::StepClock`] (the import's alignment), one frame per step, written
//! in place into the loaned slot.
//!
//! - **Stamps**: a message is placed at its header stamp (default), its receive time, or
//!   rmw_zenoh's source timestamp (`stamp` in the config). Header-less types
//!   (`Float64MultiArray`) under `header` are placed at their receive time in the robot's
//!   clock, estimated by [`timing::Transit`].
//! - **Live alignment**: every fill drains what Zenoh delivered, then tells the clock that
//!   everything stamped up to `robot now - max_gap` has arrived (its watermark). A step is
//!   written as soon as it is decided; a message later than that is dropped as `late`.
//! - **Silence**: a topic that goes quiet leaves its steps without frames: each such step is
//!   one `gap` drop naming the topic, never a stale frame beyond `max_gap`; the stream keeps
//!   running and frames resume with the topic (a new episode when the gap was longer than
//!   `episode_gap_s`). Before every topic has sent its first message there is no clock yet:
//!   one `ros_waiting` drop per second names the silent topics and keys.
//! - **Bad input**: a malformed payload, an unknown encoding, a NaN, a wrong type or length is
//!   one drop with its reason (the import's reasons: `malformed_cdr`, `unknown_encoding`,
//!   `bad_image`, `bad_vector`, `bad_stamp`; and `wrong_type`, `wrong_dim`, `no_attachment`,
//!   `out_of_order`, `late`, `time_jump`, `ros_queue_full`), logged by the stream with the
//!   topic and key; the stream goes on.
//!
//! docs/ros2-live.md has the key formats, the config and how to meet a real robot.

mod config;
pub mod keys;
mod link;
mod timing;

use std::sync::Arc;
use std::sync::mpsc::{RecvTimeoutError, TryRecvError};
use std::time::{Duration, Instant};

use wmwatch_proto::shm::{FrameShape, FrameWriter, write_bytes};
use wmwatch_proto::{EpisodeId, RobotId};
use wmwatch_ros::align::{Gap, PushError, Step, StepClock};
use wmwatch_ros::image::ImageSize;
use wmwatch_ros::msg::MsgType;
use wmwatch_ros::topic::{DecodeError, SampleValue, TopicDecoder};
use wmwatch_shm::frames::FrameMeta;

pub use config::{AlignPolicy, CameraTopic, Ros2ConfigError, Ros2SourceConfig, StampSource};
use config::{InputTopic, Role};
pub use keys::KeyLayout;
pub use link::LinkError;
use link::{Incoming, Link};
use timing::Transit;

use crate::source::{BoxError, FrameSource, SourceError};

/// A decoded value on the step clock (shared by the steps that choose it).
type Value = Arc<SampleValue>;

/// How often, at most, the source reports that it is still waiting for its first messages.
const WAITING_REPORT: Duration = Duration::from_secs(1);

/// Why the source cannot start.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum Ros2OpenError {
    /// A config field is wrong.
    #[error(transparent)]
    Config(#[from] Ros2ConfigError),
    /// The stream has no `fps`.
    #[error("fps: a ros2 stream needs the stream's `fps`, the rate of its step clock")]
    NoFps,
    /// The Zenoh side did not open.
    #[error(transparent)]
    Link(#[from] LinkError),
}

/// One message (or step) the source could not use.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum Ros2InputError {
    /// The payload did not decode (malformed CDR, unknown encoding, NaN, ...).
    #[error("key {key}: {source}")]
    Decode {
        /// The sample's key.
        key: String,
        /// The decoder's error (names the topic and the message's index on it).
        source: DecodeError,
    },
    /// The type in the key is not one this topic can take.
    #[error("topic {topic}, key {key}: {problem}")]
    WrongType {
        /// The topic.
        topic: String,
        /// The sample's key.
        key: String,
        /// What is wrong.
        problem: String,
    },
    /// A vector of another length than the frame's.
    #[error("topic {topic}, key {key}: {len} values, the frame's {role} has {want}")]
    WrongDim {
        /// The topic.
        topic: String,
        /// The sample's key.
        key: String,
        /// `state` or `action`.
        role: &'static str,
        /// What came.
        len: usize,
        /// What the shape says.
        want: usize,
    },
    /// `stamp = "attachment"` and the sample has no rmw_zenoh attachment.
    #[error("topic {topic}, key {key}: no rmw_zenoh attachment to take the source timestamp from")]
    NoAttachment {
        /// The topic.
        topic: String,
        /// The sample's key.
        key: String,
    },
    /// `stamp = "header"` and the header stamp is 0: a publisher that never sets it. Refused,
    /// as by the bag import, rather than read as a clock jump that restarts the step clock.
    #[error("topic {topic}, key {key}: header stamp is 0 (unset); use stamp = \"receive\"")]
    ZeroStamp {
        /// The topic.
        topic: String,
        /// The sample's key.
        key: String,
    },
    /// A header-less message before any stamped one: nothing to place it by yet.
    #[error("topic {topic}, key {key}: no header stamp, and no stamped message yet to place it by")]
    NoClock {
        /// The topic.
        topic: String,
        /// The sample's key.
        key: String,
    },
    /// The step clock refused the message (older than the topic's previous one, or later
    /// than its watermark).
    #[error("topic {topic}, key {key}: {source}")]
    Push {
        /// The topic.
        topic: String,
        /// The sample's key.
        key: String,
        /// The clock's error.
        source: PushError,
    },
    /// The message's stamp is far from the robot's clock as seen so far: a clock jumped.
    #[error("topic {topic}, key {key}: the robot's clock jumped by {jump_s:.1} s; the step clock starts again")]
    TimeJump {
        /// The topic.
        topic: String,
        /// The sample's key.
        key: String,
        /// How far, seconds (negative: back).
        jump_s: f64,
    },
    /// A step without a frame: a topic had no message within `max_gap`.
    #[error("no frame for {gap} (keys {keys})")]
    Gap {
        /// The clock's gap (step, time, topics).
        gap: Gap,
        /// The keys of those topics.
        keys: String,
    },
    /// Zenoh delivered faster than the stream consumed: the queue was full.
    #[error("a message was dropped: the queue from Zenoh ({queue} messages) was full ({pending} more)")]
    QueueFull {
        /// The queue's size.
        queue: usize,
        /// Further drops still to report.
        pending: u64,
    },
    /// No clock yet: some topics have sent nothing.
    #[error("waiting {waited_s:.0} s for the first message on {silent}")]
    Waiting {
        /// How long since the source opened or its step clock restarted.
        waited_s: f64,
        /// The silent topics with their keys.
        silent: String,
    },
}

impl Ros2InputError {
    /// The drop reason it is counted under.
    pub fn reason(&self) -> &'static str {
        match self {
            Ros2InputError::Decode { source, .. } => source.kind.reason(),
            Ros2InputError::WrongType { .. } => "wrong_type",
            Ros2InputError::WrongDim { .. } => "wrong_dim",
            Ros2InputError::NoAttachment { .. } => "no_attachment",
            Ros2InputError::ZeroStamp { .. } => "bad_stamp",
            Ros2InputError::NoClock { .. } => "no_clock",
            Ros2InputError::Push { source: PushError::Late { .. }, .. } => "late",
            Ros2InputError::Push { .. } => "out_of_order",
            Ros2InputError::TimeJump { .. } => "time_jump",
            Ros2InputError::Gap { .. } => "gap",
            Ros2InputError::QueueFull { .. } => "ros_queue_full",
            Ros2InputError::Waiting { .. } => "ros_waiting",
        }
    }
}

fn bad(e: Ros2InputError) -> SourceError {
    SourceError::BadInput { reason: e.reason(), source: Box::new(e) }
}

/// One subscribed topic.
#[derive(Debug)]
struct Input {
    topic: InputTopic,
    /// One decoder per type seen (exactly one when the type is configured).
    decoders: Vec<TopicDecoder>,
    /// The newest time pushed since the clock (re)started (header-less messages are kept in
    /// order with it); `None` while the topic is silent.
    newest_ns: Option<u64>,
}

/// The running episode.
#[derive(Debug)]
struct Episode {
    id: EpisodeId,
    first_step: u64,
    last_time_ns: u64,
}

/// Frames from live ROS 2 topics.
#[derive(Debug)]
pub struct Ros2Source {
    robot: RobotId,
    shape: FrameShape,
    fps: f64,
    size: ImageSize,
    stamp: StampSource,
    policy: AlignPolicy,
    max_gap: Duration,
    episode_gap_ns: u64,
    episode_steps: u64,
    queue: usize,
    inputs: Vec<Input>,
    clock: StepClock<Value>,
    next_step: u64,
    transit: Transit,
    episode: Option<Episode>,
    queue_lost: u64,
    opened: Instant,
    last_waiting_report: Instant,
    link: Link,
}

impl Ros2Source {
    /// Checks the config, opens the Zenoh session into the ROS graph and subscribes; the step
    /// clock runs at `fps`.
    pub fn open(robot: &RobotId, cfg: &Ros2SourceConfig, fps: Option<f64>) -> Result<Self, BoxError> {
        Ok(Self::open_typed(robot, cfg, fps)?)
    }

    fn open_typed(robot: &RobotId, cfg: &Ros2SourceConfig, fps: Option<f64>) -> Result<Self, Ros2OpenError> {
        let topics = cfg.validate()?;
        let fps = fps.ok_or(Ros2OpenError::NoFps)?;
        let size = ImageSize { width: cfg.width, height: cfg.height };
        let mut inputs = Vec::with_capacity(topics.len());
        for t in topics {
            // A configured type gets its decoder now; the others when their key says the type.
            let decoders = match t.msg_type {
                Some(ty) => {
                    vec![decoder(&t, ty, size).map_err(|problem| Ros2ConfigError { field: t.name.clone(), problem })?]
                }
                None => Vec::new(),
            };
            inputs.push(Input { topic: t, decoders, newest_ns: None });
        }
        let max_gap = Duration::from_secs_f64(cfg.max_gap_ms / 1e3);
        let clock = new_clock(&inputs, fps, cfg.align, max_gap);
        let link = Link::open(&cfg.zenoh, inputs.iter().map(|i| i.topic.key.clone()).collect(), cfg.queue)?;
        tracing::info!(
            robot = %robot,
            layout = ?cfg.layout,
            keys = ?inputs.iter().map(|i| i.topic.key.as_str()).collect::<Vec<_>>(),
            connect = ?cfg.zenoh.connect_endpoints(),
            "subscribed to the ROS 2 topics"
        );
        let now = Instant::now();
        Ok(Self {
            robot: robot.clone(),
            shape: cfg.shape(),
            fps,
            size,
            stamp: cfg.stamp,
            policy: cfg.align,
            max_gap,
            episode_gap_ns: (cfg.episode_gap_s * 1e9) as u64,
            episode_steps: cfg.episode_steps,
            queue: cfg.queue,
            inputs,
            clock,
            next_step: 0,
            transit: Transit::default(),
            episode: None,
            queue_lost: 0,
            opened: now,
            last_waiting_report: now,
            link,
        })
    }

    /// Starts the step clock again (after a clock jump): the next frame opens a new episode.
    fn restart_clock(&mut self) {
        self.clock = new_clock(&self.inputs, self.fps, self.policy, self.max_gap);
        self.next_step = 0;
        self.episode = None;
        self.transit.reset();
        // Every topic must speak again: the wait is reported from now, naming those that
        // have not.
        self.opened = Instant::now();
        for i in &mut self.inputs {
            i.newest_ns = None;
        }
    }

    /// The topic of input `i`, for messages.
    fn topic_of(&self, i: usize) -> String {
        self.inputs[i].topic.topic.clone()
    }

    /// Decodes one sample and puts it on the clock.
    fn accept(&mut self, m: Incoming) -> Result<(), Ros2InputError> {
        let key = m.sample.key_expr().as_str();
        let sample = {
            let size = self.size;
            let input = &mut self.inputs[m.input];
            let wrong_type = |input: &Input, problem| Ros2InputError::WrongType {
                topic: input.topic.topic.clone(),
                key: key.to_string(),
                problem,
            };
            let at = match input.topic.msg_type {
                Some(_) => 0,
                None => {
                    // rmw_zenoh without a configured type: the key says it.
                    let dds = keys::rmw_type_of(key).unwrap_or_default();
                    let Some(ty) = MsgType::from_ros_name(dds) else {
                        return Err(wrong_type(input, format!("type {dds:?} is not one wmwatch reads")));
                    };
                    match input.decoders.iter().position(|d| d.msg_type() == ty) {
                        Some(at) => at,
                        None => {
                            let d = decoder(&input.topic, ty, size).map_err(|p| wrong_type(input, p))?;
                            input.decoders.push(d);
                            input.decoders.len() - 1
                        }
                    }
                }
            };
            input.decoders[at]
                .decode(&m.sample.payload().to_bytes())
                .map_err(|source| Ros2InputError::Decode { key: key.to_string(), source })?
        };
        let role = self.inputs[m.input].topic.role;
        if let SampleValue::Vector(v) = &sample.value {
            let (role, want) = match role {
                Role::State => ("state", self.shape.state_dim as usize),
                _ => ("action", self.shape.action_dim as usize),
            };
            if v.len() != want {
                let (topic, key) = (self.topic_of(m.input), key.to_string());
                return Err(Ros2InputError::WrongDim { topic, key, role, len: v.len(), want });
            }
        }
        let stamped = match self.stamp {
            StampSource::Receive => None,
            StampSource::Header => sample.stamp_ns,
            StampSource::Attachment => Some(
                m.sample
                    .attachment()
                    .and_then(|a| keys::parse_attachment(&a.to_bytes()))
                    .and_then(|a| u64::try_from(a.source_timestamp_ns).ok())
                    .ok_or_else(|| Ros2InputError::NoAttachment {
                        topic: self.topic_of(m.input),
                        key: key.to_string(),
                    })?,
            ),
        };
        let t_ns = match (self.stamp, stamped) {
            (StampSource::Receive, _) => m.recv_ns,
            (StampSource::Header, Some(0)) => {
                return Err(Ros2InputError::ZeroStamp { topic: self.topic_of(m.input), key: key.to_string() });
            }
            (_, Some(stamp)) => {
                let d = m.recv_ns as i128 - stamp as i128;
                if self.transit.is_jump(d) {
                    let jump_s = (self.transit.min().unwrap_or(d) - d) as f64 / 1e9;
                    let e = Ros2InputError::TimeJump { topic: self.topic_of(m.input), key: key.to_string(), jump_s };
                    self.restart_clock();
                    return Err(e);
                }
                self.transit.note(m.recv_ns, stamp);
                stamp
            }
            // Header-less under `header`: its receive time in the robot's clock, in order.
            (_, None) => {
                let Some(t) = self.transit.to_robot(m.recv_ns) else {
                    return Err(Ros2InputError::NoClock { topic: self.topic_of(m.input), key: key.to_string() });
                };
                t.max(self.inputs[m.input].newest_ns.unwrap_or(0))
            }
        };
        if let Err(source) = self.clock.push(m.input, t_ns, Arc::new(sample.value)) {
            return Err(Ros2InputError::Push { topic: self.topic_of(m.input), key: key.to_string(), source });
        }
        self.inputs[m.input].newest_ns = Some(t_ns);
        Ok(())
    }

    /// The robot's "now" as seen here, at the latest.
    fn robot_now(&self, now_ns: u64) -> Option<u64> {
        match self.stamp {
            StampSource::Receive => Some(now_ns),
            _ => self.transit.to_robot(now_ns),
        }
    }

    /// Writes a step's frame into the slot.
    fn write(&mut self, step: Step<Value>, out: &mut FrameWriter<'_>) -> FrameMeta {
        let t = step.time_ns;
        let new_episode = match &self.episode {
            None => true,
            Some(e) => {
                (self.episode_gap_ns > 0 && t.saturating_sub(e.last_time_ns) > self.episode_gap_ns)
                    || (self.episode_steps > 0 && step.index - e.first_step >= self.episode_steps)
            }
        };
        if new_episode {
            let id = episode_id(&self.robot, self.episode.as_ref().map(|e| &e.id));
            tracing::info!(robot = %self.robot, episode = %id, step = step.index, "ROS 2 stream: new episode");
            self.episode = Some(Episode { id, first_step: step.index, last_time_ns: t });
        }
        let (mut state, mut action): (&[f32], &[f32]) = (&[], &[]);
        for (input, value) in self.inputs.iter().zip(&step.values) {
            match (input.topic.role, value.as_ref()) {
                (Role::Camera(v), SampleValue::Rgb(px)) => write_bytes(out.view_mut(v), px),
                (Role::State, SampleValue::Vector(x)) => state = x,
                (Role::Action, SampleValue::Vector(x)) => action = x,
                // The decoders give each role its kind of value.
                (role, _) => unreachable!("{role:?} got the other kind of value"),
            }
        }
        out.write_vectors(state, action);
        let e = self.episode.as_mut().expect("set above");
        e.last_time_ns = t;
        FrameMeta { episode: e.id.clone(), step: step.index - e.first_step, capture_time_ns: t }
    }

    fn gap_error(&self, gap: Gap) -> Ros2InputError {
        let keys: Vec<&str> = gap.streams.iter().map(|s| self.inputs[s.stream].topic.key.as_str()).collect();
        Ros2InputError::Gap { gap, keys: keys.join(", ") }
    }

    fn waiting_error(&self) -> Ros2InputError {
        let silent: Vec<String> = self
            .inputs
            .iter()
            .filter(|i| i.newest_ns.is_none())
            .map(|i| format!("{} ({})", i.topic.topic, i.topic.key))
            .collect();
        Ros2InputError::Waiting { waited_s: self.opened.elapsed().as_secs_f64(), silent: silent.join(", ") }
    }

    /// How long to wait for a message before looking at the clock again.
    fn wait_time(&self, now_ns: u64) -> Duration {
        const MAX: Duration = Duration::from_millis(50);
        let (Some(t), Some(robot_now)) = (self.clock.step_time(self.next_step), self.robot_now(now_ns)) else {
            return MAX;
        };
        // The watermark passes t at robot_now = t + max_gap.
        let due = t.saturating_add(self.max_gap.as_nanos() as u64);
        Duration::from_nanos(due.saturating_sub(robot_now)).clamp(Duration::from_millis(1), MAX)
    }
}

/// The decoder of `input` for messages of type `ty`.
fn decoder(input: &InputTopic, ty: MsgType, size: ImageSize) -> Result<TopicDecoder, String> {
    match (&input.topic, input.role, &input.spec) {
        (topic, Role::Camera(_), _) => TopicDecoder::camera(topic, ty.ros_name(), size),
        (_, _, Some(spec)) => TopicDecoder::vector(spec, ty.ros_name()),
        (topic, role, None) => unreachable!("{topic}: {role:?} without a vector spec"),
    }
    .map_err(|e| e.to_string())
}

fn new_clock(inputs: &[Input], fps: f64, policy: AlignPolicy, max_gap: Duration) -> StepClock<Value> {
    let names = inputs.iter().map(|i| i.topic.topic.clone()).collect();
    StepClock::new(names, fps, policy.into(), max_gap).expect("validated: topics exist and fps > 0")
}

/// `<robot>-<unix ms>`: unique across restarts of the service.
fn episode_id(robot: &RobotId, previous: Option<&EpisodeId>) -> EpisodeId {
    let mut ms = wmwatch_runtime::unix_time_ns() / 1_000_000;
    loop {
        let id =
            EpisodeId::suffixed(robot.as_str(), &format!("-{ms}")).expect("a robot id and digits make an episode id");
        if previous != Some(&id) {
            return id;
        }
        ms += 1;
    }
}

impl FrameSource for Ros2Source {
    fn shape(&self) -> FrameShape {
        self.shape
    }

    fn native_fps(&self) -> f64 {
        self.fps
    }

    fn fill(&mut self, out: &mut FrameWriter<'_>) -> Result<Option<FrameMeta>, SourceError> {
        loop {
            if self.queue_lost == 0 {
                self.queue_lost = self.link.overflow.swap(0, std::sync::atomic::Ordering::Relaxed);
            }
            if self.queue_lost > 0 {
                self.queue_lost -= 1;
                return Err(bad(Ros2InputError::QueueFull { queue: self.queue, pending: self.queue_lost }));
            }
            // Everything that has arrived goes on the clock before the watermark promises
            // that it has.
            let now = wmwatch_runtime::unix_time_ns();
            loop {
                match self.link.rx.try_recv() {
                    Ok(m) => self.accept(m).map_err(bad)?,
                    Err(TryRecvError::Empty) => break,
                    Err(TryRecvError::Disconnected) => return Err(disconnected()),
                }
            }
            if let Some(w) = self.robot_now(now).and_then(|t| t.checked_sub(self.max_gap.as_nanos() as u64)) {
                self.clock.watermark(w);
            }
            match self.clock.pop() {
                Some(Ok(step)) => {
                    self.next_step = step.index + 1;
                    return Ok(Some(self.write(step, out)));
                }
                Some(Err(gap)) => {
                    self.next_step = gap.index + 1;
                    return Err(bad(self.gap_error(gap)));
                }
                None => {}
            }
            match self.link.rx.recv_timeout(self.wait_time(now)) {
                Ok(m) => self.accept(m).map_err(bad)?,
                Err(RecvTimeoutError::Timeout) => {}
                Err(RecvTimeoutError::Disconnected) => return Err(disconnected()),
            }
            // Checked whether or not a message came: a fast topic (joints at 50 Hz) while a
            // camera is still silent must not keep this call from returning, or the stream
            // loop would neither count the wait nor see a shutdown.
            if self.clock.t0().is_none() && self.last_waiting_report.elapsed() >= WAITING_REPORT {
                self.last_waiting_report = Instant::now();
                return Err(bad(self.waiting_error()));
            }
        }
    }
}

fn disconnected() -> SourceError {
    SourceError::Fatal { source: "the Zenoh subscribers of the ROS 2 topics are gone".into() }
}

#[cfg(test)]
mod tests;
