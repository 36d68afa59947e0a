//! What each fault does to the episode, in numbers a CLI can print: success, coverage, and how
//! far the T slides once the agent lets go of it.
//!
//! The slide after contact ends is the friction faults' signature: with the table's friction
//! (the T's damping) halved the T slides about twice as far, with none it slides until the agent
//! or a wall stops it. Images are rendered as in any episode so the numbers describe the same
//! runs a data set would hold.

use std::ops::Range;

use serde::{Deserialize, Serialize};

use crate::episode::{Episode, SimConfig, SimConfigError, StepRecord};
use crate::fault::{FaultMode, FaultSpec};
use crate::geometry::Placement;

/// Coverage above which an episode counts as a success (gym-pusht's threshold).
pub const SUCCESS_COVERAGE: f32 = 0.95;

/// Run a whole episode of `cfg.steps` steps and keep the records (frames are rendered and dropped).
pub fn run_episode(cfg: &SimConfig) -> Result<Vec<StepRecord>, SimConfigError> {
    let mut ep = Episode::new(cfg.clone())?;
    let mut frame = vec![0; ep.frame_len()];
    Ok((0..cfg.steps).map(|_| ep.step(&mut frame)).collect())
}

/// The first step whose coverage is above [`SUCCESS_COVERAGE`].
pub fn first_success(records: &[StepRecord]) -> Option<u32> {
    records.iter().find(|r| r.coverage > SUCCESS_COVERAGE).map(|r| r.step)
}

/// How far the T's centre of mass travels after each time contact ends: from the last step with
/// contact to `window` steps later, or to the next contact if that comes first.
pub fn post_contact_travel(records: &[StepRecord], window: usize) -> Vec<f32> {
    let com = |r: &StepRecord| Placement::new(r.t_pose).com();
    let mut out = Vec::new();
    for k in 1..records.len() {
        if !records[k - 1].contact || records[k].contact {
            continue;
        }
        let end = (k..records.len().min(k + window))
            .find(|&j| records[j].contact)
            .unwrap_or(records.len().min(k + window) - 1);
        let end = if records[end].contact { end - 1 } else { end };
        out.push((com(&records[end]) - com(&records[k - 1])).length());
    }
    out
}

/// [`fault_effects`] with the faults shared out over `threads` scoped threads, in the order of
/// `faults`.
pub fn fault_effects_parallel(
    base: &SimConfig,
    seeds: Range<u64>,
    faults: &[Option<FaultSpec>],
    threads: usize,
) -> Result<Vec<FaultEffect>, SimConfigError> {
    let chunk = faults.len().div_ceil(threads.max(1)).max(1);
    let rows: Vec<_> = std::thread::scope(|s| {
        let handles: Vec<_> = faults.chunks(chunk).map(|c| s.spawn(|| fault_effects(base, seeds.clone(), c))).collect();
        handles.into_iter().map(|h| h.join().expect("a fault's episodes do not panic")).collect()
    });
    Ok(rows.into_iter().collect::<Result<Vec<_>, _>>()?.into_iter().flatten().collect())
}

/// The table `wmwatch sim check` prints: one row per fault (nominal first, as
/// [`all_faults`] orders them), then the expert's success rate on the nominal row.
pub fn effects_table(rows: &[FaultEffect], steps: u32) -> String {
    let mut out = format!(
        "{:<16} {:>9} {:>10} {:>13} {:>15} {:>22}\n",
        "mode", "success", "at end", "mean steps", "final coverage", "T travel 1 s after push"
    );
    for r in rows {
        let name = r.fault.map_or("nominal", |f| f.mode.name());
        let steps =
            if r.mean_steps_to_success.is_finite() { format!("{:.1}", r.mean_steps_to_success) } else { "-".into() };
        out.push_str(&format!(
            "{name:<16} {:>8.1}% {:>9.1}% {steps:>13} {:>15.3} {:>16.1} units ({} releases)\n",
            100.0 * r.success_rate,
            100.0 * r.final_success_rate,
            r.mean_final_coverage,
            r.mean_post_contact_travel,
            r.release_events
        ));
    }
    if let Some(nominal) = rows.iter().find(|r| r.fault.is_none()) {
        out.push_str(&format!(
            "\nexpert: {:.1}% of {} nominal episodes reach coverage > {SUCCESS_COVERAGE} within {steps} steps (target >= 90%)\n",
            100.0 * nominal.success_rate,
            nominal.episodes,
        ));
    }
    out
}

