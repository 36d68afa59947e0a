//! Tracing set-up: the one place a process initialises logging.

use tracing_subscriber::EnvFilter;

/// Initialises `tracing` to stderr. `RUST_LOG` overrides the default (`info`). Safe to call
/// more than once. (iceoryx2's own logger is quieted by `wmwatch_shm::node`.)
pub fn init_tracing() {
    let filter = EnvFilter::try_from_default_env()
        .unwrap_or_else(|_| EnvFilter::new("info,zenoh=error,zenoh_transport=error,zenoh_link_tcp=error"));
    let ansi = std::io::IsTerminal::is_terminal(&std::io::stderr());
    let _ = tracing_subscriber::fmt().with_env_filter(filter).with_ansi(ansi).with_writer(std::io::stderr).try_init();
}
