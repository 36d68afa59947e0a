//! `wmwatch-scorer`: parses flags, sets up tracing, runs the service.

use clap::Parser;

#[derive(Debug, Parser)]
#[command(
    name = "wmwatch-scorer",
    version,
    about = "wmwatch scorer: latents through the world model into non-conformity scores"
)]
struct Cli {
    #[command(flatten)]
    args: wmwatch_scorer::cli::ScorerArgs,
}

fn main() -> std::process::ExitCode {
    // Before the async runtime starts its threads.
    wmwatch_scorer::prepare_scoring_process();
    serve(Cli::parse())
}

#[tokio::main(flavor = "multi_thread", worker_threads = 2)]
async fn serve(cli: Cli) -> std::process::ExitCode {
    wmwatch_runtime::telemetry::init_tracing();
    wmwatch_runtime::service::main("wmwatch-scorer", cli.args.into_config(), wmwatch_scorer::run).await
}
