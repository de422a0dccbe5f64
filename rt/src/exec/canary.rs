//! Sleep canary: the rt executor's timing baseline measured *during* the mission.
//!
//! Issue 6 asks for tick lateness "within 2x of a bare sleep loop". A bare loop measured before
//! the mission samples the machine's load at one moment (on a shared CI box that may be quiet
//! for 2 s and then busy for the 2-minute mission, or the reverse), so the ratio compares two
//! different machines. The canary is the same [`Executor`] (same rate, same [`SkipPolicy`]) with
//! an empty tick body on a sibling thread with the rt thread's priority and CPU, running for the
//! whole mission: its lateness is what the OS alone costs under exactly the load the rt thread
//! saw, and whatever the rt tick's own work adds shows up as the difference.

use super::{Executor, Histogram, SkipPolicy, TickBody, TickControl};
use hal::Clock;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;

/// Tick body that does nothing until `stop` is raised.
struct IdleUntil<'a> {
    stop: &'a AtomicBool,
}

impl TickBody for IdleUntil<'_> {
    fn tick(&mut self, _now: Duration, _k: u64) -> TickControl {
        if self.stop.load(Ordering::Relaxed) {
            TickControl::Stop
        } else {
            TickControl::Continue
        }
    }
}

/// Runs an idle executor at `rate_hz` with `policy` on the calling thread until `stop` is set,
/// starting half a period after the call so that its wake-ups fall between the rt thread's when
/// both start together (a pinned canary then never waits behind a tick on the same CPU).
/// Returns the lateness histogram and the number of ticks it ran.
pub fn run_sleep_canary(
    clock: &dyn Clock,
    rate_hz: f64,
    policy: SkipPolicy,
    stop: &AtomicBool,
) -> (Histogram, u64) {
    let mut ex = Executor::new(clock, rate_hz, policy);
    clock.sleep_until(clock.now() + ex.period() / 2);
    ex.run(&mut IdleUntil { stop });
    (ex.stats.lateness, ex.stats.ticks)
}

#[cfg(test)]
mod tests {
    use super::*;
    use hal::RealClock;
    use std::sync::Arc;

    #[test]
    fn canary_runs_at_the_rate_until_stopped() {
        let clock = RealClock::new();
        let stop = Arc::new(AtomicBool::new(false));
        let s2 = stop.clone();
        let c2 = clock.clone();
        let h =
            std::thread::spawn(move || run_sleep_canary(&c2, 500.0, SkipPolicy::SkipMissed, &s2));
        std::thread::sleep(Duration::from_millis(300));
        stop.store(true, Ordering::Relaxed);
        let (lat, ticks) = h.join().unwrap();
        // 300 ms at 2 ms: ~150 wake-ups; a loaded machine may skip some, none may be invented.
        assert!(ticks > 20 && ticks <= 160, "ticks {ticks}");
        assert_eq!(lat.count(), ticks);
    }
}
