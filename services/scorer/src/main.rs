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
    wmwatch_scorer::prepare_scoring_process();
    let runtime = tokio::runtime::Builder::new_multi_thread().worker_threads(2).enable_all().build();
    let runtime = match runtime {
        Ok(r) => r,
        Err(e) => {
            eprintln!("wmwatch-scorer: cannot start the async runtime: {e}");
            return std::process::ExitCode::FAILURE;
        }
    };
    runtime.block_on(async {
        wmwatch_runtime::telemetry::init_tracing();
        wmwatch_runtime::service::main("wmwatch-scorer", Cli::parse().args.into_config(), wmwatch_scorer::run).await
    })
}
