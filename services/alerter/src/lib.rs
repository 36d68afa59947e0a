//! `wmwatch-alerter`: turns score streams into alarms that technicians receive anywhere.
//!
//! Scores arrive over Zenoh (`wmwatch/<fleet>/*/score`, from any scorer anywhere). Per robot
//! and score, the [`detector::Detector`] runs the paper's causal triangular filter and
//! compares it with the conformal threshold from `wmwatch calibrate`; an alarm is raised the
//! first time the filtered score exceeds it, and cleared once it has stayed below for
//! `clear_after_s`. Every alarm is appended to the durable [`journal::Journal`] (synced)
//! before it is published on `wmwatch/<fleet>/<robot>/alarm` (reliable, blocking congestion
//! control); a queryable on `wmwatch/<fleet>/alarms/history` serves the journal (selector
//! parameters `since_seq`, `since_ns`, `robot`; [`history`]), so a technician who was away
//! gets what was missed. Scores of another model than the thresholds' are dropped and counted.
//!
//! The journal is bounded on disk and in memory, and locked against a second alerter (which
//! exits with code 2). A journal that cannot be written (a full disk) does not stop the
//! alarms: they are published marked `journaled: false`, counted in
//! `wmwatch_alerter_journal_errors_total`, `wmwatch_alerter_journal_healthy` drops to 0, and
//! the next alarm tries the disk again.

pub mod cli;
pub mod client;
pub mod config;
pub mod detector;
pub mod history;
pub mod journal;
mod launch;
mod metrics;
pub use cli::AlerterArgs;
pub use config::{AlerterConfig, STALE_SCORE};
pub use history::HistoryQuery;
pub use launch::launch;
pub use metrics::AlerterMetrics;

use std::collections::HashMap;
use std::collections::hash_map::Entry;
use std::sync::{Arc, Mutex};

use anyhow::Context;
use prometheus_client::metrics::counter::Counter;
use prometheus_client::metrics::gauge::Gauge;
use wmwatch_proto::RobotKey;
use wmwatch_proto::keys::{self, Leaf, ServiceKind};
use wmwatch_proto::messages::{Alarm, AlarmKind, ScoreSample};
use wmwatch_runtime::metrics::RobotReasonLabels;
use wmwatch_runtime::service::UsageError;
use wmwatch_runtime::{SharedRegistry, Shutdown};

use crate::detector::{Detector, Rule};
use crate::journal::{Journal, JournalError};
use crate::metrics::{KEY_MISMATCH, MODEL_MISMATCH, RobotLabelSets, RobotScoreLabels, ScoreLabels, TOO_MANY_ROBOTS};

pub use wmwatch_runtime::metrics::OVERFLOW_ROBOT;

/// What the alerter did.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct AlerterReport {
    /// Alarms raised.
    pub raised: u64,
    /// Alarms cleared.
    pub cleared: u64,
    /// Score samples refused.
    pub dropped: u64,
}

