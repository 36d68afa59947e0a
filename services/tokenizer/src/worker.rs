//! The tokenizer's loop, on one thread: take frames from shared memory, pre-process each view
//! straight into the encoder's input batch (the frame's slot is released at once), run the
//! encoder when the batch is full or its oldest view has waited `max_wait`, and write each
//! frame's latents, state and action in place into a latent slot.

use std::collections::HashMap;
use std::time::{Duration, Instant};

use wmwatch_encoder::{Encoder, InputBatch, Latents};
use wmwatch_proto::latent::{LATENT_LAYOUT_VERSION, LatentHeader, LatentShape};
use wmwatch_proto::messages::LatentSample;
use wmwatch_proto::{FleetId, RobotKey};
use wmwatch_runtime::log_limit::{LogLimit, PER_SAMPLE_INTERVAL};
use wmwatch_runtime::{Shutdown, monotonic_ns};
use wmwatch_shm::RobotMetricLabels;
use wmwatch_shm::frames::{FrameSubscriber, ShmConfig};
use wmwatch_shm::latents::LatentPublisher;

use crate::metrics::TokenizerMetrics;

/// A frame whose views are in the input batch, waiting for the encoder.
#[derive(Debug)]
struct Pending {
    robot: RobotKey,
    header: LatentHeader,
    /// First view's slot in the input batch.
    first: usize,
    views: usize,
    state: Vec<f32>,
    action: Vec<f32>,
    taken_mono_ns: u64,
}

/// What the loop did, when it ends.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct WorkerReport {
    /// Frames encoded and published.
    pub encoded: u64,
    /// Encoder runs.
    pub batches: u64,
    /// Frames dropped here.
    pub dropped: u64,
}

/// Where the latents go on Zenoh too: a bounded queue to the service's Zenoh task.
pub type ZenohOut = tokio::sync::mpsc::Sender<LatentSample>;

/// Runs until `shutdown`. `on_ready` is called once the frames are subscribed to and the latents
/// published (for the readiness token), `new_robot` once per robot seen (for liveliness). With
/// `zenoh`, each frame's latents are also queued for Zenoh; a full queue drops and counts them.
#[allow(clippy::too_many_arguments)]
pub fn run_worker(
    fleet: &FleetId,
    shm: &ShmConfig,
    mut encoder: Encoder,
    max_batch: usize,
    max_wait: Duration,
    metrics: &TokenizerMetrics,
    shutdown: &Shutdown,
    zenoh: Option<&ZenohOut>,
    on_ready: impl FnOnce(),
    mut new_robot: impl FnMut(&str),
) -> anyhow::Result<WorkerReport> {
    let mut frames = FrameSubscriber::open(fleet, shm, Some(metrics.frames.clone()))?;
    let (c, lh, lw) = encoder.latent_shape();
    let max_len = LatentShape::max_payload_len(wmwatch_proto::shm::MAX_VIEWS, c as u32, lh as u32, lw as u32);
    let mut publisher = LatentPublisher::create(fleet, "wmwatch-tokenizer", max_len, shm)?;
    let capacity = max_batch.min(encoder.max_batch()).max(wmwatch_proto::shm::MAX_VIEWS as usize);
    let (ih, iw) = encoder.input_size();
    let mut batch = InputBatch::new(capacity, ih, iw);
    let mut latents: Latents = encoder.latents();
    let mut pending: Vec<Pending> = Vec::new();
    let mut oldest: Option<Instant> = None;
    // Per robot seen, its metric labels (built once).
    let mut robots: HashMap<RobotKey, RobotMetricLabels> = HashMap::new();
    let log = LogLimit::every(PER_SAMPLE_INTERVAL);
    let mut report = WorkerReport::default();
    let encoder_hash = encoder.content_hash();
    tracing::info!(encoder = encoder.identity(), input = ?(ih, iw), latent = ?(c, lh, lw), capacity, "tokenizer running");
    on_ready();

    while !shutdown.is_triggered() {
        // Take frames while the batch has room for a whole frame.
        let mut took = false;
        while batch.len() + wmwatch_proto::shm::MAX_VIEWS as usize <= batch.capacity() {
            let Some(r) = frames.receive()? else { break };
            took = true;
            let taken = monotonic_ns();
            let view = r.view();
            let h = view.header();
            // Checked on receive: the id is valid.
            let robot = h.robot.robot_key().unwrap_or(RobotKey::UNKNOWN);
            let labels = robots.entry(robot).or_insert_with(|| {
                let labels = metrics.robot_labels(robot);
                new_robot(labels.name());
                labels
            });
            metrics.stage("frame_hop", taken.saturating_sub(h.publish_mono_ns) as f64 * 1e-9);
            let shape = view.shape();
            let t0 = Instant::now();
            let first = batch.len();
            let mut ok = true;
            for v in 0..shape.views as usize {
                if let Err(e) = batch.push_rgb8(view.image(v), shape.height as usize, shape.width as usize) {
                    if let Some(suppressed) = log.allow((robot, "preprocess_error")) {
                        tracing::warn!(robot = labels.name(), error = %e, suppressed, "cannot pre-process a view; frame dropped");
                    }
                    ok = false;
                    break;
                }
            }
            if !ok {
                // The views already pushed stay in the batch unreferenced: a wasted slot, no harm.
                metrics.frames_dropped.get_or_create(labels.reason("preprocess_error")).inc();
                report.dropped += 1;
                continue;
            }
            metrics.stage("preprocess", t0.elapsed().as_secs_f64());
            let latent_shape = LatentShape {
                views: shape.views,
                channels: c as u32,
                height: lh as u32,
                width: lw as u32,
                state_dim: shape.state_dim,
                action_dim: shape.action_dim,
            };
            let mut header = LatentHeader {
                sequence: h.sequence,
                step: h.step,
                capture_time_ns: h.capture_time_ns,
                frame_publish_mono_ns: h.publish_mono_ns,
                encoder_hash,
                layout_version: LATENT_LAYOUT_VERSION,
                flags: h.flags,
                robot: h.robot,
                episode: h.episode,
                ..LatentHeader::default()
            };
            header.set_shape(latent_shape);
            pending.push(Pending {
                robot,
                header,
                first,
                views: shape.views as usize,
                state: view.state().collect(),
                action: view.action().collect(),
                taken_mono_ns: taken,
            });
            oldest.get_or_insert_with(Instant::now);
        }
        let due = oldest.is_some_and(|t| t.elapsed() >= max_wait)
            || batch.len() + wmwatch_proto::shm::MAX_VIEWS as usize > batch.capacity();
        if !pending.is_empty() && due {
            encode_and_publish(
                &mut encoder,
                &mut batch,
                &mut latents,
                &mut pending,
                &mut publisher,
                zenoh,
                metrics,
                &mut robots,
                &mut report,
            );
            oldest = None;
        } else if !took {
            std::thread::sleep(Duration::from_micros(200));
        }
    }
    Ok(report)
}

