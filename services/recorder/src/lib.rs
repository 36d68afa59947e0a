//! `wmwatch-recorder`: on every alarm, a clip of what the robot saw.
//!
//! Frames live in shared memory on the robot's host, so the clip is cut there. The recorder
//! subscribes to the host's frames (`wmwatch/<fleet>/frames`, iceoryx2; a subscriber like any
//! other: a slow recorder loses its own samples, counted, and holds up nobody) and copies each
//! into its robot's ring buffer ([`ring::Rings`]: `pre_s + post_s` seconds per robot, memory
//! bounded for the whole host, the oldest frames first). For each robot it has frames of, it
//! subscribes over Zenoh to the robot's scores (`wmwatch/<fleet>/<robot>/score`; with the
//! alerter's thresholds file, each rule's statistic is computed by the alerter's own
//! [`wmwatch_alerter::detector::Detector`]) and alarms (`.../alarm`). When an alarm is raised
//! for one of its robots, it waits until `post_s` of frames after it have arrived (at most
//! `post_s + post_grace_s` seconds), cuts `[alarm - pre_s, alarm + post_s]` of that episode
//! out of the ring and writes it as one MCAP file ([`wmwatch_clip`]) under
//! `<clips>/<robot>/<alarm seq>.mcap`, atomically; the folder is bounded on disk
//! ([`store::ClipStore`], oldest removed first). A queryable per robot
//! (`wmwatch/<fleet>/<robot>/clip/*`) serves the clips: the key `.../clip/<seq>` answers with
//! the file's bytes, an error reply while the clip is still being recorded or when this host
//! has none for that alarm.

pub mod cli;
pub mod client;
pub mod config;
mod launch;
pub mod metrics;
pub mod ring;
pub mod store;

pub use cli::RecorderArgs;
pub use config::RecorderConfig;
pub use launch::launch;

use std::collections::{HashMap, HashSet, VecDeque};
use std::path::PathBuf;
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use anyhow::Context;
use wmwatch_alerter::detector::{Detector, Rule};
use wmwatch_clip::{Clip, ClipFrame, ClipMeta, ClipScore, Filtered};
use wmwatch_proto::keys::{self, Leaf, ServiceKind};
use wmwatch_proto::messages::{Alarm, AlarmKind, ScoreSample};
use wmwatch_proto::{FleetId, RobotId};
use wmwatch_runtime::log_limit::{LogLimit, PER_SAMPLE_INTERVAL};
use wmwatch_runtime::{SharedRegistry, Shutdown};
use wmwatch_shm::frames::FrameSubscriber;

use crate::metrics::{ReasonLabels, RecorderMetrics};
use crate::ring::{Rings, Shape, StoredFrame, StoredScore};
use crate::store::ClipStore;

/// What the recorder did.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct RecorderReport {
    /// Clips written.
    pub clips: u64,
    /// Of those, incomplete.
    pub incomplete: u64,
    /// Clips that could not be written.
    pub errors: u64,
}

/// Seconds of slack a robot's ring keeps beyond `pre_s + post_s`.
const RING_SLACK_S: f64 = 2.0;
/// Alarms remembered per robot for the clips' `/alarm` channel.
const ALARMS_KEPT: usize = 64;
/// Zenoh messages waiting for the recorder at most; past it they are dropped and counted.
const EVENT_QUEUE: usize = 4096;

enum Event {
    Score(zenoh::sample::Sample),
    Alarm(zenoh::sample::Sample),
    Query(zenoh::query::Query),
}

/// An alarm whose clip waits for its seconds after.
#[derive(Debug)]
struct Pending {
    alarm: Alarm,
    arrived: Instant,
}

/// What one robot's Zenoh declarations and liveliness token hold.
struct RobotLinks {
    _scores: zenoh::pubsub::Subscriber<()>,
    _alarms: zenoh::pubsub::Subscriber<()>,
    _clips: zenoh::query::Queryable<()>,
    _alive: Option<zenoh::liveliness::LivelinessToken>,
}

