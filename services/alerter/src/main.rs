//! `wmwatch-alerter`: parses flags and launches the service (the same code path as `wmwatch alerter`).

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

fn main() -> std::process::ExitCode {
    match wmwatch_runtime::service::parse_args::<Cli>() {
        Ok(cli) => wmwatch_alerter::launch("wmwatch-alerter", cli.args).into(),
        Err(exit) => exit.into(),
    }
}
