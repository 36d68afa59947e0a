//! `wmwatch-scorer`: latents from shared memory through the world model into the paper's
//! non-conformity scores, per robot, batched across robots.
//!
//! Each robot has a streaming [`ScoreState`] (its history window, reset on a new episode).
//! Latents of many robots are gathered (one per robot per batch, at most `max_batch`, waiting
//! at most `max_wait_ms`) and scored together (`score_batch`); each robot's
//! [`ScoreSample`] (`wm_uncertainty`, and `wm_prediction_error` from its second step on) goes
//! out on Zenoh at `wmwatch/<fleet>/<robot>/score` (reliable, blocking) and into iceoryx2 at
//! `wmwatch/<fleet>/scores`. Latents of another encoder or shape than the model's are dropped
//! and counted. Metrics on `/metrics` (default 127.0.0.1:9103).
//!
//! Baselines (`baselines`, method directories of `wmwatch baseline train`) are scored per robot
//! beside the world model, each from its own stream, and their scores join the same Zenoh
//! sample; a method in pixel space gets the step's frame from the frame service.

pub mod cli;
pub mod config;
mod launch;
pub use launch::launch;

use std::collections::hash_map::Entry;
use std::collections::{HashMap, VecDeque};
use std::time::{Duration, Instant};

use anyhow::Context;
use prometheus_client::metrics::counter::Counter;
use prometheus_client::metrics::family::Family;
use prometheus_client::metrics::histogram::{Histogram, exponential_buckets};
use prometheus_client::registry::Registry;
use wmwatch_baselines::{Baseline, BaselineState, NonConformity};
use wmwatch_dataset::latent_cache;
use wmwatch_model::{Ensemble, ScoreState, StepInput, score_batch};
use wmwatch_proto::keys::{self, Leaf, ServiceKind};
use wmwatch_proto::latent::{LATENT_LAYOUT_VERSION, LatentView, ScoreHeader};
use wmwatch_proto::messages::{LatentSample, Score, ScoreSample};
use wmwatch_proto::shm::ShmId;
use wmwatch_proto::{RobotId, RobotKey};
use wmwatch_runtime::log_limit::{LogLimit, PER_SAMPLE_INTERVAL};
use wmwatch_runtime::metrics::{RobotLabels, RobotReasonLabels};
use wmwatch_runtime::{SharedRegistry, Shutdown, monotonic_ns};
use wmwatch_shm::RobotMetricLabels;
use wmwatch_shm::frames::FrameSubscriber;
use wmwatch_shm::frames::SubscriberMetrics;
use wmwatch_shm::latents::LatentSubscriber;
use wmwatch_shm::scores::ScorePublisher;

pub use config::{LatentSource, ScorerConfig};

/// Sets up a scoring process; call it at the top of `main`, before any other thread exists.
///
/// - candle's matmul runs on one thread unless `RAYON_NUM_THREADS` is set: at the world model's
///   sizes a second thread makes a step slower (README, world-model bench) and it leaves a core
///   to the other stages. candle reads the variable at every matmul.
/// - the allocator keeps freed memory ([`wmwatch_model::retain_freed_memory`]), so a step's
///   activations are not page-faulted in afresh at every step.
pub fn prepare_scoring_process() {
    if std::env::var_os("RAYON_NUM_THREADS").is_none() {
        // SAFETY: called first thing in `main`, while the process has one thread.
        unsafe { std::env::set_var("RAYON_NUM_THREADS", "1") };
    }
    wmwatch_model::retain_freed_memory();
}

/// Names of the scores, in publishing order.
pub const SCORE_NAMES: [&str; 7] = wmwatch_proto::latent::SCORE_ORDER;

/// The reasons of `latents_dropped`, whose counters start at zero for each robot seen.
pub const DROP_REASONS: [&str; 4] = ["encoder_mismatch", "shape_mismatch", "score_error", "queue_full"];

pub use wmwatch_runtime::metrics::OVERFLOW_ROBOT;