/// Runs the recorder until `shutdown`; the clips still waiting then are written with what
/// there is.
pub async fn run(
    config: RecorderConfig,
    registry: SharedRegistry,
    shutdown: Shutdown,
) -> anyhow::Result<RecorderReport> {
    config.validate()?;
    let (rules, want_model) = match &config.thresholds {
        Some(t) => {
            let file = wmwatch_conformal::thresholds::ThresholdsFile::load(t)?;
            let rules: Vec<Rule> = file
                .thresholds
                .iter()
                .cloned()
                .map(Rule::Score)
                .chain(file.detectors.iter().cloned().map(Rule::Detector))
                .collect();
            (rules, file.model_hash())
        }
        None => (Vec::new(), None),
    };
    // The statistic only: alarms are the alerter's (its clear time does not matter here).
    let mut detector = Detector::new(rules, 0.0);
    let (mut store, removed) = ClipStore::open(&config.clips, config.disk_bytes)?;
    let metrics = RecorderMetrics::register(&mut registry.lock().unwrap_or_else(|p| p.into_inner()));
    metrics.ring_limit_bytes.set(config.memory_bytes as i64);
    metrics.clips_limit_bytes.set(config.disk_bytes as i64);
    metrics.clips_removed.inc_by(removed.len() as u64);
    metrics.clips_bytes.set(store.bytes() as i64);
    if let Some(addr) = config.service.metrics_listen {
        wmwatch_runtime::metrics::serve(addr, registry.clone(), shutdown.clone()).await?;
    }
    let session = config.service.zenoh.open().await?;
    let fleet = config.service.fleet.clone();
    let rings = Arc::new(Mutex::new(Rings::new(config.pre_s + config.post_s + RING_SLACK_S, config.memory_bytes)));

    let (robots_tx, mut robots_rx) = tokio::sync::mpsc::unbounded_channel::<RobotId>();
    let (ready_tx, ready_rx) = tokio::sync::oneshot::channel::<()>();
    let reader = {
        let (fleet, shm, stop, rings, metrics) =
            (fleet.clone(), config.shm.clone(), shutdown.clone(), rings.clone(), metrics.clone());
        std::thread::Builder::new().name("recorder-frames".into()).spawn(move || {
            let r = read_frames(&fleet, &shm, &rings, &metrics, &stop, ready_tx, &robots_tx);
            stop.trigger();
            r
        })?
    };
    ready_rx.await.map_err(|_| anyhow::anyhow!("the frame reader stopped before it opened shared memory"))?;
    let _ready = wmwatch_runtime::ready::declare(&session, &fleet, ServiceKind::Recorder).await?;
    tracing::info!(
        clips = %config.clips.display(),
        pre_s = config.pre_s,
        post_s = config.post_s,
        memory_mib = config.memory_bytes >> 20,
        disk_mib = config.disk_bytes >> 20,
        held = store.len(),
        "recorder running"
    );

    let (events_tx, mut events_rx) = tokio::sync::mpsc::channel::<Event>(EVENT_QUEUE);
    let mut links: HashMap<RobotId, RobotLinks> = HashMap::new();
    let mut pending: Vec<Pending> = Vec::new();
    let mut seen: HashSet<(RobotId, u64, u64)> = HashSet::new();
    let mut alarms: HashMap<RobotId, VecDeque<Alarm>> = HashMap::new();
    let mut report = RecorderReport::default();
    let log = LogLimit::every(PER_SAMPLE_INTERVAL);
    let mut tick = tokio::time::interval(Duration::from_millis(100));
    let (pre_ns, post_ns) = ((config.pre_s * 1e9) as u64, (config.post_s * 1e9) as u64);
    let grace = Duration::from_secs_f64(config.post_s + config.post_grace_s);
    loop {
        tokio::select! {
            _ = shutdown.wait() => break,
            robot = robots_rx.recv() => {
                let Some(robot) = robot else { break };
                match link_robot(&session, &fleet, &robot, &events_tx, &metrics).await {
                    Ok(l) => {
                        links.insert(robot, l);
                    }
                    Err(e) => tracing::warn!(robot = %robot, error = format!("{e:#}"), "cannot subscribe to the robot's scores and alarms"),
                }
            }
            event = events_rx.recv() => {
                let Some(event) = event else { break };
                match event {
                    Event::Score(sample) => {
                        let s = match wmwatch_proto::decode::<ScoreSample>(&sample.payload().to_bytes()) {
                            Ok(s) => s,
                            Err(e) => {
                                metrics.messages_dropped.get_or_create(&ReasonLabels::of("malformed_score")).inc();
                                if let Some(suppressed) = log.allow((wmwatch_proto::RobotKey::UNKNOWN, "malformed_score")) {
                                    tracing::warn!(key = %sample.key_expr(), error = %e, suppressed, "dropping a malformed score message");
                                }
                                continue;
                            }
                        };
                        if keys::robot_of(sample.key_expr().as_str()).as_ref() != Some(&s.robot) {
                            metrics.messages_dropped.get_or_create(&ReasonLabels::of("key_mismatch")).inc();
                            continue;
                        }
                        let filtered = if want_model.is_none() || Some(s.model) == want_model {
                            detector
                                .push(&s)
                                .into_iter()
                                .map(|f| Filtered { rule: f.rule.name().to_string(), value: f.value, threshold: f.rule.threshold() })
                                .collect()
                        } else {
                            Vec::new()
                        };
                        let score = StoredScore {
                            episode: s.episode.to_string(),
                            model: s.model,
                            score: ClipScore {
                                step: s.step,
                                capture_time_ns: s.capture_time_ns,
                                scores: s.scores.iter().map(|x| (x.name.clone(), x.value)).collect(),
                                filtered,
                            },
                        };
                        lock(&rings).push_score(s.robot.as_str(), score);
                    }
                    Event::Alarm(sample) => {
                        let a = match wmwatch_proto::decode::<Alarm>(&sample.payload().to_bytes()) {
                            Ok(a) => a,
                            Err(e) => {
                                metrics.messages_dropped.get_or_create(&ReasonLabels::of("malformed_alarm")).inc();
                                if let Some(suppressed) = log.allow((wmwatch_proto::RobotKey::UNKNOWN, "malformed_alarm")) {
                                    tracing::warn!(key = %sample.key_expr(), error = %e, suppressed, "dropping a malformed alarm message");
                                }
                                continue;
                            }
                        };
                        if keys::robot_of(sample.key_expr().as_str()).as_ref() != Some(&a.robot) {
                            metrics.messages_dropped.get_or_create(&ReasonLabels::of("key_mismatch")).inc();
                            continue;
                        }
                        let kept = alarms.entry(a.robot.clone()).or_default();
                        kept.push_back(a.clone());
                        if kept.len() > ALARMS_KEPT {
                            kept.pop_front();
                        }
                        // Once per alarm (an alarm published again, e.g. after an alerter restart).
                        if a.kind == AlarmKind::Raised && seen.insert((a.robot.clone(), a.seq, a.time_ns)) {
                            tracing::info!(robot = %a.robot, seq = a.seq, rule = a.score, step = a.step, "alarm: recording its clip");
                            pending.push(Pending { alarm: a, arrived: Instant::now() });
                        }
                    }
                    Event::Query(query) => answer(query, &store, &pending, &metrics),
                }
            }
            _ = tick.tick() => {
                let due: Vec<Pending> = {
                    let r = lock(&rings);
                    let (due, waiting) = pending.drain(..).partition(|p: &Pending| {
                        r.newest_ns(p.alarm.robot.as_str()).is_some_and(|t| t >= p.alarm.capture_time_ns.saturating_add(post_ns))
                            || p.arrived.elapsed() >= grace
                    });
                    pending = waiting;
                    due
                };
                for p in due {
                    let kept = alarms.get(&p.alarm.robot).cloned().unwrap_or_default();
                    record(&fleet, &p.alarm, &kept, (pre_ns, post_ns), (&config, &rings, &mut store), &metrics, &mut report).await;
                }
            }
        }
    }
    // What waits is written with what there is.
    for p in std::mem::take(&mut pending) {
        let kept = alarms.get(&p.alarm.robot).cloned().unwrap_or_default();
        record(&fleet, &p.alarm, &kept, (pre_ns, post_ns), (&config, &rings, &mut store), &metrics, &mut report).await;
    }
    shutdown.trigger();
    drop(links);
    match reader.join() {
        Ok(r) => r?,
        Err(_) => anyhow::bail!("the frame reader panicked"),
    }
    tracing::info!(clips = report.clips, incomplete = report.incomplete, errors = report.errors, "recorder stopped");
    Ok(report)
}

