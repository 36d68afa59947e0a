//! Command-line flags of the recorder, shared by `wmwatch-recorder` and `wmwatch recorder`.

use std::path::PathBuf;

use wmwatch_runtime::config::CommonArgs;

use crate::RecorderConfig;

/// Runs the recorder: keeps each robot's last seconds of frames (from shared memory) and
/// scores (from Zenoh) in a bounded ring, and on every alarm writes a clip of the seconds
/// before and after it (`<clips>/<robot>/<seq>.mcap`, Foxglove's schemas), served on
/// `wmwatch/<fleet>/<robot>/clip/<seq>`. Layering: defaults, --config FILE, WMWATCH_*
/// variables, flags.
#[derive(Debug, Clone, clap::Args)]
pub struct RecorderArgs {
    #[command(flatten)]
    pub common: CommonArgs,
    /// Folder of the clips (overrides `clips`; default out/clips).
    #[arg(long)]
    pub clips: Option<PathBuf>,
    /// Seconds kept before an alarm (overrides `pre_s`; default 10).
    #[arg(long)]
    pub pre: Option<f64>,
    /// Seconds kept after it (overrides `post_s`; default 5).
    #[arg(long)]
    pub post: Option<f64>,
    /// Memory of the ring buffers, MiB (overrides `memory_bytes`; default 512).
    #[arg(long)]
    pub memory_mib: Option<u64>,
    /// Disk of the clips, MiB (overrides `disk_bytes`; default 2048).
    #[arg(long)]
    pub disk_mib: Option<u64>,
    /// The alerter's thresholds file, for each rule's statistic and threshold in the clip
    /// (overrides `thresholds`).
    #[arg(long)]
    pub thresholds: Option<PathBuf>,
}

impl RecorderArgs {
    /// The layered, validated config.
    pub fn into_config(self) -> anyhow::Result<RecorderConfig> {
        let mut c: RecorderConfig = self.common.load()?;
        if let Some(d) = self.clips {
            c.clips = d;
        }
        if let Some(s) = self.pre {
            c.pre_s = s;
        }
        if let Some(s) = self.post {
            c.post_s = s;
        }
        if let Some(m) = self.memory_mib {
            c.memory_bytes = m.saturating_mul(1 << 20);
        }
        if let Some(m) = self.disk_mib {
            c.disk_bytes = m.saturating_mul(1 << 20);
        }
        if self.thresholds.is_some() {
            c.thresholds = self.thresholds;
        }
        c.validate()?;
        Ok(c)
    }
}