/// Every scorer metric.
#[derive(Debug, Clone)]
pub struct ScorerMetrics {
    /// Latents in (received, lost or malformed on the shared-memory path).
    pub latents: SubscriberMetrics,
    /// Latents taken from Zenoh (`latents_from = "zenoh"`), per robot.
    pub zenoh_latents: Family<RobotLabels, Counter>,
    /// Latents refused here (encoder or shape mismatch, scoring errors).
    pub latents_dropped: Family<RobotReasonLabels, Counter>,
    /// Score samples published.
    pub scores_published: Family<RobotLabels, Counter>,
    /// Robots per scoring batch.
    pub batch_robots: Histogram,
    /// Time to score one batch.
    pub forward_seconds: Histogram,
    /// Capture of the frame to its scores published.
    pub capture_to_score_seconds: Histogram,
    /// Baseline scores that failed, by robot and method (the step's other scores go out).
    pub baseline_errors: Family<RobotReasonLabels, Counter>,
    /// Time of one baseline's score of one step.
    pub baseline_seconds: Histogram,
}

impl ScorerMetrics {
    /// Creates and registers the metrics under `wmwatch_scorer_`.
    pub fn register(registry: &mut Registry) -> Self {
        let r = registry.sub_registry_with_prefix("wmwatch_scorer");
        let m = Self {
            latents: SubscriberMetrics::register(r, "in", "latents"),
            zenoh_latents: Family::default(),
            latents_dropped: Family::default(),
            scores_published: Family::default(),
            batch_robots: Histogram::new(exponential_buckets(1.0, 2.0, 12)),
            forward_seconds: Histogram::new(exponential_buckets(1e-5, 2.0, 20)),
            capture_to_score_seconds: Histogram::new(exponential_buckets(1e-5, 2.0, 22)),
            baseline_errors: Family::default(),
            baseline_seconds: Histogram::new(exponential_buckets(1e-6, 2.0, 24)),
        };
        r.register("baseline_errors", "Baseline scores that failed, by method (reason)", m.baseline_errors.clone());
        r.register("baseline_seconds", "Time of one baseline's score of one step", m.baseline_seconds.clone());
        r.register("zenoh_latents", "Latent samples taken from Zenoh", m.zenoh_latents.clone());
        r.register("latents_dropped", "Latents refused by the scorer, by reason", m.latents_dropped.clone());
        r.register("scores_published", "Score samples published", m.scores_published.clone());
        r.register("batch_robots", "Robots per scoring batch", m.batch_robots.clone());
        r.register("forward_seconds", "Time to score one batch through the world model", m.forward_seconds.clone());
        r.register(
            "capture_to_score_seconds",
            "Frame capture to its scores published",
            m.capture_to_score_seconds.clone(),
        );
        m
    }

    fn drop(&self, robot: &mut Robot, reason: &str) {
        self.latents_dropped.get_or_create(robot.labels.reason(reason)).inc();
    }
}

/// A robot the scorer has seen: its streaming states (the world model's and each baseline's),
/// and what its messages and metrics carry, built once.
#[derive(Debug)]
struct Robot {
    id: RobotId,
    labels: RobotMetricLabels,
    state: ScoreState,
    /// Each baseline's stream, in the order of the scorer's baselines; empty until the first step.
    baselines: Vec<BaselineState>,
    /// The episode and step the baseline streams last took: another episode, or a step that
    /// does not follow, starts them afresh (as the world model's window).
    last: Option<(ShmId, u64)>,
}

impl Robot {
    /// A robot first seen; its drop counters start at zero, so that the first drop shows in a
    /// `rate()`.
    fn new(key: RobotKey, metrics: &ScorerMetrics) -> Self {
        let mut labels = RobotMetricLabels::new(key);
        labels.zero_reasons(&metrics.latents_dropped, &DROP_REASONS);
        Self { id: key.to_robot_id(), labels, state: ScoreState::default(), baselines: Vec::new(), last: None }
    }

