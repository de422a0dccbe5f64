//! Hypervisor steal time (`/proc/stat`, the `steal` column of the `cpu` line): time the host
//! ran something else while this machine's virtual CPUs had work. A guest cannot see it
//! happen, so inside a tick it shows up as the thread's own work (wall and CPU time alike);
//! the run logs the amount stolen during the mission beside the sleep canary
//! (`crate::flightlog::CanaryWork::steal_ms`). Machine-wide, all CPUs summed. Read outside the
//! rt thread only (file I/O).

use std::time::Duration;

/// Total steal time of all CPUs since boot; `None` where `/proc/stat` is missing or has no
/// steal column (bare metal kernels without it, non-Linux).
pub fn steal_time() -> Option<Duration> {
    let text = std::fs::read_to_string("/proc/stat").ok()?;
    steal_of(&text, clock_ticks_per_s()?)
}

/// The `steal` field (8th number) of the aggregate `cpu` line of `/proc/stat` text, converted
/// from `ticks_per_s` clock ticks.
pub fn steal_of(proc_stat: &str, ticks_per_s: u64) -> Option<Duration> {
    let line = proc_stat
        .lines()
        .find(|l| l.split_whitespace().next() == Some("cpu"))?;
    let ticks: u64 = line.split_whitespace().nth(8)?.parse().ok()?;
    (ticks_per_s > 0).then(|| Duration::from_secs_f64(ticks as f64 / ticks_per_s as f64))
}

/// `sysconf(_SC_CLK_TCK)` (the unit of `/proc/stat`).
#[allow(unsafe_code)]
fn clock_ticks_per_s() -> Option<u64> {
    // SAFETY: sysconf only reads a system constant.
    let t = unsafe { libc::sysconf(libc::_SC_CLK_TCK) };
    (t > 0).then_some(t as u64)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_steal_column_of_the_cpu_line_is_read() {
        let text = "cpu  2757173 78957 289994 1258876 12819 0 7442 12098 0 0\n\
                    cpu0 1 2 3 4 5 6 7 99999 0 0\nintr 1 2 3\n";
        assert_eq!(steal_of(text, 100), Some(Duration::from_secs_f64(120.98)));
        // Older kernels: no steal column; garbage; no aggregate line.
        assert_eq!(steal_of("cpu  1 2 3 4 5 6 7\n", 100), None);
        assert_eq!(steal_of("cpu  1 2 3 4 5 6 7 x\n", 100), None);
        assert_eq!(steal_of("cpu0 1 2 3 4 5 6 7 8\n", 100), None);
        assert_eq!(steal_of(text, 0), None);
    }

    #[test]
    fn steal_time_is_monotonic_where_the_machine_has_it() {
        let (Some(a), Some(b)) = (steal_time(), steal_time()) else {
            eprintln!("skipped: no steal column in /proc/stat on this machine");
            return;
        };
        assert!(b >= a);
    }
}
