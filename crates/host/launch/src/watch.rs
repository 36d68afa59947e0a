//! The flow watch of `wmwatch run`: frames (and latents) as they arrive through shared memory,
//! counted per robot per second and in total, with the capture-to-arrival lag and the losses
//! (sequence gaps the subscribers report).

use std::collections::BTreeMap;
use std::time::{Duration, Instant};

use wmwatch_proto::FleetId;
use wmwatch_runtime::Shutdown;
use wmwatch_shm::frames::{FrameSubscriber, ShmConfig};
use wmwatch_shm::latents::LatentSubscriber;

/// One robot's counts over a second or over the whole run.
#[derive(Debug, Default, Clone)]
pub struct Tally {
    /// Frames received.
    pub frames: u64,
    /// Latents received.
    pub latents: u64,
    /// Frames or latents lost (sequence gaps).
    pub lost: u64,
    /// Capture-to-arrival lags, seconds (of the latents where they are watched, else of the
    /// frames); only in the per-second tallies.
    pub lags: Vec<f64>,
}

impl Tally {
    fn frame(&mut self, gap: u64) {
        self.frames += 1;
        self.lost += gap;
    }

    fn latent(&mut self, gap: u64) {
        self.latents += 1;
        self.lost += gap;
    }
}

/// The whole run's tallies.
#[derive(Debug, Default)]
pub struct Totals {
    /// Per robot.
    pub robots: BTreeMap<String, Tally>,
    /// How long the watch lasted.
    pub seconds: f64,
}

/// One second's line of a robot: `frames N/s latents N/s <lag> p50 .. p99 .. lost N`.
pub fn second_line(robot: &str, t: &mut Tally, with_latents: bool) -> String {
    t.lags.sort_by(f64::total_cmp);
    let lag = if with_latents { "capture->latent" } else { "capture->frame" };
    format!(
        "{robot:<12} frames {:>4}/s  latents {:>4}/s  {lag} p50 {:6.2} ms p99 {:6.2} ms  lost {}",
        t.frames,
        t.latents,
        crate::pct(&t.lags, 0.5) * 1e3,
        crate::pct(&t.lags, 0.99) * 1e3,
        t.lost
    )
}

/// Receives frames (and latents) of `fleet` until `stop` or `limit`; after each second, hands
/// `each_second` the seconds since the start and that second's tallies.
pub fn watch(
    fleet: &FleetId,
    with_latents: bool,
    limit: Option<Duration>,
    stop: &Shutdown,
    each_second: &mut dyn FnMut(f64, &mut BTreeMap<String, Tally>),
) -> anyhow::Result<Totals> {
    let mut frames = FrameSubscriber::open(fleet, &ShmConfig::default(), None)?;
    let mut latents =
        if with_latents { Some(LatentSubscriber::open(fleet, &ShmConfig::default(), None)?) } else { None };
    let start = Instant::now();
    let mut next_tick = start + Duration::from_secs(1);
    let mut second: BTreeMap<String, Tally> = BTreeMap::new();
    let mut totals: BTreeMap<String, Tally> = BTreeMap::new();
    loop {
        let now = Instant::now();
        if stop.is_triggered() || limit.is_some_and(|l| now.duration_since(start) >= l) {
            break;
        }
        if now >= next_tick {
            each_second(now.duration_since(start).as_secs_f64(), &mut second);
            second.clear();
            next_tick += Duration::from_secs(1);
        }
        let mut idle = true;
        while let Some(r) = frames.receive()? {
            idle = false;
            let h = r.header();
            let robot = h.robot().map(|r| r.to_string()).unwrap_or_default();
            let s = second.entry(robot.clone()).or_default();
            s.frame(r.gap);
            if !with_latents {
                s.lags.push(lag_s(h.capture_time_ns));
            }
            totals.entry(robot).or_default().frame(r.gap);
        }
        if let Some(l) = latents.as_mut() {
            while let Some(r) = l.receive()? {
                idle = false;
                let h = r.header();
                let robot = h.robot().map(|r| r.to_string()).unwrap_or_default();
                let s = second.entry(robot.clone()).or_default();
                s.latent(r.gap);
                s.lags.push(lag_s(h.capture_time_ns));
                totals.entry(robot).or_default().latent(r.gap);
            }
        }
        if idle {
            std::thread::sleep(Duration::from_micros(500));
        }
    }
    Ok(Totals { robots: totals, seconds: start.elapsed().as_secs_f64() })
}

/// Seconds from a capture time to now.
fn lag_s(capture_time_ns: u64) -> f64 {
    wmwatch_runtime::unix_time_ns().saturating_sub(capture_time_ns) as f64 * 1e-9
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_second_line_sorts_the_lags_and_counts_losses() {
        let mut t = Tally::default();
        for (gap, lag) in [(0, 0.003), (2, 0.001), (0, 0.002)] {
            t.latent(gap);
            t.lags.push(lag);
        }
        t.frame(1);
        let line = second_line("pusht-0", &mut t, true);
        assert!(line.contains("frames    1/s  latents    3/s"), "{line}");
        assert!(line.contains("capture->latent p50   2.00 ms p99   3.00 ms"), "{line}");
        assert!(line.ends_with("lost 3"), "{line}");
    }
}
