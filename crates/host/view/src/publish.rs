//! The one thread that turns what the readers queued into Foxglove messages: it decodes scores
//! and alarms, runs the thresholds' rules over the scores, keeps the liveliness state, makes
//! each robot's channels when the robot is first seen, and logs on them. A log call of the SDK
//! never waits on a client (each client has its own lossy queue), so neither does this thread.

use std::collections::{BTreeMap, HashMap};
use std::sync::Arc;
use std::time::{Duration, Instant};

use foxglove::schemas::{Log, RawImage, Timestamp, log::Level};
use foxglove::{Channel, ChannelBuilder, Context, PartialMetadata, RawChannel, Schema};
use wmwatch_alerter::detector::{Detector, Rule};
use wmwatch_conformal::thresholds::ThresholdsFile;
use wmwatch_proto::keys::{self, ROOT};
use wmwatch_proto::messages::{Alarm, AlarmKind, ScoreSample};
use wmwatch_proto::{RobotId, RobotKey};
use wmwatch_runtime::log_limit::{LogLimit, PER_SAMPLE_INTERVAL};
use zenoh::bytes::ZBytes;

use crate::image::Rgb8;
use crate::messages::{self, AlarmMessage, AliveMessage, ScoresMessage, Time};
use crate::metrics::{KEY_MISMATCH, MALFORMED, TOO_MANY_ROBOTS, ViewMetrics};

/// What the readers queue.
#[derive(Debug)]
pub(crate) enum Input {
    /// A Zenoh sample on a score key.
    Score { key: String, payload: ZBytes },
    /// A Zenoh sample on an alarm key.
    Alarm { key: String, payload: ZBytes },
    /// A liveliness token declared (`true`) or gone.
    Alive { key: String, alive: bool },
    /// One frame's views, downscaled.
    Frame { robot: RobotId, capture_time_ns: u64, views: Vec<Rgb8> },
}

/// The fleet-wide alarm log (a Foxglove Log panel's topic).
pub const ALARMS_LOG_TOPIC: &str = "/alarms";

/// A robot's topics.
pub fn topic(robot: &RobotId, leaf: &str) -> String {
    format!("/{robot}/{leaf}")
}

/// The topic of view `v` of a robot's camera frames.
pub fn camera_topic(robot: &RobotId, v: usize) -> String {
    format!("/{robot}/camera/{v}")
}

#[derive(Debug)]
struct RobotChannels {
    id: RobotId,
    scores: Arc<RawChannel>,
    alarm: Arc<RawChannel>,
    alive: Arc<RawChannel>,
    cameras: Vec<Channel<RawImage>>,
    /// The robot's stages seen, and whether each holds its token now.
    stages: BTreeMap<String, bool>,
}

/// The thresholds' rules as the view runs them.
#[derive(Debug)]
struct Rules {
    detector: Detector,
    model: Option<u64>,
    warned_model: bool,
}

/// The consumer's state.
#[derive(Debug)]
pub(crate) struct Publisher {
    ctx: Arc<Context>,
    metrics: ViewMetrics,
    max_robots: usize,
    robots: HashMap<RobotKey, RobotChannels>,
    services: BTreeMap<String, bool>,
    alarms_log: Channel<Log>,
    rules: Option<Rules>,
    log: LogLimit<(RobotKey, &'static str)>,
    last_alive: Instant,
}

/// How often every robot's liveliness is sent again, for clients that joined since.
const ALIVE_EVERY: Duration = Duration::from_secs(1);

fn json_channel(ctx: &Arc<Context>, topic: String, name: &str, schema: Vec<u8>) -> Arc<RawChannel> {
    ChannelBuilder::new(topic)
        .context(ctx)
        .message_encoding("json")
        .schema(Schema::new(name, "jsonschema", schema))
        .build_raw()
        .expect("a channel with a message encoding builds")
}

fn timestamp(ns: u64) -> Timestamp {
    let t = Time::from_ns(ns);
    Timestamp::new(t.sec, t.nsec)
}

impl Publisher {
    pub(crate) fn new(
        ctx: Arc<Context>,
        metrics: ViewMetrics,
        max_robots: usize,
        thresholds: Option<&ThresholdsFile>,
    ) -> Self {
        let rules = thresholds.map(|t| Rules {
            detector: Detector::new(Rule::all_of(t), 0.0),
            model: t.model_hash(),
            warned_model: false,
        });
        let alarms_log = ChannelBuilder::new(ALARMS_LOG_TOPIC).context(&ctx).build::<Log>();
        Self {
            ctx,
            metrics,
            max_robots,
            robots: HashMap::new(),
            services: BTreeMap::new(),
            alarms_log,
            rules,
            log: LogLimit::every(PER_SAMPLE_INTERVAL),
            last_alive: Instant::now(),
        }
    }

