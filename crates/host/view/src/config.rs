//! The live view's config: where the WebSocket server listens (and its TLS identity), which
//! robots it shows, the thresholds its score plots are drawn against, the frames and their
//! rate and scale, and the bounds of its queues; validated, files read, before anything opens.

use std::net::SocketAddr;
use std::path::PathBuf;

use serde::{Deserialize, Serialize};
use wmwatch_conformal::thresholds::ThresholdsFile;
use wmwatch_proto::RobotId;
use wmwatch_runtime::config::{HasCommon, ServiceCommon};
use wmwatch_shm::frames::ShmConfig;

/// The Foxglove WebSocket port (the app's default for a live connection).
pub const DEFAULT_PORT: u16 = 8765;

/// The live view.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ViewConfig {
    /// Fleet, metrics endpoint, Zenoh (a technician's certificate, for one).
    pub service: ServiceCommon,
    /// Where the Foxglove WebSocket server listens (default loopback, 127.0.0.1:8765).
    pub listen: SocketAddr,
    /// PEM certificate of the server's TLS identity (with `tls_key`: `wss://` only).
    pub tls_cert: Option<PathBuf>,
    /// PEM PKCS#8 private key of the server's TLS identity.
    pub tls_key: Option<PathBuf>,
    /// Robots to show (default: every robot seen, up to `max_robots`).
    pub robots: Vec<RobotId>,
    /// Most robots given channels; data of further robots is dropped and counted
    /// (`wmwatch_view_dropped_total{reason="too_many_robots"}`).
    pub max_robots: usize,
    /// Thresholds file (`wmwatch calibrate`): each score message then also carries each rule's
    /// filtered statistic and its threshold. Absent: raw scores only.
    pub thresholds: Option<PathBuf>,
    /// Stream camera frames from this host's shared memory (the view must run on the robot's
    /// host; elsewhere there are no frames to read).
    pub frames: bool,
    /// Frames per second sent per robot (every view of a frame); the others are skipped.
    pub frame_rate_hz: f64,
    /// Each image is shrunk by this integer factor in width and height (box average).
    pub downscale: u32,
    /// The host's shared-memory limits (as its other stages have them).
    pub shm: ShmConfig,
    /// Messages waiting between the Zenoh and shared-memory readers and the server; past it
    /// the oldest is dropped and counted (`reason="queue_full"`).
    pub queue: usize,
    /// Frames (each every view of one robot's frame, downscaled) waiting for the server; past
    /// it the oldest is dropped and counted (`reason="queue_full"`).
    pub frame_queue: usize,
    /// Messages the server queues per client before it drops that client's oldest.
    pub client_backlog: usize,
}

impl Default for ViewConfig {
    fn default() -> Self {
        Self {
            service: ServiceCommon::default(),
            listen: SocketAddr::from(([127, 0, 0, 1], DEFAULT_PORT)),
            tls_cert: None,
            tls_key: None,
            robots: Vec::new(),
            max_robots: 64,
            thresholds: None,
            frames: false,
            frame_rate_hz: 2.0,
            downscale: 2,
            shm: ShmConfig::default(),
            queue: 1024,
            frame_queue: 8,
            client_backlog: 1024,
        }
    }
}

impl HasCommon for ViewConfig {
    fn common_mut(&mut self) -> &mut ServiceCommon {
        &mut self.service
    }
}

/// What validation read: the thresholds and the TLS identity.
#[derive(Debug, Clone)]
pub struct Checked {
    /// The thresholds file, if one was named.
    pub thresholds: Option<ThresholdsFile>,
    /// The server's TLS identity, if one was named.
    pub tls: Option<TlsPem>,
}

/// A TLS identity as read: PEM certificate and PKCS#8 key (its Debug form shows no key bytes).
#[derive(Clone)]
pub struct TlsPem {
    /// The certificate (the first in the file is the one served).
    pub cert: Vec<u8>,
    /// The private key.
    pub key: Vec<u8>,
}

impl std::fmt::Debug for TlsPem {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("TlsPem").field("cert_bytes", &self.cert.len()).finish_non_exhaustive()
    }
}

