//! A service's readiness, as the pipeline itself sees it: the liveliness token each stage
//! declares once its endpoints are open, on
//! [`service_liveliness_key`](wmwatch_proto::keys::service_liveliness_key) (one key per
//! [`ServiceKind`], built in `wmwatch_proto::keys`). No log line is parsed.

use std::process::{Command, Stdio};
use std::time::Duration;

use wmwatch_proto::FleetId;
use wmwatch_proto::keys::{self, ServiceKind};
use zenoh::handlers::FifoChannelHandler;
use zenoh::pubsub::Subscriber;
use zenoh::sample::{Sample, SampleKind};

use crate::ChildGuard;

/// A watch on one stage's readiness token, declared before the stage starts (with history,
/// so a token declared before the watch counts too).
#[derive(Debug)]
pub struct ReadyWatch {
    key: String,
    tokens: Subscriber<FifoChannelHandler<Sample>>,
}

impl ReadyWatch {
    /// Watches `stage` of `fleet` on `session`.
    pub async fn new(session: &zenoh::Session, fleet: &FleetId, stage: ServiceKind) -> Self {
        let key = keys::service_liveliness_key(fleet, stage);
        let tokens = session
            .liveliness()
            .declare_subscriber(&key)
            .history(true)
            .await
            .unwrap_or_else(|e| panic!("liveliness subscriber {key}: {e}"));
        Self { key, tokens }
    }

    /// The key watched.
    pub fn key(&self) -> &str {
        &self.key
    }

    /// Waits up to `timeout` for the token to be declared; whether it was.
    pub async fn wait(&self, timeout: Duration) -> bool {
        self.next(SampleKind::Put, timeout).await
    }

    /// Waits up to `timeout` for the token to go (its process ended, or lost its link);
    /// whether it went. A restarted stage is ready at the [`wait`](Self::wait) after this one.
    pub async fn wait_gone(&self, timeout: Duration) -> bool {
        self.next(SampleKind::Delete, timeout).await
    }

    async fn next(&self, kind: SampleKind, timeout: Duration) -> bool {
        let seen = async {
            while let Ok(s) = self.tokens.recv_async().await {
                if s.kind() == kind {
                    return true;
                }
            }
            false
        };
        tokio::time::timeout(timeout, seen).await.unwrap_or(false)
    }
}

/// Starts `cmd`, a process of `stage` that reaches `session`'s Zenoh, and waits up to
/// `timeout` for its readiness token (a process that exits first fails at once). Its stdin is
/// closed, and its stderr comes to this test's stderr line by line, so the test harness shows
/// it with a failure.
pub async fn ready_service(
    mut cmd: Command,
    session: &zenoh::Session,
    fleet: &FleetId,
    stage: ServiceKind,
    timeout: Duration,
) -> ChildGuard {
    use std::io::BufRead;
    let watch = ReadyWatch::new(session, fleet, stage).await;
    let mut child = cmd.stdin(Stdio::null()).stderr(Stdio::piped()).spawn().expect("spawn a service");
    let stderr = child.stderr.take().expect("piped");
    std::thread::spawn(move || {
        for line in std::io::BufReader::new(stderr).lines().map_while(Result::ok) {
            eprintln!("{line}");
        }
    });
    let mut guard = ChildGuard(child);
    let deadline = tokio::time::Instant::now() + timeout;
    loop {
        if watch.wait(Duration::from_millis(200)).await {
            return guard;
        }
        if let Some(status) = guard.0.try_wait().expect("a child's status") {
            panic!("{} exited ({status}) before its readiness token {}", stage.as_str(), watch.key());
        }
        assert!(
            tokio::time::Instant::now() < deadline,
            "{} declared no readiness token {} within {timeout:?}",
            stage.as_str(),
            watch.key()
        );
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A peer session on loopback only, listening on `port`, or connecting to it.
    async fn session(listen: Option<u16>, connect: Option<u16>) -> zenoh::Session {
        let mut c = zenoh::Config::default();
        let endpoints = |p: Option<u16>| p.map(|p| vec![format!("tcp/127.0.0.1:{p}")]).unwrap_or_default();
        c.insert_json5("mode", r#""peer""#).unwrap();
        c.insert_json5("listen/endpoints", &json_list(&endpoints(listen))).unwrap();
        c.insert_json5("connect/endpoints", &json_list(&endpoints(connect))).unwrap();
        c.insert_json5("scouting/multicast/enabled", "false").unwrap();
        c.insert_json5("scouting/gossip/enabled", "false").unwrap();
        zenoh::open(c).await.unwrap()
    }

    fn json_list(v: &[String]) -> String {
        format!("[{}]", v.iter().map(|s| format!("{s:?}")).collect::<Vec<_>>().join(","))
    }

    #[tokio::test(flavor = "multi_thread", worker_threads = 2)]
    async fn a_watch_sees_the_stage_token_and_no_other() {
        let port = crate::free_port();
        let hub = session(Some(port), None).await;
        let service = session(None, Some(port)).await;
        let fleet: FleetId = "ready-test".parse().unwrap();
        let watch = ReadyWatch::new(&hub, &fleet, ServiceKind::Tokenizer).await;
        assert_eq!(watch.key(), "wmwatch/ready-test/tokenizer/alive/tokenizer");
        assert!(!watch.wait(Duration::from_millis(300)).await, "ready before any token");
        // Another stage's token, and a robot's token of this stage, are not its readiness.
        let other = keys::service_liveliness_key(&fleet, ServiceKind::Scorer);
        let _other = service.liveliness().declare_token(other).await.unwrap();
        let robot = keys::liveliness_key(&fleet, &"r-1".parse().unwrap(), ServiceKind::Tokenizer);
        let _robot = service.liveliness().declare_token(robot).await.unwrap();
        assert!(!watch.wait(Duration::from_millis(500)).await, "ready on another token");
        let key = keys::service_liveliness_key(&fleet, ServiceKind::Tokenizer);
        let _token = service.liveliness().declare_token(key).await.unwrap();
        assert!(watch.wait(Duration::from_secs(20)).await, "the token never came");
        // A watch made after the token still sees it (history).
        let late = ReadyWatch::new(&hub, &fleet, ServiceKind::Tokenizer).await;
        assert!(late.wait(Duration::from_secs(20)).await);
        // Its process goes: the token goes.
        assert!(!watch.wait_gone(Duration::from_millis(300)).await, "gone while declared");
        service.close().await.unwrap();
        assert!(watch.wait_gone(Duration::from_secs(20)).await, "the token outlived its session");
    }

    #[tokio::test(flavor = "multi_thread", worker_threads = 2)]
    async fn a_service_that_exits_first_fails_at_once() {
        let hub = session(Some(crate::free_port()), None).await;
        let fleet: FleetId = "ready-exit".parse().unwrap();
        let run = tokio::spawn(async move {
            let cmd = Command::new("true");
            ready_service(cmd, &hub, &fleet, ServiceKind::Ingest, Duration::from_secs(120)).await;
        });
        let err = tokio::time::timeout(Duration::from_secs(60), run).await.unwrap().unwrap_err();
        let msg = err.into_panic();
        let msg = msg.downcast_ref::<String>().unwrap();
        assert!(msg.contains("ingest exited") && msg.contains("before its readiness token"), "{msg}");
    }
}
