//! `wmwatch frames`: the shared-memory frame inspector ([`wmwatch_launch::inspect`]).

use std::time::Duration;

use wmwatch_launch::inspect::{format_line, inspect, totals_table};
use wmwatch_proto::{FleetId, RobotId};
use wmwatch_runtime::Shutdown;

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

/// `wmwatch frames`.
pub async fn frames(args: FramesArgs) -> anyhow::Result<()> {
    let shutdown = Shutdown::new();
    shutdown.trigger_on_signals();
    let limit = args.seconds.map(Duration::from_secs_f64);
    let totals = tokio::task::spawn_blocking(move || {
        inspect(&args.fleet, args.robot.as_ref(), limit, &shutdown, |at, tallies| {
            if tallies.is_empty() {
                println!("[{at:6.1}s] no frames yet on fleet {}", args.fleet);
            }
            for (robot, t) in tallies.iter_mut() {
                println!("{}", format_line(at, robot, t, 1.0));
            }
        })
    })
    .await??;
    print!("\n{}", totals_table(&totals));
    Ok(())
}
