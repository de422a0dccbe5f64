//! The tick body of the rt thread: steps the (simulated) devices in lock-step, runs one mission
//! step, and — on the virtual clock only — holds virtual time between ticks until the workers
//! have answered (see `crate::queues` "Deterministic delivery").

use crate::exec::{TickBody, TickControl, TickStats};
use crate::mission::{Io, Mission};
use crate::pool::CloudPool;
use crate::queues::Links;
use crate::telemetry::Telemetry;
use crossbeam::queue::ArrayQueue;
use hal::{Arm, MarkerDetector, Ugv};
use std::time::Duration;

/// Devices + mission + links of the rt thread.
pub struct RtLoop<'a> {
    pub mission: Mission,
    pub arm: &'a mut dyn Arm,
    pub ugv: &'a mut dyn Ugv,
    pub detector: &'a mut dyn MarkerDetector,
    pub links: &'a Links,
    pub pool: &'a CloudPool,
    pub telemetry: &'a ArrayQueue<Telemetry>,
    pub virtual_clock: bool,
    /// Period of the `Telemetry::Ticks` summary (real clock only: its figures are wall-clock).
    pub ticks_period: Duration,
    /// When the next `Telemetry::Ticks` summary is due.
    pub next_ticks_log: Duration,
    /// Test hook ([`crate::run::RunRequest::mission_panic_at`]): the first tick at or after this
    /// time panics.
    pub panic_at: Option<Duration>,
}

impl TickBody for RtLoop<'_> {
    fn tick(&mut self, now: Duration, _k: u64) -> TickControl {
        if self.panic_at.is_some_and(|t| now >= t) {
            panic!("injected mission panic at {now:?}");
        }
        self.arm.step(now);
        self.ugv.step(now);
        let mut io = Io {
            arm: &mut *self.arm,
            ugv: &mut *self.ugv,
            detector: &mut *self.detector,
            links: self.links,
            pool: self.pool,
            telemetry: self.telemetry,
        };
        self.mission.step(now, &mut io)
    }

    fn tag(&self) -> u16 {
        self.mission.phase().tag()
    }

    /// Overruns and skipped ticks reach the flight log while the mission runs (a crash keeps
    /// every summary written before it), not only in the end-of-run histograms.
    fn after_tick(&mut self, now: Duration, stats: &TickStats) {
        if self.virtual_clock || now < self.next_ticks_log {
            return;
        }
        self.next_ticks_log = now + self.ticks_period;
        let ok = self
            .telemetry
            .push(Telemetry::Ticks {
                t: now,
                ticks: stats.ticks,
                overruns: stats.overruns,
                skipped: stats.skipped_ticks,
                work_p99_ns: stats.work.percentile_ns(0.99),
                work_max_ns: stats.work.max_ns(),
                late_p99_ns: stats.lateness.percentile_ns(0.99),
                late_max_ns: stats.lateness.max_ns(),
            })
            .is_ok();
        if !ok {
            self.mission.counters.telemetry_dropped += 1;
        }
    }

    fn before_advance(&mut self, _next: Duration) {
        if !self.virtual_clock {
            return;
        }
        self.links.wait_all_answered();
        // Never drop telemetry on the virtual clock (drops would make logs differ run to run):
        // let the logger catch up when the queue is half full.
        let cap = self.telemetry.capacity();
        if self.telemetry.len() > cap / 2 {
            while self.telemetry.len() > cap / 8
                && !self
                    .links
                    .shutdown
                    .load(std::sync::atomic::Ordering::Acquire)
            {
                std::thread::sleep(Duration::from_micros(50));
            }
        }
    }
}
