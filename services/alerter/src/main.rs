//! `wmwatch-alerter`: parses flags, sets up tracing, runs the service.

use clap::Parser;

#[derive(Debug, Parser)]
#[command(
    name = "wmwatch-alerter",
    version,
    about = "wmwatch alerter: conformal alarms over Zenoh, with a durable journal and history"
)]
struct Cli {
    #[command(flatten)]
    args: wmwatch_alerter::AlerterArgs,
}

#[tokio::main(flavor = "multi_thread", worker_threads = 2)]
async fn main() -> std::process::ExitCode {
    wmwatch_runtime::telemetry::init_tracing();
    let config = match Cli::parse().args.into_config() {
        Ok(c) => c,
        Err(e) => {
            eprintln!("wmwatch-alerter: {e:#}");
            return std::process::ExitCode::from(2);
        }
    };
    let shutdown = wmwatch_runtime::Shutdown::new();
    shutdown.trigger_on_signals();
    match wmwatch_alerter::run(config, wmwatch_runtime::metrics::new_registry(), shutdown).await {
        Ok(_) => std::process::ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("wmwatch-alerter: {e:#}");
            std::process::ExitCode::FAILURE
        }
    }
}
