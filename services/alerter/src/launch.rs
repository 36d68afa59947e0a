//! The service's one entry point, for the `wmwatch-alerter` binary and the `wmwatch alerter`
//! subcommand alike (exit codes: [`wmwatch_runtime::service::Exit`]).

use wmwatch_runtime::service::Exit;

/// Runs the service from its parsed flags until a signal; `program` names it in error lines.
pub fn launch(program: &str, args: crate::AlerterArgs) -> Exit {
    wmwatch_runtime::service::launch(program, || args.into_config(), crate::run)
}
