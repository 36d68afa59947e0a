//! `wmwatch run`: the main job on the built-in defaults. Starts the ingest service as a child
//! process (the WR1-shaped load source, unless told otherwise), watches its frames arrive
//! through shared memory in this process, and prints a per-second summary with CPU use.

use std::process::Stdio;
use std::time::Duration;

use wmwatch_ingest::cli::SourceArg;
use wmwatch_proto::FleetId;
use wmwatch_runtime::Shutdown;
use wmwatch_runtime::procstat::CpuMeter;

use crate::frames::{format_line, print_totals, watch};

/// Flags of `wmwatch run`.
#[derive(Debug, Clone, clap::Args)]
pub struct RunArgs {
    /// Stop after this many seconds (default: until Ctrl-C).
    #[arg(long)]
    pub seconds: Option<f64>,
    /// Frame source.
    #[arg(long, value_enum, default_value = "wr1")]
    pub source: SourceArg,
    /// Robot streams.
    #[arg(long, default_value_t = 1)]
    pub robots: usize,
    /// Frames per second per robot (default: 60 for wr1, 10 for pattern).
    #[arg(long)]
    pub fps: Option<f64>,
    /// Simulator source: inject a fault into the running stream, MODE[@SECONDS].
    #[arg(long, value_name = "MODE[@SECONDS]")]
    pub fault: Option<String>,
    /// Simulator source: camera frame side in pixels.
    #[arg(long, default_value_t = 96)]
    pub image_size: u32,
    /// Fleet name (default: a fresh one per run, so runs never share segments).
    #[arg(long)]
    pub fleet: Option<FleetId>,
    /// Prometheus endpoint of the ingest child.
    #[arg(long, default_value = "127.0.0.1:9101")]
    pub metrics_listen: String,
}

/// Runs the pipeline.
pub async fn run(args: RunArgs) -> anyhow::Result<()> {
    let fleet = args
        .fleet
        .clone()
        .unwrap_or_else(|| FleetId::new(format!("run-{}", std::process::id())).expect("valid fleet id"));
    // The host's Zenoh rendezvous: services connect here and find each other by gossip. If a
    // router (zenohd) already holds the port, join it instead.
    let rendezvous = match (wmwatch_runtime::zenoh_session::ZenohConfig {
        listen: vec![wmwatch_runtime::zenoh_session::LOCAL_RENDEZVOUS.into()],
        connect: vec![],
        ..Default::default()
    })
    .open()
    .await
    {
        Ok(s) => s,
        Err(_) => wmwatch_runtime::zenoh_session::ZenohConfig::default().open().await?,
    };
    let status_sub = rendezvous
        .declare_subscriber(wmwatch_proto::keys::fleet_key(&fleet, wmwatch_proto::keys::Leaf::Status))
        .await
        .map_err(|e| anyhow::anyhow!("{e}"))?;
    let exe = std::env::current_exe()?;
    let source = match args.source {
        SourceArg::Wr1 => "wr1",
        SourceArg::Pattern => "pattern",
        SourceArg::Sim => "sim",
    };
    let mut cmd = tokio::process::Command::new(exe);
    cmd.args(["ingest", "--source", source, "--robots", &args.robots.to_string()])
        .args(["--fleet", fleet.as_str(), "--metrics-listen", &args.metrics_listen])
        .stdin(Stdio::null())
        .kill_on_drop(true);
    if let Some(f) = args.fps {
        cmd.args(["--fps", &f.to_string()]);
    }
    if let Some(f) = &args.fault {
        cmd.args(["--fault", f]);
    }
    cmd.args(["--image-size", &args.image_size.to_string()]);
    let mut child = cmd.spawn()?;
    let child_pid = child.id().unwrap_or(0);
    println!(
        "wmwatch run: ingest pid {child_pid} ({} x {source}), fleet {fleet}, metrics http://{}/metrics; Ctrl-C to stop",
        args.robots, args.metrics_listen
    );

    let shutdown = Shutdown::new();
    shutdown.trigger_on_signals();
    let limit = args.seconds.map(Duration::from_secs_f64);
    let watch_fleet = fleet.clone();
    let stop = shutdown.clone();
    let watcher = tokio::task::spawn_blocking(move || {
        let mut child_cpu = CpuMeter::new(child_pid);
        let mut own_cpu = CpuMeter::new(std::process::id());
        let mut cpu_sum = (0.0, 0.0, 0u32);
        let totals = watch(&watch_fleet, None, limit, &stop, |at, tallies| {
            let (c, o) = (child_cpu.sample().unwrap_or(f64::NAN), own_cpu.sample().unwrap_or(f64::NAN));
            if at > 1.5 && c.is_finite() && o.is_finite() {
                cpu_sum = (cpu_sum.0 + c, cpu_sum.1 + o, cpu_sum.2 + 1);
            }
            if tallies.is_empty() {
                println!("[{at:6.1}s] waiting for frames ...");
            }
            for (robot, t) in tallies.iter_mut() {
                println!("{}  cpu ingest {c:5.1}% watcher {o:5.1}%", format_line(at, robot, t, 1.0));
            }
        });
        (totals, cpu_sum)
    });
    let (totals, cpu) = tokio::select! {
        r = watcher => r?,
        status = child.wait() => anyhow::bail!("the ingest process exited early: {}", status?),
    };
    let totals = totals?;
    // SAFETY: kill(2) with a pid we spawned; worst case it no longer exists.
    unsafe { libc::kill(child_pid as i32, libc::SIGTERM) };
    let status = tokio::time::timeout(Duration::from_secs(10), child.wait()).await;
    if status.is_err() {
        child.kill().await.ok();
    }
    print_totals(&totals);
    let mut statuses = 0;
    let mut last = None;
    while let Ok(Some(s)) = status_sub.try_recv() {
        statuses += 1;
        last = wmwatch_proto::decode::<wmwatch_proto::messages::StreamStatus>(&s.payload().to_bytes()).ok();
    }
    println!("zenoh: {statuses} stream-status messages received; last: {last:?}");
    if cpu.2 > 0 {
        println!(
            "mean CPU over {} s (100% = one core): ingest {:.1}%, watcher {:.1}%",
            cpu.2,
            cpu.0 / cpu.2 as f64,
            cpu.1 / cpu.2 as f64
        );
    }
    Ok(())
}
