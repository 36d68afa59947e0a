//! `wmwatch frames`: the shared-memory frame inspector. What arrives on a fleet's frame service,
//! per robot per second: rate, bytes, shape, capture-to-receive lag, losses; and the totals
//! with the frames the subscriber refused as invalid.

use std::collections::BTreeMap;
use std::time::{Duration, Instant};

use wmwatch_proto::shm::FrameShape;
use wmwatch_proto::{FleetId, RobotId};
use wmwatch_runtime::Shutdown;
use wmwatch_shm::frames::{FrameSubscriber, ShmConfig};

/// One robot's tally over one report interval.
#[derive(Debug, Default, Clone)]
pub struct FrameTally {
    /// Frames received.
    pub frames: u64,
    /// Payload bytes received.
    pub bytes: u64,
    /// Frames lost to overflow (sequence gaps).
    pub lost: u64,
    /// Capture-to-receive lags, seconds.
    pub lags: Vec<f64>,
    /// Last shape seen.
    pub shape: Option<FrameShape>,
}

/// One line per robot for an interval of `secs` seconds.
pub fn format_line(at: f64, robot: &str, t: &mut FrameTally, secs: f64) -> String {
    t.lags.sort_by(|a, b| a.total_cmp(b));
    let shape = t
        .shape
        .map(|s| format!("{}x{}x{} P{} A{}", s.views, s.height, s.width, s.state_dim, s.action_dim))
        .unwrap_or_else(|| "-".into());
    format!(
        "[{at:6.1}s] {robot:<14} {:7.1} fps {:9.1} MB/s  {shape:<22} lag p50 {:6.2} ms p99 {:6.2} ms  lost {}",
        t.frames as f64 / secs,
        t.bytes as f64 / secs / 1e6,
        crate::pct(&t.lags, 0.5) * 1e3,
        crate::pct(&t.lags, 0.99) * 1e3,
        t.lost
    )
}

/// Totals over a whole inspection.
#[derive(Debug, Default, Clone)]
pub struct FrameTotals {
    /// Per robot: frames, bytes, lost, invalid.
    pub robots: BTreeMap<String, (u64, u64, u64, u64)>,
    /// Seconds watched.
    pub seconds: f64,
}

/// Receives frames until `shutdown` or `limit`, calling `tick(elapsed, per_robot)` every second.
/// Runs on the calling thread (iceoryx2 ports are not `Send`).
pub fn inspect(
    fleet: &FleetId,
    robot: Option<&RobotId>,
    limit: Option<Duration>,
    shutdown: &Shutdown,
    mut tick: impl FnMut(f64, &mut BTreeMap<String, FrameTally>),
) -> anyhow::Result<FrameTotals> {
    let mut sub = FrameSubscriber::open(fleet, &ShmConfig::default(), None)?;
    let start = Instant::now();
    let mut next_tick = start + Duration::from_secs(1);
    let mut tallies: BTreeMap<String, FrameTally> = BTreeMap::new();
    let mut totals = FrameTotals::default();
    let want = robot.map(|r| r.to_string());
    loop {
        let now = Instant::now();
        if shutdown.is_triggered() || limit.is_some_and(|l| now.duration_since(start) >= l) {
            break;
        }
        if now >= next_tick {
            tick(now.duration_since(start).as_secs_f64(), &mut tallies);
            tallies.values_mut().for_each(|t| *t = FrameTally { shape: t.shape, ..FrameTally::default() });
            next_tick += Duration::from_secs(1);
        }
        let Some(r) = sub.receive_timeout(Duration::from_millis(20), Duration::from_micros(200))? else { continue };
        let h = r.header();
        let name = h.robot().map(|r| r.to_string()).unwrap_or_default();
        if want.as_ref().is_some_and(|w| *w != name) {
            continue;
        }
        let lag = wmwatch_runtime::unix_time_ns().saturating_sub(h.capture_time_ns) as f64 * 1e-9;
        let t = tallies.entry(name.clone()).or_default();
        t.frames += 1;
        t.bytes += r.view().payload().len() as u64;
        t.lost += r.gap;
        t.lags.push(lag);
        t.shape = Some(r.view().shape());
        let e = totals.robots.entry(name).or_default();
        e.0 += 1;
        e.1 += r.view().payload().len() as u64;
        e.2 += r.gap;
    }
    for (robot, c) in sub.counts() {
        totals.robots.entry(robot.clone()).or_default().3 = c.invalid;
    }
    totals.seconds = start.elapsed().as_secs_f64();
    Ok(totals)
}

/// The totals table.
pub fn totals_table(t: &FrameTotals) -> String {
    let mut out =
        format!("{:<14} {:>10} {:>9} {:>10} {:>8} {:>8}\n", "robot", "frames", "fps", "MB/s", "lost", "invalid");
    for (robot, (frames, bytes, lost, invalid)) in &t.robots {
        out.push_str(&format!(
            "{robot:<14} {frames:>10} {:>9.1} {:>10.1} {lost:>8} {invalid:>8}\n",
            *frames as f64 / t.seconds,
            *bytes as f64 / t.seconds / 1e6
        ));
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn lines_and_totals_show_rates_shapes_and_losses() {
        let shape = FrameShape { views: 2, height: 96, width: 128, state_dim: 2, action_dim: 2 };
        let mut t = FrameTally { frames: 10, bytes: 2_000_000, lost: 1, lags: vec![0.002, 0.001], shape: Some(shape) };
        let line = format_line(3.0, "pusht-0", &mut t, 1.0);
        assert!(line.contains("10.0 fps       2.0 MB/s  2x96x128 P2 A2"), "{line}");
        assert!(line.contains("lag p50   2.00 ms p99   2.00 ms  lost 1"), "{line}");
        let totals = FrameTotals { robots: BTreeMap::from([("pusht-0".into(), (20, 4_000_000, 1, 3))]), seconds: 2.0 };
        let table = totals_table(&totals);
        assert!(
            table.lines().nth(1).unwrap().split_whitespace().eq(["pusht-0", "20", "10.0", "2.0", "1", "3"]),
            "{table}"
        );
    }
}
