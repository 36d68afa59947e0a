//! `wmwatch alarms`: the technician's client. Subscribes to live alarms first, then fetches
//! the history it missed from the alerter's journal, prints the history in sequence order,
//! then the live alarms, never one twice.

use std::collections::BTreeMap;
use std::time::Duration;

use wmwatch_alerter::HistoryQuery;
use wmwatch_proto::keys::{self, Leaf};
use wmwatch_proto::messages::{Alarm, AlarmKind};
use wmwatch_proto::{FleetId, RobotId};
use wmwatch_runtime::config::CommonArgs;

/// Flags of `wmwatch alarms`.
#[derive(Debug, Clone, clap::Args)]
pub struct AlarmsArgs {
    #[command(flatten)]
    pub common: CommonArgs,
    /// Keep following live alarms after the history (default: print the history and exit).
    #[arg(long)]
    pub follow: bool,
    /// Only this robot.
    #[arg(long)]
    pub robot: Option<RobotId>,
    /// History since this time: seconds ago (`600`), or ns since the Unix epoch (`1797...`).
    #[arg(long)]
    pub since: Option<u64>,
    /// History after this journal sequence number.
    #[arg(long, default_value_t = 0)]
    pub since_seq: u64,
    /// One JSON object per line instead of text.
    #[arg(long)]
    pub json: bool,
    /// Stop following after this many seconds.
    #[arg(long)]
    pub seconds: Option<f64>,
}

fn line(a: &Alarm, json: bool) -> String {
    if json {
        // `Alarm`'s own serde form: its field names, ids as strings, `kind` in lower case.
        return serde_json::to_string(a)
            .unwrap_or_else(|e| format!("{{\"error\":\"cannot write alarm {} as JSON: {e}\"}}", a.seq));
    }
    let kind = match a.kind {
        AlarmKind::Raised => "ALARM  ",
        AlarmKind::Cleared => "cleared",
        other => other.as_str(),
    };
    format!(
        "#{:<5} {kind} robot {} episode {} step {}: {} filtered {:.5} vs threshold {:.5} (alpha {})",
        a.seq, a.robot, a.episode, a.step, a.score, a.filtered, a.threshold, a.alpha
    )
}

/// Runs the client.
pub async fn run(a: AlarmsArgs) -> anyhow::Result<()> {
    let common: wmwatch_runtime::config::ServiceCommon = a.common.load()?;
    common.zenoh.validate()?;
    let fleet: FleetId = common.fleet.clone();
    let session = common.zenoh.open().await?;
    let zerr = |e: zenoh::Error| anyhow::anyhow!("{e}");
    let live_key = match &a.robot {
        Some(r) => keys::robot_key(&fleet, r, Leaf::Alarm),
        None => keys::fleet_key(&fleet, Leaf::Alarm),
    };
    // Live first, so that nothing published while the history is fetched is lost.
    let live = session.declare_subscriber(live_key).await.map_err(zerr)?;
    let since_ns = match a.since {
        Some(s) if s < 1_000_000_000_000 => wmwatch_runtime::unix_time_ns().saturating_sub(s * 1_000_000_000),
        Some(s) => s,
        None => 0,
    };
    let asked = HistoryQuery { since_seq: a.since_seq, since_ns, robot: a.robot.clone() };
    let selector = format!("{}?{}", keys::alarm_history_key(&fleet), asked.to_parameters());
    // The alerter may not be reachable at once (starting, or the route not yet known): retry
    // for up to about 20 s.
    let mut history: BTreeMap<u64, Alarm> = BTreeMap::new();
    let mut answered = false;
    for _ in 0..40 {
        // Every reply has the history key: no consolidation, or only the last would be kept.
        let replies = session
            .get(selector.as_str())
            .consolidation(zenoh::query::ConsolidationMode::None)
            .timeout(Duration::from_secs(2))
            .await
            .map_err(zerr)?;
        while let Ok(reply) = replies.recv_async().await {
            answered = true;
            match reply.result() {
                Ok(sample) => match wmwatch_proto::decode::<Alarm>(&sample.payload().to_bytes()) {
                    Ok(alarm) => {
                        history.insert(alarm.seq, alarm);
                    }
                    Err(e) => eprintln!("skipping a malformed history reply: {e}"),
                },
                Err(e) => anyhow::bail!(
                    "the alerter refused the history query: {}",
                    e.payload().try_to_string().unwrap_or_default()
                ),
            }
        }
        if answered {
            break;
        }
        tokio::time::sleep(Duration::from_millis(500)).await;
    }
    if !answered {
        eprintln!("no alerter answered the history query (it may have no alarms yet, or be unreachable)");
    }
    let mut last = a.since_seq;
    for alarm in history.values() {
        println!("{}", line(alarm, a.json));
        last = last.max(alarm.seq);
    }
    if !a.follow {
        return Ok(());
    }
    let stop = wmwatch_runtime::Shutdown::new();
    stop.trigger_on_signals();
    let deadline = a.seconds.map(|s| tokio::time::Instant::now() + Duration::from_secs_f64(s));
    loop {
        let sleep = async {
            match deadline {
                Some(d) => tokio::time::sleep_until(d).await,
                None => std::future::pending().await,
            }
        };
        let sample = tokio::select! {
            _ = stop.wait() => break,
            _ = sleep => break,
            s = live.recv_async() => match s { Ok(s) => s, Err(_) => break },
        };
        match wmwatch_proto::decode::<Alarm>(&sample.payload().to_bytes()) {
            // Skip what the history already printed (the live subscription overlaps it).
            Ok(alarm) if alarm.seq > last => {
                last = alarm.seq;
                println!("{}", line(&alarm, a.json));
            }
            Ok(_) => {}
            Err(e) => eprintln!("skipping a malformed alarm: {e}"),
        }
    }
    session.close().await.ok();
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn alarm(kind: AlarmKind) -> Alarm {
        Alarm {
            seq: 42,
            kind,
            robot: "wr1-07".parse().unwrap(),
            episode: "ep-000123".parse().unwrap(),
            score: "wm_uncertainty".into(),
            filtered: 1.0 / 3.0,
            threshold: 0.125,
            alpha: 0.15,
            step: 17,
            capture_time_ns: 1_797_000_000_000_000_001,
            time_ns: 1_797_000_000_000_000_002,
        }
    }

    #[test]
    fn json_lines_are_alarms_with_lower_case_kinds() {
        for (kind, name) in [(AlarmKind::Raised, "raised"), (AlarmKind::Cleared, "cleared")] {
            let a = alarm(kind);
            let text = line(&a, true);
            let v: serde_json::Value = serde_json::from_str(&text).unwrap();
            assert_eq!(v["kind"], name);
            assert_eq!(v["robot"], "wr1-07");
            assert_eq!(v["seq"], 42);
            // The line reads back as the same alarm, floats and ns timestamps exactly.
            assert_eq!(serde_json::from_str::<Alarm>(&text).unwrap(), a);
        }
    }

    #[test]
    fn text_lines_name_the_kind() {
        assert!(line(&alarm(AlarmKind::Raised), false).contains("ALARM"));
        assert!(line(&alarm(AlarmKind::Cleared), false).contains("cleared"));
    }
}
