//! wmwatch on one host: what `wmwatch run` and `wmwatch load` do between parsing their flags and
//! printing their summaries.
//!
//! - [`run`]: the main job. Each stage (ingest, tokenizer, scorer, alerter) is this executable's
//!   service subcommand in its own process, supervised ([`stage`]); the frames and latents are
//!   watched through shared memory ([`watch`]); the alarms arrive over Zenoh and are judged
//!   against the run's fault plan ([`fault_plan`], [`summary`]).
//! - [`inspect`]: `wmwatch frames`, what arrives on a fleet's shared-memory frame path.
//! - [`load`]: N synthetic robots through every stage for each N of a sweep, and what the
//!   pipeline sustains.
//!
//! The stages are started from [`std::env::current_exe`]: the `wmwatch` binary, whose service
//! subcommands are the stages' own binaries' launchers.

pub mod fault_plan;
pub mod inspect;
pub mod load;
pub mod run;
pub mod stage;
pub mod summary;
pub mod watch;

/// The `q` quantile of sorted values (nearest rank; NaN when empty).
pub fn pct(sorted: &[f64], q: f64) -> f64 {
    if sorted.is_empty() { f64::NAN } else { sorted[((sorted.len() - 1) as f64 * q).round() as usize] }
}

#[cfg(test)]
mod tests {
    #[test]
    fn quantiles_are_nearest_rank() {
        let v = [1.0, 2.0, 3.0, 4.0, 5.0];
        assert_eq!(super::pct(&v, 0.5), 3.0);
        assert_eq!(super::pct(&v, 1.0), 5.0);
        assert_eq!(super::pct(&v, 0.0), 1.0);
        assert!(super::pct(&[], 0.5).is_nan());
    }
}
