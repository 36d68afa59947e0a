//! `wmwatch alarms --follow` shows the alarms raised while it could not hear the alerter: the
//! alerter is stopped, restarted on another Zenoh network that the client does not reach (where
//! it raises an alarm into its journal), stopped again and restarted where the client is; when
//! its liveliness token comes back, the client asks for the history again and shows the missed
//! alarm, then the live ones, each once and in order.

#![allow(clippy::unwrap_used)] // a test: a failed unwrap is a failed test

use std::io::{BufRead, BufReader};
use std::path::Path;
use std::process::{Child, Command, Stdio};
use std::sync::mpsc;
use std::time::Duration;

use wmwatch_alerter::AlerterConfig;
use wmwatch_proto::FleetId;
use wmwatch_proto::keys::{self, Leaf, ServiceKind};
use wmwatch_proto::messages::{Alarm, AlarmKind, Score, ScoreSample};
use wmwatch_runtime::zenoh_session;
use wmwatch_runtime::{Shutdown, metrics::new_registry};
use wmwatch_test_support::{ReadyWatch, free_port};

/// Kills the client when the test ends, however it ends.
struct Killed(Child);

impl Drop for Killed {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

/// An alerter of `fleet` on the hub at `port`, journal `dir/journal`: one rule,
/// `wm_uncertainty` > 0.5 (window 1), cleared at once below it.
fn alerter_config(dir: &Path, fleet: &FleetId, port: u16) -> AlerterConfig {
    let thresholds = dir.join("thresholds.json");
    std::fs::write(
        &thresholds,
        r#"{"format_version":1,"dataset":"d","model":"m","model_hash":"00000000000000aa","thresholds":[{"score":"wm_uncertainty","alpha":0.15,"threshold":0.5,"n":7,"window":1}]}"#,
    )
    .unwrap();
    let mut cfg =
        AlerterConfig { thresholds, journal: dir.join("journal"), clear_after_s: 0.0, ..AlerterConfig::default() };
    cfg.service.fleet = fleet.clone();
    cfg.service.metrics_listen = None;
    cfg.service.zenoh = zenoh_session::loopback(None, &[port]);
    cfg
}

/// A hub (the test's router) and its view of the alerter: its token and its alarms.
struct Hub {
    session: zenoh::Session,
    fleet: FleetId,
    alarms: zenoh::pubsub::Subscriber<zenoh::handlers::FifoChannelHandler<zenoh::sample::Sample>>,
    step: u64,
}

impl Hub {
    async fn open(port: u16, fleet: &FleetId) -> Self {
        let session = zenoh_session::loopback(Some(port), &[]).open().await.unwrap();
        let alarms = session.declare_subscriber(keys::fleet_key(fleet, Leaf::Alarm)).await.unwrap();
        Self { session, fleet: fleet.clone(), alarms, step: 0 }
    }

    /// Waits until an alerter's readiness token is up on this hub.
    async fn alerter_up(&self) {
        let ready = ReadyWatch::new(&self.session, &self.fleet, ServiceKind::Alerter).await;
        assert!(ready.wait(Duration::from_secs(30)).await, "the alerter never came up");
    }