    /// The robot's channels, made on first sight; `None` past `max_robots` (counted).
    fn robot(&mut self, robot: &RobotId) -> Option<&mut RobotChannels> {
        let key = RobotKey::new(robot);
        if !self.robots.contains_key(&key) {
            if self.robots.len() >= self.max_robots {
                self.metrics.drop_one(TOO_MANY_ROBOTS);
                if let Some(suppressed) = self.log.allow((RobotKey::UNKNOWN, TOO_MANY_ROBOTS)) {
                    tracing::warn!(%robot, max_robots = self.max_robots, suppressed, "one robot too many; not shown");
                }
                return None;
            }
            tracing::info!(%robot, "showing a robot");
            let ctx = &self.ctx;
            self.robots.insert(
                key,
                RobotChannels {
                    id: robot.clone(),
                    scores: json_channel(ctx, topic(robot, "scores"), "wmwatch.Scores", messages::scores_schema()),
                    alarm: json_channel(ctx, topic(robot, "alarm"), "wmwatch.Alarm", messages::alarm_schema()),
                    alive: json_channel(ctx, topic(robot, "alive"), "wmwatch.Alive", messages::alive_schema()),
                    cameras: Vec::new(),
                    stages: BTreeMap::new(),
                },
            );
            self.metrics.robots.set(self.robots.len() as i64);
        }
        self.robots.get_mut(&key)
    }

    /// A payload that does not decode, or under another robot's key: counted, logged (rate
    /// limited), dropped.
    fn refuse(&self, key: &str, reason: &'static str, detail: &str) {
        self.metrics.drop_one(reason);
        let robot = keys::robot_of(key).map_or(RobotKey::UNKNOWN, |r| RobotKey::new(&r));
        if let Some(suppressed) = self.log.allow((robot, reason)) {
            tracing::warn!(key, reason, error = detail, suppressed, "dropping a message the view cannot show");
        }
    }

    /// The payload's message, if it decodes and names the key's robot.
    fn decode<M>(&self, key: &str, payload: &ZBytes, robot_of: impl Fn(&M) -> &RobotId) -> Option<M>
    where
        M: wmwatch_proto::messages::WireMessage + serde::de::DeserializeOwned,
    {
        let m = match wmwatch_proto::decode::<M>(&payload.to_bytes()) {
            Ok(m) => m,
            Err(e) => {
                self.refuse(key, MALFORMED, &format!("{} ({e})", e.reason()));
                return None;
            }
        };
        if keys::robot_of(key).as_ref() != Some(robot_of(&m)) {
            self.refuse(key, KEY_MISMATCH, &format!("the payload names robot {}", robot_of(&m)));
            return None;
        }
        Some(m)
    }

    pub(crate) fn handle(&mut self, input: Input) {
        match input {
            Input::Score { key, payload } => {
                ViewMetrics::count(&self.metrics.received, "score");
                if let Some(s) = self.decode::<ScoreSample>(&key, &payload, |s| &s.robot) {
                    self.score(&s);
                }
            }
            Input::Alarm { key, payload } => {
                ViewMetrics::count(&self.metrics.received, "alarm");
                if let Some(a) = self.decode::<Alarm>(&key, &payload, |a| &a.robot) {
                    self.alarm(&a);
                }
            }
            Input::Alive { key, alive } => {
                ViewMetrics::count(&self.metrics.received, "alive");
                self.alive(&key, alive);
            }
            Input::Frame { robot, capture_time_ns, views } => {
                ViewMetrics::count(&self.metrics.received, "frame");
                self.frame(&robot, capture_time_ns, views);
            }
        }
    }

    fn score(&mut self, s: &ScoreSample) {
        let mut msg = ScoresMessage::new(s);
        // The rules run on every sample (their filters need each step), shown or not.
        if let Some(rules) = &mut self.rules {
            if rules.model == Some(s.model) {
                for f in rules.detector.push(s) {
                    msg.filtered.insert(f.rule.name(), f.value);
                    msg.threshold.insert(f.rule.name(), f.rule.threshold());
                }
            } else if !rules.warned_model {
                rules.warned_model = true;
                tracing::warn!(
                    robot = %s.robot,
                    scores_model = format!("{:016x}", s.model),
                    thresholds_model = ?rules.model.map(|m| format!("{m:016x}")),
                    "scores of another model than the thresholds'; showing their raw scores only"
                );
            }
        }
        let bytes = serde_json::to_vec(&msg).expect("a scores message serializes");
        let metrics = self.metrics.clone();
        let Some(r) = self.robot(&s.robot) else { return };
        if r.scores.has_sinks() {
            r.scores.log_with_meta(&bytes, PartialMetadata::with_log_time(s.capture_time_ns));
            ViewMetrics::count(&metrics.sent, "score");
        }
    }

