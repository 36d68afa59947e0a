//! `wmwatch-recorder`: parses flags and launches the service (the same code path as `wmwatch recorder`).

use clap::Parser;

#[derive(Debug, Parser)]
#[command(name = "wmwatch-recorder", version, about = "wmwatch recorder: alarm clips of what the robot saw")]
struct Cli {
    #[command(flatten)]
    args: wmwatch_recorder::cli::RecorderArgs,
}

fn main() -> std::process::ExitCode {
    match wmwatch_runtime::service::parse_args::<Cli>() {
        Ok(cli) => wmwatch_recorder::launch("wmwatch-recorder", cli.args).into(),
        Err(exit) => exit.into(),
    }
}
