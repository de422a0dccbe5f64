//! Messages between the rt thread and its workers, and the bounded lock-free queues that carry
//! them (ARCHITECTURE.md "job queue (SPSC, bounded) / result queue / telemetry queue").
//!
//! Queue choice: crossbeam `ArrayQueue` — bounded, lock-free, allocation-free after
//! construction, `&self` push/pop (so one `Arc<Links>` is shared without splitting into
//! producer/consumer halves with lifetimes, as heapless `spsc` would need for non-`'static`
//! queues), and it is MPMC, which the pool free list needs anyway. Every message is a plain
//! fixed-size value (no `Vec`, no `String`): moving one through a queue never allocates or frees
//! on the rt thread. A full queue is counted back-pressure; the rt thread never waits on a queue.
//!
//! Deterministic delivery ([`ServerModel`]): on the virtual clock every worker result carries a
//! deterministic virtual cost (camera: a configured capture latency; planner: fixed latency +
//! quanta used x ns per quantum). The inbox models each worker as a FIFO server
//! (`start = max(submit, previous finish)`, `deliver_at = start + cost`) and hands the result to
//! the mission only in the first tick at or after `deliver_at`. The executor's
//! `before_advance` waits (outside the tick) until all submitted work has come back, so which
//! tick sees a result depends only on virtual quantities. On the real clock results are
//! delivered as soon as they arrive.

use crate::pool::FrameHandle;
use crossbeam::queue::ArrayQueue;
use hal::{FrameMeta, Joints};
use nalgebra::Isometry3;
use std::sync::atomic::{AtomicBool, AtomicU64, AtomicUsize, Ordering};
use std::time::Duration;

/// Max occluded regions carried in one result (ALGORITHMS.md §3.9 regions after merging).
pub const MAX_REGIONS: usize = 8;
/// Max ranked, IK-feasible stage-2 targets carried in one result.
pub const MAX_TARGETS: usize = 16;

/// Index of a plant within the run (0-based, in order of discovery).
pub type PlantIdx = u16;

/// Which phase a capture belongs to (recorded with the frame).
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub enum Stage {
    Stage1,
    Stage2,
    /// The overhead views after the last Stage-2 round (`[stage2] overhead_views`).
    Overhead,
}

/// Work for the planner thread.
#[derive(Debug)]
pub enum Job {
    /// Starts a plant workspace with its localized pose (ALGORITHMS.md §3.13 Eq 6.8).
    BeginPlant {
        plant: PlantIdx,
        marker_id: u32,
        t_b_p: Isometry3<f64>,
    },
    /// IK for a camera goal `T_B_C*` (flange goal `T_B_C* inv(T_F_C)`, §1.4), seeded at `seed`.
    IkCamera { t_b_c: Isometry3<f64>, seed: Joints },
    /// Optional downstream step (issue 6, thesis §7 "petiole cut"): choose a segmented petiole
    /// and solve the stand-off and touch flange poses (IK); the mission checks the envelope and
    /// moves.
    PlanApproach { plant: PlantIdx, seed: Joints },
    /// Head-on viewpoint `i` of §3.14 (Eq 6.9–6.15) for the current plant, with IK.
    HeadOnView {
        plant: PlantIdx,
        index: u16,
        seed: Joints,
    },
    /// Filter (§3.6) + ICP merge (§3.7) one captured frame into `P_global`; releases the frame.
    FilterAndMerge {
        plant: PlantIdx,
        frame: FrameHandle,
        /// `T_B_C(q_capture)` (Eq 6.17).
        t_b_c: Isometry3<f64>,
        stage: Stage,
        view: u16,
    },
    /// SEA occlusion check (§3.9) + relevance filter on `P_global`.
    OcclusionCheck { plant: PlantIdx, round: u8 },
    /// Cylinder viewpoints (§3.10) for the current regions, blocking-index ranking (§3.11) and IK
    /// for each, best first.
    RankViewpoints {
        plant: PlantIdx,
        round: u8,
        seed: Joints,
    },
    /// The configured overhead views (`planner::plant::overhead`) above the measured plant
    /// height, with IK for each (first feasible roll), in configuration order.
    OverheadViews { plant: PlantIdx, seed: Joints },
    /// Organ segmentation (§3.12) on the final cloud and stem.
    Segment { plant: PlantIdx },
    /// Closes the plant: writes clouds, emits the per-plant report to the report collector.
    /// Also sent for plants that failed before a workspace existed (then only the summary).
    FinishPlant { summary: PlantSummary },
}

