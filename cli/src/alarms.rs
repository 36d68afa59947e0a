//! `wmwatch alarms`: the technician's client. Subscribes to live alarms first, then fetches
//! the history it missed from the alerter's journal, prints the history in sequence order,
//! then the live alarms, never one twice.
//!
//! Following, it watches the alerter's liveliness token: when the token appears again (the
//! alerter restarted, or this client or the alerter got back to the router), the history is
//! asked for again from the last alarm shown, so that alarms raised while the two could not
//! hear each other are shown too (before the live ones that came in meanwhile).

use std::time::Duration;

use anyhow::Context;
use wmwatch_alerter::HistoryQuery;
use wmwatch_alerter::client::{Shown, fetch_history};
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
    /// Save each raised alarm's clip (from the recorder of the robot's host, over Zenoh) as
    /// `DIR/<robot>/<seq>.mcap`, and say where; `wmwatch clip show FILE` draws one.
    #[arg(long, value_name = "DIR")]
    pub clips: Option<std::path::PathBuf>,
    /// How long to wait for a clip: a clip is written once its seconds after the alarm have
    /// passed (the recorder's post window, 5 s by default).
    #[arg(long, default_value_t = 30.0, value_name = "SECONDS")]
    pub clip_wait: f64,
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
    // An alarm the alerter could not write to its journal (a full disk) says so: a restarted
    // alerter will not have it in its history.
    let unjournaled = if a.journaled { "" } else { " [not journalled]" };
    format!(
        "#{:<5} {kind} robot {} episode {} step {}: {} filtered {:.5} vs threshold {:.5} (alpha {}){unjournaled}",
        a.seq, a.robot, a.episode, a.step, a.score, a.filtered, a.threshold, a.alpha
    )
}

/// Prints the alarms `shown` has not shown yet, and with `--clips` starts fetching the clip of
/// each raised one.
fn print_new(shown: &mut Shown, alarms: impl IntoIterator<Item = Alarm>, json: bool, clips: &mut Option<ClipSaver>) {
    for alarm in shown.take_new(alarms) {
        println!("{}", line(&alarm, json));
        if let Some(saver) = clips
            && alarm.kind == AlarmKind::Raised
        {
            saver.fetch(&alarm);
        }
    }
}

/// Fetches and saves alarms' clips in the background.
struct ClipSaver {
    session: zenoh::Session,
    fleet: FleetId,
    dir: std::path::PathBuf,
    wait: Duration,
    tasks: tokio::task::JoinSet<()>,
    /// A few fetches at a time: a long history does not flood the recorders.
    at_once: std::sync::Arc<tokio::sync::Semaphore>,
}

impl ClipSaver {
    fn fetch(&mut self, alarm: &Alarm) {
        let (session, fleet, dir, wait) = (self.session.clone(), self.fleet.clone(), self.dir.clone(), self.wait);
        let (robot, seq) = (alarm.robot.clone(), alarm.seq);
        let path = dir.join(robot.as_str()).join(format!("{seq}.mcap"));
        if path.is_file() {
            println!("clip of #{seq} ({robot}) already saved: {}", path.display());
            return;
        }
        while self.tasks.try_join_next().is_some() {}
        let at_once = self.at_once.clone();
        self.tasks.spawn(async move {
            use wmwatch_recorder::client::{Fetched, fetch_clip, save_clip};
            let _permit = at_once.acquire_owned().await;
            match fetch_clip(&session, &fleet, &robot, seq, wait).await {
                Ok(Fetched::Clip(bytes)) => match save_clip(&dir, &robot, seq, &bytes) {
                    Ok(path) => println!("clip of #{seq} ({robot}) saved: {} ({} bytes)", path.display(), bytes.len()),
                    Err(e) => eprintln!("clip of #{seq} ({robot}): {e:#}"),
                },
                Ok(Fetched::Refused(why)) => eprintln!("no clip of #{seq} ({robot}): {why}"),
                Ok(Fetched::NoAnswer) => eprintln!(
                    "no clip of #{seq} ({robot}): no recorder answered in {:.0} s (none runs for the robot, or this identity may not ask for clips)",
                    wait.as_secs_f64()
                ),
                Err(e) => eprintln!("no clip of #{seq} ({robot}): {e:#}"),
            }
        });
    }

    /// Waits for the fetches under way.
    async fn finish(mut self) {
        while self.tasks.join_next().await.is_some() {}
    }
}

/// The history `asked` for, the malformed replies reported.
async fn history(
    session: &zenoh::Session,
    fleet: &FleetId,
    asked: &HistoryQuery,
    attempts: usize,
) -> anyhow::Result<Option<Vec<Alarm>>> {
    let got = fetch_history(session, fleet, asked, attempts).await?;
    Ok(got.map(|(alarms, malformed)| {
        if malformed > 0 {
            eprintln!("skipped {malformed} malformed history replies");
        }
        alarms
    }))
}

