//! `wmwatch-ingest`: parses flags, sets up tracing, runs the service.

use clap::Parser;

#[derive(Debug, Parser)]
#[command(name = "wmwatch-ingest", version, about = "wmwatch camera ingest: frame sources into iceoryx2 shared memory")]
struct Cli {
    #[command(flatten)]
    args: wmwatch_ingest::cli::IngestArgs,
}

#[tokio::main(flavor = "multi_thread", worker_threads = 2)]
async fn main() -> std::process::ExitCode {
    wmwatch_runtime::telemetry::init_tracing();
    wmwatch_runtime::service::main("wmwatch-ingest", Cli::parse().args.into_config(), wmwatch_ingest::run).await
}