fn lock(rings: &Mutex<Rings>) -> std::sync::MutexGuard<'_, Rings> {
    rings.lock().unwrap_or_else(|p| p.into_inner())
}

/// Copies every frame of the host out of shared memory into the rings, until `stop`.
fn read_frames(
    fleet: &FleetId,
    shm: &wmwatch_shm::frames::ShmConfig,
    rings: &Mutex<Rings>,
    metrics: &RecorderMetrics,
    stop: &Shutdown,
    ready: tokio::sync::oneshot::Sender<()>,
    robots: &tokio::sync::mpsc::UnboundedSender<RobotId>,
) -> anyhow::Result<()> {
    let mut frames = FrameSubscriber::open(fleet, shm, Some(metrics.frames.clone()))
        .with_context(|| format!("cannot subscribe to the frames of fleet {fleet}"))?;
    let _ = ready.send(());
    let evicted = metrics.frames_evicted.get_or_create(&ReasonLabels::of("memory")).clone();
    while !stop.is_triggered() {
        let r = match frames.receive_timeout(Duration::from_millis(100), Duration::from_millis(5)) {
            Ok(Some(r)) => r,
            Ok(None) => continue,
            Err(wmwatch_shm::ShmError::Interrupted) => break,
            Err(e) => return Err(e.into()),
        };
        let view = r.view();
        let h = view.header();
        // Checked on receive: the ids are valid.
        let (Ok(robot), Ok(episode)) = (h.robot(), h.episode()) else { continue };
        let shape = view.shape();
        let stored = StoredFrame {
            episode: episode.to_string(),
            frame: ClipFrame {
                step: h.step,
                capture_time_ns: h.capture_time_ns,
                images: (0..shape.views as usize).map(|v| view.image(v).to_vec()).collect(),
                state: view.state().collect(),
                action: view.action().collect(),
            },
            shape: Shape {
                width: shape.width,
                height: shape.height,
                views: shape.views,
                state_dim: shape.state_dim,
                action_dim: shape.action_dim,
            },
        };
        drop(r);
        let new = {
            let mut g = lock(rings);
            let before = g.evicted_for_memory();
            let new = g.push_frame(robot.as_str(), stored);
            evicted.inc_by(g.evicted_for_memory() - before);
            metrics.ring_bytes.set(g.bytes() as i64);
            new
        };
        if new {
            let _ = robots.send(robot);
        }
    }
    Ok(())
}

