//! Process clocks: real (monotonic) and virtual (advanced explicitly, for fast deterministic runs).

use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

/// Monotonic time since the process (clock) started.
pub trait Clock: Send + Sync {
    fn now(&self) -> Duration;
    /// Sleeps until the absolute time `t` (returns at once if `t` is past). The virtual clock
    /// jumps to `t` instead of sleeping.
    fn sleep_until(&self, t: Duration);
    fn is_virtual(&self) -> bool;
}

/// Wall-clock `Instant` based clock.
#[derive(Clone, Debug)]
pub struct RealClock {
    origin: Instant,
}

impl RealClock {
    pub fn new() -> Self {
        RealClock {
            origin: Instant::now(),
        }
    }
}

impl Default for RealClock {
    fn default() -> Self {
        Self::new()
    }
}

impl Clock for RealClock {
    fn now(&self) -> Duration {
        self.origin.elapsed()
    }
    fn sleep_until(&self, t: Duration) {
        let now = self.now();
        if t > now {
            std::thread::sleep(t - now);
        }
    }
    fn is_virtual(&self) -> bool {
        false
    }
}

/// A clock that only moves when told to; cheap to clone and share (`Arc` inside).
#[derive(Clone, Debug, Default)]
pub struct VirtualClock {
    nanos: Arc<AtomicU64>,
}

impl VirtualClock {
    pub fn new() -> Self {
        Self::default()
    }
    /// Moves time forward to `t` (never backwards).
    pub fn advance_to(&self, t: Duration) {
        self.nanos.fetch_max(t.as_nanos() as u64, Ordering::AcqRel);
    }
    pub fn advance_by(&self, d: Duration) {
        self.nanos.fetch_add(d.as_nanos() as u64, Ordering::AcqRel);
    }
}

impl Clock for VirtualClock {
    fn now(&self) -> Duration {
        Duration::from_nanos(self.nanos.load(Ordering::Acquire))
    }
    fn sleep_until(&self, t: Duration) {
        self.advance_to(t);
    }
    fn is_virtual(&self) -> bool {
        true
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn virtual_clock_jumps_and_never_goes_back() {
        let c = VirtualClock::new();
        c.sleep_until(Duration::from_millis(5));
        assert_eq!(c.now(), Duration::from_millis(5));
        c.advance_to(Duration::from_millis(1));
        assert_eq!(c.now(), Duration::from_millis(5));
        c.advance_by(Duration::from_millis(1));
        assert_eq!(c.now(), Duration::from_millis(6));
    }
}
