//! Runtime glue shared by every wmwatch process: shutdown, tracing, metrics, configuration
//! layering, the Zenoh session, readiness, the clock. The shared-memory transport is
//! `wmwatch-shm`.
//!
//! Algorithms do not live here; this crate only moves data and reports on it.

pub mod config;
pub mod exposition;
pub mod log_limit;
pub mod metrics;
pub mod procstat;
pub mod ready;
pub mod service;
pub mod shutdown;
pub mod supervise;
pub mod telemetry;
pub mod zenoh_session;

pub use metrics::SharedRegistry;
pub use shutdown::Shutdown;

/// Nanoseconds since the Unix epoch (CLOCK_REALTIME).
pub fn unix_time_ns() -> u64 {
    std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).map(|d| d.as_nanos() as u64).unwrap_or(0)
}

/// Nanoseconds of CLOCK_MONOTONIC: comparable between processes of one host.
pub fn monotonic_ns() -> u64 {
    let ts = rustix::time::clock_gettime(rustix::time::ClockId::Monotonic);
    ts.tv_sec as u64 * 1_000_000_000 + ts.tv_nsec as u64
}
