//! Measure the scripted expert over many seeds and each fault's effect.
//!
//! `cargo run --release -p wmwatch-sim --example expert_success -- [--seeds N] [--fps F]
//! [--steps N] [--size PX] [--onset K] [--no-faults] [--verbose]`
//!
//! Prints the nominal success rate (coverage > 0.95 at some step within the episode, and at the
//! last step), the mean steps to success, and for every fault mode the same numbers with the mean
//! slide of the T after contact ends (nominal vs faulty).

#![allow(clippy::unwrap_used)] // an example: a failed unwrap stops a run nobody serves

use wmwatch_sim::{SimConfig, all_faults, fault_effects, first_success, run_episode};

fn main() {
    let mut seeds = 100u64;
    let mut cfg = SimConfig::default();
    let mut onset = 0u32;
    let (mut faults, mut verbose) = (true, false);
    let mut args = std::env::args().skip(1);
    while let Some(a) = args.next() {
        let mut value = || args.next().unwrap_or_else(|| panic!("{a} needs a value"));
        match a.as_str() {
            "--seeds" => seeds = value().parse().expect("--seeds N"),
            "--fps" => cfg.fps = value().parse().expect("--fps F"),
            "--steps" => cfg.steps = value().parse().expect("--steps N"),
            "--size" => cfg.image_size = value().parse().expect("--size PX"),
            "--onset" => onset = value().parse().expect("--onset K"),
            "--no-faults" => faults = false,
            "--verbose" => verbose = true,
            other => panic!("unknown argument {other}"),
        }
    }

    let start = std::time::Instant::now();
    let (mut ok, mut ok_final, mut steps) = (0u32, 0u32, 0u64);
    for seed in 0..seeds {
        let records = run_episode(&SimConfig { seed, ..cfg.clone() }).expect("valid config");
        let first = first_success(&records);
        let last = records.last().map_or(0.0, |r| r.coverage);
        if let Some(s) = first {
            ok += 1;
            steps += u64::from(s) + 1;
        }
        ok_final += u32::from(last > 0.95);
        if verbose {
            let max = records.iter().map(|r| r.coverage).fold(0.0f32, f32::max);
            println!("seed {seed:3}: first success {first:?}, final coverage {last:.3}, max {max:.3}");
        }
    }
    let secs = start.elapsed().as_secs_f64();
    println!(
        "expert: {ok}/{seeds} succeeded ({:.1}%), {ok_final}/{seeds} at the last step; mean steps to success {:.1}; \
         {:.0} steps/s with {} px frames",
        100.0 * f64::from(ok) / seeds as f64,
        steps as f64 / f64::from(ok.max(1)),
        (seeds * u64::from(cfg.steps)) as f64 / secs,
        cfg.image_size,
    );
    if !faults {
        return;
    }
    println!(
        "\n{:<16} {:>8} {:>8} {:>10} {:>9} {:>12} {:>8}",
        "fault", "success", "final", "steps", "coverage", "slide", "events"
    );
    let effects = fault_effects(&cfg, 0..seeds, &all_faults(onset)).expect("valid config");
    for e in effects {
        let name = e.fault.map_or("nominal".to_owned(), |f| f.mode.to_string());
        println!(
            "{name:<16} {:>7.1}% {:>7.1}% {:>10.1} {:>9.3} {:>12.2} {:>8}",
            100.0 * e.success_rate,
            100.0 * e.final_success_rate,
            e.mean_steps_to_success,
            e.mean_final_coverage,
            e.mean_post_contact_travel,
            e.release_events
        );
    }
}