/// What the rt thread knows about a plant when it closes it (fixed size).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PlantSummary {
    pub plant: PlantIdx,
    pub marker_id: u32,
    pub plant_name_index: u16,
    pub status: PlantStatus,
    /// `T_B_P` (Eq 6.8) when the localization succeeded.
    pub t_b_p: Option<Isometry3<f64>>,
    pub marker_std_m: [f64; 3],
    pub marker_samples: u16,
    pub stage1_views: u16,
    pub stage2_views: u16,
    pub stage2_rounds: u8,
    /// Per [`crate::mission::phase::PhaseGroup`], milliseconds on the mission clock.
    pub phase_ms: [u64; crate::mission::phase::N_GROUPS],
    pub started: Duration,
    pub ended: Duration,
    /// The petiole approach, when enabled and attempted.
    pub approach: Option<ApproachSummary>,
}

impl Job {
    pub fn kind(&self) -> JobKind {
        match self {
            Job::BeginPlant { .. } => JobKind::BeginPlant,
            Job::IkCamera { .. } => JobKind::Ik,
            Job::PlanApproach { .. } => JobKind::Approach,
            Job::HeadOnView { .. } => JobKind::HeadOnView,
            Job::FilterAndMerge { .. } => JobKind::FilterAndMerge,
            Job::OcclusionCheck { .. } => JobKind::OcclusionCheck,
            Job::RankViewpoints { .. } => JobKind::RankViewpoints,
            Job::OverheadViews { .. } => JobKind::OverheadViews,
            Job::Segment { .. } => JobKind::Segment,
            Job::FinishPlant { .. } => JobKind::FinishPlant,
        }
    }

    /// The plant the job belongs to, where the job names it (`IkCamera` does not).
    pub fn plant(&self) -> Option<PlantIdx> {
        match self {
            Job::BeginPlant { plant, .. }
            | Job::PlanApproach { plant, .. }
            | Job::HeadOnView { plant, .. }
            | Job::FilterAndMerge { plant, .. }
            | Job::OcclusionCheck { plant, .. }
            | Job::RankViewpoints { plant, .. }
            | Job::OverheadViews { plant, .. }
            | Job::Segment { plant } => Some(*plant),
            Job::FinishPlant { summary } => Some(summary.plant),
            Job::IkCamera { .. } => None,
        }
    }
}

/// Job type tag (for logs and timing).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, serde::Serialize, serde::Deserialize)]
pub enum JobKind {
    BeginPlant,
    Ik,
    HeadOnView,
    FilterAndMerge,
    OcclusionCheck,
    RankViewpoints,
    Segment,
    FinishPlant,
    Approach,
    OverheadViews,
}

/// How a plant ended (recorded reason for every failure branch, issue 6).
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub enum PlantStatus {
    Done,
    /// Sweep ended without the marker (§3.13 step 2 NotFound).
    NoMarker,
    /// Marker averaging std above the limit after the retries (§3.13).
    MarkerUnstable,
    /// No IK solution for a required pose (closer view / every head-on viewpoint).
    IkFailure,
    /// Stage 1 produced no points at all.
    EmptyClouds,
    /// A planner job ran out of budget and its result was unusable.
    PlannerBudget,
    /// The arm/UGV/camera reported a fault or a watchdog fired.
    DriverFault,
    /// The mission ended (time limit / end-mission policy) while the plant was in progress.
    Aborted,
    /// A registered plant whose board was never detected on the drive along the row (reported
    /// at the end of the row so no registered plant goes missing silently).
    NotSeen,
    /// A planner job of this plant panicked (a bug met by this plant's data): the planner thread
    /// caught it, the plant was closed with what had been measured, and the row went on.
    PlannerFault,
    /// A worker thread (planner or camera) died outside a job while the plant was measured; the
    /// run ended there and the record was written from the rt summary alone.
    WorkerLost,
}

