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
use crate::ring::{Rings, StoredFrame, StoredScore};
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
/// Alarms remembered per robot for the clips' `/alarm` channel, and raised alarms remembered
/// per robot so that one published twice gets one clip.
const ALARMS_KEPT: usize = 64;
/// Score samples waiting for the recorder at most; past it they are dropped and counted.
const SCORE_QUEUE: usize = 4096;
/// Alarm messages waiting at most (an alarm is rare; one is never dropped unless the alerter
/// floods this many faster than the recorder reads them).
const ALARM_QUEUE: usize = 65_536;
/// Clip queries waiting at most; past it a query gets no answer (counted).
const QUERY_QUEUE: usize = 64;
/// Clip files being read for queries at once.
const QUERIES_AT_ONCE: usize = 4;

/// An alarm whose clip waits for its seconds after.
#[derive(Debug)]
struct Pending {
    alarm: Alarm,
    arrived: Instant,
}

/// A clip to cut and write: its alarm and the robot's alarms around it.
#[derive(Debug)]
struct Job {
    alarm: Alarm,
    kept: Vec<Alarm>,
}

/// What one robot's Zenoh declarations and liveliness token hold.
struct RobotLinks {
    _scores: zenoh::pubsub::Subscriber<()>,
    _alarms: zenoh::pubsub::Subscriber<()>,
    _clips: zenoh::query::Queryable<()>,
    _alive: Option<zenoh::liveliness::LivelinessToken>,
}

/// The queues the Zenoh callbacks put on; they never wait, a full one drops and counts.
#[derive(Clone)]
struct Queues {
    scores: tokio::sync::mpsc::Sender<zenoh::sample::Sample>,
    alarms: tokio::sync::mpsc::Sender<zenoh::sample::Sample>,
    queries: tokio::sync::mpsc::Sender<zenoh::query::Query>,
}