    /// Scores one step with every baseline, through this robot's streams; a failed method is
    /// counted and logged, and its score left out of this step's sample.
    fn score_baselines(
        &mut self,
        baselines: &[Baseline],
        p: &Pending,
        images: Option<&[Vec<u8>]>,
        metrics: &ScorerMetrics,
        log: &Logs,
    ) -> Vec<Score> {
        let fresh = !matches!(self.last, Some((e, s)) if e == p.episode_id && s + 1 == p.step);
        if fresh || self.baselines.len() != baselines.len() {
            self.baselines = baselines.iter().map(NonConformity::new_state).collect();
        }
        self.last = Some((p.episode_id, p.step));
        let input =
            wmwatch_baselines::StepInput { latents: &p.latents, state: &p.state, images: images.unwrap_or_default() };
        let mut out = Vec::new();
        for (b, state) in baselines.iter().zip(&mut self.baselines) {
            let name = b.method().score_name();
            let t = Instant::now();
            match b.step(state, &input) {
                Ok(Some(value)) => out.push(Score { name: name.to_string(), value }),
                Ok(None) => {}
                Err(e) => {
                    metrics.baseline_errors.get_or_create(self.labels.reason(name)).inc();
                    if let Some(suppressed) = log.per_robot.allow((p.robot, name)) {
                        tracing::warn!(robot = self.labels.name(), method = name, error = %e, suppressed, "baseline score failed; left out of this step");
                    }
                }
            }
            metrics.baseline_seconds.observe(t.elapsed().as_secs_f64());
        }
        out
    }
}

/// Frames kept per robot for the baselines in pixel space until their latents arrive.
const RECENT_FRAMES: usize = 64;

/// A robot's frame, kept until the latents of its step arrive.
#[derive(Debug)]
struct RecentFrame {
    episode: ShmId,
    step: u64,
    images: Vec<Vec<u8>>,
}

/// Per-sample warnings, each once per interval with the count held back.
#[derive(Debug)]
struct Logs {
    /// Per robot and reason.
    per_robot: LogLimit<(RobotKey, &'static str)>,
    /// Per failed batch.
    batch: LogLimit<()>,
}

/// One latent sample copied out of shared memory, waiting for its batch.
#[derive(Debug, Clone)]
struct Pending {
    robot: RobotKey,
    robot_id: ShmId,
    episode_id: ShmId,
    sequence: u64,
    step: u64,
    capture_time_ns: u64,
    latents: Vec<f32>,
    state: Vec<f32>,
    action: Vec<f32>,
}

/// What the loop did.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct ScorerReport {
    /// Steps scored.
    pub scored: u64,
    /// Scoring batches (`score_batch` calls).
    pub batches: u64,
    /// Latents refused.
    pub dropped: u64,
}

/// The hash a model card records (hex), as the number latent headers carry; at start-up.
fn parse_hash(hex: &str) -> Option<u64> {
    u64::from_str_radix(hex, 16).ok()
}

