//! Reconnect back-off: the wait before each attempt doubles up to a maximum, and starts again
//! from the initial wait once a connection has been healthy for a while.

use std::time::Duration;

/// Doubling back-off between `initial` and `max`.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Backoff {
    initial: Duration,
    max: Duration,
    next: Duration,
}

impl Backoff {
    /// Starts at `initial`, doubling to at most `max` (at least `initial`).
    pub fn new(initial: Duration, max: Duration) -> Self {
        Self { initial, max: max.max(initial), next: initial }
    }

    /// The wait before the next attempt, after a failure; the one after it doubles.
    pub fn failed(&mut self) -> Duration {
        let wait = self.next;
        self.next = self.next.saturating_mul(2).min(self.max);
        wait
    }

    /// The source has been healthy: the next failure waits `initial` again.
    pub fn reset(&mut self) {
        self.next = self.initial;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn waits_double_to_the_maximum_and_reset_after_health() {
        let ms = Duration::from_millis;
        let mut b = Backoff::new(ms(250), ms(1800));
        let waits: Vec<_> = (0..6).map(|_| b.failed()).collect();
        assert_eq!(waits, [ms(250), ms(500), ms(1000), ms(1800), ms(1800), ms(1800)]);
        b.reset();
        assert_eq!((b.failed(), b.failed()), (ms(250), ms(500)));
        // A maximum below the initial wait is the initial wait.
        let mut b = Backoff::new(ms(300), ms(100));
        assert_eq!((b.failed(), b.failed()), (ms(300), ms(300)));
    }
}