/// Subscribes to a robot's scores and alarms, serves its clips and declares its token.
async fn link_robot(
    session: &zenoh::Session,
    fleet: &FleetId,
    robot: &RobotId,
    events: &tokio::sync::mpsc::Sender<Event>,
    metrics: &RecorderMetrics,
) -> anyhow::Result<RobotLinks> {
    let full = metrics.messages_dropped.get_or_create(&ReasonLabels::of("queue_full")).clone();
    let forward = |wrap: fn(zenoh::sample::Sample) -> Event| {
        let (events, full) = (events.clone(), full.clone());
        move |s: zenoh::sample::Sample| {
            if events.try_send(wrap(s)).is_err() {
                full.inc();
            }
        }
    };
    let key = keys::robot_key(fleet, robot, Leaf::Score);
    let scores = session
        .declare_subscriber(key.clone())
        .callback(forward(Event::Score))
        .await
        .map_err(anyhow::Error::from_boxed)
        .with_context(|| format!("subscriber {key}"))?;
    let key = keys::robot_key(fleet, robot, Leaf::Alarm);
    let alarms = session
        .declare_subscriber(key.clone())
        .callback(forward(Event::Alarm))
        .await
        .map_err(anyhow::Error::from_boxed)
        .with_context(|| format!("subscriber {key}"))?;
    let key = keys::robot_clips(fleet, robot);
    let (events, full) = (events.clone(), full.clone());
    let clips = session
        .declare_queryable(key.clone())
        .callback(move |q| {
            if events.try_send(Event::Query(q)).is_err() {
                full.inc();
            }
        })
        .await
        .map_err(anyhow::Error::from_boxed)
        .with_context(|| format!("queryable {key}"))?;
    let key = keys::liveliness_key(fleet, robot, ServiceKind::Recorder);
    let alive = match session.liveliness().declare_token(key.clone()).await {
        Ok(t) => Some(t),
        Err(e) => {
            tracing::warn!(key, error = %e, "cannot declare liveliness");
            None
        }
    };
    Ok(RobotLinks { _scores: scores, _alarms: alarms, _clips: clips, _alive: alive })
}

