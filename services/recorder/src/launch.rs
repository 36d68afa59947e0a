//! The service's one entry point, for the `wmwatch-recorder` binary and the `wmwatch recorder`
//! subcommand alike (exit codes: [`wmwatch_runtime::service::Exit`]).

use wmwatch_runtime::service::Exit;

/// Runs the service from its parsed flags until a signal; `program` names it in error lines.
pub fn launch(program: &str, args: crate::cli::RecorderArgs) -> Exit {
    wmwatch_runtime::service::launch(program, || args.into_config(), crate::run)
}
