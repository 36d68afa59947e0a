//! Opening the Zenoh session from a typed config.
//!
//! The default is peer-to-peer on loopback with no UDP: listen on an ephemeral loopback port,
//! connect to the host's rendezvous at `tcp/127.0.0.1:7447` (a `wmwatch router`, or the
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

impl ZenohMode {
    fn as_str(self) -> &'static str {
        match self {
            ZenohMode::Peer => "peer",
            ZenohMode::Client => "client",
        }
    }
}

/// How a service joins Zenoh.
///
/// Without `config_file`, an unset field takes the loopback default below. With one, the file
/// says everything and only the fields set here (in the TOML or by a flag) go on top of it, so a
/// file's `mode`, TLS endpoints and scouting are used as written.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(default, deny_unknown_fields)]
pub struct ZenohConfig {
    /// `peer` or `client` (default `peer`).
    pub mode: Option<ZenohMode>,
    /// Endpoints to listen on (default `["tcp/127.0.0.1:0"]`).
    pub listen: Option<Vec<String>>,
    /// Endpoints to connect to, routers or peers (default the host's rendezvous,
    /// `["tcp/127.0.0.1:7447"]`).
    pub connect: Option<Vec<String>>,
    /// UDP multicast scouting (default off: it opens UDP sockets on every interface).
    pub multicast_scouting: Option<bool>,
    /// Gossip scouting: learn other peers through the ones already connected (default on).
    pub gossip_scouting: Option<bool>,
    /// A complete Zenoh configuration file (JSON5), e.g. for TLS and access control
    /// (`wmwatch certs` writes one per host and role).
    pub config_file: Option<PathBuf>,
}

/// The loopback defaults of a service without a Zenoh file.
const DEFAULT_LISTEN: &str = "tcp/127.0.0.1:0";

/// A loopback-only config that listens on `listen_port` and connects to `connect_ports`;
/// for tests and the local supervisor.
pub fn loopback(listen_port: Option<u16>, connect_ports: &[u16]) -> ZenohConfig {
    ZenohConfig {
        listen: Some(listen_port.map(|p| vec![format!("tcp/127.0.0.1:{p}")]).unwrap_or_default()),
        connect: Some(connect_ports.iter().map(|p| format!("tcp/127.0.0.1:{p}")).collect()),
        ..ZenohConfig::default()
    }
}

impl ZenohConfig {
    /// Checks the endpoints and the config file, without opening anything.
    pub fn validate(&self) -> anyhow::Result<()> {
        for (field, list) in [("zenoh.listen", &self.listen), ("zenoh.connect", &self.connect)] {
            for e in list.iter().flatten() {
                e.parse::<zenoh::config::EndPoint>()
                    .map_err(|err| anyhow::anyhow!("{field}: {e:?} is not a Zenoh endpoint: {err}"))?;
            }
        }
        self.to_zenoh().map(|_| ())
    }

    /// The endpoints this connects to, as they will be used (for messages).
    pub fn connect_endpoints(&self) -> Vec<String> {
        match (&self.connect, &self.config_file) {
            (Some(c), _) => c.clone(),
            (None, Some(_)) => vec!["(from the Zenoh file)".into()],
            (None, None) => vec![LOCAL_RENDEZVOUS.into()],
        }
    }

    /// The `zenoh::Config` this describes.
    pub fn to_zenoh(&self) -> anyhow::Result<zenoh::Config> {
        let file = self.config_file.is_some();
        let mut c = match &self.config_file {
            Some(path) => zenoh::Config::from_file(path)
                .map_err(anyhow::Error::from_boxed)
                .with_context(|| format!("zenoh.config_file {}", path.display()))?,
            None => zenoh::Config::default(),
        };
        let set = |c: &mut zenoh::Config, key: &str, value: String| {
            c.insert_json5(key, &value)
                .map_err(anyhow::Error::from_boxed)
                .with_context(|| format!("zenoh config {key} = {value}"))
        };
        // Unset fields: the file's value, or the loopback default when there is no file.
        let pick = |v: Option<String>, default: String| if file { v } else { Some(v.unwrap_or(default)) };
        if let Some(mode) = pick(self.mode.map(|m| format!("{:?}", m.as_str())), "\"peer\"".into()) {
            set(&mut c, "mode", mode)?;
        }
        if let Some(l) = pick(self.listen.as_deref().map(serde_json_list), serde_json_list(&[DEFAULT_LISTEN.into()])) {
            set(&mut c, "listen/endpoints", l)?;
        }
        if let Some(l) = pick(self.connect.as_deref().map(serde_json_list), serde_json_list(&[LOCAL_RENDEZVOUS.into()]))
        {
            set(&mut c, "connect/endpoints", l)?;
        }
        if let Some(m) = pick(self.multicast_scouting.map(|b| b.to_string()), "false".into()) {
            set(&mut c, "scouting/multicast/enabled", m)?;
        }
        if let Some(g) = pick(self.gossip_scouting.map(|b| b.to_string()), "true".into()) {
            set(&mut c, "scouting/gossip/enabled", g)?;
        }
        Ok(c)
    }

    /// Opens the session.
    pub async fn open(&self) -> anyhow::Result<zenoh::Session> {
        let cfg = self.to_zenoh()?;
        zenoh::open(cfg).await.map_err(anyhow::Error::from_boxed).with_context(|| {
            format!("cannot open the Zenoh session (listen {:?}, connect {:?})", self.listen, self.connect_endpoints())
        })
    }
}

/// Holds the host's rendezvous ([`LOCAL_RENDEZVOUS`]): a session listening there, which the
/// services on the host connect to and find each other through by gossip. If a router or
/// another supervisor holds the port already, joins it instead (the default config).
pub async fn hold_or_join_rendezvous() -> anyhow::Result<zenoh::Session> {
    let hold = ZenohConfig { listen: Some(vec![LOCAL_RENDEZVOUS.into()]), connect: Some(vec![]), ..Default::default() };
    match hold.open().await {
        Ok(s) => Ok(s),
        Err(_) => ZenohConfig::default().open().await,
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
        let c = ZenohConfig { connect: Some(vec!["nonsense".into()]), ..Default::default() };
        let e = c.validate().unwrap_err().to_string();
        assert!(e.starts_with("zenoh.connect:"), "{e}");
        assert!(ZenohConfig::default().validate().is_ok());
    }

    #[tokio::test(flavor = "multi_thread", worker_threads = 2)]
    async fn two_loopback_peers_exchange_a_sample() {
        let port = wmwatch_test_support::free_port();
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
