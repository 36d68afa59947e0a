//! The technician's side of the alerter: its alarm history asked for over Zenoh (the queryable
//! on [`keys::alarm_history_key`], [`HistoryQuery`]'s parameters), and the bookkeeping that
//! shows each alarm once when the history and the live subscription overlap. `wmwatch alarms`
//! prints through these; `wmwatch run` counts a run's alarms from the history.

use std::collections::BTreeSet;
use std::time::Duration;

use anyhow::Context;
use wmwatch_proto::FleetId;
use wmwatch_proto::keys;
use wmwatch_proto::messages::Alarm;

use crate::HistoryQuery;

/// Asks the alerter for the history `asked` for, up to `attempts` times (half a second apart)
/// until some alerter answers; `None` if none did. A malformed reply is skipped and counted in
/// the second value; a refusal (the alerter's error reply) is an error with its text.
pub async fn fetch_history(
    session: &zenoh::Session,
    fleet: &FleetId,
    asked: &HistoryQuery,
    attempts: usize,
) -> anyhow::Result<Option<(Vec<Alarm>, usize)>> {
    let selector = format!("{}?{}", keys::alarm_history_key(fleet), asked.to_parameters());
    let (mut history, mut malformed) = (Vec::new(), 0);
    for attempt in 0..attempts {
        if attempt > 0 {
            tokio::time::sleep(Duration::from_millis(500)).await;
        }
        // Every reply has the history key: no consolidation, or only the last would be kept.
        let replies = session
            .get(selector.as_str())
            .consolidation(zenoh::query::ConsolidationMode::None)
            .timeout(Duration::from_secs(2))
            .await
            .map_err(anyhow::Error::from_boxed)
            .with_context(|| format!("history query {selector}"))?;
        let mut answered = false;
        while let Ok(reply) = replies.recv_async().await {
            answered = true;
            match reply.result() {
                Ok(sample) => match wmwatch_proto::decode::<Alarm>(&sample.payload().to_bytes()) {
                    Ok(alarm) => history.push(alarm),
                    Err(_) => malformed += 1,
                },
                Err(e) => anyhow::bail!(
                    "the alerter refused the history query: {}",
                    e.payload().try_to_string().unwrap_or_default()
                ),
            }
        }
        if answered {
            return Ok(Some((history, malformed)));
        }
    }
    Ok(None)
}

/// The alarms shown so far, by sequence number and time (a number alone is not enough: an
/// alarm the alerter could not journal may see its number again after a restart).
#[derive(Debug, Default)]
pub struct Shown {
    seen: BTreeSet<(u64, u64)>,
    last_seq: u64,
}

impl Shown {
    /// The most remembered; past it the oldest are forgotten (they will not come again).
    pub const MAX: usize = 100_000;

    /// The alarms not shown yet, in sequence order, now marked shown.
    pub fn take_new(&mut self, alarms: impl IntoIterator<Item = Alarm>) -> Vec<Alarm> {
        let mut alarms: Vec<Alarm> = alarms.into_iter().collect();
        alarms.sort_by_key(|a| a.seq);
        alarms.retain(|alarm| {
            let new = self.seen.insert((alarm.seq, alarm.time_ns));
            if new {
                self.last_seq = self.last_seq.max(alarm.seq);
                if self.seen.len() > Self::MAX {
                    self.seen.pop_first();
                }
            }
            new
        });
        alarms
    }

    /// The largest sequence number shown.
    pub fn last_seq(&self) -> u64 {
        self.last_seq
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use wmwatch_proto::messages::AlarmKind;

    fn alarm(seq: u64, time_ns: u64) -> Alarm {
        Alarm {
            seq,
            kind: AlarmKind::Raised,
            robot: "r-0".parse().unwrap(),
            episode: "r-0-e0".parse().unwrap(),
            score: "wm_event".into(),
            filtered: 1.0,
            threshold: 0.5,
            alpha: 0.01,
            step: seq,
            capture_time_ns: time_ns,
            time_ns,
            journaled: true,
        }
    }

    #[test]
    fn each_alarm_is_shown_once_in_sequence_order() {
        let mut shown = Shown::default();
        let first: Vec<u64> = shown.take_new([alarm(3, 30), alarm(1, 10)]).iter().map(|a| a.seq).collect();
        assert_eq!(first, [1, 3]);
        // The live subscription overlaps the history: 3 again is not new, 4 is.
        let next: Vec<u64> = shown.take_new([alarm(3, 30), alarm(4, 40)]).iter().map(|a| a.seq).collect();
        assert_eq!(next, [4]);
        // A number seen again at another time (an alerter restarted without its journal) is new.
        assert_eq!(shown.take_new([alarm(3, 99)]).len(), 1);
        assert_eq!(shown.last_seq(), 4);
    }
}
