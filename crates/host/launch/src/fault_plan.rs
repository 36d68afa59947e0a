//! The faults of a run: which robot gets which fault when, from `--fault` flags or, for the
//! default detection run, one of the paper's faults for every robot but the first.

use std::collections::BTreeMap;

/// Faults of the default detection run, given in turn to robots `<prefix>-1`, `<prefix>-2`, ...
pub const DEMO_FAULTS: [&str; 4] = ["recolor-orange", "friction-zero", "recolor-green", "friction-half"];

/// When the default plan's faults start, in seconds.
pub const DEMO_ONSET_S: f64 = 10.0;

/// One robot's fault in this run.
#[derive(Debug, Clone, PartialEq)]
pub struct PlannedFault {
    /// The fault mode's name (`recolor-orange`, ...).
    pub mode: String,
    /// Seconds into the robot's stream at which it starts (and stays on in later episodes).
    pub at_seconds: f64,
}

/// The default detection run's `--fault` flags: robot `i >= 1` of `robots` gets
/// `DEMO_FAULTS[(i - 1) % 4]` at [`DEMO_ONSET_S`]; robot 0 stays nominal.
pub fn demo_faults(prefix: &str, robots: usize) -> Vec<String> {
    (1..robots).map(|i| format!("{prefix}-{i}={}@{DEMO_ONSET_S}", DEMO_FAULTS[(i - 1) % DEMO_FAULTS.len()])).collect()
}

/// Each robot's fault from `--fault` flags (`[ROBOT=]MODE[@SECONDS]`, the ingest's syntax): one
/// without a robot goes to every robot `<prefix>-0 .. <prefix>-<robots - 1>`; a later flag for
/// the same robot replaces an earlier one, as in the ingest.
pub fn plan(flags: &[String], prefix: &str, robots: usize) -> anyhow::Result<BTreeMap<String, PlannedFault>> {
    let mut out = BTreeMap::new();
    for f in flags {
        let (robot, fault) = wmwatch_ingest::cli::parse_robot_fault(f)?;
        let fault = PlannedFault { mode: fault.mode.to_string(), at_seconds: fault.at_seconds };
        match robot {
            Some(r) => {
                out.insert(r.to_string(), fault);
            }
            None => out.extend((0..robots).map(|i| (format!("{prefix}-{i}"), fault.clone()))),
        }
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_demo_plan_leaves_the_first_robot_nominal_and_cycles_the_faults() {
        let flags = demo_faults("pusht", 6);
        assert_eq!(flags.len(), 5);
        assert_eq!(flags[0], "pusht-1=recolor-orange@10");
        assert_eq!(flags[4], "pusht-5=recolor-orange@10");
        let p = plan(&flags, "pusht", 6).unwrap();
        assert!(!p.contains_key("pusht-0"));
        assert_eq!(p["pusht-2"], PlannedFault { mode: "friction-zero".into(), at_seconds: 10.0 });
        assert!(demo_faults("pusht", 1).is_empty());
    }

    #[test]
    fn a_fault_without_robot_goes_to_every_robot_and_a_later_flag_wins() {
        let flags = ["camera-blackout@3".to_string(), "r-1=recolor-green@5".to_string()];
        let p = plan(&flags, "r", 3).unwrap();
        assert_eq!(p.len(), 3);
        assert_eq!(p["r-0"].mode, "camera-blackout");
        assert_eq!(p["r-0"].at_seconds, 3.0);
        assert_eq!(p["r-1"], PlannedFault { mode: "recolor-green".into(), at_seconds: 5.0 });
    }

    #[test]
    fn a_bad_flag_names_itself() {
        let e = plan(&["r-1=no-such-fault".to_string()], "r", 2).unwrap_err();
        assert!(format!("{e:#}").contains("no-such-fault"), "{e:#}");
        let e = plan(&["blackout@soon".to_string()], "r", 2).unwrap_err();
        assert!(format!("{e:#}").contains("soon"), "{e:#}");
    }
}
