//! Who made a tick wake late: the machine or the tick (issue 6 "Timing"; `phenotool audit`).
//!
//! The flight log's [`LateWakesRecord`] lists the rt thread's wake-ups at least
//! `executor.deadline_miss_us` late and the sleep canary's (`rt::exec::canary`: the same executor
//! with a fixed tiny body, half a period out of phase, one SCHED_FIFO level below the rt thread)
//! down to a fifth of that, `tol`. When the host stalls the virtual CPU, or the kernel holds it,
//! both threads are held and released together; the canary's deadline may fall anywhere in the
//! stall, so its own delay can be much shorter than the rt thread's. A late rt wake (due `d`,
//! woke `w`) is a **host stall** when
//! * the canary was due before `w`, was held at least `tol`, and woke within `tol` of `w`
//!   (both released at once), and
//! * no rt tick's own work (its thread CPU time where the log has it: a stall inside a tick
//!   stretches the tick's wall time, not its CPU time) reached the rt threshold (else that long
//!   tick could itself have held the canary on a shared CPU and released both: then nothing is
//!   attributed).
//!
//! The canary shares the rt thread's CPU only when `rt_cpus` pins them: unpinned, a stall of
//! the rt thread's CPU alone is not seen by a canary on another CPU and stays the tick's own.
//!
//! Every other late wake, and every late wake beyond the log's kept list, is the tick's own.

use rt::flightlog::LateWakesRecord;
use serde::Serialize;
use std::time::Duration;

/// The attribution of the rt thread's late wakes.
#[derive(Clone, Debug, Default, PartialEq, Serialize)]
pub struct StallAttribution {
    /// Late wakes of the rt thread (all, kept or not).
    pub rt_late_wakes: u64,
    /// Of those, released together with a canary stall (the machine held both).
    pub host_stalls: u64,
    /// The rest: the rt thread alone woke late (or it could not be told).
    pub own: u64,
    /// Late wakes of the canary (all).
    pub canary_late_wakes: u64,
    /// Why nothing was attributed, when so (no canary, a tick's work reached the threshold).
    pub not_attributed: Option<String>,
    /// The worst kept rt late wakes: `(deadline s, lateness ms, host stall)`.
    pub worst: Vec<(f64, f64, bool)>,
}

/// How many of the worst late wakes the audit lists.
const WORST_LISTED: usize = 5;

/// Attributes `rec`'s rt late wakes (see the module docs); `work_max` is the longest rt tick
/// work of the run (CPU time where logged).
pub fn attribute(rec: &LateWakesRecord, work_max: Duration) -> StallAttribution {
    let rt_total = rec.rt.total;
    let mut a = StallAttribution {
        rt_late_wakes: rt_total,
        own: rt_total,
        canary_late_wakes: rec.canary.as_ref().map_or(0, |c| c.total),
        ..Default::default()
    };
    let shared: Vec<bool> = match &rec.canary {
        None => {
            a.not_attributed = Some("no sleep canary in this run".into());
            vec![false; rec.rt.kept.len()]
        }
        Some(_) if work_max >= rec.rt.threshold => {
            a.not_attributed = Some(format!(
                "a tick's own work ({:.1} ms) reached the threshold",
                work_max.as_secs_f64() * 1e3
            ));
            vec![false; rec.rt.kept.len()]
        }
        Some(c) => {
            let tol = c.threshold.max(Duration::from_micros(1));
            rec.rt
                .kept
                .iter()
                .map(|&(d, l)| {
                    let woke = d + l;
                    c.kept
                        .iter()
                        .any(|&(dc, lc)| dc < woke && lc >= tol && (dc + lc).abs_diff(woke) <= tol)
                })
                .collect()
        }
    };
    a.host_stalls = shared.iter().filter(|s| **s).count() as u64;
    a.own = rt_total - a.host_stalls;
    let mut worst: Vec<(f64, f64, bool)> = rec
        .rt
        .kept
        .iter()
        .zip(&shared)
        .map(|(&(d, l), &s)| (d.as_secs_f64(), l.as_secs_f64() * 1e3, s))
        .collect();
    worst.sort_by(|x, y| y.1.total_cmp(&x.1));
    worst.truncate(WORST_LISTED);
    a.worst = worst;
    a
}

#[cfg(test)]
mod tests {
    use super::*;
    use rt::flightlog::LateWakeList;

    const MS: Duration = Duration::from_millis(1);
    const US: Duration = Duration::from_micros(1);
    const WORK: Duration = Duration::from_micros(50);

    /// rt late wakes (ms), threshold 1 ms.
    fn list(v: &[(u64, u64)], extra: u64) -> LateWakeList {
        LateWakeList {
            threshold: MS,
            kept: v
                .iter()
                .map(|&(d, l)| (MS * d as u32, MS * l as u32))
                .collect(),
            total: v.len() as u64 + extra,
        }
    }

    /// Canary late wakes (us), threshold 200 us.
    fn canary(v: &[(u64, u64)]) -> Option<LateWakeList> {
        Some(LateWakeList {
            threshold: 200 * US,
            kept: v
                .iter()
                .map(|&(d, l)| (US * d as u32, US * l as u32))
                .collect(),
            total: v.len() as u64,
        })
    }

    fn rec(rt: LateWakeList, canary: Option<LateWakeList>) -> LateWakesRecord {
        LateWakesRecord { rt, canary }
    }

    #[test]
    fn a_stall_both_threads_came_out_of_together_is_the_hosts() {
        // rt: due at 100 ms, woke at 118 ms; canary: due at 117 ms, woke at 118.05 ms (its
        // deadline fell late in the same stall: held only 1.05 ms).
        let r = rec(list(&[(100, 18)], 0), canary(&[(117_000, 1_050)]));
        let a = attribute(&r, WORK);
        assert_eq!((a.host_stalls, a.own), (1, 0));
        assert_eq!(a.worst, vec![(0.1, 18.0, true)]);
    }

    #[test]
    fn a_late_wake_the_canary_did_not_share_is_the_ticks_own() {
        // The canary's stall ended 10 ms before the rt thread woke.
        let r = rec(list(&[(100, 18)], 0), canary(&[(101_000, 7_000)]));
        let a = attribute(&r, WORK);
        assert_eq!((a.host_stalls, a.own), (0, 1));
        assert!(a.not_attributed.is_none());
        // A canary due after the rt thread woke was not held with it.
        let r = rec(list(&[(100, 18)], 0), canary(&[(118_100, 300)]));
        assert_eq!(attribute(&r, WORK).host_stalls, 0);
    }

    #[test]
    fn nothing_is_excused_without_a_canary_or_after_a_long_tick() {
        let both = |c| rec(list(&[(100, 18)], 0), c);
        let a = attribute(&both(None), WORK);
        assert_eq!((a.host_stalls, a.own), (0, 1));
        assert!(a.not_attributed.is_some());
        // A tick that itself ran 3 ms could have held the canary: no attribution.
        let a = attribute(&both(canary(&[(117_000, 1_050)])), 3 * MS);
        assert_eq!((a.host_stalls, a.own), (0, 1));
        assert!(a.not_attributed.unwrap().contains("work"));
    }

    #[test]
    fn late_wakes_beyond_the_kept_list_count_as_the_ticks_own() {
        let r = rec(list(&[(100, 18)], 4), canary(&[(117_000, 1_050)]));
        let a = attribute(&r, WORK);
        assert_eq!((a.rt_late_wakes, a.host_stalls, a.own), (5, 1, 4));
    }
}