impl ViewConfig {
    /// Checks the config and reads its files, before anything is opened.
    pub fn validate(&self) -> anyhow::Result<Checked> {
        self.service.zenoh.validate()?;
        self.shm.validate()?;
        anyhow::ensure!(
            (1..=4096).contains(&self.max_robots),
            "max_robots = {} is out of range 1..=4096",
            self.max_robots
        );
        anyhow::ensure!(
            self.robots.len() <= self.max_robots,
            "robots: {} robots named, more than max_robots = {}",
            self.robots.len(),
            self.max_robots
        );
        anyhow::ensure!(
            self.frame_rate_hz.is_finite() && self.frame_rate_hz > 0.0 && self.frame_rate_hz <= 120.0,
            "frame_rate_hz = {} is out of range (0, 120]",
            self.frame_rate_hz
        );
        anyhow::ensure!((1..=64).contains(&self.downscale), "downscale = {} is out of range 1..=64", self.downscale);
        anyhow::ensure!((1..=1 << 20).contains(&self.queue), "queue = {} is out of range 1..=1048576", self.queue);
        anyhow::ensure!(
            (1..=1024).contains(&self.frame_queue),
            "frame_queue = {} is out of range 1..=1024",
            self.frame_queue
        );
        anyhow::ensure!(
            (1..=1 << 20).contains(&self.client_backlog),
            "client_backlog = {} is out of range 1..=1048576",
            self.client_backlog
        );
        let tls = match (&self.tls_cert, &self.tls_key) {
            (None, None) => None,
            (Some(cert), Some(key)) => {
                let read = |field: &str, path: &std::path::Path, marker: &str| -> anyhow::Result<Vec<u8>> {
                    let bytes = fs_err::read(path).map_err(|e| anyhow::anyhow!("{field}: {e}"))?;
                    anyhow::ensure!(
                        String::from_utf8_lossy(&bytes).contains(marker),
                        "{field}: {} holds no PEM {marker:?} block",
                        path.display()
                    );
                    Ok(bytes)
                };
                Some(TlsPem {
                    cert: read("tls_cert", cert, "-----BEGIN CERTIFICATE-----")?,
                    key: read("tls_key", key, "PRIVATE KEY-----")?,
                })
            }
            (Some(_), None) => anyhow::bail!("tls_cert is set without tls_key (both, or neither)"),
            (None, Some(_)) => anyhow::bail!("tls_key is set without tls_cert (both, or neither)"),
        };
        let thresholds = match &self.thresholds {
            Some(path) => Some(ThresholdsFile::load(path)?),
            None => None,
        };
        Ok(Checked { thresholds, tls })
    }
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]

    use super::*;

    #[test]
    fn defaults_are_loopback_and_valid() {
        let c = ViewConfig::default();
        assert_eq!(c.listen.to_string(), "127.0.0.1:8765");
        let checked = c.validate().unwrap();
        assert!(checked.thresholds.is_none() && checked.tls.is_none());
    }

    #[test]
    fn errors_name_the_field_or_file() {
        let bad = |c: ViewConfig| c.validate().unwrap_err().to_string();
        let e = bad(ViewConfig { downscale: 0, ..ViewConfig::default() });
        assert!(e.starts_with("downscale = 0"), "{e}");
        let e = bad(ViewConfig { frame_rate_hz: f64::NAN, ..ViewConfig::default() });
        assert!(e.starts_with("frame_rate_hz"), "{e}");
        let e = bad(ViewConfig { tls_cert: Some("c.pem".into()), ..ViewConfig::default() });
        assert!(e.contains("without tls_key"), "{e}");
        let dir = tempfile::tempdir().unwrap();
        let missing = dir.path().join("missing-key.pem");
        let cert = dir.path().join("cert.pem");
        std::fs::write(&cert, "-----BEGIN CERTIFICATE-----\n").unwrap();
        let e = bad(ViewConfig { tls_cert: Some(cert.clone()), tls_key: Some(missing), ..ViewConfig::default() });
        assert!(e.starts_with("tls_key:") && e.contains("missing-key.pem"), "{e}");
        let e = bad(ViewConfig { tls_cert: Some(cert.clone()), tls_key: Some(cert), ..ViewConfig::default() });
        assert!(e.starts_with("tls_key:") && e.contains("no PEM"), "{e}");
        let e = bad(ViewConfig { thresholds: Some(dir.path().join("t.json")), ..ViewConfig::default() });
        assert!(e.contains("t.json"), "{e}");
    }
}
