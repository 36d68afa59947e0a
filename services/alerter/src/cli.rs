//! Command-line flags of the alerter, shared by `wmwatch-alerter` and `wmwatch alerter`.

use std::path::PathBuf;

use crate::AlerterConfig;

/// Command-line flags of the alerter, shared by `wmwatch-alerter` and `wmwatch alerter`.
#[derive(Debug, Clone, clap::Args)]
pub struct AlerterArgs {
    #[command(flatten)]
    pub common: wmwatch_runtime::config::CommonArgs,
    /// Thresholds file (overrides `thresholds`).
    #[arg(long)]
    pub thresholds: Option<PathBuf>,
    /// Alarm journal directory (overrides `journal`).
    #[arg(long)]
    pub journal: Option<PathBuf>,
    /// Seconds below the threshold before a clear (overrides `clear_after_s`).
    #[arg(long)]
    pub clear_after: Option<f64>,
    /// Raise a `stale` alarm for a robot whose scores stop for this many seconds (overrides
    /// `stale_after_s`; default: off).
    #[arg(long, value_name = "SECONDS")]
    pub stale_after: Option<f64>,
}

impl AlerterArgs {
    /// The layered config, validated (so a bad thresholds file fails at the command line; `run`
    /// validates again for callers that build the config themselves).
    pub fn into_config(self) -> anyhow::Result<AlerterConfig> {
        let mut c: AlerterConfig = self.common.load()?;
        if let Some(t) = self.thresholds {
            c.thresholds = t;
        }
        if let Some(j) = self.journal {
            c.journal = j;
        }
        if let Some(s) = self.clear_after {
            c.clear_after_s = s;
        }
        if let Some(s) = self.stale_after {
            c.stale_after_s = Some(s);
        }
        c.validate()?;
        Ok(c)
    }
}