/// How a job ended (mirrors `planner::Status` without the heap-carrying reason).
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub enum JobStatus {
    Done,
    BudgetExhausted,
    Failed,
    /// The job panicked; the planner thread caught the panic and serves the next job (its
    /// plant is closed as [`PlantStatus::PlannerFault`]).
    Panicked,
}

impl From<&planner::Status> for JobStatus {
    fn from(s: &planner::Status) -> Self {
        match s {
            planner::Status::Done => JobStatus::Done,
            planner::Status::BudgetExhausted => JobStatus::BudgetExhausted,
            planner::Status::Failed(_) => JobStatus::Failed,
        }
    }
}

/// Planner result payloads (fixed size).
// Fixed-size on purpose: results travel through a preallocated queue, boxing would allocate.
#[allow(clippy::large_enum_variant)]
#[derive(Clone, Debug, PartialEq)]
pub enum Payload {
    None,
    /// IK solution or `None` when infeasible.
    Ik {
        q: Option<Joints>,
    },
    /// Head-on viewpoint: `exhausted` = no viewpoint with that index (§3.14 list exhausted).
    HeadOn {
        exhausted: bool,
        height_m: f64,
        q: Option<Joints>,
    },
    Merged {
        n_frame: u32,
        n_filtered: u32,
        n_global: u32,
        /// Eq 6.20 height of `P_global` after the merge.
        height_m: f64,
        /// ICP RMSD of the merge (m), NaN when the frame seeded the model.
        rmsd_m: f64,
        /// Stage 1 termination decision of §3.14 for this frame (`None` while continuing).
        stage1_stop: Option<Stage1Stop>,
    },
    Occlusion {
        valid_stem: bool,
        /// `eta_sp >= eta_sp_th` (§3.9).
        meets_target: bool,
        eta_sp: f64,
        stem_score: f64,
        d_adj_m: f64,
        /// Relevant occluded regions `(h_l, h_u)` in `{P}` (m).
        regions: heapless::Vec<(f32, f32), MAX_REGIONS>,
        /// The region set equals the previous round's (§3.15 "no progress").
        same_as_previous: bool,
    },
    Ranked {
        n_candidates: u16,
        /// IK-feasible targets best first: joints and blocking index.
        targets: heapless::Vec<(Joints, f32), MAX_TARGETS>,
    },
    Segmented {
        nodes: u16,
        leaves: u16,
    },
    /// Petiole approach plan: `petiole` is `None` when no petiole qualifies; `pre` / `touch`
    /// are `None` when IK has no solution.
    Approach {
        petiole: Option<u16>,
        target_b_m: [f64; 3],
        pre: Option<Joints>,
        touch: Option<Joints>,
    },
}

/// How the petiole approach of a plant ended.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub enum ApproachOutcome {
    /// Stand-off, guarded touch move and retreat all completed.
    Reached,
    /// No segmented petiole above the configured height.
    NoPetiole,
    /// No IK solution for the stand-off or the touch pose.
    IkInfeasible,
    /// The envelope check refused the move (nothing was commanded).
    EnvelopeRefused,
    /// The planning job failed.
    PlannerFailed,
}

/// The approach result carried to the report (fixed size).
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct ApproachSummary {
    pub petiole: Option<u16>,
    pub target_b_m: [f64; 3],
    pub outcome: ApproachOutcome,
}

/// Why stage 1 stops (§3.14).
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub enum Stage1Stop {
    EmptyCloud,
    HeightRate,
}

