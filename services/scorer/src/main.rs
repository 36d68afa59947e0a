//! `wmwatch-scorer`: parses flags and launches the service (the same code path as `wmwatch scorer`).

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
    match wmwatch_runtime::service::parse_args::<Cli>() {
        Ok(cli) => {
            // SAFETY: first thing in `main` after parsing the flags: no other thread exists yet
            // (the async runtime starts inside `launch`).
            unsafe { wmwatch_scorer::prepare_scoring_process() };
            wmwatch_scorer::launch("wmwatch-scorer", cli.args).into()
        }
        Err(exit) => exit.into(),
    }
}
