//! `wmwatch frames`: a shared-memory frame inspector, and the per-second tally that
//! `wmwatch run` prints too.

use std::collections::BTreeMap;
use std::time::{Duration, Instant};

use wmwatch_ingest::FrameSubscriber;
use wmwatch_proto::shm::FrameShape;
use wmwatch_proto::{FleetId, RobotId};
use wmwatch_runtime::Shutdown;
use wmwatch_shm::frames::ShmConfig;

/// Flags of `wmwatch frames`.
#[derive(Debug, Clone, clap::Args)]
pub struct FramesArgs {
    /// Fleet whose frame service to watch.
    #[arg(long, env = "WMWATCH_FLEET", default_value = "default")]
    pub fleet: FleetId,
    /// Only this robot (default: every robot of the fleet).
    #[arg(long)]
    pub robot: Option<RobotId>,
    /// Stop after this many seconds (default: until Ctrl-C).
    #[arg(long)]
    pub seconds: Option<f64>,
}

/// One robot's tally over one report interval.
#[derive(Debug, Default, Clone)]
pub struct Tally {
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

fn percentile(sorted: &[f64], q: f64) -> f64 {
    if sorted.is_empty() {
        return f64::NAN;
    }
    sorted[((sorted.len() - 1) as f64 * q).round() as usize]
}

/// One line per robot for an interval of `secs` seconds.
pub fn format_line(at: f64, robot: &str, t: &mut Tally, secs: f64) -> String {
    t.lags.sort_by(|a, b| a.total_cmp(b));
    let shape = t
        .shape
        .map(|s| format!("{}x{}x{} P{} A{}", s.views, s.height, s.width, s.state_dim, s.action_dim))
        .unwrap_or_else(|| "-".into());
    format!(
        "[{at:6.1}s] {robot:<14} {:7.1} fps {:9.1} MB/s  {shape:<22} lag p50 {:6.2} ms p99 {:6.2} ms  lost {}",
        t.frames as f64 / secs,
        t.bytes as f64 / secs / 1e6,
        percentile(&t.lags, 0.5) * 1e3,
        percentile(&t.lags, 0.99) * 1e3,
        t.lost
    )
}

/// Totals over a whole watch.
#[derive(Debug, Default, Clone)]
pub struct Totals {
    /// Per robot: frames, bytes, lost, invalid.
    pub robots: BTreeMap<String, (u64, u64, u64, u64)>,
    /// Seconds watched.
    pub seconds: f64,
}

/// Receives frames until `shutdown` or `limit`, calling `tick(elapsed, per_robot)` every second.
/// Runs on the calling thread (iceoryx2 ports are not `Send`).
pub fn watch(
    fleet: &FleetId,
    robot: Option<&RobotId>,
    limit: Option<Duration>,
    shutdown: &Shutdown,
    mut tick: impl FnMut(f64, &mut BTreeMap<String, Tally>),
) -> anyhow::Result<Totals> {
    let mut sub = FrameSubscriber::open(fleet, &ShmConfig::default(), None)?;
    let start = Instant::now();
    let mut next_tick = start + Duration::from_secs(1);
    let mut tallies: BTreeMap<String, Tally> = BTreeMap::new();
    let mut totals = Totals::default();
    let want = robot.map(|r| r.to_string());
    loop {
        let now = Instant::now();
        if shutdown.is_triggered() || limit.is_some_and(|l| now.duration_since(start) >= l) {
            break;
        }
        if now >= next_tick {
            tick(now.duration_since(start).as_secs_f64(), &mut tallies);
            tallies.values_mut().for_each(|t| *t = Tally { shape: t.shape, ..Tally::default() });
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

/// Prints the totals table.
pub fn print_totals(t: &Totals) {
    println!("\n{:<14} {:>10} {:>9} {:>10} {:>8} {:>8}", "robot", "frames", "fps", "MB/s", "lost", "invalid");
    for (robot, (frames, bytes, lost, invalid)) in &t.robots {
        println!(
            "{robot:<14} {frames:>10} {:>9.1} {:>10.1} {lost:>8} {invalid:>8}",
            *frames as f64 / t.seconds,
            *bytes as f64 / t.seconds / 1e6
        );
    }
}

/// `wmwatch frames`.
pub async fn frames(args: FramesArgs) -> anyhow::Result<()> {
    let shutdown = Shutdown::new();
    shutdown.trigger_on_signals();
    let limit = args.seconds.map(Duration::from_secs_f64);
    let totals = tokio::task::spawn_blocking(move || {
        watch(&args.fleet, args.robot.as_ref(), limit, &shutdown, |at, tallies| {
            if tallies.is_empty() {
                println!("[{at:6.1}s] no frames yet on fleet {}", args.fleet);
            }
            for (robot, t) in tallies.iter_mut() {
                println!("{}", format_line(at, robot, t, 1.0));
            }
        })
    })
    .await??;
    print_totals(&totals);
    Ok(())
}
