//! Opening the Zenoh session from a typed config.
//!
//! The default is peer-to-peer on loopback with no UDP: listen on an ephemeral loopback port,
//! connect to the host's rendezvous at `tcp/127.0.0.1:7447` (a `zenohd` router, or the
//! `wmwatch run` supervisor, when one runs; the connection is retried in the background when
//! none does), and learn the other local peers by gossip. Across sites, point `connect` at a
//! router and give a full Zenoh config file for TLS and access control (see `deploy/zenoh/`).

use std::path::PathBuf;

use anyhow::Context;
use serde::{Deserialize, Serialize};

/// Well-known rendezvous endpoint on one host.
pub const LOCAL_RENDEZVOUS: &str = "tcp/127.0.0.1:7447";

/// Zenoh session mode.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "lowercase")]
pub enum ZenohMode {
    /// Peer-to-peer (the default).
    #[default]
    Peer,
    /// Client of a router.
    Client,
}

/// How a service joins Zenoh.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ZenohConfig {
    /// `peer` or `client`.
    pub mode: ZenohMode,
    /// Endpoints to listen on, e.g. `tcp/127.0.0.1:0`.
    pub listen: Vec<String>,
    /// Endpoints to connect to (routers or peers), e.g. `tcp/127.0.0.1:7447`.
    pub connect: Vec<String>,
    /// UDP multicast scouting (off by default: it opens UDP sockets on every interface).
    pub multicast_scouting: bool,
    /// Gossip scouting: learn other peers through the ones already connected.
    pub gossip_scouting: bool,
    /// A complete Zenoh configuration file (JSON5), e.g. for TLS and access control.
    /// `listen`/`connect`/`mode` above still apply on top of it when set.
    pub config_file: Option<PathBuf>,
}

impl Default for ZenohConfig {
    fn default() -> Self {
        Self {
            mode: ZenohMode::Peer,
            listen: vec!["tcp/127.0.0.1:0".into()],
            connect: vec![LOCAL_RENDEZVOUS.into()],
            multicast_scouting: false,
            gossip_scouting: true,
            config_file: None,
        }
    }
}

/// A loopback-only config that listens on `listen_port` and connects to `connect_ports`;
/// for tests and the local supervisor.
pub fn loopback(listen_port: Option<u16>, connect_ports: &[u16]) -> ZenohConfig {
    ZenohConfig {
        listen: listen_port.map(|p| vec![format!("tcp/127.0.0.1:{p}")]).unwrap_or_default(),
        connect: connect_ports.iter().map(|p| format!("tcp/127.0.0.1:{p}")).collect(),
        ..ZenohConfig::default()
    }
}

impl ZenohConfig {
    /// Checks the endpoints and the config file, without opening anything.
    pub fn validate(&self) -> anyhow::Result<()> {
        for (field, list) in [("zenoh.listen", &self.listen), ("zenoh.connect", &self.connect)] {
            for e in list {
                e.parse::<zenoh::config::EndPoint>()
                    .map_err(|err| anyhow::anyhow!("{field}: {e:?} is not a Zenoh endpoint: {err}"))?;
            }
        }
        if let Some(path) = &self.config_file {
            zenoh::Config::from_file(path).map_err(|e| anyhow::anyhow!("zenoh.config_file {}: {e}", path.display()))?;
        }
        Ok(())
    }

    /// The `zenoh::Config` this describes.
    pub fn to_zenoh(&self) -> anyhow::Result<zenoh::Config> {
        let mut c = match &self.config_file {
            Some(path) => zenoh::Config::from_file(path)
                .map_err(|e| anyhow::anyhow!("zenoh.config_file {}: {e}", path.display()))?,
            None => zenoh::Config::default(),
        };
        let set = |c: &mut zenoh::Config, key: &str, value: String| {
            c.insert_json5(key, &value).map_err(|e| anyhow::anyhow!("zenoh config {key} = {value}: {e}"))
        };
        let mode = match self.mode {
            ZenohMode::Peer => "peer",
            ZenohMode::Client => "client",
        };
        set(&mut c, "mode", format!("{mode:?}"))?;
        let json_list = |v: &[String]| serde_json_list(v);
        if self.config_file.is_none() || !self.listen.is_empty() {
            set(&mut c, "listen/endpoints", json_list(&self.listen))?;
        }
        if self.config_file.is_none() || !self.connect.is_empty() {
            set(&mut c, "connect/endpoints", json_list(&self.connect))?;
        }
        set(&mut c, "scouting/multicast/enabled", self.multicast_scouting.to_string())?;
        set(&mut c, "scouting/gossip/enabled", self.gossip_scouting.to_string())?;
        Ok(c)
    }

    /// Opens the session.
    pub async fn open(&self) -> anyhow::Result<zenoh::Session> {
        let cfg = self.to_zenoh()?;
        zenoh::open(cfg).await.map_err(|e| anyhow::anyhow!("{e}")).with_context(|| {
            format!("cannot open the Zenoh session (listen {:?}, connect {:?})", self.listen, self.connect)
        })
    }
}

fn serde_json_list(v: &[String]) -> String {
    let items: Vec<String> = v.iter().map(|s| format!("{s:?}")).collect();
    format!("[{}]", items.join(","))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn bad_endpoint_names_the_field() {
        let c = ZenohConfig { connect: vec!["nonsense".into()], ..Default::default() };
        let e = c.validate().unwrap_err().to_string();
        assert!(e.starts_with("zenoh.connect:"), "{e}");
        assert!(ZenohConfig::default().validate().is_ok());
    }

    #[tokio::test(flavor = "multi_thread", worker_threads = 2)]
    async fn two_loopback_peers_exchange_a_sample() {
        let port = crate::config::free_port();
        let a = loopback(Some(port), &[]).open().await.unwrap();
        let b = loopback(None, &[port]).open().await.unwrap();
        let sub = a.declare_subscriber("wmwatch/test/x").await.unwrap();
        let got = tokio::time::timeout(std::time::Duration::from_secs(20), async {
            loop {
                b.put("wmwatch/test/x", "hello").await.unwrap();
                if let Ok(Ok(s)) = tokio::time::timeout(std::time::Duration::from_millis(200), sub.recv_async()).await {
                    return s.payload().to_bytes().to_vec();
                }
            }
        })
        .await
        .unwrap();
        assert_eq!(got, b"hello");
    }
}