/// The scoring loop, on one thread, until `shutdown`. Every sample goes to `emit`. The latents
/// come from shared memory, or from `zenoh_latents` when given (see [`subscribe_latents`]).
#[allow(clippy::too_many_arguments)]
pub fn run_worker(
    config: &ScorerConfig,
    model: &Ensemble,
    baselines: &[Baseline],
    encoder_hash: Option<u64>,
    model_hash: u64,
    metrics: &ScorerMetrics,
    shutdown: &Shutdown,
    zenoh_latents: Option<&std::sync::mpsc::Receiver<LatentSample>>,
    mut emit: impl FnMut(ScoreSample),
) -> anyhow::Result<ScorerReport> {
    let fleet = &config.service.fleet;
    // Latents from shared memory (the scorer on the tokenizer's host), or from Zenoh.
    let mut latents = match zenoh_latents {
        None => Some(LatentSubscriber::open(fleet, &config.shm, Some(metrics.latents.clone()))?),
        Some(_) => None,
    };
    // A baseline in pixel space (ae-recon, ae-zsim) needs each step's frame: the scorer then
    // subscribes to the frames too, and keeps each robot's last few until their latents come.
    if let Some(b) = baselines.iter().find(|b| b.method().needs_frames()) {
        anyhow::ensure!(
            zenoh_latents.is_none(),
            "baseline {:?} scores frames, which only shared memory carries: run it with latents_from = \"shm\"",
            b.method()
        );
    }
    let mut frames = if baselines.iter().any(|b| b.method().needs_frames()) {
        Some(FrameSubscriber::open(fleet, &config.shm, None)?)
    } else {
        None
    };
    let mut recent_frames: HashMap<RobotKey, VecDeque<RecentFrame>> = HashMap::new();
    let mut scores = ScorePublisher::create(fleet, "wmwatch-scorer", SCORE_NAMES.len(), &config.shm)?;
    let c = model.config();
    let want = (c.views, c.channels, c.latent_height, c.latent_width, c.state_dim, c.action_dim);
    let mut robots: HashMap<RobotKey, Robot> = HashMap::new();
    let mut queue: HashMap<RobotKey, VecDeque<Pending>> = HashMap::new();
    let log = Logs { per_robot: LogLimit::every(PER_SAMPLE_INTERVAL), batch: LogLimit::every(PER_SAMPLE_INTERVAL) };
    let mut oldest: Option<Instant> = None;
    let max_wait = Duration::from_secs_f64(config.max_wait_ms / 1e3);
    let mut report = ScorerReport::default();
    tracing::info!(model = %config.model.display(), shape = ?want, "scorer running");
    while !shutdown.is_triggered() {
        let mut took = false;
        // Frames first: a frame is published before the latents made of it.
        while let Some(f) = frames.as_mut().map(FrameSubscriber::receive).transpose()?.flatten() {
            let v = f.view();
            let h = v.header();
            let key = h.robot.robot_key().unwrap_or(RobotKey::UNKNOWN);
            let images = (0..h.views as usize).map(|i| v.image(i).to_vec()).collect();
            let q = recent_frames.entry(key).or_default();
            q.push_back(RecentFrame { episode: h.episode, step: h.step, images });
            while q.len() > RECENT_FRAMES {
                q.pop_front();
            }
        }
        {
            // One latent sample, from shared memory or from Zenoh: checked and queued.
            let mut accept = |v: LatentView<'_>| {
                took = true;
                let h = v.header();
                // Checked on receive: the id is valid.
                let key = h.robot.robot_key().unwrap_or(RobotKey::UNKNOWN);
                // A robot past `max_robots` gets no state and no metric series of its own: a
                // flood of ids cannot grow either. Its latents count under one overflow series.
                if !robots.contains_key(&key) && robots.len() >= config.max_robots {
                    metrics.latents_dropped.get_or_create(&RobotReasonLabels::overflow("too_many_robots")).inc();
                    if let Some(suppressed) = log.per_robot.allow((RobotKey::UNKNOWN, "too_many_robots")) {
                        tracing::warn!(
                            max_robots = config.max_robots,
                            suppressed,
                            "latents of one robot too many; dropped"
                        );
                    }
                    report.dropped += 1;
                    return;
                }
                let robot = robots.entry(key).or_insert_with(|| Robot::new(key, metrics));
                if let Some(want_hash) = encoder_hash.filter(|w| *w != h.encoder_hash) {
                    if metrics.latents_dropped.get_or_create(robot.labels.reason("encoder_mismatch")).get() == 0 {
                        // Once per robot.
                        tracing::error!(
                            robot = robot.labels.name(),
                            model_encoder = format!("{want_hash:016x}"),
                            latent_encoder = format!("{:016x}", h.encoder_hash),
                            "latents of another encoder than the model's; dropping them"
                        );
                    }
                    metrics.drop(robot, "encoder_mismatch");
                    report.dropped += 1;
                    return;
                }
                let s = v.shape();
                let got = (
                    s.views as usize,
                    s.channels as usize,
                    s.height as usize,
                    s.width as usize,
                    s.state_dim as usize,
                    s.action_dim as usize,
                );
                if got != want {
                    if let Some(suppressed) = log.per_robot.allow((key, "shape_mismatch")) {
                        tracing::warn!(robot = robot.labels.name(), expected = ?want, found = ?got, suppressed, "latents of another shape than the model's; dropped");
                    }
                    metrics.drop(robot, "shape_mismatch");
                    report.dropped += 1;
                    return;
                }
                let q = queue.entry(key).or_default();
                // A robot whose steps come faster than they are scored: its newest step goes
                // (the older ones are its stream's next steps), counted.
                if q.len() >= config.max_queue {
                    metrics.drop(robot, "queue_full");
                    report.dropped += 1;
                    return;
                }
                q.push_back(Pending {
                    robot: key,
                    robot_id: h.robot,
                    episode_id: h.episode,
                    sequence: h.sequence,
                    step: h.step,
                    capture_time_ns: h.capture_time_ns,
                    latents: v.latents().to_vec(),
                    state: v.state().to_vec(),
                    action: v.action().to_vec(),
                });
                oldest.get_or_insert_with(Instant::now);
            };
            if let Some(shm) = latents.as_mut() {
                while let Some(r) = shm.receive()? {
                    accept(r.view());
                }
            }
            if let Some(rx) = zenoh_latents {
                while let Ok(sample) = rx.try_recv() {
                    let (header, payload) = sample.to_shm();
                    match LatentView::parse(&header, &payload) {
                        Ok(v) => accept(v),
                        // The codec checked what parse checks; kept for a layout change.
                        Err(e) => {
                            tracing::warn!(robot = %sample.robot, error = %e, "latents from Zenoh do not parse");
                            metrics
                                .latents_dropped
                                .get_or_create(&RobotReasonLabels {
                                    robot: sample.robot.to_string(),
                                    reason: e.reason().into(),
                                })
                                .inc();
                        }
                    }
                }
            }
        }
        let robots_waiting = queue.values().filter(|q| !q.is_empty()).count();
        let due = robots_waiting >= config.max_batch || oldest.is_some_and(|t| t.elapsed() >= max_wait);
        if robots_waiting > 0 && due {
            // One step per robot per pass: a robot's next step depends on this one.
            // By key, which orders as the robots' ids do.
            let mut due: Vec<RobotKey> = queue.iter().filter(|(_, q)| !q.is_empty()).map(|(r, _)| *r).collect();
            due.sort();
            due.truncate(config.max_batch);
            let batch: Vec<Pending> =
                due.iter().filter_map(|r| queue.get_mut(r).and_then(VecDeque::pop_front)).collect();
            score_and_emit(
                model,
                baselines,
                &mut recent_frames,
                &batch,
                &mut robots,
                &mut scores,
                model_hash,
                metrics,
                &log,
                &mut report,
                &mut emit,
            );
            oldest = if queue.values().any(|q| !q.is_empty()) { Some(Instant::now()) } else { None };
        } else if !took {
            std::thread::sleep(Duration::from_micros(200));
        }
    }
    Ok(report)
}