/// Runs the alerter until `shutdown`.
pub async fn run(config: AlerterConfig, registry: SharedRegistry, shutdown: Shutdown) -> anyhow::Result<AlerterReport> {
    let thresholds = config.validate()?;
    let journal = open_journal(&config)?;
    let rules: Vec<Rule> = Rule::all_of(&thresholds)
        .into_iter()
        .filter(|r| config.scores.is_empty() || config.scores.iter().any(|s| s == r.name()))
        .collect();
    // Alarms the journal leaves open stay open after a restart, and clear normally; so do
    // stale alarms (the robot's next score clears them). One pass over the segments.
    let mut detector = Detector::new(rules.clone(), config.clear_after_s);
    let mut stale: std::collections::HashSet<RobotKey> = std::collections::HashSet::new();
    {
        let mut unreadable = None;
        let alarms = journal.replay().map_while(|a| a.map_err(|e| unreadable = Some(e)).ok()).inspect(|a| {
            if a.score == STALE_SCORE {
                let robot = RobotKey::new(&a.robot);
                match a.kind {
                    AlarmKind::Raised => stale.insert(robot),
                    _ => stale.remove(&robot),
                };
            }
        });
        let reopened = detector.restore(alarms);
        if let Some(e) = unreadable {
            return Err(e.into());
        }
        if reopened + stale.len() > 0 {
            tracing::info!(reopened, stale = stale.len(), "open alarms from the journal");
        }
    }
    let metrics = AlerterMetrics::register(&mut registry.lock().unwrap_or_else(|p| p.into_inner()));
    for r in &rules {
        metrics.threshold.get_or_create(&ScoreLabels { score: r.name().to_string() }).set(r.threshold());
    }
    let journal = Journalling::new(journal, &metrics);
    if let Some(addr) = config.service.metrics_listen {
        wmwatch_runtime::metrics::serve(addr, registry.clone(), shutdown.clone()).await?;
    }
    let session = config.service.zenoh.open().await?;
    let fleet = config.service.fleet.clone();

    // History, from the journal.
    let history_key = keys::alarm_history_key(&fleet);
    let queryable = session
        .declare_queryable(history_key.clone())
        .await
        .map_err(anyhow::Error::from_boxed)
        .with_context(|| format!("queryable {history_key}"))?;
    let history_task = tokio::spawn(history::serve(queryable, journal.journal.clone()));
    let scores_key = keys::fleet_key(&fleet, Leaf::Score);
    let scores = session
        .declare_subscriber(&scores_key)
        .await
        .map_err(anyhow::Error::from_boxed)
        .with_context(|| format!("subscriber {scores_key}"))?;
    let mut label_sets: HashMap<RobotKey, RobotLabelSets> = HashMap::new();
    let mut publishers = HashMap::new();
    let mut report = AlerterReport::default();
    let mut warned_model = false;
    let malformed_log = wmwatch_runtime::log_limit::LogLimit::every(wmwatch_runtime::log_limit::PER_SAMPLE_INTERVAL);
    let want_model = thresholds.model_hash();
    // Each robot's last score (when, and what it was); `stale` holds the robots whose stale
    // alarm is open.
    let stale_after = config.stale_after_s.map(std::time::Duration::from_secs_f64);
    let mut last_seen: HashMap<RobotKey, (tokio::time::Instant, ScoreSample)> = HashMap::new();
    let mut stale_tick = tokio::time::interval(std::time::Duration::from_millis(100));
    // Robots whose scorer's liveliness token went: stale at the next tick, not after the wait.
    let mut token_gone: std::collections::HashSet<RobotKey> = std::collections::HashSet::new();
    let scorer_tokens = match stale_after {
        Some(_) => Some(
            session
                .liveliness()
                .declare_subscriber(keys::fleet_service_liveliness(&fleet, ServiceKind::Scorer))
                .await
                .map_err(anyhow::Error::from_boxed)
                .context("liveliness subscriber of the scorers' tokens")?,
        ),
        None => None,
    };
    let stale_alpha = rules.first().map_or(0.5, Rule::alpha);
    // The alerter's token, which serves the whole fleet (the service's own, not a robot's):
    // declared once the history is served and the scores are subscribed to, so that a client
    // that sees it can ask for the history, and a scorer's scores reach it.
    let token = wmwatch_runtime::ready::declare(&session, &fleet, ServiceKind::Alerter).await?;
    tracing::info!(thresholds = %config.thresholds.display(), journal = %config.journal.display(), "alerter running");
    loop {
        let sample = tokio::select! {
            _ = shutdown.wait() => break,
            s = scores.recv_async() => match s { Ok(s) => s, Err(_) => break },
            token = async { scorer_tokens.as_ref()?.recv_async().await.ok() }, if scorer_tokens.is_some() => {
                if let Some(t) = token.filter(|t| t.kind() == zenoh::sample::SampleKind::Delete)
                    && let Some(r) = keys::robot_of(t.key_expr().as_str())
                {
                    let robot = RobotKey::new(&r);
                    if last_seen.contains_key(&robot) && !stale.contains(&robot) {
                        tracing::warn!(robot = %r, "the robot's scorer liveliness token went");
                        token_gone.insert(robot);
                    }
                }
                continue;
            }
            _ = stale_tick.tick(), if stale_after.is_some() => {
                let limit = stale_after.unwrap_or_default();
                let now = tokio::time::Instant::now();
                let due: Vec<RobotKey> = last_seen
                    .iter()
                    .filter(|(r, (t, _))| {
                        !stale.contains(*r) && (now.duration_since(*t) > limit || token_gone.contains(*r))
                    })
                    .map(|(r, _)| *r)
                    .collect();
                token_gone.clear();
                for robot in due {
                    let (t, last) = &last_seen[&robot];
                    let silent = now.duration_since(*t).as_secs_f64();
                    // A stale alarm carries the alerter's first threshold's alpha (an alarm's alpha must
                    // lie in (0, 1); silence has none of its own).
                    let (_, bytes) = journal.alarm(last, AlarmKind::Raised, STALE_SCORE, (silent, limit.as_secs_f64(), stale_alpha))?;
                    let labels = RobotScoreLabels { robot: last.robot.to_string(), score: STALE_SCORE.into() };
                    metrics.raised.get_or_create(&labels).inc();
                    metrics.alarmed.get_or_create(&labels).set(1);
                    report.raised += 1;
                    tracing::warn!(robot = %last.robot, silent_s = silent, "ALARM raised: no scores from the robot");
                    publish_alarm(&session, &fleet, &mut publishers, robot, &last.robot, bytes).await?;
                    stale.insert(robot);
                }
                continue;
            }
        };
        let bytes = sample.payload().to_bytes();
        let s = match wmwatch_proto::decode::<ScoreSample>(&bytes) {
            Ok(s) => s,
            Err(e) => {
                let mut robot =
                    keys::robot_of(sample.key_expr().as_str()).map_or(RobotKey::UNKNOWN, |r| RobotKey::new(&r));
                if !label_sets.contains_key(&robot) && label_sets.len() >= config.max_robots {
                    robot = RobotKey::UNKNOWN;
                }
                let robot_labels =
                    label_sets.entry(robot).or_insert_with(|| RobotLabelSets::new(robot, &rules, &metrics));
                if let Some(suppressed) = malformed_log.allow((robot, e.reason())) {
                    tracing::warn!(robot = robot_labels.name(), error = %e, suppressed, "dropping a malformed score message");
                }
                metrics.scores_dropped.get_or_create(robot_labels.reason(e.reason())).inc();
                report.dropped += 1;
                continue;
            }
        };
        let robot = RobotKey::new(&s.robot);
        // The robot is the key's, as the router's access control checked it, not only the
        // payload's: a score put under another robot's key is refused.
        if keys::robot_of(sample.key_expr().as_str()).as_ref() != Some(&s.robot) {
            if let Some(suppressed) = malformed_log.allow((robot, KEY_MISMATCH)) {
                tracing::warn!(key = %sample.key_expr(), robot = %s.robot, suppressed, "a score under another robot's key; dropped");
            }
            metrics.scores_dropped.get_or_create(&RobotReasonLabels::overflow(KEY_MISMATCH)).inc();
            report.dropped += 1;
            continue;
        }
        if !label_sets.contains_key(&robot) && label_sets.len() >= config.max_robots {
            if let Some(suppressed) = malformed_log.allow((RobotKey::UNKNOWN, TOO_MANY_ROBOTS)) {
                tracing::warn!(robot = %s.robot, max_robots = config.max_robots, suppressed, "scores of one robot too many; dropped");
            }
            metrics.scores_dropped.get_or_create(&RobotReasonLabels::overflow(TOO_MANY_ROBOTS)).inc();
            report.dropped += 1;
            continue;
        }
        let robot_labels = label_sets.entry(robot).or_insert_with(|| RobotLabelSets::new(robot, &rules, &metrics));
        if Some(s.model) != want_model {
            if !warned_model {
                // Once.
                tracing::error!(
                    robot = robot_labels.name(),
                    scores_model = format!("{:016x}", s.model),
                    thresholds_model = thresholds.model_hash,
                    "scores of another model than the thresholds'; dropping them"
                );
                warned_model = true;
            }
            metrics.scores_dropped.get_or_create(robot_labels.reason(MODEL_MISMATCH)).inc();
            report.dropped += 1;
            continue;
        }
        metrics.scores_received.get_or_create(robot_labels.labels.robot()).inc();
        if stale_after.is_some() {
            if stale.remove(&robot) {
                let limit = stale_after.unwrap_or_default().as_secs_f64();
                let (_, bytes) = journal.alarm(&s, AlarmKind::Cleared, STALE_SCORE, (0.0, limit, stale_alpha))?;
                let labels = RobotScoreLabels { robot: s.robot.to_string(), score: STALE_SCORE.into() };
                metrics.cleared.get_or_create(&labels).inc();
                metrics.alarmed.get_or_create(&labels).set(0);
                report.cleared += 1;
                tracing::info!(robot = %s.robot, "stale alarm cleared: scores again");
                publish_alarm(&session, &fleet, &mut publishers, robot, &s.robot, bytes).await?;
            }
            last_seen.insert(robot, (tokio::time::Instant::now(), s.clone()));
            // Scores again after a token went: a new scorer took over; nothing is stale.
            token_gone.remove(&robot);
        }
        for f in detector.push(&s) {
            let labels = &robot_labels.scores[f.index];
            if f.value.is_finite() {
                metrics.filtered.get_or_create(labels).set(f.value);
            }
            let Some(kind) = f.change else { continue };
            let d = f.rule;
            let (alarm, bytes) = journal.alarm(&s, kind, d.name(), (f.value, d.threshold(), d.alpha()))?;
            match kind {
                AlarmKind::Raised => {
                    metrics.raised.get_or_create(labels).inc();
                    metrics.alarmed.get_or_create(labels).set(1);
                    report.raised += 1;
                    tracing::info!(robot = %s.robot, episode = %s.episode, score = d.name(), step = s.step, filtered = f.value, threshold = d.threshold(), seq = alarm.seq, "ALARM raised");
                }
                _ => {
                    metrics.cleared.get_or_create(labels).inc();
                    metrics.alarmed.get_or_create(labels).set(0);
                    report.cleared += 1;
                    tracing::info!(robot = %s.robot, score = d.name(), step = s.step, seq = alarm.seq, "alarm cleared");
                }
            }
            publish_alarm(&session, &fleet, &mut publishers, robot, &s.robot, bytes).await?;
            metrics
                .capture_to_alarm_seconds
                .observe(wmwatch_runtime::unix_time_ns().saturating_sub(s.capture_time_ns) as f64 * 1e-9);
        }
    }
    // The history task holds the journal too: wait until it is gone, so that the journal's
    // lock is free when `run` returns (a restart in the same process takes it at once).
    history_task.abort();
    let _ = history_task.await;
    drop(journal);
    drop(token);
    session.close().await.ok();
    tracing::info!(?report, "alerter stopped");
    Ok(report)
}

