//! The alarm history: the queryable on `wmwatch/<fleet>/alarms/history` that serves the
//! journal (selector parameters `since_seq`, `since_ns`, `robot`), and the parsing of its
//! selector, which `wmwatch alarms` shares to build its queries.

use std::sync::{Arc, Mutex};

use crate::journal::Journal;

/// What a history query asks for: alarms with `seq > since_seq` and `time_ns >= since_ns`,
/// optionally of one robot (selector parameters `since_seq`, `since_ns`, `robot`).
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct HistoryQuery {
    /// Alarms after this journal sequence number.
    pub since_seq: u64,
    /// Alarms decided at or after this time, ns since the Unix epoch.
    pub since_ns: u64,
    /// Only this robot.
    pub robot: Option<wmwatch_proto::RobotId>,
}

impl HistoryQuery {
    /// Reads a selector's parameters (zenoh's `a=1;b=2`). An unknown key or a bad value is an
    /// error naming it, so that a typo is answered with an error instead of the whole history.
    pub fn from_parameters(params: &zenoh::query::Parameters<'_>) -> Result<Self, String> {
        let mut q = Self::default();
        for (k, v) in params.iter() {
            let number = |v: &str| v.parse::<u64>().map_err(|e| format!("history parameter {k}={v:?}: {e}"));
            match k {
                "since_seq" => q.since_seq = number(v)?,
                "since_ns" => q.since_ns = number(v)?,
                "robot" => q.robot = Some(v.parse().map_err(|e| format!("history parameter robot={v:?}: {e}"))?),
                // Zenoh's own selector parameters (`_time`, `_anyke`, ...).
                _ if k.starts_with('_') => {}
                _ => return Err(format!("unknown history parameter {k:?} (known: since_seq, since_ns, robot)")),
            }
        }
        Ok(q)
    }

    /// The selector parameters that ask for this query (the inverse of `from_parameters`).
    pub fn to_parameters(&self) -> zenoh::query::Parameters<'static> {
        let mut p = zenoh::query::Parameters::empty();
        p.insert("since_seq", self.since_seq.to_string());
        p.insert("since_ns", self.since_ns.to_string());
        if let Some(r) = &self.robot {
            p.insert("robot", r.as_str());
        }
        p
    }
}

/// Answers history queries until the queryable closes: the alarms asked for, one reply each
/// (with the history key: a reply must match the query; the robot is in each alarm), from
/// memory and, reaching further back, from the journal's segments (read off the async
/// threads and without the journal's lock). A malformed selector gets one error reply naming
/// the parameter, never the whole history; a journal that cannot be read ends the answer with
/// an error reply.
pub(crate) async fn serve(
    queryable: zenoh::query::Queryable<zenoh::handlers::FifoChannelHandler<zenoh::query::Query>>,
    journal: Arc<Mutex<Journal>>,
) {
    while let Ok(query) = queryable.recv_async().await {
        let refuse = |msg: String| {
            let query = &query;
            async move {
                tracing::warn!(selector = %query.selector(), "refusing a history query: {msg}");
                if let Err(e) = query.reply_err(msg).await {
                    tracing::warn!(error = %e, "cannot send an error reply to a history query");
                }
            }
        };
        let asked = match HistoryQuery::from_parameters(query.parameters()) {
            Ok(q) => q,
            Err(msg) => {
                refuse(msg).await;
                continue;
            }
        };
        let history = {
            let j = journal.lock().unwrap_or_else(|p| p.into_inner());
            j.since(asked.since_seq, asked.since_ns, asked.robot.as_ref().map(|r| r.as_str()))
        };
        // Read off the async threads, through a short queue, so that a long history is never
        // all in memory at once.
        let (tx, mut rx) = tokio::sync::mpsc::channel(256);
        let reader = tokio::task::spawn_blocking(move || {
            for a in history.alarms() {
                let stop = a.is_err();
                if tx.blocking_send(a).is_err() || stop {
                    break;
                }
            }
        });
        while let Some(a) = rx.recv().await {
            let a = match a {
                Ok(a) => a,
                Err(e) => {
                    refuse(format!("cannot read the alarm history: {e}")).await;
                    break;
                }
            };
            let bytes = match wmwatch_proto::encode(&a) {
                Ok(b) => b,
                Err(e) => {
                    tracing::warn!(seq = a.seq, error = %e, "cannot encode a history alarm");
                    continue;
                }
            };
            if let Err(e) = query.reply(query.key_expr().clone(), bytes).await {
                tracing::warn!(error = %e, "cannot reply to a history query");
            }
        }
        drop(rx);
        let _ = reader.await;
    }
}

#[cfg(test)]
mod tests {
    use super::HistoryQuery;
    use zenoh::query::Parameters;

    fn parse(s: &str) -> Result<HistoryQuery, String> {
        HistoryQuery::from_parameters(&Parameters::from(s))
    }

    #[test]
    fn history_parameters_parse() {
        let r1 = Some("r1".parse().unwrap());
        assert_eq!(parse("since_seq=3;robot=r1"), Ok(HistoryQuery { since_seq: 3, since_ns: 0, robot: r1.clone() }));
        assert_eq!(parse("since_ns=99"), Ok(HistoryQuery { since_seq: 0, since_ns: 99, robot: None }));
        assert_eq!(parse(""), Ok(HistoryQuery::default()));
        assert_eq!(parse("_anyke;since_seq=2"), Ok(HistoryQuery { since_seq: 2, ..Default::default() }));
        let q = HistoryQuery { since_seq: 7, since_ns: 12, robot: r1 };
        assert_eq!(parse(q.to_parameters().as_str()), Ok(q));
    }

    #[test]
    fn a_repeated_parameter_counts_with_its_last_value_and_each_value_is_checked() {
        // What docs/protocol.md says of the history's selector.
        assert_eq!(parse("since_seq=3;since_seq=5"), Ok(HistoryQuery { since_seq: 5, ..Default::default() }));
        let r2 = Some("r2".parse().unwrap());
        assert_eq!(parse("robot=r1;robot=r2"), Ok(HistoryQuery { robot: r2, ..Default::default() }));
        let e = parse("since_seq=abc;since_seq=3").unwrap_err();
        assert!(e.contains("since_seq") && e.contains("abc"), "{e}");
    }

    #[test]
    fn bad_history_parameters_are_errors_naming_them() {
        let e = parse("since_seq=abc").unwrap_err();
        assert!(e.contains("since_seq") && e.contains("abc"), "{e}");
        let e = parse("since_ns=-1").unwrap_err();
        assert!(e.contains("since_ns"), "{e}");
        let e = parse("robot=has space").unwrap_err();
        assert!(e.contains("robot"), "{e}");
        let e = parse("since_sequence=1").unwrap_err();
        assert!(e.contains("unknown") && e.contains("since_sequence"), "{e}");
    }
}
