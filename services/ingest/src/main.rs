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
    let cli = Cli::parse();
    let config = match cli.args.into_config() {
        Ok(c) => c,
        Err(e) => {
            eprintln!("wmwatch-ingest: {e:#}");
            return std::process::ExitCode::from(2);
        }
    };
    let shutdown = wmwatch_runtime::Shutdown::new();
    shutdown.trigger_on_signals();
    match wmwatch_ingest::run(config, wmwatch_runtime::metrics::new_registry(), shutdown).await {
        Ok(_) => std::process::ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("wmwatch-ingest: {e:#}");
            std::process::ExitCode::FAILURE
        }
    }
}
