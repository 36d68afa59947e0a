//! Latents over Zenoh, for a scorer on another host than the tokenizers.

use anyhow::Context;
use wmwatch_proto::keys::{self, Leaf};
use wmwatch_proto::messages::LatentSample;
use wmwatch_runtime::log_limit::{LogLimit, PER_SAMPLE_INTERVAL};
use wmwatch_runtime::metrics::{OVERFLOW_ROBOT, RobotLabels, RobotReasonLabels};

use crate::metrics::ScorerMetrics;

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
        .map_err(anyhow::Error::from_boxed)
        .with_context(|| format!("subscriber {key}"))?;
    Ok((sub, rx))
}