#[allow(clippy::too_many_arguments)]
fn score_and_emit(
    model: &Ensemble,
    baselines: &[Baseline],
    recent_frames: &mut HashMap<RobotKey, VecDeque<RecentFrame>>,
    batch: &[Pending],
    robots: &mut HashMap<RobotKey, Robot>,
    scores: &mut ScorePublisher,
    model_hash: u64,
    metrics: &ScorerMetrics,
    log: &Logs,
    report: &mut ScorerReport,
    emit: &mut impl FnMut(ScoreSample),
) {
    for p in batch {
        robots.entry(p.robot).or_insert_with(|| Robot::new(p.robot, metrics));
    }
    // Disjoint mutable borrows of the robots' states, in batch order.
    let mut picked: Vec<(&RobotKey, &mut Robot)> =
        robots.iter_mut().filter(|(r, _)| batch.iter().any(|p| p.robot == **r)).collect();
    picked.sort_by_key(|(r, _)| batch.iter().position(|p| p.robot == **r));
    let mut refs: Vec<&mut ScoreState> = picked.into_iter().map(|(_, r)| &mut r.state).collect();
    let inputs: Vec<StepInput<'_>> = batch
        .iter()
        .map(|p| StepInput {
            // Checked on receive: valid, hence UTF-8.
            episode_id: p.episode_id.as_str().unwrap_or_default(),
            step: p.step,
            latents: &p.latents,
            state: &p.state,
            action: &p.action,
        })
        .collect();
    let t = Instant::now();
    let result = score_batch(model, &mut refs, &inputs);
    metrics.forward_seconds.observe(t.elapsed().as_secs_f64());
    metrics.batch_robots.observe(batch.len() as f64);
    report.batches += 1;
    let out = match result {
        Ok(o) => o,
        Err(e) => {
            if let Some(suppressed) = log.batch.allow(()) {
                tracing::warn!(error = %e, robots = batch.len(), suppressed, "scoring failed; the batch is dropped");
            }
            for p in batch {
                metrics.drop(robots.entry(p.robot).or_insert_with(|| Robot::new(p.robot, metrics)), "score_error");
                report.dropped += 1;
            }
            return;
        }
    };
    for (p, s) in batch.iter().zip(out) {
        let values = s.values();
        let _ = scores.publish_with::<()>(values.len(), |payload, h| {
            for (d, v) in payload.iter_mut().zip(values) {
                d.write(v.unwrap_or(f64::NAN));
            }
            *h = ScoreHeader {
                sequence: p.sequence,
                step: p.step,
                capture_time_ns: p.capture_time_ns,
                publish_mono_ns: monotonic_ns(),
                model_hash,
                layout_version: LATENT_LAYOUT_VERSION,
                present: values.iter().enumerate().filter(|(_, v)| v.is_some()).map(|(i, _)| 1 << i).sum(),
                robot: p.robot_id,
                episode: p.episode_id,
            };
            Ok(true)
        });
        let robot = robots.entry(p.robot).or_insert_with(|| Robot::new(p.robot, metrics));
        // The step's frame, for a baseline in pixel space; older frames of the robot go.
        let frame = recent_frames.get_mut(&p.robot).and_then(|q| {
            while q.front().is_some_and(|f| !(f.episode == p.episode_id && f.step == p.step)) {
                q.pop_front();
            }
            q.pop_front()
        });
        let extra = robot.score_baselines(baselines, p, frame.as_ref().map(|f| f.images.as_slice()), metrics, log);
        // The episode id was checked on receive.
        let Ok(episode) = p.episode_id.as_str().unwrap_or_default().parse() else { continue };
        let sample = ScoreSample {
            robot: robot.id.clone(),
            episode,
            sequence: p.sequence,
            step: p.step,
            capture_time_ns: p.capture_time_ns,
            scored_time_ns: wmwatch_runtime::unix_time_ns(),
            model: model_hash,
            members: model.members() as u32,
            scores: SCORE_NAMES
                .iter()
                .zip(values)
                .filter_map(|(n, v)| v.map(|value| Score { name: n.to_string(), value }))
                .chain(extra)
                .collect(),
        };
        metrics.capture_to_score_seconds.observe(sample.scored_time_ns.saturating_sub(p.capture_time_ns) as f64 * 1e-9);
        metrics.scores_published.get_or_create(robot.labels.robot()).inc();
        report.scored += 1;
        emit(sample);
    }
}

