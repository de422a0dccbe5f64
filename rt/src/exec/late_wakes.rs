//! Late wake-ups kept with their times, so that a timing audit can tell a stall of the machine
//! from a stall of the tick (issue 6 "Timing"; `phenotool audit`).
//!
//! The lateness histogram says *how many* ticks woke late, not *when*. When the host takes a
//! virtual machine's CPUs (hypervisor steal) every thread of the process is held and released
//! together: the rt thread and the sleep canary (`super::canary`) then both wake late, at the same
//! moment. Keeping each late wake's deadline and lateness lets the audit match the two.
//!
//! Fixed capacity, allocated when the executor is made (before its loop): recording is an array
//! store (no allocation, no lock). The first `capacity` late wakes are kept; the rest are only
//! counted in [`LateWakes::total`].

use std::time::Duration;

/// How many late wakes of the rt thread are kept with their times (by default).
pub const LATE_WAKES_CAP: usize = 64;

/// How many late wakes the sleep canary keeps: it lists wakes down to a fifth of the rt
/// threshold (the audit needs the canary's smaller delays too: a stall that ends just after a
/// canary deadline delays it only a little), so it sees many more on a noisy machine.
pub const CANARY_LATE_WAKES_CAP: usize = 4096;

/// One wake-up at or after the threshold: the deadline it was scheduled for and how late it
/// came (process clock).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct LateWake {
    pub deadline: Duration,
    pub late: Duration,
}

impl LateWake {
    /// When the thread actually ran again.
    pub fn woke(&self) -> Duration {
        self.deadline + self.late
    }
}

/// Wake-ups at least `threshold` late (the first `capacity` of them, all counted).
#[derive(Clone, Debug)]
pub struct LateWakes {
    threshold: Duration,
    kept: Box<[LateWake]>,
    len: usize,
    total: u64,
}

impl Default for LateWakes {
    fn default() -> Self {
        Self::new(Duration::from_millis(1), LATE_WAKES_CAP)
    }
}

impl LateWakes {
    /// Keeps the first `capacity` wake-ups at least `threshold` late (for the rt thread the
    /// config's `executor.deadline_miss_us`). Allocates here, never in [`LateWakes::record`].
    pub fn new(threshold: Duration, capacity: usize) -> Self {
        LateWakes {
            threshold,
            kept: vec![LateWake::default(); capacity].into_boxed_slice(),
            len: 0,
            total: 0,
        }
    }

    pub fn threshold(&self) -> Duration {
        self.threshold
    }

    /// Notes a wake-up `late` after `deadline` (ignored below the threshold).
    #[inline]
    pub fn record(&mut self, deadline: Duration, late: Duration) {
        if late < self.threshold {
            return;
        }
        self.total += 1;
        if self.len < self.kept.len() {
            self.kept[self.len] = LateWake { deadline, late };
            self.len += 1;
        }
    }

    /// The kept late wakes, in time order.
    pub fn kept(&self) -> &[LateWake] {
        &self.kept[..self.len]
    }

    /// Every late wake seen (kept or not).
    pub fn total(&self) -> u64 {
        self.total
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const MS: Duration = Duration::from_millis(1);

    #[test]
    fn keeps_only_wakes_at_or_over_the_threshold() {
        let mut w = LateWakes::new(MS, LATE_WAKES_CAP);
        w.record(2 * MS, MS - Duration::from_nanos(1));
        w.record(4 * MS, MS);
        w.record(6 * MS, 18 * MS);
        assert_eq!(w.total(), 2);
        assert_eq!(w.kept().len(), 2);
        assert_eq!(w.kept()[1].woke(), 24 * MS);
    }

    #[test]
    fn counts_past_its_capacity_without_growing() {
        let mut w = LateWakes::new(MS, LATE_WAKES_CAP);
        for k in 0..(LATE_WAKES_CAP as u32 + 10) {
            w.record(k * 2 * MS, 2 * MS);
        }
        assert_eq!(w.kept().len(), LATE_WAKES_CAP);
        assert_eq!(w.total(), LATE_WAKES_CAP as u64 + 10);
        assert_eq!(
            w.kept()[0].deadline,
            Duration::ZERO,
            "the first ones are kept"
        );
    }
}
