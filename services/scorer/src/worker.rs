//! The scoring loop, on a thread of its own: latents in (from shared memory or from Zenoh),
//! checked and queued per robot, scored in batches across robots, scores out to shared memory
//! and to the caller.

use std::collections::{HashMap, VecDeque};
use std::time::{Duration, Instant};

use wmwatch_baselines::{Baseline, NonConformity};
use wmwatch_model::{Ensemble, ScoreState, ScoringThreads, StepInput};
use wmwatch_proto::RobotKey;
use wmwatch_proto::latent::{LATENT_LAYOUT_VERSION, LatentView, ScoreHeader};
use wmwatch_proto::messages::{LatentSample, Score, ScoreSample};
use wmwatch_runtime::log_limit::{LogLimit, PER_SAMPLE_INTERVAL};
use wmwatch_runtime::metrics::RobotReasonLabels;
use wmwatch_runtime::{Shutdown, monotonic_ns};
use wmwatch_shm::frames::FrameSubscriber;
use wmwatch_shm::latents::LatentSubscriber;
use wmwatch_shm::scores::ScorePublisher;

use crate::SCORE_NAMES;
use crate::config::ScorerConfig;
use crate::metrics::ScorerMetrics;
use crate::robot::{Logs, Pending, RECENT_FRAMES, RecentFrame, Robot};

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
    emit: impl FnMut(ScoreSample),
) -> anyhow::Result<ScorerReport> {
    let ready = || {};
    run_worker_ready(config, model, baselines, encoder_hash, model_hash, metrics, shutdown, zenoh_latents, ready, emit)
}

/// [`run_worker`], calling `on_ready` once its subscriptions and publisher are open (for the
/// service's readiness token).
#[allow(clippy::too_many_arguments)]
pub(crate) fn run_worker_ready(
    config: &ScorerConfig,
    model: &Ensemble,
    baselines: &[Baseline],
    encoder_hash: Option<u64>,
    model_hash: u64,
    metrics: &ScorerMetrics,
    shutdown: &Shutdown,
    zenoh_latents: Option<&std::sync::mpsc::Receiver<LatentSample>>,
    on_ready: impl FnOnce(),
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
    let threads = ScoringThreads::new(config.threads)?;
    tracing::info!(model = %config.model.display(), shape = ?want, threads = config.threads, scoring_path = ?config.scoring_path, "scorer running");
    on_ready();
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
                    metrics.drop(&mut robot.labels, "encoder_mismatch");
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
                    metrics.drop(&mut robot.labels, "shape_mismatch");
                    report.dropped += 1;
                    return;
                }
                let q = queue.entry(key).or_default();
                // A robot whose steps come faster than they are scored: its newest step goes
                // (the older ones are its stream's next steps), counted.
                if q.len() >= config.max_queue {
                    metrics.drop(&mut robot.labels, "queue_full");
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
                &threads,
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
    threads: &ScoringThreads,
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
    let result = threads.score(model, &mut refs, &inputs);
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
                metrics.drop(
                    &mut robots.entry(p.robot).or_insert_with(|| Robot::new(p.robot, metrics)).labels,
                    "score_error",
                );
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
            // The scores, then the step's measurements (what the alerter's detectors condition
            // on), then the baselines'.
            scores: SCORE_NAMES
                .iter()
                .zip(values)
                .chain(wmwatch_model::MEASUREMENT_NAMES.iter().zip(s.measurements()))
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
