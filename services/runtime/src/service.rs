//! The common `main` of every service binary: config errors exit with code 2 and one line,
//! SIGINT/SIGTERM stop the service cleanly, a service error exits with code 1.

use std::future::Future;

use crate::{SharedRegistry, Shutdown};

/// Runs a service with a fresh registry until a signal; for the services' `main` and the
/// `wmwatch <service>` subcommands.
pub async fn run_service<C, R, Fut>(
    config: C,
    run: impl FnOnce(C, SharedRegistry, Shutdown) -> Fut,
) -> anyhow::Result<R>
where
    Fut: Future<Output = anyhow::Result<R>>,
{
    let shutdown = Shutdown::new();
    shutdown.trigger_on_signals();
    run(config, crate::metrics::new_registry(), shutdown).await
}

/// The whole `main` of a service binary named `name`.
pub async fn main<C, R, Fut>(
    name: &str,
    config: anyhow::Result<C>,
    run: impl FnOnce(C, SharedRegistry, Shutdown) -> Fut,
) -> std::process::ExitCode
where
    Fut: Future<Output = anyhow::Result<R>>,
{
    let config = match config {
        Ok(c) => c,
        Err(e) => {
            eprintln!("{name}: {e:#}");
            return std::process::ExitCode::from(2);
        }
    };
    match run_service(config, run).await {
        Ok(_) => std::process::ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("{name}: {e:#}");
            std::process::ExitCode::FAILURE
        }
    }
}