/// Loads the model (one or an ensemble) and checks it against the configured encoder.
pub fn load(config: &ScorerConfig) -> anyhow::Result<(Ensemble, Option<u64>, u64)> {
    let (model, cards) =
        Ensemble::load(&config.model).with_context(|| format!("cannot load the model {}", config.model.display()))?;
    let card = &cards[0];
    let encoder_hash = parse_hash(&card.encoder.hash);
    if let Some(enc) = &config.encoder {
        let path = wmwatch_encoder_config::model_path(enc)?;
        let bytes = std::fs::read(&path).with_context(|| format!("encoder {}", path.display()))?;
        let hash = latent_cache::fnv1a_hex(&bytes);
        anyhow::ensure!(
            hash == card.encoder.hash,
            "model {} was trained on latents of encoder {} ({}), but the tokenizer runs {} ({hash}); retrain or change encoder",
            config.model.display(),
            card.encoder.name,
            card.encoder.hash,
            path.display()
        );
    }
    let hash = wmwatch_model::model_hash(&config.model)
        .with_context(|| format!("cannot hash the model {}", config.model.display()))?;
    Ok((model, encoder_hash, hash))
}

/// Loads the configured baselines and checks each against the model: latents of the same
/// encoder, a score name of its own.
pub fn load_baselines(config: &ScorerConfig) -> anyhow::Result<Vec<Baseline>> {
    let (_, cards) =
        Ensemble::load(&config.model).with_context(|| format!("cannot load the model {}", config.model.display()))?;
    let encoder = &cards[0].encoder;
    let mut out: Vec<Baseline> = Vec::new();
    for dir in &config.baselines {
        let b = Baseline::load(dir).map_err(|e| anyhow::anyhow!("baseline {}: {e}", dir.display()))?;
        let (method, card) = (b.method(), b.card());
        anyhow::ensure!(
            card.encoder.hash == encoder.hash,
            "baseline {}: trained on latents of encoder {} ({}), the model on {} ({})",
            dir.display(),
            card.encoder.name,
            card.encoder.hash,
            encoder.name,
            encoder.hash
        );
        let name = method.score_name();
        anyhow::ensure!(
            !SCORE_NAMES.contains(&name) && !out.iter().any(|o| o.method().score_name() == name),
            "baseline {}: a second score named {name}",
            dir.display()
        );
        out.push(b);
    }
    Ok(out)
}

