//! Tracing set-up: the one place a process initialises logging.

use tracing_subscriber::EnvFilter;

/// Initialises `tracing` to stderr. `RUST_LOG` overrides the default (`info`). Also quiets
/// iceoryx2's own logger to errors unless `IOX2_LOG_LEVEL` says otherwise (it otherwise warns
/// about a missing config file in every process). Safe to call more than once.
pub fn init_tracing() {
    let filter = EnvFilter::try_from_default_env()
        .unwrap_or_else(|_| EnvFilter::new("info,zenoh=error,zenoh_transport=error,zenoh_link_tcp=error"));
    let ansi = std::io::IsTerminal::is_terminal(&std::io::stderr());
    let _ = tracing_subscriber::fmt().with_env_filter(filter).with_ansi(ansi).with_writer(std::io::stderr).try_init();
    quiet_iceoryx2();
}

/// Sets iceoryx2's log level to `Error` unless `IOX2_LOG_LEVEL` is set.
pub fn quiet_iceoryx2() {
    iceoryx2::prelude::set_log_level_from_env_or(iceoryx2::prelude::LogLevel::Error);
}
