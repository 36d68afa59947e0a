//! The service's one entry point, for the `wmwatch-tokenizer` binary and the `wmwatch tokenizer`
//! subcommand alike (exit codes: [`wmwatch_runtime::service::Exit`]).

use wmwatch_runtime::service::Exit;

/// Runs the service from its parsed flags until a signal; `program` names it in error lines.
pub fn launch(program: &str, args: crate::cli::TokenizerArgs) -> Exit {
    wmwatch_runtime::service::launch(program, || args.into_config(), crate::run)
}