/// Opens the journal; another alerter on it is a [`UsageError`] (exit 2: restarting will not
/// help while the other one runs).
fn open_journal(config: &AlerterConfig) -> anyhow::Result<Journal> {
    Journal::open(&config.journal_options()).map_err(|e| match e {
        JournalError::Locked { .. } => anyhow::Error::new(UsageError(Box::new(e))),
        e => anyhow::Error::new(e),
    })
}

/// The journal as the alarm loop writes it: a failed write is counted, logged (at most once
/// per [`PER_SAMPLE_INTERVAL`](wmwatch_runtime::log_limit::PER_SAMPLE_INTERVAL)) and leaves
/// the alarm marked not journalled, but never stops it.
struct Journalling {
    journal: Arc<Mutex<Journal>>,
    errors: Counter,
    healthy: Gauge,
    failure_log: wmwatch_runtime::log_limit::LogLimit<()>,
}

impl Journalling {
    fn new(journal: Journal, metrics: &AlerterMetrics) -> Self {
        metrics.journal_healthy.set(1);
        Self {
            journal: Arc::new(Mutex::new(journal)),
            errors: metrics.journal_errors.clone(),
            healthy: metrics.journal_healthy.clone(),
            failure_log: wmwatch_runtime::log_limit::LogLimit::every(wmwatch_runtime::log_limit::PER_SAMPLE_INTERVAL),
        }
    }

