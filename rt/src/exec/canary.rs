//! Sleep canary: the rt executor's timing baseline measured *during* the mission.
//!
//! Issue 6 asks for tick lateness "within 2x of a bare sleep loop". A bare loop measured before
//! the mission samples the machine's load at one moment (on a shared CI box that may be quiet
//! for 2 s and then busy for the 2-minute mission, or the reverse), so the ratio compares two
//! different machines. The canary is the same [`Executor`] (same rate, same [`SkipPolicy`]) with
//! a tiny fixed tick body (below) on a sibling thread on the rt thread's CPU, one SCHED_FIFO
//! level below it (so the rt thread preempts it and never waits behind it), running for the
//! whole mission: its lateness is what the OS alone costs under the load the rt thread saw, and
//! whatever the rt tick's own work adds shows up as the difference.
//!
//! Each canary tick also runs the same fixed work quantum ([`CANARY_QUANTUM_STEPS`] steps of a
//! register-only xorshift chain: no memory, no branches that depend on data). Its work time is
//! then the same instructions every tick, so the spread of the canary's work histogram — above
//! all its CPU-time tail — is what the machine adds (hypervisor steal charged to the running
//! thread, interrupts, frequency changes), not code: the audit prints it beside the rt tick's
//! work so a tail of the tick can be told apart from a tail of the machine.

use super::{Executor, Histogram, LateWakes, SkipPolicy, TickBody, TickControl};
use hal::Clock;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;

/// Steps of the canary's fixed work quantum (a few microseconds on a current x86 core,
/// comparable to the rt tick's median work).
pub const CANARY_QUANTUM_STEPS: u32 = 2048;

/// The fixed work quantum: `steps` dependent xorshift64 steps on a register.
#[inline(never)]
pub fn work_quantum(steps: u32) -> u64 {
    let mut x = std::hint::black_box(0x9E37_79B9_7F4A_7C15u64);
    for _ in 0..steps {
        x ^= x << 13;
        x ^= x >> 7;
        x ^= x << 17;
    }
    std::hint::black_box(x)
}

/// Tick body that runs the fixed work quantum until `stop` is raised.
struct FixedWorkUntil<'a> {
    stop: &'a AtomicBool,
}

impl TickBody for FixedWorkUntil<'_> {
    fn tick(&mut self, _now: Duration, _k: u64) -> TickControl {
        // The quantum first, so that every timed tick, the stopping one included, is the same.
        work_quantum(CANARY_QUANTUM_STEPS);
        if self.stop.load(Ordering::Relaxed) {
            TickControl::Stop
        } else {
            TickControl::Continue
        }
    }
}

/// What the canary measured.
#[derive(Clone, Debug, Default)]
pub struct CanaryStats {
    pub ticks: u64,
    /// Wake-up lateness (the relative timing gate's baseline).
    pub lateness: Histogram,
    /// Wall time of the fixed quantum.
    pub work: Histogram,
    /// Thread CPU time of the fixed quantum (empty where that clock is unavailable).
    pub work_cpu: Histogram,
    /// The canary's own late wake-ups with their times (matched against the rt thread's by
    /// the audit: both released at once is the machine, not the tick).
    pub late_wakes: LateWakes,
}

/// Runs the canary executor (fixed work quantum per tick) at `rate_hz` with `policy` on the
/// calling thread until `stop` is set, starting half a period after the call so that its
/// wake-ups fall between the rt thread's when both start together (a pinned canary then never
/// waits behind a tick on the same CPU). Wake-ups at least `late_wake` late are kept with
/// their times (the first [`super::late_wakes::CANARY_LATE_WAKES_CAP`]).
pub fn run_sleep_canary(
    clock: &dyn Clock,
    rate_hz: f64,
    policy: SkipPolicy,
    late_wake: Duration,
    stop: &AtomicBool,
) -> CanaryStats {
    let mut ex = Executor::new(clock, rate_hz, policy)
        .with_late_wakes(late_wake, super::late_wakes::CANARY_LATE_WAKES_CAP);
    clock.sleep_until(clock.now() + ex.period() / 2);
    ex.run(&mut FixedWorkUntil { stop });
    CanaryStats {
        ticks: ex.stats.ticks,
        lateness: ex.stats.lateness,
        work: ex.stats.work,
        work_cpu: ex.stats.work_cpu,
        late_wakes: ex.stats.late_wakes,
    }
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
        let h = std::thread::spawn(move || {
            run_sleep_canary(
                &c2,
                500.0,
                SkipPolicy::SkipMissed,
                Duration::from_millis(1),
                &s2,
            )
        });
        std::thread::sleep(Duration::from_millis(300));
        stop.store(true, Ordering::Relaxed);
        let c = h.join().unwrap();
        let ticks = c.ticks;
        // 300 ms at 2 ms: ~150 wake-ups; a loaded machine may skip some, none may be invented.
        assert!(ticks > 20 && ticks <= 160, "ticks {ticks}");
        assert_eq!(c.lateness.count(), ticks);
        // Every tick ran the quantum (the stopping tick too).
        assert_eq!(c.work.count(), ticks);
        assert!(c.work.max_ns() > 0);
        assert!(c.work_cpu.count() == 0 || c.work_cpu.count() == ticks);
    }

    #[test]
    fn the_work_quantum_is_deterministic_and_scales_with_its_steps() {
        assert_eq!(
            work_quantum(CANARY_QUANTUM_STEPS),
            work_quantum(CANARY_QUANTUM_STEPS)
        );
        assert_ne!(work_quantum(1), work_quantum(2));
        assert_ne!(work_quantum(0), work_quantum(CANARY_QUANTUM_STEPS));
    }
}