    fn alarm(&mut self, a: &Alarm) {
        let bytes = serde_json::to_vec(&AlarmMessage { timestamp: Time::from_ns(a.capture_time_ns), alarm: a })
            .expect("an alarm serializes");
        let metrics = self.metrics.clone();
        let Some(r) = self.robot(&a.robot) else { return };
        r.alarm.log_with_meta(&bytes, PartialMetadata::with_log_time(a.capture_time_ns));
        let level = match a.kind {
            AlarmKind::Raised => Level::Warning,
            _ => Level::Info,
        };
        let line = Log {
            timestamp: Some(timestamp(a.capture_time_ns)),
            level: level as i32,
            message: messages::alarm_line(a),
            name: a.robot.to_string(),
            file: String::new(),
            line: 0,
        };
        self.alarms_log.log_with_time(&line, a.capture_time_ns);
        ViewMetrics::count(&metrics.sent, "alarm");
    }

    fn alive(&mut self, key: &str, alive: bool) {
        // `wmwatch/<fleet>/<robot>/alive/<service>`; a service's own readiness token has the
        // service's name where the robot's would be.
        let mut parts = key.split('/');
        let (Some(ROOT), Some(_fleet), Some(robot), Some("alive"), Some(service), None) =
            (parts.next(), parts.next(), parts.next(), parts.next(), parts.next(), parts.next())
        else {
            return self.refuse(key, MALFORMED, "not a liveliness key");
        };
        if robot == service {
            self.services.insert(service.to_string(), alive);
            self.send_alive_all();
            return;
        }
        let Ok(id) = robot.parse::<RobotId>() else { return self.refuse(key, MALFORMED, "not a robot id") };
        let Some(r) = self.robot(&id) else { return };
        r.stages.insert(service.to_string(), alive);
        let key = RobotKey::new(&id);
        self.send_alive(key);
    }

    fn send_alive(&self, key: RobotKey) {
        let Some(r) = self.robots.get(&key) else { return };
        let now = wmwatch_runtime::unix_time_ns();
        let msg = AliveMessage {
            timestamp: Time::from_ns(now),
            robot: r.id.as_str(),
            stages: &r.stages,
            services: &self.services,
        };
        if r.alive.has_sinks() {
            r.alive.log_with_meta(&serde_json::to_vec(&msg).expect("serializes"), PartialMetadata::with_log_time(now));
            ViewMetrics::count(&self.metrics.sent, "alive");
        }
    }

    fn send_alive_all(&mut self) {
        let robots: Vec<RobotKey> = self.robots.keys().copied().collect();
        for r in robots {
            self.send_alive(r);
        }
        self.last_alive = Instant::now();
    }

    /// Every second, each robot's liveliness again (for a client that joined since).
    pub(crate) fn tick(&mut self) {
        if self.last_alive.elapsed() >= ALIVE_EVERY {
            self.send_alive_all();
        }
    }

    fn frame(&mut self, robot: &RobotId, capture_time_ns: u64, views: Vec<Rgb8>) {
        let metrics = self.metrics.clone();
        let ctx = self.ctx.clone();
        let Some(r) = self.robot(robot) else { return };
        while r.cameras.len() < views.len() {
            let topic = camera_topic(robot, r.cameras.len());
            r.cameras.push(ChannelBuilder::new(topic).context(&ctx).build::<RawImage>());
        }
        for (v, img) in views.into_iter().enumerate() {
            let channel = &r.cameras[v];
            if !channel.has_sinks() {
                continue;
            }
            let msg = RawImage {
                timestamp: Some(timestamp(capture_time_ns)),
                frame_id: format!("{robot}/camera/{v}"),
                width: img.width,
                height: img.height,
                encoding: "rgb8".into(),
                step: img.width * 3,
                data: img.data.into(),
            };
            channel.log_with_time(&msg, capture_time_ns);
            ViewMetrics::count(&metrics.sent, "image");
        }
    }
}
