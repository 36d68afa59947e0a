//! The one launcher of every service, for its own binary (`wmwatch-<service>`) and for the
//! `wmwatch <service>` subcommand alike, and the exit codes of every wmwatch binary ([`Exit`]):
//! a bad command line or config exits with code 2 and one line before anything is opened,
//! SIGINT/SIGTERM stop the service cleanly (0), a service error exits with code 1.

use std::future::Future;

use crate::{SharedRegistry, Shutdown};

/// The exit codes of `wmwatch` and of every `wmwatch-<service>` binary (the README's "Exit
/// codes" lists them).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[repr(u8)]
#[non_exhaustive]
pub enum Exit {
    /// 0: done; a service stopped by SIGINT or SIGTERM; `--help` and `--version`.
    Ok = 0,
    /// 1: the command or service failed while running (a port in use, a model or encoder that
    /// does not load, a lost connection, a failed offline command).
    Failure = 1,
    /// 2: bad usage, nothing started: an unknown flag, a bad flag value, or a service config
    /// that cannot be read, parsed or validated; or a [`UsageError`] of a starting service
    /// (its state directory locked by another instance). Supervisors do not restart on it.
    Usage = 2,
}

/// A service's refusal to start that a restart cannot mend, found once it runs rather than
/// in its config (another instance holds the alerter's journal directory): [`launch`] exits
/// with [`Exit::Usage`] for it, as for a bad config, so that supervisors do not restart it.
/// Anywhere in an error's chain (under `.context(...)` too).
#[derive(Debug, thiserror::Error)]
#[error(transparent)]
pub struct UsageError(pub Box<dyn std::error::Error + Send + Sync + 'static>);

impl Exit {
    /// [`Exit::Usage`] for an error with a [`UsageError`] in its chain, [`Exit::Failure`] else.
    pub fn of_error(e: &anyhow::Error) -> Self {
        if e.chain().any(|c| c.is::<UsageError>()) { Exit::Usage } else { Exit::Failure }
    }
}

impl Exit {
    /// The process exit code.
    pub fn code(self) -> u8 {
        self as u8
    }
}

impl From<Exit> for std::process::ExitCode {
    fn from(e: Exit) -> Self {
        std::process::ExitCode::from(e.code())
    }
}

/// Parses the command line into `P`; on `--help`, `--version` or a bad command line prints
/// what clap says and returns the exit code to end with ([`Exit::Ok`] or [`Exit::Usage`]).
pub fn parse_args<P: clap::Parser>() -> Result<P, Exit> {
    P::try_parse().map_err(|e| {
        let _ = e.print();
        if e.use_stderr() { Exit::Usage } else { Exit::Ok }
    })
}

/// Runs a service with a fresh registry until a signal, on the caller's async runtime.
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

/// The whole life of a service process after its flags are parsed, for `wmwatch-<service>`
/// and `wmwatch <service>` alike: tracing, the config (`config` builds it from the flags; an
/// error is one line `<program>: ...` and [`Exit::Usage`]), a two-worker async runtime, and
/// the service until a signal ([`Exit::Ok`]) or an error (one line, [`Exit::Failure`], or
/// [`Exit::Usage`] for a [`UsageError`]).
pub fn launch<C, R, Fut>(
    program: &str,
    config: impl FnOnce() -> anyhow::Result<C>,
    run: impl FnOnce(C, SharedRegistry, Shutdown) -> Fut,
) -> Exit
where
    Fut: Future<Output = anyhow::Result<R>>,
{
    crate::telemetry::init_tracing();
    let config = match config() {
        Ok(c) => c,
        Err(e) => {
            eprintln!("{program}: {}", error_line(&e));
            return Exit::Usage;
        }
    };
    let runtime = match tokio::runtime::Builder::new_multi_thread().worker_threads(2).enable_all().build() {
        Ok(r) => r,
        Err(e) => {
            eprintln!("{program}: cannot start the async runtime: {e}");
            return Exit::Failure;
        }
    };
    match runtime.block_on(run_service(config, run)) {
        Ok(_) => Exit::Ok,
        Err(e) => {
            eprintln!("{program}: {}", error_line(&e));
            Exit::of_error(&e)
        }
    }
}

/// An error as the one line a command or service ends with: the chain of causes joined by
/// `: ` like `{e:#}`, except that a cause is left out where the message before it already ends
/// with it (an error type that writes its source into its own message, `"{file}: {source}"`,
/// would otherwise print that source twice).
pub fn error_line(e: &anyhow::Error) -> String {
    let mut line = String::new();
    for cause in e.chain() {
        let text = cause.to_string();
        if line.is_empty() {
            line = text;
        } else if !line.ends_with(&text) {
            line.push_str(": ");
            line.push_str(&text);
        }
    }
    line
}

/// Checks a service binary against the exit-code table, for each service's own test: `--help`
/// exits 0 with the usage of `name`; a config file with an unknown key exits 2 with one line
/// naming the key; an unknown flag exits 2. `scratch` is a folder for the bad config file.
#[cfg(any(test, feature = "test-support"))]
pub fn check_exit_codes(bin: &str, name: &str, scratch: &std::path::Path) {
    use std::process::{Command, Output};
    let run = |args: &[&str]| -> Output {
        Command::new(bin).args(args).env_remove("WMWATCH_CONFIG").output().unwrap_or_else(|e| panic!("run {bin}: {e}"))
    };
    let out = run(&["--help"]);
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert_eq!(out.status.code(), Some(i32::from(Exit::Ok.code())), "{name} --help: {stdout}");
    assert!(stdout.contains(&format!("Usage: {name}")), "{stdout}");

    let path = scratch.join(format!("exit-codes-{name}.toml"));
    std::fs::write(&path, "no_such_key = 1\n").unwrap_or_else(|e| panic!("write {}: {e}", path.display()));
    let out = run(&["--config", &path.display().to_string()]);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(i32::from(Exit::Usage.code())), "{name} with a bad config: {stderr}");
    assert_eq!(stderr.lines().count(), 1, "{stderr}");
    assert!(stderr.starts_with(&format!("{name}: ")) && stderr.contains("no_such_key"), "{stderr}");

    let out = run(&["--no-such-flag"]);
    assert_eq!(
        out.status.code(),
        Some(i32::from(Exit::Usage.code())),
        "{name} --no-such-flag: {}",
        String::from_utf8_lossy(&out.stderr)
    );
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_documented_codes() {
        assert_eq!([Exit::Ok.code(), Exit::Failure.code(), Exit::Usage.code()], [0, 1, 2]);
    }

    #[test]
    fn a_bad_config_is_usage_and_starts_nothing() {
        let started = std::cell::Cell::new(false);
        let code = launch(
            "demo",
            || -> anyhow::Result<()> { anyhow::bail!("bad config") },
            |(), _, _| {
                started.set(true);
                async { anyhow::Ok(()) }
            },
        );
        assert_eq!((code, started.get()), (Exit::Usage, false));
    }

    #[test]
    fn a_service_error_is_failure_and_a_clean_return_ok() {
        let failing = launch(
            "demo",
            || anyhow::Ok(()),
            |(), _, _| async { anyhow::bail!("lost the router") as anyhow::Result<()> },
        );
        assert_eq!(failing, Exit::Failure);
        let ok = launch("demo", || anyhow::Ok(()), |(), _, _| async { anyhow::Ok(()) });
        assert_eq!(ok, Exit::Ok);
    }

    #[test]
    fn a_usage_error_of_a_running_service_is_usage_under_context_too() {
        use anyhow::Context;
        let locked = || -> anyhow::Result<()> {
            Err(UsageError("locked by another instance".into())).context("journal /var/lib/x")
        };
        let e = locked().unwrap_err();
        assert_eq!(Exit::of_error(&e), Exit::Usage);
        assert_eq!(format!("{e:#}"), "journal /var/lib/x: locked by another instance");
        assert_eq!(error_line(&e), "journal /var/lib/x: locked by another instance");
        assert_eq!(Exit::of_error(&anyhow::anyhow!("lost the router")), Exit::Failure);
        let code = launch("demo", || anyhow::Ok(()), |(), _, _| async move { locked() });
        assert_eq!(code, Exit::Usage);
    }

    #[test]
    fn a_source_written_into_its_message_is_printed_once() {
        #[derive(Debug, thiserror::Error)]
        #[error("meta/info.json: {source}")]
        struct Bad {
            source: std::io::Error,
        }
        let e = anyhow::Error::new(Bad { source: std::io::Error::other("key must be a string") });
        assert_eq!(format!("{e:#}"), "meta/info.json: key must be a string: key must be a string");
        assert_eq!(error_line(&e), "meta/info.json: key must be a string");
        let chained = anyhow::anyhow!("cannot start").context("wmwatch-x");
        assert_eq!(error_line(&chained), "wmwatch-x: cannot start");
    }
}
