//! `wmwatch probe`: what a Zenoh identity can do, tried for real. An operator checking a new
//! host's certificate (or an access-control change) puts, subscribes, queries and lists
//! liveliness with that host's Zenoh file and reads what came through. Access control denies
//! silently (the router drops the message), so every answer is a count: samples received,
//! replies and errors, tokens seen.

use std::time::Duration;

use anyhow::Context;
use wmwatch_proto::messages::{Alarm, AlarmKind};
use wmwatch_proto::{EpisodeId, RobotId};
use wmwatch_runtime::config::CommonArgs;

/// Flags of `wmwatch probe`.
#[derive(Debug, Clone, clap::Args)]
pub struct ProbeArgs {
    #[command(flatten)]
    pub common: CommonArgs,
    #[command(subcommand)]
    pub what: ProbeCmd,
}

/// What to try.
#[derive(Debug, Clone, clap::Subcommand)]
pub enum ProbeCmd {
    /// Put samples on a key (with --alarm ROBOT: a well-formed, fake `raised` alarm).
    Put {
        /// Key expression.
        key: String,
        /// Put a fake alarm of this robot instead of the text `probe`.
        #[arg(long, value_name = "ROBOT")]
        alarm: Option<RobotId>,
        /// Samples to put, 0.1 s apart (a new session's first puts may precede its routes).
        #[arg(long, default_value_t = 20)]
        count: u32,
    },
    /// Subscribe to a key for a while and print how many samples came.
    Sub {
        /// Key expression.
        key: String,
        /// Seconds to listen.
        #[arg(long, default_value_t = 5.0)]
        seconds: f64,
    },
    /// Query a selector and print the replies and errors.
    Query {
        /// Selector, e.g. `wmwatch/site-a/alarms/history?since_seq=0`.
        selector: String,
    },
    /// List the liveliness tokens under a key expression.
    Liveliness {
        /// Key expression, e.g. `wmwatch/site-a/*/alive/**`.
        key: String,
    },
}

fn fake_alarm(robot: RobotId, seq: u64) -> anyhow::Result<Alarm> {
    let now = wmwatch_runtime::unix_time_ns();
    Ok(Alarm {
        seq,
        kind: AlarmKind::Raised,
        episode: EpisodeId::new(format!("{robot}-probe"))?,
        robot,
        score: "wm_uncertainty_phase".into(),
        filtered: 1.0,
        threshold: 0.5,
        alpha: 0.1,
        step: 1,
        capture_time_ns: now,
        time_ns: now,
        journaled: false,
    })
}

/// Runs one probe.
pub async fn run(a: ProbeArgs) -> anyhow::Result<()> {
    let common: wmwatch_runtime::config::ServiceCommon = a.common.load()?;
    common.zenoh.validate()?;
    let session = common.zenoh.open().await?;
    // Give the session its routes (and a denied one its refusals) before acting.
    tokio::time::sleep(Duration::from_millis(500)).await;
    match a.what {
        ProbeCmd::Put { key, alarm, count } => {
            for i in 0..count {
                let bytes = match &alarm {
                    Some(r) => wmwatch_proto::encode(&fake_alarm(r.clone(), 1_000_000 + u64::from(i))?)?,
                    None => b"probe".to_vec(),
                };
                session
                    .put(&key, bytes)
                    .await
                    .map_err(anyhow::Error::from_boxed)
                    .with_context(|| format!("put on {key}"))?;
                tokio::time::sleep(Duration::from_millis(100)).await;
            }
            println!("put {count} on {key}");
        }
        ProbeCmd::Sub { key, seconds } => {
            let sub = session
                .declare_subscriber(&key)
                .await
                .map_err(anyhow::Error::from_boxed)
                .with_context(|| format!("subscriber {key}"))?;
            println!("subscribed to {key}");
            let mut n = 0u64;
            let end = tokio::time::Instant::now() + Duration::from_secs_f64(seconds);
            while let Ok(Ok(s)) = tokio::time::timeout_at(end, sub.recv_async()).await {
                n += 1;
                if n == 1 {
                    println!("first sample on {}", s.key_expr());
                }
            }
            println!("received {n} on {key}");
        }
        ProbeCmd::Query { selector } => {
            let replies = session
                .get(selector.as_str())
                .timeout(Duration::from_secs(3))
                .await
                .map_err(anyhow::Error::from_boxed)
                .with_context(|| format!("query {selector}"))?;
            let (mut ok, mut err) = (0u64, 0u64);
            while let Ok(r) = replies.recv_async().await {
                match r.result() {
                    Ok(_) => ok += 1,
                    Err(e) => {
                        err += 1;
                        println!("error reply: {}", String::from_utf8_lossy(&e.payload().to_bytes()));
                    }
                }
            }
            println!("replies {ok} errors {err} for {selector}");
        }
        ProbeCmd::Liveliness { key } => {
            let replies = session
                .liveliness()
                .get(&key)
                .timeout(Duration::from_secs(3))
                .await
                .map_err(anyhow::Error::from_boxed)
                .with_context(|| format!("liveliness query {key}"))?;
            let mut n = 0u64;
            while let Ok(r) = replies.recv_async().await {
                if let Ok(s) = r.result() {
                    n += 1;
                    println!("token {}", s.key_expr());
                }
            }
            println!("tokens {n} under {key}");
        }
    }
    session.close().await.map_err(anyhow::Error::from_boxed).context("closing the session")?;
    Ok(())
}
