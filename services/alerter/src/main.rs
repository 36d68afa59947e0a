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
    wmwatch_runtime::service::main("wmwatch-alerter", Cli::parse().args.into_config(), wmwatch_alerter::run).await
}