    /// Journals an alarm on `score` of the robot of sample `s` (the one that raised or
    /// cleared it, or for `stale`, the robot's last), with its `(filtered, threshold, alpha)`;
    /// returns it and its bytes. Durable before anyone is told, if the disk allows.
    fn alarm(
        &self,
        s: &ScoreSample,
        kind: AlarmKind,
        score: &str,
        (filtered, threshold, alpha): (f64, f64, f64),
    ) -> anyhow::Result<(Alarm, Vec<u8>)> {
        let mut j = self.journal.lock().unwrap_or_else(|p| p.into_inner());
        let alarm = Alarm {
            seq: j.next_seq(),
            kind,
            robot: s.robot.clone(),
            episode: s.episode.clone(),
            score: score.to_string(),
            filtered,
            threshold,
            alpha,
            step: s.step,
            capture_time_ns: s.capture_time_ns,
            time_ns: wmwatch_runtime::unix_time_ns(),
            journaled: true,
        };
        let appended = j.append(alarm)?;
        drop(j);
        match &appended.failed {
            None => {
                if self.healthy.set(1) == 0 {
                    tracing::info!("the alarm journal is written again");
                }
            }
            Some(e) => {
                self.errors.inc();
                self.healthy.set(0);
                if let Some(suppressed) = self.failure_log.allow(()) {
                    tracing::error!(error = %e, seq = appended.alarm.seq, suppressed, "cannot write the alarm journal; publishing the alarm marked not journalled");
                }
            }
        }
        Ok((appended.alarm, appended.bytes))
    }
}

/// Publishes an alarm's bytes on the robot's alarm key (reliable, blocking).
async fn publish_alarm<'a>(
    session: &zenoh::Session,
    fleet: &wmwatch_proto::FleetId,
    publishers: &mut HashMap<RobotKey, zenoh::pubsub::Publisher<'a>>,
    robot: RobotKey,
    robot_id: &wmwatch_proto::RobotId,
    bytes: Vec<u8>,
) -> anyhow::Result<()> {
    let publisher = match publishers.entry(robot) {
        Entry::Occupied(p) => p.into_mut(),
        Entry::Vacant(slot) => {
            let key = keys::robot_key(fleet, robot_id, Leaf::Alarm);
            let p = session
                .declare_publisher(key.clone())
                .congestion_control(zenoh::qos::CongestionControl::Block)
                .await
                .map_err(anyhow::Error::from_boxed)
                .with_context(|| format!("publisher {key}"))?;
            slot.insert(p)
        }
    };
    publisher.put(bytes).await.map_err(anyhow::Error::from_boxed).context("publishing an alarm")
}