/// Answers a clip query: the file's bytes, or an error reply saying why there is none.
fn answer(query: zenoh::query::Query, store: &ClipStore, pending: &[Pending], metrics: &RecorderMetrics) {
    let key = query.key_expr().as_str().to_string();
    let asked = keys::clip_of(&key);
    let path: Result<PathBuf, String> = match &asked {
        None => Err(format!("{key}: not a clip key (wmwatch/<fleet>/<robot>/clip/<alarm seq>)")),
        Some((robot, seq)) => match store.path_if_held(robot.as_str(), *seq) {
            Some(p) => Ok(p),
            None if pending.iter().any(|p| p.alarm.robot == *robot && p.alarm.seq == *seq) => Err(format!(
                "clip {seq} of {robot} is being recorded (written once its seconds after the alarm have passed)"
            )),
            None => Err(format!(
                "no clip of alarm {seq} for {robot} on this host (never raised here, or removed by the disk bound)"
            )),
        },
    };
    let result = match &path {
        Ok(_) => "served",
        Err(_) if asked.is_none() => "error",
        Err(m) if m.contains("being recorded") => "pending",
        Err(_) => "unknown",
    };
    metrics.clip_queries.get_or_create(&ReasonLabels::of(result)).inc();
    tokio::spawn(async move {
        let reply = match path {
            Ok(p) => match tokio::task::spawn_blocking(move || {
                std::fs::read(&p).map_err(|e| format!("{}: {e}", p.display()))
            })
            .await
            {
                Ok(r) => r,
                Err(e) => Err(format!("cannot read the clip: {e}")),
            },
            Err(m) => Err(m),
        };
        let sent = match reply {
            Ok(bytes) => query.reply(query.key_expr().clone(), bytes).await,
            Err(m) => query.reply_err(m).await,
        };
        if let Err(e) = sent {
            tracing::warn!(key, error = %e, "cannot reply to a clip query");
        }
    });
}