/// Subscribes to every robot's latents of the fleet on Zenoh (`wmwatch/<fleet>/*/latents`),
/// for a scorer on another host than the tokenizers. Each sample is decoded and checked in
/// Zenoh's callback and queued for the scoring thread in a queue of `capacity`; a sample that
/// does not decode, whose robot is not its key's, or that finds the queue full is dropped and
/// counted in `wmwatch_scorer_latents_dropped` (reasons `malformed`, `key_mismatch`,
/// `queue_full`).
pub async fn subscribe_latents(
    session: &zenoh::Session,
    fleet: &wmwatch_proto::FleetId,
    capacity: usize,
    max_robots: usize,
    metrics: &ScorerMetrics,
) -> anyhow::Result<(zenoh::pubsub::Subscriber<()>, std::sync::mpsc::Receiver<LatentSample>)> {
    let (tx, rx) = std::sync::mpsc::sync_channel(capacity);
    let (dropped, received) = (metrics.latents_dropped.clone(), metrics.zenoh_latents.clone());
    let log = LogLimit::every(PER_SAMPLE_INTERVAL);
    // Robot names get series of their own up to `max_robots`; the rest go under the overflow.
    let named = std::sync::Mutex::new(std::collections::HashSet::new());
    let key = keys::fleet_key(fleet, Leaf::Latents);
    let sub = session
        .declare_subscriber(key.clone())
        .callback(move |sample| {
            let key_robot = keys::robot_of(sample.key_expr().as_str());
            let mut name = key_robot.as_ref().map_or("unknown", |r| r.as_str()).to_string();
            {
                let mut named = named.lock().unwrap_or_else(|p| p.into_inner());
                if !named.contains(&name) {
                    if named.len() < max_robots {
                        named.insert(name.clone());
                    } else {
                        name = OVERFLOW_ROBOT.into();
                    }
                }
            }
            let reason = match wmwatch_proto::decode::<LatentSample>(&sample.payload().to_bytes()) {
                Err(e) => {
                    if let Some(suppressed) = log.allow((name.clone(), "malformed")) {
                        tracing::warn!(key = %sample.key_expr(), error = %e, suppressed, "malformed latents on Zenoh; dropped");
                    }
                    "malformed"
                }
                Ok(l) if key_robot.as_ref() != Some(&l.robot) => "key_mismatch",
                Ok(l) => match tx.try_send(l) {
                    Ok(()) => {
                        received.get_or_create(&RobotLabels { robot: name }).inc();
                        return;
                    }
                    Err(std::sync::mpsc::TrySendError::Full(_)) => "queue_full",
                    Err(std::sync::mpsc::TrySendError::Disconnected(_)) => return,
                },
            };
            dropped.get_or_create(&RobotReasonLabels { robot: name, reason: reason.into() }).inc();
        })
        .await
        .map_err(|e| anyhow::anyhow!("subscriber {key}: {e}"))?;
    Ok((sub, rx))
}

