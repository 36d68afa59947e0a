//! `wmwatch`: the command-line tool. Thin: each subcommand parses its flags and calls library code.

mod dataset;
mod encode;
mod frames;
mod run;
mod sim;

use clap::{Parser, Subcommand};

#[derive(Debug, Parser)]
#[command(
    name = "wmwatch",
    version,
    about = "Runtime failure detection for robot manipulators with a foundational world model"
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Debug, Subcommand)]
enum Command {
    /// Run the pipeline on the built-in defaults and print a per-second summary.
    Run(run::RunArgs),
    /// Run the ingest service in this process (same as the wmwatch-ingest binary).
    Ingest(Box<wmwatch_ingest::cli::IngestArgs>),
    /// Run the tokenizer service in this process (same as the wmwatch-tokenizer binary).
    Tokenizer(Box<wmwatch_tokenizer::cli::TokenizerArgs>),
    /// Print what arrives on the shared-memory frame path: rate, sizes, lag, losses.
    Frames(frames::FramesArgs),
    /// The Push-T simulator: record data sets, check the expert and faults, contact sheets.
    #[command(subcommand)]
    Sim(sim::SimCmd),
    /// Encode a data set once into a latent cache (one memory-mappable file per episode).
    Encode(encode::EncodeArgs),
    /// Data sets: summarise, index, split.
    #[command(subcommand)]
    Dataset(dataset::DatasetCmd),
}

#[tokio::main(flavor = "multi_thread", worker_threads = 2)]
async fn main() -> std::process::ExitCode {
    wmwatch_runtime::telemetry::init_tracing();
    let cli = Cli::parse();
    let result = match cli.command {
        Command::Run(a) => run::run(a).await,
        Command::Ingest(a) => ingest(*a).await,
        Command::Tokenizer(a) => tokenizer(*a).await,
        Command::Frames(a) => frames::frames(a).await,
        Command::Dataset(c) => dataset::run(c),
        Command::Sim(c) => sim::run(c),
        Command::Encode(a) => encode::run(a),
    };
    match result {
        Ok(()) => std::process::ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("wmwatch: {e:#}");
            std::process::ExitCode::FAILURE
        }
    }
}

async fn tokenizer(args: wmwatch_tokenizer::cli::TokenizerArgs) -> anyhow::Result<()> {
    let config = args.into_config()?;
    let shutdown = wmwatch_runtime::Shutdown::new();
    shutdown.trigger_on_signals();
    wmwatch_tokenizer::run(config, wmwatch_runtime::metrics::new_registry(), shutdown).await?;
    Ok(())
}

async fn ingest(args: wmwatch_ingest::cli::IngestArgs) -> anyhow::Result<()> {
    let config = args.into_config()?;
    let shutdown = wmwatch_runtime::Shutdown::new();
    shutdown.trigger_on_signals();
    wmwatch_ingest::run(config, wmwatch_runtime::metrics::new_registry(), shutdown).await?;
    Ok(())
}