/// A finished planner job.
#[derive(Clone, Debug, PartialEq)]
pub struct JobResult {
    pub seq: u64,
    pub kind: JobKind,
    pub status: JobStatus,
    pub quanta: u64,
    /// Wall time the job took on the planner thread (not used for virtual delivery).
    pub wall_ns: u64,
    pub payload: Payload,
}

/// Camera thread request.
#[derive(Debug, Clone, Copy)]
pub struct CaptureRequest {
    pub seq: u64,
    /// Process time of the request (the arm is still).
    pub at: Duration,
    /// Joint state at the request (= at the image stamp: the arm is still, §1.4 note).
    pub q: Joints,
}

/// Camera thread answer.
#[derive(Debug)]
pub struct CaptureResult {
    pub seq: u64,
    pub q: Joints,
    pub outcome: Result<(FrameHandle, FrameMeta), CaptureFailure>,
    pub wall_ns: u64,
}

/// Why a capture produced no frame.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub enum CaptureFailure {
    /// No free pool frame (counted back-pressure).
    PoolExhausted,
    /// The device reported an error.
    Device,
    /// The camera driver panicked during the capture; the camera thread caught it (the frame
    /// went back to the pool) and serves the next request.
    DriverPanic,
}

/// One job envelope on the job queue.
#[derive(Debug)]
pub struct JobMsg {
    pub seq: u64,
    pub job: Job,
}

/// The queues and counters shared by the rt thread and its workers (all made at start-up).
pub struct Links {
    pub jobs: ArrayQueue<JobMsg>,
    pub results: ArrayQueue<JobResult>,
    pub captures: ArrayQueue<CaptureRequest>,
    pub frames: ArrayQueue<CaptureResult>,
    /// The operator asked the process to stop (SIGTERM / SIGINT): the mission SafeStops and
    /// ends the run.
    pub stop_requested: AtomicBool,
    /// Jobs / captures submitted and not yet answered (for the virtual-clock barrier):
    /// incremented by the rt thread on submit, decremented by the worker after it pushed the
    /// answer.
    pub planner_in_flight: AtomicUsize,
    pub camera_in_flight: AtomicUsize,
    /// Back-pressure counters: a push found the queue full.
    pub jobs_full: AtomicU64,
    pub captures_full: AtomicU64,
    /// Planner jobs that panicked (caught on the planner thread, [`JobStatus::Panicked`]).
    pub planner_panics: AtomicU64,
    /// Captures whose camera driver panicked (caught, [`CaptureFailure::DriverPanic`]).
    pub camera_panics: AtomicU64,
    /// Workers stop when set.
    pub shutdown: AtomicBool,
}

impl std::fmt::Debug for Links {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Links")
            .field("jobs", &self.jobs.len())
            .field("results", &self.results.len())
            .finish()
    }
}

impl Links {
    pub fn new(job_capacity: usize, result_capacity: usize, capture_capacity: usize) -> Self {
        Links {
            jobs: ArrayQueue::new(job_capacity.max(1)),
            results: ArrayQueue::new(result_capacity.max(1)),
            captures: ArrayQueue::new(capture_capacity.max(1)),
            frames: ArrayQueue::new(capture_capacity.max(1)),
            stop_requested: AtomicBool::new(false),
            planner_in_flight: AtomicUsize::new(0),
            camera_in_flight: AtomicUsize::new(0),
            jobs_full: AtomicU64::new(0),
            captures_full: AtomicU64::new(0),
            planner_panics: AtomicU64::new(0),
            camera_panics: AtomicU64::new(0),
            shutdown: AtomicBool::new(false),
        }
    }

    /// Submits a job (non-blocking). On a full queue the job is handed back (counted).
    // The job is handed back by value so the caller keeps it without allocating.
    #[allow(clippy::result_large_err)]
    pub fn submit_job(&self, msg: JobMsg) -> Result<(), JobMsg> {
        self.planner_in_flight.fetch_add(1, Ordering::AcqRel);
        match self.jobs.push(msg) {
            Ok(()) => Ok(()),
            Err(m) => {
                self.planner_in_flight.fetch_sub(1, Ordering::AcqRel);
                self.jobs_full.fetch_add(1, Ordering::Relaxed);
                Err(m)
            }
        }
    }

