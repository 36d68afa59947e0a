//! The service's one entry point, for the `wmwatch-scorer` binary and the `wmwatch scorer`
//! subcommand alike (exit codes: [`wmwatch_runtime::service::Exit`]).

use wmwatch_runtime::service::Exit;

/// Runs the service from its parsed flags until a signal; `program` names it in error lines.
/// Its caller sets the process up first, from `main` before any other thread starts
/// ([`crate::prepare_scoring_process`]: it sets an environment variable, which only the caller
/// can know to be safe).
pub fn launch(program: &str, args: crate::cli::ScorerArgs) -> Exit {
    wmwatch_runtime::service::launch(program, || args.into_config(), crate::run)
}