    /// Score samples of `value` for robot r1 until the alerter answers with an alarm.
    async fn alarm(&mut self, value: f64) -> Alarm {
        let key = keys::robot_key(&self.fleet, &"r1".parse().unwrap(), Leaf::Score);
        for _ in 0..300 {
            let s = ScoreSample {
                robot: "r1".parse().unwrap(),
                episode: "e".parse().unwrap(),
                sequence: self.step,
                step: self.step,
                capture_time_ns: self.step,
                scored_time_ns: self.step,
                model: 0xaa,
                members: 1,
                scores: vec![Score { name: "wm_uncertainty".into(), value }],
            };
            self.step += 1;
            self.session.put(&key, wmwatch_proto::encode(&s).unwrap()).await.unwrap();
            if let Ok(Ok(s)) = tokio::time::timeout(Duration::from_millis(100), self.alarms.recv_async()).await {
                return wmwatch_proto::decode(&s.payload().to_bytes()).unwrap();
            }
        }
        panic!("no alarm");
    }
}

/// Runs an alerter until the returned shutdown is triggered.
fn start(cfg: &AlerterConfig) -> (Shutdown, tokio::task::JoinHandle<anyhow::Result<wmwatch_alerter::AlerterReport>>) {
    let shutdown = Shutdown::new();
    (shutdown.clone(), tokio::spawn(wmwatch_alerter::run(cfg.clone(), new_registry(), shutdown)))
}

async fn stop((shutdown, task): (Shutdown, tokio::task::JoinHandle<anyhow::Result<wmwatch_alerter::AlerterReport>>)) {
    shutdown.trigger();
    tokio::time::timeout(Duration::from_secs(20), task).await.unwrap().unwrap().unwrap();
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_follower_shows_the_alarms_raised_while_it_could_not_hear_the_alerter() {
    // Removed when the test ends.
    let scratch = tempfile::Builder::new().prefix("wmwatch-alarms-follow-").tempdir().unwrap();
    let fleet: FleetId = format!("af{}", std::process::id()).parse().unwrap();
    let (port, elsewhere) = (free_port(), free_port());
    let mut hub = Hub::open(port, &fleet).await;
    let cfg = alerter_config(scratch.path(), &fleet, port);

    // First life, where the client is: alarm 1.
    let alerter = start(&cfg);
    hub.alerter_up().await;
    let first = hub.alarm(9.0).await;
    assert_eq!((first.seq, first.kind), (1, AlarmKind::Raised));

    // The client: history (alarm 1), then following.
    let mut client = Killed(
        Command::new(env!("CARGO_BIN_EXE_wmwatch"))
            .args(["alarms", "--follow", "--json", "--seconds", "120", "--fleet", fleet.as_str()])
            .args(["--zenoh-connect", &format!("tcp/127.0.0.1:{port}"), "--zenoh-listen", "tcp/127.0.0.1:0"])
            .env_remove("WMWATCH_CONFIG")
            .stdout(Stdio::piped())
            .spawn()
            .unwrap(),
    );
    let (tx, lines) = mpsc::channel::<String>();
    let stdout = client.0.stdout.take().unwrap();
    std::thread::spawn(move || {
        for l in BufReader::new(stdout).lines().map_while(Result::ok) {
            let _ = tx.send(l);
        }
    });
    // (Off the async threads' hands while it waits: the alerter runs on them.)
    let line_within = |within: Duration| tokio::task::block_in_place(|| lines.recv_timeout(within).ok());
    let next_line = |what: &str| {
        let l = line_within(Duration::from_secs(60)).unwrap_or_else(|| panic!("the client never showed {what}"));
        serde_json::from_str::<Alarm>(&l).unwrap_or_else(|e| panic!("{l}: {e}"))
    };
    assert_eq!(next_line("the history").seq, 1);
    stop(alerter).await;

    // Second life on a network the client does not reach: alarm 2 goes to the journal only.
    let mut other = Hub::open(elsewhere, &fleet).await;
    other.step = hub.step;
    let mut isolated = cfg.clone();
    isolated.service.zenoh = zenoh_session::loopback(None, &[elsewhere]);
    let alerter = start(&isolated);
    other.alerter_up().await;
    let missed = other.alarm(0.1).await;
    assert_eq!((missed.seq, missed.kind), (2, AlarmKind::Cleared));
    stop(alerter).await;
    hub.step = other.step;
    assert_eq!(line_within(Duration::from_millis(500)), None, "the client heard the isolated alerter");

    // Third life, where the client is again: its token comes back, the client catches up.
    let alerter = start(&cfg);
    assert_eq!(next_line("the alarm raised while it could not hear the alerter"), missed);
    // Then the live ones, once each.
    let live = hub.alarm(9.0).await;
    assert_eq!(live.seq, 3);
    assert_eq!(next_line("the live alarm"), live);
    assert_eq!(line_within(Duration::from_millis(500)), None, "an alarm shown twice");
    stop(alerter).await;
}