    /// Requests a capture (non-blocking). `false` = queue full (counted).
    pub fn submit_capture(&self, req: CaptureRequest) -> bool {
        self.camera_in_flight.fetch_add(1, Ordering::AcqRel);
        if self.captures.push(req).is_err() {
            self.camera_in_flight.fetch_sub(1, Ordering::AcqRel);
            self.captures_full.fetch_add(1, Ordering::Relaxed);
            false
        } else {
            true
        }
    }

    /// Virtual-clock barrier: waits (outside the tick) until every submitted job and capture has
    /// produced its result. Never called on the real clock.
    pub fn wait_all_answered(&self) {
        let mut spins = 0u32;
        while self.planner_in_flight.load(Ordering::Acquire) != 0
            || self.camera_in_flight.load(Ordering::Acquire) != 0
        {
            if self.shutdown.load(Ordering::Acquire) {
                return;
            }
            spins += 1;
            if spins < 64 {
                std::hint::spin_loop();
            } else {
                std::thread::sleep(Duration::from_micros(20));
            }
        }
    }
}

/// The message of a caught panic (`panic!` with a literal or a formatted message), for logs and
/// reports.
pub fn panic_text(payload: &(dyn std::any::Any + Send)) -> String {
    payload
        .downcast_ref::<&str>()
        .map(|s| s.to_string())
        .or_else(|| payload.downcast_ref::<String>().cloned())
        .unwrap_or_else(|| "(no message)".into())
}

/// Held by a worker thread (planner, camera): if the worker panics, dropping it during the
/// unwind sets `shutdown`, so neither the virtual-clock barrier ([`Links::wait_all_answered`])
/// nor the end-of-run drain waits forever for an answer that will never come; the run then
/// ends with the worker's thread error, the mission's watchdogs having closed what was open.
/// (A planner job or a camera capture that panics does not get here: `PlannerWorker::run` and
/// `run_camera` catch those and carry on.)
pub struct ShutdownOnPanic(pub std::sync::Arc<Links>);

impl Drop for ShutdownOnPanic {
    fn drop(&mut self) {
        if std::thread::panicking() {
            self.0.shutdown.store(true, Ordering::Release);
        }
    }
}

/// A result waiting for its deterministic delivery time (see module docs).
#[derive(Debug)]
pub struct Pending<T> {
    pub deliver_at: Duration,
    pub item: T,
}

/// Per-worker FIFO-server model of the virtual delivery time.
#[derive(Debug, Default, Clone, Copy)]
pub struct ServerModel {
    free_at: Duration,
}

impl ServerModel {
    /// Delivery time of a job submitted at `submit` costing `cost` on a FIFO worker.
    pub fn deliver_at(&mut self, submit: Duration, cost: Duration) -> Duration {
        let start = self.free_at.max(submit);
        self.free_at = start + cost;
        self.free_at
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn server_model_is_fifo() {
        let mut s = ServerModel::default();
        let ms = Duration::from_millis;
        assert_eq!(s.deliver_at(ms(0), ms(10)), ms(10));
        // Submitted while busy: starts when the previous one finishes.
        assert_eq!(s.deliver_at(ms(5), ms(10)), ms(20));
        // Submitted after idle: starts at submit.
        assert_eq!(s.deliver_at(ms(100), ms(1)), ms(101));
    }

    #[test]
    fn full_job_queue_hands_the_job_back_and_counts() {
        let l = Links::new(1, 1, 1);
        let j = |seq| JobMsg {
            seq,
            job: Job::Segment { plant: 0 },
        };
        assert!(l.submit_job(j(1)).is_ok());
        let back = l.submit_job(j(2)).unwrap_err();
        assert_eq!(back.seq, 2);
        assert_eq!(l.jobs_full.load(Ordering::Relaxed), 1);
        assert_eq!(l.planner_in_flight.load(Ordering::Relaxed), 1);
    }
}