/// One fault's effect over a set of seeds.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct FaultEffect {
    /// The fault, or `None` for nominal episodes.
    pub fault: Option<FaultSpec>,
    /// Episodes run.
    pub episodes: u32,
    /// Fraction of episodes whose coverage went above [`SUCCESS_COVERAGE`] at some step.
    pub success_rate: f32,
    /// Fraction of episodes whose coverage was above [`SUCCESS_COVERAGE`] at the last step.
    pub final_success_rate: f32,
    /// Mean first success step over the successful episodes (NaN if none).
    pub mean_steps_to_success: f32,
    /// Mean coverage at the last step.
    pub mean_final_coverage: f32,
    /// Mean travel of the T's centre of mass over the second after contact ends (see
    /// [`post_contact_travel`]), in workspace units (NaN if contact never ended).
    pub mean_post_contact_travel: f32,
    /// How many contact-end events that mean is over.
    pub release_events: u32,
}

/// Run `base` for every seed in `seeds` under each of `faults` (`None` = nominal; `base.fault`
/// is replaced) and summarise each.
pub fn fault_effects(
    base: &SimConfig,
    seeds: Range<u64>,
    faults: &[Option<FaultSpec>],
) -> Result<Vec<FaultEffect>, SimConfigError> {
    let window = base.fps.round().max(1.0) as usize;
    faults
        .iter()
        .map(|&fault| {
            let (mut n, mut succ, mut fin, mut steps, mut cov) = (0u32, 0u32, 0u32, 0u64, 0.0f64);
            let mut travel = Vec::new();
            for seed in seeds.clone() {
                let records = run_episode(&SimConfig { seed, fault, ..base.clone() })?;
                n += 1;
                if let Some(s) = first_success(&records) {
                    succ += 1;
                    steps += u64::from(s) + 1;
                }
                let last = records.last().map_or(0.0, |r| r.coverage);
                fin += u32::from(last > SUCCESS_COVERAGE);
                cov += f64::from(last);
                travel.extend(post_contact_travel(&records, window));
            }
            let mean = |s: f64, k: usize| if k == 0 { f32::NAN } else { (s / k as f64) as f32 };
            Ok(FaultEffect {
                fault,
                episodes: n,
                success_rate: mean(f64::from(succ), n as usize),
                final_success_rate: mean(f64::from(fin), n as usize),
                mean_steps_to_success: mean(steps as f64, succ as usize),
                mean_final_coverage: mean(cov, n as usize),
                mean_post_contact_travel: mean(travel.iter().map(|&t| f64::from(t)).sum(), travel.len()),
                release_events: travel.len() as u32,
            })
        })
        .collect()
}

/// Nominal plus every fault mode at its default strength from `onset_step`: the input to
/// [`fault_effects`] for a full table.
pub fn all_faults(onset_step: u32) -> Vec<Option<FaultSpec>> {
    std::iter::once(None).chain(FaultMode::ALL.iter().map(|&m| Some(FaultSpec::new(m, onset_step)))).collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn record(step: u32, x: f32, contact: bool) -> StepRecord {
        StepRecord {
            step,
            state: [0.0; 2],
            action: [0.0; 2],
            t_pose: [x, 100.0, 0.0],
            coverage: 0.0,
            contact,
            fault_active: false,
        }
    }

    #[test]
    fn travel_is_measured_from_the_last_contact_to_the_window_or_the_next_contact() {
        let xs = [0.0, 5.0, 9.0, 12.0, 14.0, 15.0, 15.0, 20.0];
        let contact = [true, true, false, false, false, false, true, true];
        let rs: Vec<_> = (0..8).map(|k| record(k as u32, xs[k], contact[k])).collect();
        // Contact ends after step 1 (x = 5); with a window of 3 it runs to step 4 (x = 14).
        assert_eq!(post_contact_travel(&rs, 3), vec![9.0]);
        // With a long window it stops at step 5, before the next contact (x = 15).
        assert_eq!(post_contact_travel(&rs, 20), vec![10.0]);
    }

    #[test]
    fn the_parallel_effects_are_the_sequential_ones_in_order() {
        let base = SimConfig { steps: 30, image_size: 64, ..SimConfig::default() };
        let faults =
            [None, Some(FaultSpec::new(FaultMode::FrictionZero, 5)), Some(FaultSpec::new(FaultMode::RecolorGreen, 5))];
        let seq = fault_effects(&base, 0..2, &faults).unwrap();
        for threads in [1, 2, 5] {
            // Debug forms: a mean over no successes is NaN, which `==` never equals.
            assert_eq!(
                format!("{:?}", fault_effects_parallel(&base, 0..2, &faults, threads).unwrap()),
                format!("{seq:?}")
            );
        }
        let table = effects_table(&seq, base.steps);
        let modes: Vec<&str> = table.lines().skip(1).take(3).map(|l| l.split_whitespace().next().unwrap()).collect();
        assert_eq!(modes, ["nominal", "friction-zero", "recolor-green"]);
        assert!(table.contains("nominal episodes reach coverage > 0.95 within 30 steps"), "{table}");
    }
}