/// Runs the scorer until `shutdown`.
pub async fn run(config: ScorerConfig, registry: SharedRegistry, shutdown: Shutdown) -> anyhow::Result<ScorerReport> {
    config.validate()?;
    let (model, encoder_hash, model_hash) = load(&config)?;
    let baselines = load_baselines(&config)?;
    let metrics = ScorerMetrics::register(&mut registry.lock().unwrap_or_else(|p| p.into_inner()));
    if let Some(addr) = config.service.metrics_listen {
        wmwatch_runtime::metrics::serve(addr, registry.clone(), shutdown.clone()).await?;
    }
    let session = config.service.zenoh.open().await?;
    let fleet = config.service.fleet.clone();
    let (zenoh_sub, zenoh_rx) = match config.latents_from {
        LatentSource::Zenoh => {
            let (sub, rx) =
                subscribe_latents(&session, &fleet, config.zenoh_queue, config.max_robots, &metrics).await?;
            (Some(sub), Some(rx))
        }
        LatentSource::Shm => (None, None),
    };
    let (tx, mut rx) = tokio::sync::mpsc::unbounded_channel::<ScoreSample>();
    let worker = {
        let (cfg, stop) = (config.clone(), shutdown.clone());
        std::thread::Builder::new().name("scorer".into()).spawn(move || {
            let r = run_worker(
                &cfg,
                &model,
                &baselines,
                encoder_hash,
                model_hash,
                &metrics,
                &stop,
                zenoh_rx.as_ref(),
                |s| {
                    let _ = tx.send(s);
                },
            );
            stop.trigger();
            r
        })?
    };
    let mut publishers = HashMap::new();
    let mut tokens = Vec::new();
    let log = LogLimit::every(PER_SAMPLE_INTERVAL);
    loop {
        let sample = tokio::select! {
            _ = shutdown.wait() => None,
            s = rx.recv() => s,
        };
        let Some(sample) = sample else { break };
        let robot = &sample.robot;
        let robot_key = RobotKey::new(robot);
        let publisher = match publishers.entry(robot_key) {
            Entry::Occupied(p) => p.into_mut(),
            Entry::Vacant(slot) => {
                let key = keys::robot_key(&fleet, robot, Leaf::Score);
                let p = session
                    .declare_publisher(key.clone())
                    .congestion_control(zenoh::qos::CongestionControl::Block)
                    .await
                    .map_err(|e| anyhow::anyhow!("publisher {key}: {e}"))?;
                let live = keys::liveliness_key(&fleet, robot, ServiceKind::Scorer);
                match session.liveliness().declare_token(live.clone()).await {
                    Ok(t) => tokens.push(t),
                    Err(e) => tracing::warn!(key = live, error = %e, "cannot declare liveliness"),
                }
                slot.insert(p)
            }
        };
        match wmwatch_proto::encode(&sample) {
            Ok(bytes) => {
                if let Err(e) = publisher.put(bytes).await
                    && let Some(suppressed) = log.allow((robot_key, "publish"))
                {
                    tracing::warn!(robot = %robot, error = %e, suppressed, "cannot publish scores");
                }
            }
            Err(e) => {
                if let Some(suppressed) = log.allow((robot_key, "encode")) {
                    tracing::warn!(robot = %robot, error = %e, suppressed, "cannot encode scores");
                }
            }
        }
    }
    // Publish what the worker scored before it stopped.
    while let Ok(sample) = rx.try_recv() {
        if let (Some(p), Ok(bytes)) = (publishers.get(&RobotKey::new(&sample.robot)), wmwatch_proto::encode(&sample)) {
            let _ = p.put(bytes).await;
        }
    }
    let report = tokio::task::spawn_blocking(move || worker.join())
        .await?
        .map_err(|_| anyhow::anyhow!("the scorer thread panicked"))??;
    drop(tokens);
    drop(publishers);
    drop(zenoh_sub);
    session.close().await.ok();
    tracing::info!(?report, "scorer stopped");
    Ok(report)
}