/// Cuts and writes the clip of `alarm`.
async fn record(
    fleet: &FleetId,
    alarm: &Alarm,
    kept: &VecDeque<Alarm>,
    (pre_ns, post_ns): (u64, u64),
    (config, rings, store): (&RecorderConfig, &Mutex<Rings>, &mut ClipStore),
    metrics: &RecorderMetrics,
    report: &mut RecorderReport,
) {
    let cut = lock(rings).cut(alarm.robot.as_str(), alarm.episode.as_str(), alarm.capture_time_ns, pre_ns, post_ns);
    let fail = |reason: &str, report: &mut RecorderReport| {
        metrics.clip_errors.get_or_create(&ReasonLabels::of(reason)).inc();
        report.errors += 1;
    };
    let Some(first) = cut.frames.first() else {
        tracing::warn!(robot = %alarm.robot, seq = alarm.seq, "no frames of the alarm's episode in the ring; no clip");
        fail("no_frames", report);
        return;
    };
    let shape = first.shape;
    // One shape in a clip: frames of another (a resolution change mid-episode) are left out.
    let frames: Vec<ClipFrame> = cut.frames.iter().filter(|f| f.shape == shape).map(|f| f.frame.clone()).collect();
    let (from, to) = (alarm.capture_time_ns.saturating_sub(pre_ns), alarm.capture_time_ns.saturating_add(post_ns));
    let alarms: Vec<Alarm> = kept
        .iter()
        .filter(|a| a.episode == alarm.episode && (from..=to).contains(&a.capture_time_ns))
        .cloned()
        .collect();
    let complete = cut.complete_before && cut.complete_after && frames.len() == cut.frames.len();
    let meta = ClipMeta {
        format_version: wmwatch_clip::FORMAT_VERSION,
        fleet: fleet.to_string(),
        robot: alarm.robot.to_string(),
        episode: alarm.episode.to_string(),
        alarm_seq: alarm.seq,
        rule: alarm.score.clone(),
        alarm_step: alarm.step,
        alarm_capture_ns: alarm.capture_time_ns,
        filtered: alarm.filtered,
        threshold: alarm.threshold,
        pre_s: config.pre_s,
        post_s: config.post_s,
        cameras: (0..shape.views).map(|v| format!("view{v}")).collect(),
        width: shape.width,
        height: shape.height,
        state_dim: shape.state_dim,
        action_dim: shape.action_dim,
        frames: frames.len() as u64,
        scores: cut.scores.len() as u64,
        complete,
        model: cut.scores.last().map_or(0, |s| s.model),
    };
    let clip = Clip { meta, frames, scores: cut.scores.into_iter().map(|s| s.score).collect(), alarms };
    let path = match store.path_for(alarm.robot.as_str(), alarm.seq) {
        Ok(p) => p,
        Err(e) => {
            tracing::error!(robot = %alarm.robot, seq = alarm.seq, error = %e, "cannot make the robot's clip folder");
            fail("io", report);
            return;
        }
    };
    let (n, incomplete) = (clip.frames.len(), !clip.meta.complete);
    // Encoded in memory first: its size is known, and room is made for it on disk before any
    // byte of it is there, so the folder never holds more than its bound.
    let encoded = {
        let path = path.clone();
        tokio::task::spawn_blocking(move || wmwatch_clip::encode(&path, &clip)).await
    };
    let bytes = match encoded {
        Ok(Ok(b)) => b,
        Ok(Err(e)) => {
            tracing::error!(robot = %alarm.robot, seq = alarm.seq, error = %e, "cannot encode the clip");
            fail("encode", report);
            return;
        }
        Err(e) => {
            tracing::error!(robot = %alarm.robot, seq = alarm.seq, error = %e, "the clip encoder panicked");
            fail("panic", report);
            return;
        }
    };
    if !store.fits(bytes.len() as u64) {
        tracing::warn!(robot = %alarm.robot, seq = alarm.seq, bytes = bytes.len(), limit = config.disk_bytes, "the clip alone is larger than the disk bound; not written");
        fail("too_large", report);
        return;
    }
    let mut removed = store.make_room(bytes.len() as u64);
    let size = bytes.len() as u64;
    let written = {
        let path = path.clone();
        tokio::task::spawn_blocking(move || wmwatch_clip::write_file(&path, &bytes)).await
    };
    match written {
        Ok(Ok(())) => {
            removed.extend(store.add(alarm.robot.as_str(), alarm.seq, size));
            for r in removed.drain(..) {
                tracing::info!(robot = r.robot, seq = r.seq, bytes = r.bytes, "clip removed: past the disk bound");
                metrics.clips_removed.inc();
            }
            metrics.clips_bytes.set(store.bytes() as i64);
            metrics.clips_written.inc();
            report.clips += 1;
            if incomplete {
                metrics.clips_incomplete.inc();
                report.incomplete += 1;
            }
            tracing::info!(robot = %alarm.robot, seq = alarm.seq, frames = n, bytes = size, incomplete, file = %path.display(), "clip written");
        }
        Ok(Err(e)) => {
            metrics.clips_removed.inc_by(removed.len() as u64);
            metrics.clips_bytes.set(store.bytes() as i64);
            tracing::error!(robot = %alarm.robot, seq = alarm.seq, error = %e, "cannot write the clip");
            fail("io", report);
        }
        Err(e) => {
            tracing::error!(robot = %alarm.robot, seq = alarm.seq, error = %e, "the clip writer panicked");
            fail("panic", report);
        }
    }
}