/// Runs the client.
pub async fn run(a: AlarmsArgs) -> anyhow::Result<()> {
    let common: wmwatch_runtime::config::ServiceCommon = a.common.load()?;
    common.zenoh.validate()?;
    let fleet: FleetId = common.fleet.clone();
    let session = common.zenoh.open().await?;
    let live_key = match &a.robot {
        Some(r) => keys::robot_key(&fleet, r, Leaf::Alarm),
        None => keys::fleet_key(&fleet, Leaf::Alarm),
    };
    // Live first, so that nothing published while the history is fetched is lost.
    let live = session
        .declare_subscriber(&live_key)
        .await
        .map_err(anyhow::Error::from_boxed)
        .with_context(|| format!("subscriber {live_key}"))?;
    let since_ns = match a.since {
        Some(s) if s < 1_000_000_000_000 => wmwatch_runtime::unix_time_ns().saturating_sub(s * 1_000_000_000),
        Some(s) => s,
        None => 0,
    };
    // The alerter's token: only changes from now on (no history), so each `Put` means the
    // alerter (re)appeared.
    let alerter_token = keys::service_liveliness_key(&fleet, keys::ServiceKind::Alerter);
    let alerter_seen = session
        .liveliness()
        .declare_subscriber(&alerter_token)
        .await
        .map_err(anyhow::Error::from_boxed)
        .with_context(|| format!("liveliness subscriber {alerter_token}"))?;
    let asked = HistoryQuery { since_seq: a.since_seq, since_ns, robot: a.robot.clone() };
    // The alerter may not be reachable at once (starting, or the route not yet known): retry
    // for up to about 20 s.
    let mut shown = Shown::default();
    anyhow::ensure!(
        a.clip_wait.is_finite() && (0.0..=3600.0).contains(&a.clip_wait),
        "--clip-wait {} is out of range 0..=3600",
        a.clip_wait
    );
    let mut clips = a.clips.clone().map(|dir| ClipSaver {
        session: session.clone(),
        fleet: fleet.clone(),
        dir,
        wait: Duration::from_secs_f64(a.clip_wait),
        tasks: tokio::task::JoinSet::new(),
        at_once: std::sync::Arc::new(tokio::sync::Semaphore::new(4)),
    });
    match history(&session, &fleet, &asked, 40).await? {
        Some(alarms) => print_new(&mut shown, alarms, a.json, &mut clips),
        None => eprintln!("no alerter answered the history query (it may have no alarms yet, or be unreachable)"),
    }
    if !a.follow {
        if let Some(c) = clips {
            c.finish().await;
        }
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
            t = alerter_seen.recv_async() => {
                let Ok(t) = t else { break };
                if t.kind() == zenoh::sample::SampleKind::Put {
                    // Back: what it raised while we could not hear it (live alarms that came in
                    // meanwhile wait in the subscriber's queue and are printed after).
                    let since = HistoryQuery { since_seq: shown.last_seq().max(a.since_seq), ..asked.clone() };
                    match history(&session, &fleet, &since, 3).await {
                        Ok(Some(alarms)) => print_new(&mut shown, alarms, a.json, &mut clips),
                        // Nothing missed (an empty answer and none look the same).
                        Ok(None) => {}
                        Err(e) => eprintln!("the alerter is back; {e:#}"),
                    }
                }
                continue;
            }
        };
        match wmwatch_proto::decode::<Alarm>(&sample.payload().to_bytes()) {
            // Skip what the history already printed (the live subscription overlaps it).
            Ok(alarm) => print_new(&mut shown, [alarm], a.json, &mut clips),
            Err(e) => eprintln!("skipping a malformed alarm: {e}"),
        }
    }
    if let Some(c) = clips {
        c.finish().await;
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
            journaled: true,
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
    fn text_lines_name_the_kind_and_an_alarm_not_journalled() {
        assert!(line(&alarm(AlarmKind::Raised), false).contains("ALARM"));
        assert!(line(&alarm(AlarmKind::Cleared), false).contains("cleared"));
        assert!(!line(&alarm(AlarmKind::Raised), false).contains("journalled"));
        let lost = Alarm { journaled: false, ..alarm(AlarmKind::Raised) };
        assert!(line(&lost, false).ends_with("[not journalled]"), "{}", line(&lost, false));
        assert_eq!(serde_json::from_str::<serde_json::Value>(&line(&lost, true)).unwrap()["journaled"], false);
    }
}
