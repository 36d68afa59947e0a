//! The recorder service's configuration.

use std::path::PathBuf;

use serde::{Deserialize, Serialize};
use wmwatch_runtime::config::{HasCommon, ServiceCommon};
use wmwatch_shm::frames::ShmConfig;

/// The recorder service.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct RecorderConfig {
    /// Fleet, metrics endpoint, Zenoh.
    pub service: ServiceCommon,
    /// Shared-memory limits (same on every process of the host).
    pub shm: ShmConfig,
    /// Folder of the clips: `<clips>/<robot>/<alarm seq>.mcap`.
    pub clips: PathBuf,
    /// Seconds of each robot's frames kept before an alarm.
    pub pre_s: f64,
    /// Seconds kept after it: the clip is written once they have passed.
    pub post_s: f64,
    /// Memory the ring buffers of every robot may hold, bytes; past it the oldest frames of
    /// the host go first (counted in `wmwatch_recorder_frames_evicted_total{reason="memory"}`).
    pub memory_bytes: u64,
    /// Disk the clips may take, bytes; past it the oldest clips are removed.
    pub disk_bytes: u64,
    /// The alerter's thresholds file: with it, each rule's statistic (the filtered score or the
    /// detector's excess) and threshold are in the clip beside the raw scores, computed by the
    /// alerter's own detector.
    pub thresholds: Option<PathBuf>,
    /// Longest a clip waits for its `post_s` of frames after the alarm arrived (a stream that
    /// stops): past it the clip is written with what there is, marked incomplete.
    pub post_grace_s: f64,
}

impl Default for RecorderConfig {
    fn default() -> Self {
        Self {
            service: ServiceCommon::with_metrics_port(9105),
            shm: ShmConfig::default(),
            clips: PathBuf::from("out/clips"),
            pre_s: 10.0,
            post_s: 5.0,
            memory_bytes: 512 << 20,
            disk_bytes: 2 << 30,
            thresholds: None,
            post_grace_s: 3.0,
        }
    }
}

impl HasCommon for RecorderConfig {
    fn common_mut(&mut self) -> &mut ServiceCommon {
        &mut self.service
    }
}

impl RecorderConfig {
    /// Checks what can be checked before anything is opened.
    pub fn validate(&self) -> anyhow::Result<()> {
        self.service.zenoh.validate()?;
        self.shm.validate()?;
        for (field, v, max) in
            [("pre_s", self.pre_s, 600.0), ("post_s", self.post_s, 600.0), ("post_grace_s", self.post_grace_s, 600.0)]
        {
            anyhow::ensure!(v.is_finite() && (0.0..=max).contains(&v), "{field} = {v} is out of range 0..={max}");
        }
        anyhow::ensure!(self.memory_bytes >= 1 << 20, "memory_bytes = {} is less than 1 MiB", self.memory_bytes);
        anyhow::ensure!(self.disk_bytes >= 1 << 20, "disk_bytes = {} is less than 1 MiB", self.disk_bytes);
        if let Some(t) = &self.thresholds {
            wmwatch_conformal::thresholds::ThresholdsFile::load(t)?;
        }
        Ok(())
    }
}
