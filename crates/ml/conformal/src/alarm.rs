//! When an alarm is raised and cleared: one state machine for the live alerter and the offline
//! evaluation, so that an alarm counted in a report is an alarm an operator would have seen.
//!
//! An alarm is raised the first time the detection statistic exceeds its threshold and cleared
//! once the statistic has stayed at or below it for a hold time; only then can the next
//! exceedance raise a new alarm. The hold keeps a statistic that hovers at the threshold from
//! raising an alarm every other step.

/// What one step did to an alarm.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum AlarmChange {
    /// The statistic went above the threshold with no alarm open.
    Raised,
    /// The statistic stayed at or below the threshold for the hold time.
    Cleared,
}

/// One robot's alarm state for one rule and episode.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct AlarmState {
    alarmed: bool,
    /// Time since which the statistic has been at or below the threshold, while alarmed.
    below_since_ns: Option<u64>,
}

impl AlarmState {
    /// No alarm open.
    pub fn new() -> Self {
        Self::default()
    }

    /// An alarm open (reopened from a journal after a restart).
    pub fn open() -> Self {
        Self { alarmed: true, below_since_ns: None }
    }

    /// Whether an alarm is open.
    pub fn is_alarmed(&self) -> bool {
        self.alarmed
    }

    /// Takes one step at `time_ns`: whether the statistic exceeded the threshold, and the hold
    /// before a clear. Returns the change it makes, if any.
    pub fn update(&mut self, exceeded: bool, time_ns: u64, clear_after_ns: u64) -> Option<AlarmChange> {
        if exceeded {
            self.below_since_ns = None;
            if !self.alarmed {
                self.alarmed = true;
                return Some(AlarmChange::Raised);
            }
        } else if self.alarmed {
            let since = *self.below_since_ns.get_or_insert(time_ns);
            if time_ns.saturating_sub(since) >= clear_after_ns {
                *self = Self::new();
                return Some(AlarmChange::Cleared);
            }
        }
        None
    }
}

/// The steps at which alarms are raised over one episode's statistic, stepped at `fps` from an
/// empty state (the offline form of the alerter's per-episode state; `NaN` never exceeds).
pub fn raised_at(statistic: &[f64], threshold: f64, fps: f64, clear_after_s: f64) -> Vec<usize> {
    let step_ns = 1e9 / fps;
    let hold = (clear_after_s.max(0.0) * 1e9).round() as u64;
    let mut state = AlarmState::new();
    statistic
        .iter()
        .enumerate()
        .filter_map(|(t, &v)| {
            let at = (t as f64 * step_ns).round() as u64;
            (state.update(crate::flagged(v, threshold), at, hold) == Some(AlarmChange::Raised)).then_some(t)
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn raised_once_cleared_after_the_hold_then_raised_again() {
        // Threshold 1; 10 steps a second, hold 0.3 s: below from step 3 (0.3 s), cleared at step
        // 6 (0.6 s), raised again at 7.
        let s = [0.5, 2.0, 3.0, 0.5, 0.5, 0.5, 0.5, 2.0, 0.5];
        assert_eq!(raised_at(&s, 1.0, 10.0, 0.3), vec![1, 7]);
        // A dip shorter than the hold does not clear: one alarm.
        assert_eq!(raised_at(&[2.0, 0.5, 0.5, 2.0], 1.0, 10.0, 0.3), vec![0]);
        // At the threshold is not above it; NaN never exceeds.
        assert_eq!(raised_at(&[1.0, f64::NAN, 1.0], 1.0, 10.0, 0.0), Vec::<usize>::new());
        let mut st = AlarmState::open();
        assert!(st.is_alarmed());
        assert_eq!(st.update(false, 0, 0), Some(AlarmChange::Cleared));
        assert_eq!(st.update(true, 1, 0), Some(AlarmChange::Raised));
        assert_eq!(st.update(true, 2, 0), None);
    }
}
