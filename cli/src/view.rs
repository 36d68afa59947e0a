//! `wmwatch view`: the live view in Foxglove. Starts the view's Foxglove WebSocket server
//! (`wmwatch_view`), prints the URL to open in the Foxglove app, and serves until Ctrl-C (or
//! `--seconds`).

use std::net::SocketAddr;
use std::path::PathBuf;
use std::time::Duration;

use wmwatch_proto::RobotId;
use wmwatch_runtime::config::CommonArgs;
use wmwatch_view::ViewConfig;

/// Flags of `wmwatch view`. Each overrides the same field of the `--config` file's
/// `ViewConfig` (fields `listen`, `tls_cert`, `tls_key`, `robots`, `max_robots`, `thresholds`,
/// `frames`, `frame_rate_hz`, `downscale`, `shm`, `queue`, `frame_queue`, `client_backlog`).
#[derive(Debug, Clone, clap::Args)]
#[command(after_help = "Topics, per robot shown: /<robot>/scores (JSON: scores, and with --thresholds each rule's \
filtered statistic and threshold), /<robot>/alarm (JSON alarms), /<robot>/alive (JSON: stages holding their \
liveliness token), /<robot>/camera/<view> (foxglove.RawImage, with --frames); and /alarms (foxglove.Log, every \
robot's alarms). Open deploy/foxglove/layout.json in the Foxglove app for image panels, a score-against-threshold \
plot and the alarm log.

Examples:
  wmwatch view --thresholds models/pusht-wm/thresholds.json --frames          # on the robot host
  wmwatch view --zenoh-config technician.json5 --robot wr1-07 --thresholds t.json   # anywhere")]
pub struct ViewArgs {
    #[command(flatten)]
    pub common: CommonArgs,
    /// Address of the Foxglove WebSocket server (default 127.0.0.1:8765, loopback only; port 0
    /// picks a free one).
    #[arg(long, value_name = "ADDR")]
    pub listen: Option<SocketAddr>,
    /// PEM certificate of the server's TLS identity: with --tls-key, the view serves `wss://`
    /// only (e.g. a host certificate from `wmwatch certs`).
    #[arg(long, value_name = "FILE", requires = "tls_key")]
    pub tls_cert: Option<PathBuf>,
    /// PEM PKCS#8 private key of the TLS identity.
    #[arg(long, value_name = "FILE", requires = "tls_cert")]
    pub tls_key: Option<PathBuf>,
    /// A robot to show (repeat for more; default every robot seen).
    #[arg(long = "robot", value_name = "ROBOT")]
    pub robots: Vec<RobotId>,
    /// Most robots shown when none is named (default 64); further robots are dropped and counted.
    #[arg(long, value_name = "N")]
    pub max_robots: Option<usize>,
    /// Thresholds file (`wmwatch calibrate`): the scores then carry each rule's filtered
    /// statistic and threshold, for a plot of score against threshold (default: raw scores).
    #[arg(long, value_name = "FILE")]
    pub thresholds: Option<PathBuf>,
    /// Stream camera frames from this host's shared memory (run the view on the robot's host).
    #[arg(long)]
    pub frames: bool,
    /// Frames per second sent per robot with --frames (default 2).
    #[arg(long, value_name = "HZ")]
    pub frame_rate: Option<f64>,
    /// Shrink each camera view by this integer factor in width and height (default 2).
    #[arg(long, value_name = "N")]
    pub downscale: Option<u32>,
    /// Messages each client may have waiting in the server before its oldest are dropped
    /// (default 1024).
    #[arg(long, value_name = "N")]
    pub client_backlog: Option<usize>,
    /// Stop after this many seconds (default: until Ctrl-C).
    #[arg(long, value_name = "S")]
    pub seconds: Option<f64>,
}

impl ViewArgs {
    /// The config: defaults, the `--config` file, `WMWATCH_*`, then these flags.
    fn config(&self) -> anyhow::Result<ViewConfig> {
        let mut c: ViewConfig = self.common.load()?;
        if let Some(l) = self.listen {
            c.listen = l;
        }
        if self.tls_cert.is_some() {
            c.tls_cert = self.tls_cert.clone();
            c.tls_key = self.tls_key.clone();
        }
        if !self.robots.is_empty() {
            c.robots = self.robots.clone();
        }
        if let Some(n) = self.max_robots {
            c.max_robots = n;
        }
        if self.thresholds.is_some() {
            c.thresholds = self.thresholds.clone();
        }
        c.frames |= self.frames;
        if let Some(r) = self.frame_rate {
            c.frame_rate_hz = r;
        }
        if let Some(d) = self.downscale {
            c.downscale = d;
        }
        if let Some(b) = self.client_backlog {
            c.client_backlog = b;
        }
        Ok(c)
    }
}

/// Runs the view.
pub async fn run(a: ViewArgs) -> anyhow::Result<()> {
    if let Some(s) = a.seconds {
        anyhow::ensure!(s.is_finite() && s > 0.0, "--seconds {s}: must be positive");
    }
    let config = a.config()?;
    let shutdown = wmwatch_runtime::Shutdown::new();
    shutdown.trigger_on_signals();
    if let Some(s) = a.seconds {
        let stop = shutdown.clone();
        tokio::spawn(async move {
            tokio::time::sleep(Duration::from_secs_f64(s)).await;
            stop.trigger();
        });
    }
    let registry = wmwatch_runtime::metrics::new_registry();
    let fleet = config.service.fleet.clone();
    let report = wmwatch_view::run(config, registry, shutdown, |view| {
        println!("live view of fleet {fleet} on {}", view.url());
        println!("open in Foxglove: {}", view.app_url());
    })
    .await?;
    println!(
        "read {} scores, {} alarms, {} frames; dropped {} before the server",
        report.scores, report.alarms, report.frames, report.dropped
    );
    Ok(())
}