/// The Zenoh message of a frame's latents, as just written into shared memory.
fn zenoh_sample(p: &Pending, latents: &Latents) -> Result<LatentSample, wmwatch_proto::latent::LatentError> {
    let h = &p.header;
    let shape = h.shape();
    let mut all = Vec::with_capacity(shape.latents_len());
    for v in 0..p.views {
        all.extend_from_slice(latents.frame(p.first + v));
    }
    Ok(LatentSample {
        robot: h.robot()?,
        episode: h.episode()?,
        sequence: h.sequence,
        step: h.step,
        capture_time_ns: h.capture_time_ns,
        encoder_hash: h.encoder_hash,
        flags: h.flags,
        shape,
        latents: all,
        state: p.state.clone(),
        action: p.action.clone(),
    })
}

/// A robot's labels (every pending frame's robot has them, made when its frame was taken).
fn labels_of(robots: &mut HashMap<RobotKey, RobotMetricLabels>, robot: RobotKey) -> &mut RobotMetricLabels {
    robots.entry(robot).or_insert_with(|| RobotMetricLabels::new(robot))
}

#[allow(clippy::too_many_arguments)]
fn encode_and_publish(
    encoder: &mut Encoder,
    batch: &mut InputBatch,
    latents: &mut Latents,
    pending: &mut Vec<Pending>,
    publisher: &mut LatentPublisher,
    zenoh: Option<&ZenohOut>,
    metrics: &TokenizerMetrics,
    robots: &mut HashMap<RobotKey, RobotMetricLabels>,
    report: &mut WorkerReport,
) {
    let start = monotonic_ns();
    for p in pending.iter() {
        metrics.stage("batch_wait", start.saturating_sub(p.taken_mono_ns) as f64 * 1e-9);
    }
    let t0 = Instant::now();
    let result = encoder.encode_batch(batch, latents);
    let encode_s = t0.elapsed().as_secs_f64();
    metrics.batch_size.observe(batch.len() as f64);
    metrics.encode_seconds.observe(encode_s);
    metrics.stage("encode", encode_s);
    report.batches += 1;
    if let Err(e) = result {
        tracing::warn!(error = %e, frames = pending.len(), "encoder run failed; its frames are dropped");
        for p in pending.drain(..) {
            metrics.frames_dropped.get_or_create(labels_of(robots, p.robot).reason("encoder_error")).inc();
            report.dropped += 1;
        }
        batch.clear();
        return;
    }
    for p in pending.drain(..) {
        let shape = p.header.shape();
        let t = Instant::now();
        let result = publisher.publish_with::<()>(shape.payload_len(), |out, header| {
            let per_view = shape.view_len();
            for v in 0..p.views {
                let src = latents.frame(p.first + v);
                for (d, s) in out[v * per_view..(v + 1) * per_view].iter_mut().zip(src) {
                    d.write(*s);
                }
            }
            let tail = &mut out[shape.latents_len()..];
            for (d, s) in tail.iter_mut().zip(p.state.iter().chain(&p.action)) {
                d.write(*s);
            }
            *header = p.header;
            header.publish_mono_ns = monotonic_ns();
            Ok(true)
        });
        match result {
            Ok(_) => {
                metrics.frames_encoded.get_or_create(labels_of(robots, p.robot).robot()).inc();
                metrics.stage("publish", t.elapsed().as_secs_f64());
                let now = wmwatch_runtime::unix_time_ns();
                metrics.stage("capture_to_latent", now.saturating_sub(p.header.capture_time_ns) as f64 * 1e-9);
                report.encoded += 1;
                if let Some(out) = zenoh {
                    let reason = match zenoh_sample(&p, latents) {
                        Err(_) => Some("zenoh_bad_header"),
                        Ok(s) => match out.try_send(s) {
                            Ok(()) => None,
                            Err(tokio::sync::mpsc::error::TrySendError::Full(_)) => Some("zenoh_queue_full"),
                            Err(tokio::sync::mpsc::error::TrySendError::Closed(_)) => Some("zenoh_closed"),
                        },
                    };
                    if let Some(reason) = reason {
                        metrics.frames_dropped.get_or_create(labels_of(robots, p.robot).reason(reason)).inc();
                    }
                }
            }
            Err(e) => {
                let labels = labels_of(robots, p.robot);
                tracing::debug!(robot = labels.name(), error = ?e, "cannot publish latents");
                metrics.frames_dropped.get_or_create(labels.reason("no_free_slot")).inc();
                report.dropped += 1;
            }
        }
    }
    batch.clear();
}
