//! `wmwatch-ingest`: parses flags and launches the service (the same code path as `wmwatch ingest`).

use clap::Parser;

#[derive(Debug, Parser)]
#[command(name = "wmwatch-ingest", version, about = "wmwatch camera ingest: frame sources into iceoryx2 shared memory")]
struct Cli {
    #[command(flatten)]
    args: wmwatch_ingest::cli::IngestArgs,
}

fn main() -> std::process::ExitCode {
    match wmwatch_runtime::service::parse_args::<Cli>() {
        Ok(cli) => wmwatch_ingest::launch("wmwatch-ingest", cli.args).into(),
        Err(exit) => exit.into(),
    }
}
