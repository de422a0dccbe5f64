//! Counters the mock peers keep (what they received, what faults they applied), readable from
//! tests while the mock runs.

use std::sync::atomic::{AtomicU64, Ordering};

/// A monotonically increasing event counter.
#[derive(Debug, Default)]
pub struct Counter(AtomicU64);

impl Counter {
    pub fn inc(&self) {
        self.0.fetch_add(1, Ordering::Relaxed);
    }
    pub fn add(&self, n: u64) {
        self.0.fetch_add(n, Ordering::Relaxed);
    }
    pub fn get(&self) -> u64 {
        self.0.load(Ordering::Relaxed)
    }
}

/// Counters of the mock TM5-900.
#[derive(Debug, Default)]
pub struct MockTmStats {
    pub modbus_connections: Counter,
    pub modbus_requests: Counter,
    pub modbus_replies: Counter,
    pub modbus_exceptions: Counter,
    pub modbus_dropped: Counter,
    pub modbus_corrupted: Counter,
    pub modbus_stalled: Counter,
    pub modbus_disconnects: Counter,
    pub modbus_refused: Counter,
    pub coil_writes: Counter,
    pub ln_connections: Counter,
    pub ln_frames: Counter,
    /// Frames rejected by the mock's own parser (answered with CPERR).
    pub ln_bad_frames: Counter,
    pub ln_scripts_ok: Counter,
    pub ln_error_replies: Counter,
    pub ln_cperr_replies: Counter,
    pub ln_dropped: Counter,
    pub ln_corrupted: Counter,
    pub ln_disconnects: Counter,
    pub ln_refused: Counter,
    pub ln_sta_queries: Counter,
    pub ptp_queued: Counter,
    pub stop_and_clear: Counter,
    pub pauses: Counter,
    pub resumes: Counter,
}

/// Counters of the mock UGV.
#[derive(Debug, Default)]
pub struct MockUgvStats {
    pub datagrams_rx: Counter,
    pub datagrams_bad: Counter,
    pub frames_rx: Counter,
    pub frames_unknown: Counter,
    pub motion_cmds: Counter,
    /// 0x111 with non-zero speed received while in e-stop or standby (ignored by the vehicle).
    pub motion_cmds_ignored: Counter,
    pub mode_cmds: Counter,
    pub clear_error_cmds: Counter,
    pub watchdog_trips: Counter,
    pub feedback_datagrams_tx: Counter,
    pub feedback_dropped: Counter,
    pub feedback_corrupted: Counter,
    pub feedback_stalled_ticks: Counter,
    /// Feedback periods skipped because the mock's thread woke more than one period late
    /// (skip policy: no burst catch-up; the next period starts from the late wake-up).
    pub feedback_periods_skipped: Counter,
}
