//! The readers: Zenoh subscribers (scores, alarms, liveliness) whose callbacks only queue the
//! sample, and the shared-memory frame thread, which keeps at most `frame_rate_hz` frames per
//! robot, shrinks their views and queues them. None of them waits on the view: the Zenoh
//! callbacks return at once, and the frame subscriber's own queue overwrites its oldest when
//! the thread is slow (iceoryx2's safe overflow), so neither transport is backed up.

use std::collections::HashMap;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};
use std::time::{Duration, Instant};

use anyhow::Context as _;
use wmwatch_proto::keys::{self, Leaf, ServiceKind};
use wmwatch_proto::{FleetId, RobotId, RobotKey};
use wmwatch_shm::frames::{FrameSubscriber, ShmConfig};

use crate::image::downscale;
use crate::intake::{Intake, Lane};
use crate::publish::Input;

/// The declared Zenoh subscribers (undeclared when dropped).
#[derive(Debug, Default)]
pub(crate) struct ZenohReaders {
    data: Vec<zenoh::pubsub::Subscriber<()>>,
    alive: Vec<zenoh::pubsub::Subscriber<()>>,
}

/// Subscribes to the scores, alarms and liveliness tokens of `robots` (all the fleet's when
/// empty), each sample queued on `intake` from Zenoh's callback.
pub(crate) async fn subscribe(
    session: &zenoh::Session,
    fleet: &FleetId,
    robots: &[RobotId],
    intake: &Intake<Input>,
) -> anyhow::Result<ZenohReaders> {
    let mut readers = ZenohReaders::default();
    let per_leaf = |leaf| -> Vec<String> {
        if robots.is_empty() {
            vec![keys::fleet_key(fleet, leaf)]
        } else {
            robots.iter().map(|r| keys::robot_key(fleet, r, leaf)).collect()
        }
    };
    for (leaf, score) in [(Leaf::Score, true), (Leaf::Alarm, false)] {
        for key in per_leaf(leaf) {
            let intake = intake.clone();
            let sub = session
                .declare_subscriber(&key)
                .callback(move |s| {
                    let (key, payload) = (s.key_expr().as_str().to_string(), s.payload().clone());
                    intake.offer(
                        Lane::Messages,
                        if score { Input::Score { key, payload } } else { Input::Alarm { key, payload } },
                    );
                })
                .await
                .map_err(anyhow::Error::from_boxed)
                .with_context(|| format!("subscriber {key}"))?;
            readers.data.push(sub);
        }
    }
    let alive_keys: Vec<String> = if robots.is_empty() {
        vec![keys::fleet_liveliness(fleet)]
    } else {
        robots
            .iter()
            .map(|r| keys::robot_liveliness(fleet, r))
            .chain([keys::service_liveliness_key(fleet, ServiceKind::Alerter)])
            .collect()
    };
    for key in alive_keys {
        let intake = intake.clone();
        let sub = session
            .liveliness()
            .declare_subscriber(&key)
            .history(true)
            .callback(move |s| {
                let alive = s.kind() == zenoh::sample::SampleKind::Put;
                intake.offer(Lane::Messages, Input::Alive { key: s.key_expr().as_str().to_string(), alive });
            })
            .await
            .map_err(anyhow::Error::from_boxed)
            .with_context(|| format!("liveliness subscriber {key}"))?;
        readers.alive.push(sub);
    }
    Ok(readers)
}

/// What the frame thread needs.
#[derive(Debug, Clone)]
pub(crate) struct FrameReader {
    pub(crate) fleet: FleetId,
    pub(crate) shm: ShmConfig,
    pub(crate) robots: Vec<RobotId>,
    pub(crate) max_robots: usize,
    pub(crate) frame_rate_hz: f64,
    pub(crate) downscale: u32,
    /// Clients connected now: with none, frames are received (and released) but not shrunk.
    pub(crate) clients: Arc<AtomicUsize>,
    pub(crate) stop: Arc<AtomicBool>,
}

impl FrameReader {
    /// Starts the thread (iceoryx2 ports stay on the thread that opened them); returns once
    /// the subscriber is open, or with the error that kept it from opening.
    pub(crate) fn spawn(self, intake: Intake<Input>) -> anyhow::Result<std::thread::JoinHandle<()>> {
        let (opened, result) = std::sync::mpsc::sync_channel::<anyhow::Result<()>>(1);
        let thread = std::thread::Builder::new()
            .name("view-frames".into())
            .spawn(move || {
                let sub = match FrameSubscriber::open(&self.fleet, &self.shm, None) {
                    Ok(s) => {
                        let _ = opened.send(Ok(()));
                        s
                    }
                    Err(e) => {
                        let _ = opened.send(Err(anyhow::Error::new(e).context("the shared-memory frame subscriber")));
                        return;
                    }
                };
                if let Err(e) = self.read(sub, &intake) {
                    tracing::error!(error = %format!("{e:#}"), "the frame reader stopped; no more frames are shown");
                }
            })
            .context("cannot start the frame thread")?;
        result.recv().context("the frame thread ended before opening its subscriber")??;
        Ok(thread)
    }

    fn read(&self, mut sub: FrameSubscriber, intake: &Intake<Input>) -> anyhow::Result<()> {
        let interval = Duration::from_secs_f64(1.0 / self.frame_rate_hz);
        let wanted: Vec<RobotKey> = self.robots.iter().map(RobotKey::new).collect();
        let mut last: HashMap<RobotKey, Instant> = HashMap::new();
        while !self.stop.load(Ordering::Relaxed) {
            let Some(r) = sub.receive_timeout(Duration::from_millis(50), Duration::from_millis(2))? else { continue };
            let Some(key) = r.header().robot.robot_key().ok() else { continue };
            if !wanted.is_empty() && !wanted.contains(&key) {
                continue;
            }
            if self.clients.load(Ordering::Relaxed) == 0 {
                continue;
            }
            let now = Instant::now();
            match last.get(&key) {
                Some(t) if now.duration_since(*t) < interval => continue,
                None if last.len() >= self.max_robots => continue,
                _ => {}
            }
            last.insert(key, now);
            let view = r.view();
            let Ok(robot) = view.header().robot() else { continue };
            let shape = view.shape();
            let views = (0..shape.views as usize)
                .map(|v| downscale(view.image(v), shape.width, shape.height, self.downscale))
                .collect();
            let capture_time_ns = view.header().capture_time_ns;
            drop(r);
            intake.offer(Lane::Frames, Input::Frame { robot, capture_time_ns, views });
        }
        Ok(())
    }
}
