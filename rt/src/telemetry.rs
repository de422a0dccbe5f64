//! Fixed-size telemetry the rt thread emits (no heap): procedure-state events, joint states,
//! UGV states, marker poses, plant poses, heights, occluded regions, cloud references, job
//! timings and counted faults (thesis Table 7.5 recorded variables; issue 6 "Flight log").
//! The logger thread converts these into flight-log records and writes them; the rt thread only
//! pushes into a bounded queue (a full queue is counted as dropped records).

use crate::mission::phase::Phase;
use crate::queues::{
    CaptureFailure, JobKind, JobStatus, PlantIdx, PlantStatus, Stage, MAX_REGIONS,
};
use crate::safety::Violation;
use crate::watchdog::WatchdogTrip;
use hal::Joints;
use std::time::Duration;

/// A pose as translation + quaternion `(x, y, z, w)` (ALGORITHMS.md §1.2 quaternion order).
pub type Pose7 = [f64; 7];

/// Converts an isometry to [`Pose7`].
pub fn pose7(t: &nalgebra::Isometry3<f64>) -> Pose7 {
    let p = t.translation.vector;
    let q = t.rotation.coords; // (i, j, k, w)
    [p.x, p.y, p.z, q.x, q.y, q.z, q.w]
}

/// Why something failed / what was noted at a phase change.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub enum Note {
    None,
    PlantEnded(PlantStatus),
    Violation(Violation),
    Watchdog(WatchdogTrip),
    Capture(CaptureFailure),
    ArmFault,
    UgvFault,
    MotionTimeout,
    /// The arm controller rejected the awaited motion for good (`ArmState::failed_tag`).
    ArmCommandRejected,
    IkInfeasible {
        view: u16,
    },
    /// Logs before stop 21: a view skipped at the envelope (now [`Note::EnvelopeSkipped`],
    /// which also names the rule). Kept so that older logs decode.
    EnvelopeSkip {
        view: u16,
    },
    MarkerStd {
        std_m: [f64; 3],
        accepted: bool,
    },
    AveragingTimeout,
    /// The closer view was hidden: the board is averaged from the pose the sweep found it at.
    AverageAtSweepPose,
    QueueFull,
    MissionTimeLimit,
    EndOfRow {
        odom_m: f64,
    },
    Stage1Stop {
        empty: bool,
    },
    Stage2End {
        success: bool,
        no_progress: bool,
        rounds: u8,
    },
    /// No board detected on the way for `search_gap_m`: the UGV stops and sweeps.
    SearchStop,
    /// A re-localization attempt for the current plant: UGV shift along the row.
    Relocate {
        attempt: u8,
        shift_m: f64,
    },
    /// The arm's status held a value no sane controller reports (`ArmState::out_of_range`: a
    /// joint beyond its limit, NaN / infinite): nothing moves on it (SafeStop until it clears).
    ArmOutOfRange,
    /// The overhead views of the plant (`[stage2] overhead_views`): candidate poses (views x
    /// rolls) and the views the arm reaches (IK), which it now visits.
    OverheadViews {
        candidates: u16,
        reachable: u8,
    },
    /// The straight joint path to view `view` (Stage 1 index / Stage 2 target) leaves the
    /// envelope but both legs through the search pose `q_init` clear it: the arm goes there
    /// first (`Mission::move_to_view`).
    ViaSearchPose {
        view: u16,
    },
    /// The straight joint path to `to` leaves the envelope; the arm goes round known-clear
    /// poses instead (`Mission::route`): back along its last move (`retrace`), then through the
    /// search pose `q_init` (`search_pose`). (A detour through `q_init` alone on the way to a
    /// view is `ViaSearchPose`.)
    Detour {
        to: MoveTarget,
        retrace: bool,
        search_pose: bool,
    },
    /// View `view` (Stage 1 index / Stage 2 target; 0 for the closer marker view) is skipped:
    /// no way there clears the envelope. `straight` is what the straight joint path broke (the
    /// first rule: joint limit, speed, or the keep-out box index into `[safety] keep_out` with
    /// the path sample) — the box to look at when a view is skipped on the robot.
    EnvelopeSkipped {
        view: u16,
        straight: Violation,
    },
    /// A worker thread (planner or camera) died: the mission SafeStops and ends (nothing it
    /// would wait for can come).
    WorkerLost,
    /// The operator asked the process to stop (SIGTERM / SIGINT): SafeStop, then the run ends
    /// with what was done.
    StopRequested,
    /// A planner job of the plant panicked (caught on the planner thread): the plant closes as
    /// `PlannerFault` with what was measured and the row goes on.
    PlannerPanic {
        kind: crate::queues::JobKind,
    },
    /// The mission step itself panicked (a bug): the rt thread caught it, told the UGV and the
    /// arm to stop, and the run ended (`ended: "mission_panic"`); the plant in progress has no
    /// record.
    MissionPanic,
}

/// The target of a [`Note::Detour`].
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub enum MoveTarget {
    /// A Stage-1 head-on view (its index) or a Stage-2 / overhead target (its index).
    View(u16),
    /// The travel pose, before the UGV drives on.
    Travel,
}

/// One telemetry record.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub enum Telemetry {
    /// Procedure-state event: entering `phase`.
    Phase {
        t: Duration,
        plant: Option<PlantIdx>,
        marker_id: Option<u32>,
        phase: Phase,
        note: Note,
    },
    Joint {
        t: Duration,
        q_rad: Joints,
        /// `T_B_F` from FK.
        flange: Pose7,
        moving: bool,
    },
    Ugv {
        t: Duration,
        linear_mps: f64,
        angular_radps: f64,
        odom_m: f64,
    },
    Marker {
        t: Duration,
        id: u32,
        /// `T_C_M` of the detection.
        t_c_m: Pose7,
        /// `T_B_M` via the camera pose at the stamp.
        t_b_m: Pose7,
    },
    PlantPose {
        t: Duration,
        plant: PlantIdx,
        marker_id: u32,
        t_b_p: Pose7,
        std_m: [f64; 3],
        samples: u16,
    },
    Capture {
        t: Duration,
        plant: PlantIdx,
        stage: Stage,
        view: u16,
        seq: u64,
        n_points: u32,
        q_rad: Joints,
    },
    Height {
        t: Duration,
        plant: PlantIdx,
        view: u16,
        height_m: f64,
        n_global: u32,
        rmsd_m: f64,
    },
    Occlusion {
        t: Duration,
        plant: PlantIdx,
        round: u8,
        valid_stem: bool,
        eta_sp: f64,
        stem_score: f64,
        d_adj_m: f64,
        n_regions: u8,
        regions: [(f32, f32); MAX_REGIONS],
    },
    Job {
        t: Duration,
        kind: JobKind,
        status: JobStatus,
        quanta: u64,
        /// Wall time on the planner thread; 0 on the virtual clock (keeps logs deterministic).
        wall_us: u64,
    },
    /// Periodic executor summary (real clock only: wall-clock figures are not deterministic).
    Ticks {
        t: Duration,
        ticks: u64,
        overruns: u64,
        skipped: u64,
        work_p99_ns: u64,
        work_max_ns: u64,
        late_p99_ns: u64,
        late_max_ns: u64,
    },
    Counters {
        t: Duration,
        pool_exhausted: u64,
        jobs_full: u64,
        captures_full: u64,
        telemetry_dropped: u64,
        safety_refusals: u64,
        watchdog_trips: u64,
    },
}