/// The alarms whose clips are waiting or being written: a query for one is told so.
type Recording = Arc<Mutex<HashSet<(RobotId, u64)>>>;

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
            (Rule::all_of(&file), file.model_hash())
        }
        None => (Vec::new(), None),
    };
    // The statistic only: alarms are the alerter's (its clear time does not matter here).
    let mut detector = Detector::new(rules, 0.0);
    let (store, removed) = ClipStore::open(&config.clips, config.disk_bytes)?;
    let metrics = RecorderMetrics::register(&mut registry.lock().unwrap_or_else(|p| p.into_inner()));
    metrics.ring_limit_bytes.set(config.memory_bytes as i64);
    metrics.clips_limit_bytes.set(config.disk_bytes as i64);
    metrics.clips_removed.inc_by(removed.len() as u64);
    metrics.clips_bytes.set(store.bytes() as i64);
    let held = store.len();
    let store = Arc::new(Mutex::new(store));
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
        held,
        "recorder running"
    );

    // The clips are cut and written by a task of their own, so that this loop keeps taking
    // scores, alarms and queries while one is encoded.
    let recording: Recording = Arc::default();
    let (jobs_tx, jobs_rx) = tokio::sync::mpsc::unbounded_channel::<Job>();
    let writer = tokio::spawn(write_clips(
        jobs_rx,
        Writer {
            fleet: fleet.clone(),
            config: config.clone(),
            rings: rings.clone(),
            store: store.clone(),
            recording: recording.clone(),
            metrics: metrics.clone(),
        },
    ));
    let (scores_tx, mut scores_rx) = tokio::sync::mpsc::channel(SCORE_QUEUE);
    let (alarms_tx, mut alarms_rx) = tokio::sync::mpsc::channel(ALARM_QUEUE);
    let (queries_tx, mut queries_rx) = tokio::sync::mpsc::channel(QUERY_QUEUE);
    let queues = Queues { scores: scores_tx, alarms: alarms_tx, queries: queries_tx };
    let reading = Arc::new(tokio::sync::Semaphore::new(QUERIES_AT_ONCE));
    let mut links: HashMap<RobotId, RobotLinks> = HashMap::new();
    let mut unlinked: Vec<RobotId> = Vec::new();
    let mut pending: Vec<Pending> = Vec::new();
    let mut raised: HashMap<RobotId, VecDeque<(u64, u64)>> = HashMap::new();
    let mut alarms: HashMap<RobotId, VecDeque<Alarm>> = HashMap::new();
    let log = LogLimit::every(PER_SAMPLE_INTERVAL);
    let mut tick = tokio::time::interval(Duration::from_millis(100));
    let mut full_seen: HashMap<&'static str, f64> = HashMap::new();
    let (post_ns, grace) = ((config.post_s * 1e9) as u64, Duration::from_secs_f64(config.post_s + config.post_grace_s));
    loop {
        tokio::select! {
            _ = shutdown.wait() => break,
            robot = robots_rx.recv() => {
                let Some(robot) = robot else { break };
                match link_robot(&session, &fleet, &robot, &queues, &metrics).await {
                    Ok(l) => {
                        links.insert(robot, l);
                    }
                    Err(e) => {
                        tracing::warn!(robot = %robot, error = format!("{e:#}"), "cannot subscribe to the robot's scores and alarms; trying again");
                        unlinked.push(robot);
                    }
                }
            }
            sample = scores_rx.recv() => {
                let Some(sample) = sample else { break };
                let Some(s) = checked::<ScoreSample>(&sample, ("score", "malformed_score"), |s| &s.robot, (&metrics, &log)) else { continue };
                let filtered = if want_model.is_none() || Some(s.model) == want_model {
                    detector
                        .push(&s)
                        .into_iter()
                        .filter(|f| f.value.is_finite())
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
            sample = alarms_rx.recv() => {
                let Some(sample) = sample else { break };
                let Some(a) = checked::<Alarm>(&sample, ("alarm", "malformed_alarm"), |a| &a.robot, (&metrics, &log)) else { continue };
                let kept = alarms.entry(a.robot.clone()).or_default();
                kept.push_back(a.clone());
                if kept.len() > ALARMS_KEPT {
                    kept.pop_front();
                }
                // Once per alarm (one published again, e.g. after an alerter restart, is the
                // same seq and decision time).
                let seen = raised.entry(a.robot.clone()).or_default();
                if a.kind == AlarmKind::Raised && !seen.contains(&(a.seq, a.time_ns)) {
                    seen.push_back((a.seq, a.time_ns));
                    if seen.len() > ALARMS_KEPT {
                        seen.pop_front();
                    }
                    tracing::info!(robot = %a.robot, seq = a.seq, rule = a.score, step = a.step, "alarm: recording its clip");
                    lock(&recording).insert((a.robot.clone(), a.seq));
                    pending.push(Pending { alarm: a, arrived: Instant::now() });
                }
            }
            query = queries_rx.recv() => {
                let Some(query) = query else { break };
                answer(query, &store, &recording, &reading, &metrics);
            }
            _ = tick.tick() => {
                // Due: frames and scores reach `post_s` past the alarm, or the grace has passed.
                let due: Vec<Pending> = {
                    let r = lock(&rings);
                    let (due, waiting) = pending.drain(..).partition(|p: &Pending| {
                        let (robot, end) = (p.alarm.robot.as_str(), p.alarm.capture_time_ns.saturating_add(post_ns));
                        let reached = |t: Option<u64>| t.is_some_and(|t| t >= end);
                        (reached(r.newest_ns(robot)) && reached(r.newest_score_ns(robot))) || p.arrived.elapsed() >= grace
                    });
                    pending = waiting;
                    due
                };
                for p in due {
                    let kept = alarms.get(&p.alarm.robot).map(|k| k.iter().cloned().collect()).unwrap_or_default();
                    let _ = jobs_tx.send(Job { alarm: p.alarm, kept });
                }
                for robot in std::mem::take(&mut unlinked) {
                    match link_robot(&session, &fleet, &robot, &queues, &metrics).await {
                        Ok(l) => {
                            links.insert(robot, l);
                        }
                        Err(_) => unlinked.push(robot),
                    }
                }
                // What the callbacks dropped since the last tick, in the log too.
                for reason in ["queue_full_scores", "queue_full_alarms", "queue_full_queries"] {
                    let n = metrics.messages_dropped.get_or_create(&ReasonLabels::of(reason)).get() as f64;
                    let before = full_seen.insert(reason, n).unwrap_or(0.0);
                    if n > before {
                        tracing::warn!(reason, dropped = n - before, "the recorder's queue was full: messages dropped");
                    }
                }
            }
        }
    }
    // What waits is written with what there is.
    for p in std::mem::take(&mut pending) {
        let kept = alarms.get(&p.alarm.robot).map(|k| k.iter().cloned().collect()).unwrap_or_default();
        let _ = jobs_tx.send(Job { alarm: p.alarm, kept });
    }
    drop(jobs_tx);
    let report = writer.await.map_err(|e| anyhow::anyhow!("the clip writer failed: {e}"))?;
    shutdown.trigger();
    drop(links);
    match reader.join() {
        Ok(r) => r?,
        Err(_) => anyhow::bail!("the frame reader panicked"),
    }
    tracing::info!(clips = report.clips, incomplete = report.incomplete, errors = report.errors, "recorder stopped");
    Ok(report)
}

/// The message a sample carries, if it decodes and its robot is its key's; otherwise dropped
/// (`malformed` or `key_mismatch`: counted and logged).
fn checked<M: wmwatch_proto::messages::WireMessage + serde::de::DeserializeOwned>(
    sample: &zenoh::sample::Sample,
    (what, malformed): (&str, &'static str),
    robot: impl Fn(&M) -> &RobotId,
    (metrics, log): (&RecorderMetrics, &LogLimit<&'static str>),
) -> Option<M> {
    let m = match wmwatch_proto::decode::<M>(&sample.payload().to_bytes()) {
        Ok(m) => m,
        Err(e) => {
            dropped(metrics, log, malformed, &format!("{} ({e})", sample.key_expr()));
            return None;
        }
    };
    if keys::robot_of(sample.key_expr().as_str()).as_ref() != Some(robot(&m)) {
        dropped(metrics, log, "key_mismatch", &format!("{what} of {} under {}", robot(&m), sample.key_expr()));
        return None;
    }
    Some(m)
}

/// A message dropped: counted by `reason`, and logged (rate-limited).
fn dropped(metrics: &RecorderMetrics, log: &LogLimit<&'static str>, reason: &'static str, what: &str) {
    metrics.messages_dropped.get_or_create(&ReasonLabels::of(reason)).inc();
    if let Some(suppressed) = log.allow(reason) {
        tracing::warn!(reason, suppressed, "dropping a message: {what}");
    }
}

fn lock<T>(m: &Mutex<T>) -> std::sync::MutexGuard<'_, T> {
    m.lock().unwrap_or_else(|p| p.into_inner())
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
            shape,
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

/// A Zenoh callback that puts on `queue` and never waits: a full queue drops and counts
/// (`queue_full_<what>`).
fn forward<T: Send + 'static>(
    queue: &tokio::sync::mpsc::Sender<T>,
    metrics: &RecorderMetrics,
    what: &str,
) -> impl Fn(T) + Send + Sync + 'static {
    let q = queue.clone();
    let full = metrics.messages_dropped.get_or_create(&ReasonLabels::of(&format!("queue_full_{what}"))).clone();
    move |m| {
        if q.try_send(m).is_err() {
            full.inc();
        }
    }
}

/// Subscribes to a robot's scores and alarms, serves its clips and declares its token.
async fn link_robot(
    session: &zenoh::Session,
    fleet: &FleetId,
    robot: &RobotId,
    queues: &Queues,
    metrics: &RecorderMetrics,
) -> anyhow::Result<RobotLinks> {
    let key = keys::robot_key(fleet, robot, Leaf::Score);
    let scores = session
        .declare_subscriber(key.clone())
        .callback(forward(&queues.scores, metrics, "scores"))
        .await
        .map_err(anyhow::Error::from_boxed)
        .with_context(|| format!("subscriber {key}"))?;
    let key = keys::robot_key(fleet, robot, Leaf::Alarm);
    let alarms = session
        .declare_subscriber(key.clone())
        .callback(forward(&queues.alarms, metrics, "alarms"))
        .await
        .map_err(anyhow::Error::from_boxed)
        .with_context(|| format!("subscriber {key}"))?;
    let key = keys::robot_clips(fleet, robot);
    let clips = session
        .declare_queryable(key.clone())
        .callback(forward(&queues.queries, metrics, "queries"))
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

/// The error reply's words while a clip is waiting or being written ([`client::fetch_clip`]
/// asks again on them).
pub const BEING_RECORDED: &str = "is being recorded";

/// Answers a clip query: the file's bytes, or an error reply saying why there is none. The
/// file is read off the async threads, a few at a time.
fn answer(
    query: zenoh::query::Query,
    store: &Mutex<ClipStore>,
    recording: &Recording,
    reading: &Arc<tokio::sync::Semaphore>,
    metrics: &RecorderMetrics,
) {
    let key = query.key_expr().as_str().to_string();
    let asked = keys::clip_of(&key);
    let path: Result<PathBuf, String> = match &asked {
        None => Err(format!("{key}: not a clip key (wmwatch/<fleet>/<robot>/clip/<alarm seq>)")),
        Some((robot, seq)) => match lock(store).path_if_held(robot.as_str(), *seq) {
            _ if lock(recording).contains(&(robot.clone(), *seq)) => Err(format!(
                "clip {seq} of {robot} {BEING_RECORDED} (written once its seconds after the alarm have passed)"
            )),
            Some(p) => Ok(p),
            None => Err(format!(
                "no clip of alarm {seq} for {robot} on this host (never raised here, or removed by the disk bound)"
            )),
        },
    };
    let result = match &path {
        Ok(_) => "served",
        Err(_) if asked.is_none() => "error",
        Err(m) if m.contains(BEING_RECORDED) => "pending",
        Err(_) => "unknown",
    };
    metrics.clip_queries.get_or_create(&ReasonLabels::of(result)).inc();
    let reading = reading.clone();
    tokio::spawn(async move {
        let reply = match path {
            Ok(p) => {
                let _permit = reading.acquire_owned().await;
                match tokio::task::spawn_blocking(move || {
                    std::fs::read(&p).map_err(|e| format!("{}: {e}", p.display()))
                })
                .await
                {
                    Ok(r) => r,
                    Err(e) => Err(format!("cannot read the clip: {e}")),
                }
            }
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

/// What the clip writer works with.
struct Writer {
    fleet: FleetId,
    config: RecorderConfig,
    rings: Arc<Mutex<Rings>>,
    store: Arc<Mutex<ClipStore>>,
    recording: Recording,
    metrics: RecorderMetrics,
}

/// Cuts and writes each job's clip, in order, until the jobs end; what it did.
async fn write_clips(mut jobs: tokio::sync::mpsc::UnboundedReceiver<Job>, w: Writer) -> RecorderReport {
    let mut report = RecorderReport::default();
    while let Some(job) = jobs.recv().await {
        let (robot, seq) = (job.alarm.robot.clone(), job.alarm.seq);
        record(job, &w, &mut report).await;
        lock(&w.recording).remove(&(robot, seq));
    }
    report
}

/// Cuts and writes the clip of `job.alarm`.
async fn record(job: Job, w: &Writer, report: &mut RecorderReport) {
    let Job { alarm, kept } = job;
    let fail = |reason: &str, report: &mut RecorderReport| {
        w.metrics.clip_errors.get_or_create(&ReasonLabels::of(reason)).inc();
        report.errors += 1;
    };
    let path = match lock(&w.store).path_for(alarm.robot.as_str(), alarm.seq) {
        Ok(p) => p,
        Err(e) => {
            tracing::error!(robot = %alarm.robot, seq = alarm.seq, error = %e, "cannot make the robot's clip folder");
            fail("io", report);
            return;
        }
    };
    // Cut, copied and encoded off the async threads: the clip's size is known before any byte
    // of it is on disk, so room is made for it first and the folder never holds more than its
    // bound.
    let built = {
        let (fleet, config, rings, path, alarm) =
            (w.fleet.clone(), w.config.clone(), w.rings.clone(), path.clone(), alarm.clone());
        tokio::task::spawn_blocking(move || build(&fleet, &config, &rings, &alarm, &kept, &path)).await
    };
    let (bytes, frames, incomplete) = match built {
        Ok(Ok(Some(b))) => b,
        Ok(Ok(None)) => {
            tracing::warn!(robot = %alarm.robot, seq = alarm.seq, "no frames of the alarm's episode in the ring; no clip");
            fail("no_frames", report);
            return;
        }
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
    let size = bytes.len() as u64;
    let removed = {
        let mut store = lock(&w.store);
        if !store.fits(size) {
            drop(store);
            tracing::warn!(robot = %alarm.robot, seq = alarm.seq, bytes = size, limit = w.config.disk_bytes, "the clip alone is larger than the disk bound; not written");
            fail("too_large", report);
            return;
        }
        // A clip of the same alarm number (a journal started over) is replaced, not counted twice.
        store.forget(alarm.robot.as_str(), alarm.seq);
        store.make_room(size)
    };
    let written = {
        let path = path.clone();
        tokio::task::spawn_blocking(move || wmwatch_clip::write_file(&path, &bytes)).await
    };
    let mut store = lock(&w.store);
    let mut removed = removed;
    match written {
        Ok(Ok(())) => {
            removed.extend(store.add(alarm.robot.as_str(), alarm.seq, size));
            w.metrics.clips_written.inc();
            report.clips += 1;
            if incomplete {
                w.metrics.clips_incomplete.inc();
                report.incomplete += 1;
            }
            tracing::info!(robot = %alarm.robot, seq = alarm.seq, frames, bytes = size, incomplete, file = %path.display(), "clip written");
        }
        Ok(Err(e)) => {
            tracing::error!(robot = %alarm.robot, seq = alarm.seq, error = %e, "cannot write the clip");
            fail("io", report);
        }
        Err(e) => {
            tracing::error!(robot = %alarm.robot, seq = alarm.seq, error = %e, "the clip writer panicked");
            fail("panic", report);
        }
    }
    for r in &removed {
        tracing::info!(robot = r.robot, seq = r.seq, bytes = r.bytes, "clip removed: past the disk bound");
    }
    w.metrics.clips_removed.inc_by(removed.len() as u64);
    w.metrics.clips_bytes.set(store.bytes() as i64);
}

/// The clip of `alarm` from the rings, encoded: its bytes, frames and whether it is
/// incomplete; `None` without a frame of the alarm's episode.
fn build(
    fleet: &FleetId,
    config: &RecorderConfig,
    rings: &Mutex<Rings>,
    alarm: &Alarm,
    kept: &[Alarm],
    path: &std::path::Path,
) -> Result<Option<(Vec<u8>, usize, bool)>, wmwatch_clip::ClipError> {
    let (pre_ns, post_ns) = ((config.pre_s * 1e9) as u64, (config.post_s * 1e9) as u64);
    let cut = lock(rings).cut(alarm.robot.as_str(), alarm.episode.as_str(), alarm.capture_time_ns, pre_ns, post_ns);
    let Some(first) = cut.frames.first() else { return Ok(None) };
    let shape = first.shape;
    // One shape in a clip: frames of another (a resolution change mid-episode) are left out.
    let frames: Vec<ClipFrame> = cut.frames.iter().filter(|f| f.shape == shape).map(|f| f.frame.clone()).collect();
    let (from, to) = (alarm.capture_time_ns.saturating_sub(pre_ns), alarm.capture_time_ns.saturating_add(post_ns));
    let alarms: Vec<Alarm> = kept
        .iter()
        .filter(|a| a.episode == alarm.episode && (from..=to).contains(&a.capture_time_ns))
        .cloned()
        .collect();
    // Every step of the window there: none lost in shared memory, none of another shape.
    let consecutive = frames.windows(2).all(|p| p[1].step == p[0].step + 1);
    let complete = cut.complete_before && cut.complete_after && consecutive && frames.len() == cut.frames.len();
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
    let n = frames.len();
    let clip = Clip { meta, frames, scores: cut.scores.into_iter().map(|s| s.score).collect(), alarms };
    Ok(Some((wmwatch_clip::encode(path, &clip)?, n, !complete)))
}
