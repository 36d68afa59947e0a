//! CPU time and resident memory of a process, read from `/proc` (Linux), for the figures in
//! summaries.

use std::time::Duration;

/// User + system CPU time consumed so far by process `pid` (all its threads).
pub fn cpu_time(pid: u32) -> Option<Duration> {
    let stat = std::fs::read_to_string(format!("/proc/{pid}/stat")).ok()?;
    // Fields after the parenthesised command name; utime and stime are fields 14 and 15.
    let rest = stat.rsplit_once(')')?.1;
    let fields: Vec<&str> = rest.split_whitespace().collect();
    let utime: u64 = fields.get(11)?.parse().ok()?;
    let stime: u64 = fields.get(12)?.parse().ok()?;
    let ticks = match rustix::param::clock_ticks_per_second() {
        0 => 100,
        t => t,
    };
    Some(Duration::from_secs_f64((utime + stime) as f64 / ticks as f64))
}

/// Resident set size of process `pid`, MiB.
pub fn rss_mib(pid: u32) -> Option<f64> {
    let status = std::fs::read_to_string(format!("/proc/{pid}/status")).ok()?;
    let kb: f64 = status.lines().find_map(|l| l.strip_prefix("VmRSS:"))?.split_whitespace().next()?.parse().ok()?;
    Some(kb / 1024.0)
}

/// CPU use between two readings, as a percentage of one core.
#[derive(Debug, Clone)]
pub struct CpuMeter {
    pid: u32,
    last: Option<(std::time::Instant, Duration)>,
}

impl CpuMeter {
    /// A meter for `pid`.
    pub fn new(pid: u32) -> Self {
        let mut m = Self { pid, last: None };
        m.sample();
        m
    }

    /// Percent of one core used since the previous call (None on the first or if unreadable).
    pub fn sample(&mut self) -> Option<f64> {
        let now = std::time::Instant::now();
        let cpu = cpu_time(self.pid)?;
        let pct = self.last.map(|(t, c)| {
            let wall = now.duration_since(t).as_secs_f64().max(1e-9);
            100.0 * cpu.saturating_sub(c).as_secs_f64() / wall
        });
        self.last = Some((now, cpu));
        pct
    }
}

#[cfg(test)]
mod tests {
    #[test]
    fn own_cpu_time_grows_with_work() {
        let pid = std::process::id();
        let before = super::cpu_time(pid).unwrap();
        let t = std::time::Instant::now();
        let mut x = 0u64;
        while t.elapsed() < std::time::Duration::from_millis(200) {
            x = x.wrapping_mul(6364136223846793005).wrapping_add(1);
        }
        std::hint::black_box(x);
        assert!(super::cpu_time(pid).unwrap() > before);
    }

    #[test]
    fn own_memory_is_resident_and_a_meter_reads_a_rate() {
        let pid = std::process::id();
        assert!(super::rss_mib(pid).is_some_and(|m| m > 0.0));
        assert_eq!(super::rss_mib(u32::MAX), None);
        let mut meter = super::CpuMeter::new(pid);
        // Busy until the kernel has counted some CPU time (ticks of 10 ms; on a loaded machine
        // that takes longer than 10 ms of wall time, hence no fixed duration).
        let before = super::cpu_time(pid).unwrap();
        let t = std::time::Instant::now();
        let mut x = 0u64;
        while super::cpu_time(pid).unwrap() == before && t.elapsed() < std::time::Duration::from_secs(60) {
            for _ in 0..100_000 {
                x = x.wrapping_mul(6364136223846793005).wrapping_add(1);
            }
        }
        std::hint::black_box(x);
        assert!(meter.sample().is_some_and(|p| p > 0.0), "no CPU use measured");
        assert_eq!(super::CpuMeter::new(u32::MAX).sample(), None);
    }
}
