//! Configuration layering: built-in defaults, then a TOML file, then `WMWATCH_*` environment
//! variables, then command-line flags. Each service has a typed config struct
//! (`#[serde(default, deny_unknown_fields)]`); the fields every service shares are
//! [`ServiceCommon`], and their flags are one flattened clap struct, [`CommonArgs`].

use std::net::SocketAddr;
use std::path::{Path, PathBuf};

use anyhow::Context;
use serde::de::DeserializeOwned;
use serde::{Deserialize, Serialize};
use wmwatch_proto::FleetId;

use crate::zenoh_session::ZenohConfig;

/// Fields every service config has.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ServiceCommon {
    /// Fleet this service serves: the second segment of every key expression.
    pub fleet: FleetId,
    /// Address of the Prometheus `/metrics` endpoint; absent to serve none.
    pub metrics_listen: Option<SocketAddr>,
    /// Zenoh session.
    pub zenoh: ZenohConfig,
}

impl ServiceCommon {
    /// Defaults with a given metrics port.
    pub fn with_metrics_port(port: u16) -> Self {
        Self { metrics_listen: Some(SocketAddr::from(([127, 0, 0, 1], port))), ..Self::default() }
    }
}

impl Default for ServiceCommon {
    fn default() -> Self {
        Self { fleet: FleetId::new("default").expect("valid"), metrics_listen: None, zenoh: ZenohConfig::default() }
    }
}

/// Flags shared by every service binary. Each also reads a `WMWATCH_*` variable; a flag wins
/// over the variable, and both win over the config file.
#[derive(Debug, Clone, Default, clap::Args)]
pub struct CommonArgs {
    /// TOML config file.
    #[arg(long, env = "WMWATCH_CONFIG", value_name = "FILE")]
    pub config: Option<PathBuf>,
    /// Fleet name (overrides `fleet`).
    #[arg(long, env = "WMWATCH_FLEET")]
    pub fleet: Option<FleetId>,
    /// Prometheus endpoint, e.g. 127.0.0.1:9101 (overrides `metrics_listen`).
    #[arg(long, env = "WMWATCH_METRICS_LISTEN", value_name = "ADDR")]
    pub metrics_listen: Option<SocketAddr>,
    /// Zenoh listen endpoints, comma-separated (overrides `zenoh.listen`).
    #[arg(long, env = "WMWATCH_ZENOH_LISTEN", value_delimiter = ',', value_name = "ENDPOINT")]
    pub zenoh_listen: Option<Vec<String>>,
    /// Zenoh connect endpoints, comma-separated (overrides `zenoh.connect`).
    #[arg(long, env = "WMWATCH_ZENOH_CONNECT", value_delimiter = ',', value_name = "ENDPOINT")]
    pub zenoh_connect: Option<Vec<String>>,
    /// Full Zenoh config file, JSON5, e.g. for TLS (overrides `zenoh.config_file`).
    #[arg(long, env = "WMWATCH_ZENOH_CONFIG", value_name = "FILE")]
    pub zenoh_config: Option<PathBuf>,
}

impl CommonArgs {
    /// Loads the config file named by `--config` (or defaults) and applies the overrides.
    pub fn load<T: DeserializeOwned + Default + HasCommon>(&self) -> anyhow::Result<T> {
        let mut cfg: T = match &self.config {
            Some(path) => load_toml(path)?,
            None => T::default(),
        };
        self.apply(cfg.common_mut());
        Ok(cfg)
    }

    /// Applies flag/env overrides to the shared fields.
    pub fn apply(&self, c: &mut ServiceCommon) {
        if let Some(f) = &self.fleet {
            c.fleet = f.clone();
        }
        if let Some(m) = self.metrics_listen {
            c.metrics_listen = Some(m);
        }
        if let Some(l) = &self.zenoh_listen {
            c.zenoh.listen = Some(l.clone());
        }
        if let Some(l) = &self.zenoh_connect {
            c.zenoh.connect = Some(l.clone());
        }
        if let Some(p) = &self.zenoh_config {
            c.zenoh.config_file = Some(p.clone());
        }
    }
}

/// A service config that embeds [`ServiceCommon`].
pub trait HasCommon {
    /// The shared fields.
    fn common_mut(&mut self) -> &mut ServiceCommon;
}

/// A client that needs only the shared fields loads a [`ServiceCommon`] itself.
impl HasCommon for ServiceCommon {
    fn common_mut(&mut self) -> &mut ServiceCommon {
        self
    }
}

/// Reads and parses a TOML config file; errors are one line naming the file, line and column.
pub fn load_toml<T: DeserializeOwned>(path: &Path) -> anyhow::Result<T> {
    let text = std::fs::read_to_string(path).with_context(|| format!("cannot read config {}", path.display()))?;
    parse_toml(&text, &path.display().to_string())
}

/// Parses TOML text; `origin` names it in errors.
pub fn parse_toml<T: DeserializeOwned>(text: &str, origin: &str) -> anyhow::Result<T> {
    toml::from_str(text).map_err(|e| {
        let at = e
            .span()
            .map(|s| {
                let before = &text[..s.start.min(text.len())];
                let line = before.matches('\n').count() + 1;
                let col = before.rsplit('\n').next().map_or(0, |l| l.chars().count()) + 1;
                format!(":{line}:{col}")
            })
            .unwrap_or_default();
        anyhow::anyhow!("{origin}{at}: {}", e.message().trim())
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[derive(Debug, Default, Deserialize)]
    #[serde(default, deny_unknown_fields)]
    struct Demo {
        common: ServiceCommon,
        rate: u32,
    }

    impl HasCommon for Demo {
        fn common_mut(&mut self) -> &mut ServiceCommon {
            &mut self.common
        }
    }

    #[test]
    fn unknown_field_error_names_origin_line_and_field() {
        let e = parse_toml::<Demo>("rate = 3\nrat = 4\n", "demo.toml").unwrap_err().to_string();
        assert!(e.starts_with("demo.toml:2:1: unknown field `rat`"), "{e}");
        assert_eq!(e.lines().count(), 1);
        let e = parse_toml::<Demo>("[common]\nfleet = \"a/b\"\n", "x.toml").unwrap_err().to_string();
        assert!(e.starts_with("x.toml:2:9:") && e.contains("'/'"), "{e}");
    }

    #[test]
    fn flags_override_the_file() {
        // Removed when the test ends.
        let scratch_dir = tempfile::Builder::new().prefix("wmwatch-cfg-").tempdir().unwrap();
        let dir = scratch_dir.path().to_path_buf();
        let path = dir.join("c.toml");
        std::fs::write(&path, "rate = 7\n[common]\nfleet = \"from-file\"\n").unwrap();
        let args = CommonArgs { config: Some(path), fleet: Some("from-flag".parse().unwrap()), ..Default::default() };
        let d: Demo = args.load().unwrap();
        assert_eq!((d.rate, d.common.fleet.as_str()), (7, "from-flag"));
        let args = CommonArgs { config: Some(dir.join("missing.toml")), ..Default::default() };
        let e = args.load::<Demo>().unwrap_err().to_string();
        assert!(e.contains("missing.toml"), "{e}");
    }
}
