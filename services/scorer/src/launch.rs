//! The service's one entry point, for the `wmwatch-scorer` binary and the `wmwatch scorer`
//! subcommand alike (exit codes: [`wmwatch_runtime::service::Exit`]).

use wmwatch_runtime::service::Exit;

/// Runs the service from its parsed flags until a signal; `program` names it in error lines.
/// Call it from `main` before any other thread starts ([`crate::prepare_scoring_process`]).
pub fn launch(program: &str, args: crate::cli::ScorerArgs) -> Exit {
    // Before the async runtime starts its threads.
    crate::prepare_scoring_process();
    wmwatch_runtime::service::launch(program, || args.into_config(), crate::run)
}
