//! The mission state machine of the rt thread: a whole greenhouse row (ALGORITHMS.md §2, §3.13–
//! §3.16). One [`Mission::step`] per tick reads the latest device snapshots, advances at most a
//! few cheap state transitions, emits guarded commands and hands heavy work to the planner and
//! camera threads. It never waits: every wait point is a [`Phase`] that polls.
//!
//! Allocation-free by construction: fixed-size state only (`heapless` containers, arrays), FK
//! and a few isometry products per transition; no formatting, no logging macros.
//!
//! Failure branches: every one is a recorded [`Note`] + [`PlantStatus`]; where it is safe
//! (no marker, IK failure, empty clouds, planner budget, camera fault) the mission reports the
//! plant, brings the arm to the travel pose and continues with the next plant
//! (`mission.on_plant_failure`). Safety violations and driver/watchdog faults go to
//! [`Phase::SafeStop`] (zero UGV + arm StopAndClear); after a watchdog fault clears for
//! `recovery_hold` the mission resumes with the next plant or ends (`mission.on_recovery`);
//! after an envelope violation it ends.

pub mod marker_avg;
pub mod params;
pub mod phase;

use crate::exec::TickControl;
use crate::pool::CloudPool;
use crate::queues::*;
use crate::safety::{Envelope, Violation};
use crate::telemetry::{pose7, MoveTarget, Note, Telemetry};
use crate::watchdog::{WatchInputs, WatchdogTrip, Watchdogs};
use crossbeam::queue::ArrayQueue;
use hal::{Arm, ArmCommand, ArmState, Joints, MarkerDetection, MarkerDetector, Ugv, UgvCommand};
use hal::{UgvFeedback, VehicleState};
use marker_avg::MarkerAverager;
use nalgebra::{Isometry3, Rotation3, Translation3, UnitQuaternion, Vector3};
use params::{AfterFailure, MissionParams, Reaction, RegistryEntry, MAX_MARKERS};
use phase::{Phase, N_GROUPS};
use std::sync::atomic::Ordering;
use std::time::Duration;

/// What the mission talks to in one tick.
pub struct Io<'a> {
    pub arm: &'a mut dyn Arm,
    pub ugv: &'a mut dyn Ugv,
    pub detector: &'a mut dyn MarkerDetector,
    pub links: &'a Links,
    pub pool: &'a CloudPool,
    pub telemetry: &'a ArrayQueue<Telemetry>,
}

/// Period at which the cruise command is re-sent while driving (well inside the UGV link's
/// command-refresh watchdog and the vehicle's 500 ms timeout).
pub const DRIVE_REFRESH: Duration = Duration::from_millis(100);

/// Counted events of the run (reported at the end).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct MissionCounters {
    pub telemetry_dropped: u64,
    pub safety_refusals: u64,
    pub watchdog_trips: u64,
    /// Arm stop sends (`StopAndClear`) the driver refused (re-sent every tick until taken).
    pub arm_stop_refused: u64,
    /// SafeStops that gave up waiting for a planner job after `SAFE_STOP_JOB_WAIT`.
    pub safe_stop_job_abandoned: u64,
    pub job_queue_full: u64,
    pub capture_queue_full: u64,
    pub capture_failures: u64,
    pub stale_results: u64,
    pub plants_done: u32,
    pub plants_failed: u32,
    /// UGV re-positionings for a marker not seen / out of reach (all plants).
    pub relocations: u32,
}

/// The plant being worked on.
#[derive(Clone, Copy, Debug)]
struct CurPlant {
    idx: PlantIdx,
    marker_id: u32,
    entry: RegistryEntry,
    workspace: bool,
    t_b_p: Option<Isometry3<f64>>,
    std_m: [f64; 3],
    samples: u16,
    stage1_views: u16,
    stage2_views: u16,
    rounds: u8,
    n_global: u32,
    started: Duration,
    phase_ms: [Duration; N_GROUPS],
    approach: Option<ApproachSummary>,
    /// UGV re-positionings made for this plant's marker (bounded by `relocate_max`).
    relocations: u8,
    /// Its record (`FinishPlant`) went out: it is never closed a second time.
    reported: bool,
}

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum SafeCause {
    /// An envelope refusal: the row ends (no recovery).
    Violation,
    /// A driver fault / watchdog: recovers once healthy (`mission.on_recovery`).
    Fault,
    /// The operator asked the process to stop: the row ends (no recovery).
    StopRequested,
}

/// Arm history ring length (for `q(tmf)` interpolation, §1.4 note).
const ARM_HIST: usize = 128;
/// UGV odometry history (feedback stamps) for dating marker detections while driving.
const ODOM_HIST: usize = 128;
/// Longest wait in SafeStop for an outstanding planner job (a plant's record) before it is
/// abandoned (counted `safe_stop_job_abandoned`); well under the unit's `TimeoutStopSec` (30 s, `config/phenobot.service`).
const SAFE_STOP_JOB_WAIT: Duration = Duration::from_secs(5);
/// Overshoot of a marker's stop point beyond which the UGV backs up to it, m.
const REVERSE_TOLERANCE_M: f64 = 0.03;

/// What [`Mission::move_to_view`] did.
#[derive(Clone, Copy, Debug, PartialEq)]
enum ViewMove {
    /// The move (straight, or its first leg to the search pose) was commanded.
    Commanded,
    /// The envelope passed the plan but the command was refused (SafeStop entered).
    Refused,
    /// Neither way clears the envelope: the view is skipped (what the straight path broke).
    OutsideEnvelope(Violation),
}

/// How a joint move gets from the arm's joints to a target within the envelope
/// ([`Mission::route`]): the waypoints before the target, in order.
#[derive(Clone, Copy, Debug, PartialEq)]
enum Route {
    /// The straight joint path clears it.
    Straight,
    /// Through known-clear poses: back along the last move to where it started (`retrace`),
    /// then (`search_pose`) through `q_init`; every leg clears the envelope.
    Detour {
        retrace: Option<Joints>,
        search_pose: bool,
    },
    /// None of these; what the straight path broke.
    Blocked(Violation),
}

/// The row mission.
pub struct Mission {
    p: MissionParams,
    env: Envelope,
    wd: Watchdogs,
    virtual_clock: bool,
    phase: Phase,
    phase_since: Duration,
    started: Duration,
    running: bool,
    next_plant_idx: PlantIdx,
    cur: Option<CurPlant>,
    processed: heapless::Vec<u32, MAX_MARKERS>,
    end_after_plant: bool,
    // devices
    arm: Option<ArmState>,
    ugv: Option<UgvFeedback>,
    arm_hist: heapless::Deque<(Duration, Joints), ARM_HIST>,
    odom_hist: heapless::Deque<(Duration, f64), ODOM_HIST>,
    arm_tag: u32,
    move_tag: u32,
    move_since: Duration,
    move_timeout: Duration,
    move_done_at: Option<Duration>,
    odom_start: Option<f64>,
    /// Odometry of the last stop (plant or search); a search stop is made `search_gap_m` on.
    search_from_odom: Option<f64>,
    /// Re-sweeps made at the current search stop (bounded by `relocate_max`).
    search_retries: u8,
    /// Motion tag whose rejection was already reacted to (once per tag).
    rejected_tag_seen: u32,
    /// Odometry at which the UGV stops for the detected marker (marker abeam of the base).
    stop_at_odom: Option<f64>,
    /// Drive direction towards `stop_at_odom`: +1 along the row, -1 backing up to a marker that
    /// was first seen (occluded before) only after the UGV had passed its stop point.
    drive_dir: f64,
    /// UGV shift (m along the row) to make once the arm is in its travel pose (Relocate).
    pending_shift_m: f64,
    /// The current drive is a short re-positioning at reduced speed, not cruising.
    relocating: bool,
    /// Planned petiole approach: (stand-off joints, touch joints).
    approach_q: Option<(Joints, Joints)>,
    /// When the drive command is next re-sent (see [`DRIVE_REFRESH`]).
    drive_refresh_at: Duration,
    ugv_enabled: bool,
    /// A SafeStop's arm stop was refused by the driver: re-sent until taken.
    arm_stop_pending: bool,
    /// The first move (to the travel pose) went out: sent only once the arm reported its joints.
    init_move_sent: bool,
    // detection
    next_detect: Duration,
    detections: heapless::Vec<MarkerDetection, 8>,
    last_det_stamp: Option<Duration>,
    target_marker: Option<u32>,
    /// Latest sighting of the target board: `T_B_M` then and the odometry then (its along-row
    /// position on the odometry axis is `odom + x`).
    target_seen: Option<(Isometry3<f64>, f64)>,
    /// Re-localization of a marker seen but out of reach: its pose in `{B}` and the odometry at
    /// the detection; after the UGV shift it is dead-reckoned and the closer view planned from
    /// it directly (the N_avg averaging at the closer view then measures it again).
    reloc_marker: Option<(Isometry3<f64>, f64)>,
    /// Plant localized too far along the row: its averaged `T_B_P` and the odometry then,
    /// dead-reckoned after the UGV shift.
    reloc_plant: Option<(Isometry3<f64>, f64)>,
    /// Arm pose at which the sweep saw the target board (valid until the UGV moves): the
    /// averaging falls back to it when the closer view is hidden.
    q_found: Option<Joints>,
    /// The current averaging runs at `q_found`, not at the closer view.
    avg_at_sweep_pose: bool,
    tmf: Option<(Duration, Isometry3<f64>)>,
    avg: MarkerAverager,
    avg_retries: u32,
    avg_started: Duration,
    // async work
    job_seq: u64,
    await_job: Option<(u64, JobKind, Duration)>,
    job_inbox: heapless::Deque<Pending<JobResult>, 8>,
    planner_model: ServerModel,
    cap_seq: u64,
    await_cap: Option<(u64, Duration)>,
    cap_inbox: heapless::Deque<Pending<CaptureResult>, 4>,
    camera_model: ServerModel,
    /// A job that found the queue full, retried next tick.
    retry_job: Option<Job>,
    // stage state
    view_index: u16,
    round: u8,
    targets: heapless::Vec<(Joints, f32), MAX_TARGETS>,
    target_i: usize,
    /// The overhead views of this plant were planned (once per plant).
    overhead_planned: bool,
    /// `targets` are the overhead views: when they are done, segment (no further round).
    overhead_visiting: bool,
    /// The legs still to command (joints, speed), next last, while the arm goes round a detour
    /// ([`Self::route`]); any phase but a view move or the move to the travel pose drops them.
    pending_legs: heapless::Vec<(Joints, f64), 2>,
    /// Where the last commanded move started: the path from there to the arm's joints cleared
    /// the envelope, so going back along it does too ([`Self::route`]'s retrace).
    last_move_from: Option<Joints>,
    // safe stop
    safe_cause: SafeCause,
    fault_clear_since: Option<Duration>,
    tripped: Option<WatchdogTrip>,
    // logging
    next_joint_log: Duration,
    next_ugv_log: Duration,
    next_counter_log: Duration,
    pub counters: MissionCounters,
}

fn rx(a: f64) -> UnitQuaternion<f64> {
    UnitQuaternion::from_axis_angle(&Vector3::x_axis(), a)
}

impl Mission {
    pub fn new(p: MissionParams, env: Envelope, wd: Watchdogs, virtual_clock: bool) -> Self {
        Mission {
            p,
            env,
            wd,
            virtual_clock,
            phase: Phase::Init,
            phase_since: Duration::ZERO,
            started: Duration::ZERO,
            running: false,
            next_plant_idx: 0,
            cur: None,
            processed: heapless::Vec::new(),
            end_after_plant: false,
            arm: None,
            ugv: None,
            arm_hist: heapless::Deque::new(),
            odom_hist: heapless::Deque::new(),
            arm_tag: 0,
            move_tag: 0,
            move_since: Duration::ZERO,
            move_timeout: Duration::ZERO,
            move_done_at: None,
            odom_start: None,
            search_from_odom: None,
            rejected_tag_seen: 0,
            search_retries: 0,
            stop_at_odom: None,
            drive_dir: 1.0,
            pending_shift_m: 0.0,
            relocating: false,
            approach_q: None,
            drive_refresh_at: Duration::ZERO,
            ugv_enabled: false,
            arm_stop_pending: false,
            init_move_sent: false,
            next_detect: Duration::ZERO,
            detections: heapless::Vec::new(),
            last_det_stamp: None,
            target_marker: None,
            target_seen: None,
            reloc_marker: None,
            reloc_plant: None,
            q_found: None,
            avg_at_sweep_pose: false,
            tmf: None,
            avg: MarkerAverager::default(),
            avg_retries: 0,
            avg_started: Duration::ZERO,
            job_seq: 0,
            await_job: None,
            job_inbox: heapless::Deque::new(),
            planner_model: ServerModel::default(),
            cap_seq: 0,
            await_cap: None,
            cap_inbox: heapless::Deque::new(),
            camera_model: ServerModel::default(),
            retry_job: None,
            view_index: 0,
            round: 0,
            targets: heapless::Vec::new(),
            target_i: 0,
            overhead_planned: false,
            overhead_visiting: false,
            pending_legs: heapless::Vec::new(),
            last_move_from: None,
            safe_cause: SafeCause::Fault,
            fault_clear_since: None,
            tripped: None,
            next_joint_log: Duration::ZERO,
            next_ugv_log: Duration::ZERO,
            next_counter_log: Duration::ZERO,
            counters: MissionCounters::default(),
        }
    }

    pub fn phase(&self) -> Phase {
        self.phase
    }
    pub fn params(&self) -> &MissionParams {
        &self.p
    }

    /// Whether a planner job or capture is outstanding (for the virtual-clock barrier).
    pub fn async_outstanding(&self) -> bool {
        self.await_job.is_some() || self.await_cap.is_some()
    }

    // ------------------------------------------------------------------ plumbing

    fn emit(&mut self, io: &Io, t: Telemetry) {
        if io.telemetry.push(t).is_err() {
            self.counters.telemetry_dropped += 1;
        }
    }

    fn enter(&mut self, now: Duration, io: &Io, phase: Phase, note: Note) {
        let spent = now.checked_sub(self.phase_since).unwrap_or_default();
        let g = self.phase.group() as usize;
        if let Some(c) = &mut self.cur {
            c.phase_ms[g] += spent;
        }
        if !matches!(
            phase,
            Phase::Stage1Move | Phase::Stage2Move | Phase::ToTravel
        ) {
            self.pending_legs.clear();
        }
        self.phase = phase;
        self.phase_since = now;
        let (plant, marker_id) = match &self.cur {
            Some(c) => (Some(c.idx), Some(c.marker_id)),
            None => (None, None),
        };
        self.emit(
            io,
            Telemetry::Phase {
                t: now,
                plant,
                marker_id,
                phase,
                note,
            },
        );
    }

    /// Submits a job; `false` when the queue was full (then retried next tick).
    fn submit(&mut self, now: Duration, io: &Io, job: Job) -> bool {
        self.job_seq += 1;
        let kind = job.kind();
        match io.links.submit_job(JobMsg {
            seq: self.job_seq,
            job,
        }) {
            Ok(()) => {
                self.await_job = Some((self.job_seq, kind, now));
                true
            }
            Err(m) => {
                self.counters.job_queue_full += 1;
                self.retry_job = Some(m.job);
                false
            }
        }
    }

    fn take_result(&mut self, now: Duration) -> Option<JobResult> {
        if self.job_inbox.front().is_some_and(|p| p.deliver_at <= now) {
            self.await_job = None;
            self.job_inbox.pop_front().map(|p| p.item)
        } else {
            None
        }
    }

    fn take_capture(&mut self, now: Duration) -> Option<CaptureResult> {
        if self.cap_inbox.front().is_some_and(|p| p.deliver_at <= now) {
            self.await_cap = None;
            self.cap_inbox.pop_front().map(|p| p.item)
        } else {
            None
        }
    }

    fn request_capture(&mut self, now: Duration, io: &Io) -> bool {
        let Some(a) = self.arm else { return false };
        self.cap_seq += 1;
        if io.links.submit_capture(CaptureRequest {
            seq: self.cap_seq,
            at: now,
            q: a.q_rad,
        }) {
            self.await_cap = Some((self.cap_seq, now));
            true
        } else {
            self.counters.capture_queue_full += 1;
            false
        }
    }

    fn q_now(&self) -> Joints {
        self.arm.map(|a| a.q_rad).unwrap_or(self.p.q_travel)
    }

    /// Guarded joint move. A refusal sends the mission to SafeStop and returns `false`.
    /// The speed is lowered to the envelope's Cartesian cap ([`Envelope::capped_speed_frac`]);
    /// without an arm state there is no start to check the path from: refused.
    fn command_move(&mut self, now: Duration, io: &mut Io, target: Joints, speed: f64) -> bool {
        let Some(from) = self.arm.map(|a| a.q_rad) else {
            self.counters.safety_refusals += 1;
            let v = crate::safety::Violation::ArmStateUnknown;
            self.safe_stop(now, io, SafeCause::Violation, Note::Violation(v));
            return false;
        };
        let speed = self.env.capped_speed_frac(&from, &target, speed);
        if let Err(v) = self.env.check_arm_move(&from, &target, speed) {
            self.counters.safety_refusals += 1;
            self.safe_stop(now, io, SafeCause::Violation, Note::Violation(v));
            return false;
        }
        self.arm_tag += 1;
        let cmd = ArmCommand::MoveJoints {
            target_rad: target,
            speed_frac: speed,
            tag: self.arm_tag,
        };
        if io.arm.command(cmd).is_err() {
            self.safe_stop(now, io, SafeCause::Fault, Note::ArmFault);
            return false;
        }
        // Expected duration at the commanded speed, plus the configured margin.
        let mut t = 0.0f64;
        for j in 0..6 {
            let v = speed * self.env.joint_speed_max_radps[j];
            if v > 0.0 {
                t = t.max((target[j] - from[j]).abs() / v);
            }
        }
        self.last_move_from = Some(from);
        self.move_tag = self.arm_tag;
        self.move_since = now;
        self.move_timeout = self.p.motion_timeout + Duration::from_secs_f64(t * 1.5);
        self.move_done_at = None;
        true
    }

    /// Starts the move to a view's joints `q` (Stage 1 head-on view or Stage 2 / overhead
    /// target `view`): straight there when the joint path clears the envelope; otherwise round
    /// the first detour of [`Self::route`] that clears it: to `q_init` first (noted
    /// `ViaSearchPose`), or back along the last move first (noted `Detour`); the Stage-1/2 move
    /// phase then commands the remaining legs. Not in the
    /// thesis: with the camera low beside the plant (Stage 1's h = 0.2 m view) the TM5-900's
    /// nearest solution is a different arm configuration, and the straight joint path to it from
    /// the closer view sweeps the tool through `ugv_body` (70 of 160 simulated plants lost that
    /// view).
    fn move_to_view(
        &mut self,
        now: Duration,
        io: &mut Io,
        q: Joints,
        speed: f64,
        view: u16,
    ) -> ViewMove {
        let done = |ok: bool| {
            if ok {
                ViewMove::Commanded
            } else {
                ViewMove::Refused
            }
        };
        match self.route(q, speed) {
            Route::Straight => done(self.command_move(now, io, q, speed)),
            Route::Blocked(v) => ViewMove::OutsideEnvelope(v),
            Route::Detour {
                retrace,
                search_pose,
            } => {
                let note = match retrace {
                    None => Note::ViaSearchPose { view },
                    Some(_) => Note::Detour {
                        to: MoveTarget::View(view),
                        retrace: true,
                        search_pose,
                    },
                };
                self.note(now, io, note);
                done(self.start_detour(now, io, q, speed, retrace, search_pose))
            }
        }
    }

    /// How the arm gets from its joints to `q` at `speed` inside the envelope, first that
    /// clears it: straight; through the search pose `q_init`; back along the last move to
    /// where it started ([`Self::last_move_from`]), then straight or through `q_init`. Not in
    /// the thesis: the TM5-900's closed-form IK can put a view in an arm configuration beside
    /// `ugv_body` from which most straight joint paths sweep the tool through it, while the
    /// way in is clear (a simulated Stage-2 view left the arm where every later target and
    /// the travel pose were refused, ending the row). Bounded (at most 7 path checks), no
    /// allocation.
    fn route(&self, q: Joints, speed: f64) -> Route {
        let from = self.q_now();
        let clear = |a: &Joints, b: &Joints| self.env.check_arm_move(a, b, speed).is_ok();
        let Err(straight) = self.env.check_arm_move(&from, &q, speed) else {
            return Route::Straight;
        };
        let home = self.p.q_init;
        if clear(&from, &home) && clear(&home, &q) {
            return Route::Detour {
                retrace: None,
                search_pose: true,
            };
        }
        if let Some(back) = self.last_move_from.filter(|b| clear(&from, b)) {
            if clear(&back, &q) {
                return Route::Detour {
                    retrace: Some(back),
                    search_pose: false,
                };
            }
            if clear(&back, &home) && clear(&home, &q) {
                return Route::Detour {
                    retrace: Some(back),
                    search_pose: true,
                };
            }
        }
        Route::Blocked(straight)
    }

    /// Commands the first leg of a detour to `q` ([`Route::Detour`]) and queues the others.
    fn start_detour(
        &mut self,
        now: Duration,
        io: &mut Io,
        q: Joints,
        speed: f64,
        retrace: Option<Joints>,
        search_pose: bool,
    ) -> bool {
        let mut legs: heapless::Vec<Joints, 3> = heapless::Vec::new();
        // capacity 3 holds every combination (retrace, search pose, target)
        legs.extend(retrace);
        if search_pose {
            let _ = legs.push(self.p.q_init);
        }
        let _ = legs.push(q);
        let first = legs[0];
        if !self.command_move(now, io, first, speed) {
            return false;
        }
        self.pending_legs.clear();
        for &leg in legs[1..].iter().rev() {
            let _ = self.pending_legs.push((leg, speed));
        }
        true
    }

    /// `true` once the last move completed and the arm has been still for `settle`.
    /// Handles the motion timeout.
    fn move_settled(&mut self, now: Duration, io: &mut Io) -> bool {
        let done = self
            .arm
            .is_some_and(|a| a.completed_tag >= self.move_tag && !a.moving);
        if done {
            let at = *self.move_done_at.get_or_insert(now);
            return now >= at + self.p.settle;
        }
        let rejected = self
            .arm
            .is_some_and(|a| self.move_tag != 0 && a.failed_tag >= self.move_tag);
        if rejected && self.rejected_tag_seen != self.move_tag {
            self.rejected_tag_seen = self.move_tag;
            // The controller refused this motion for good (ERROR, or CPERR beyond the driver's
            // retry cap): react now, as to a motion timeout, instead of waiting it out.
            self.move_since = now;
            self.motion_failed(now, io, Note::ArmCommandRejected);
            return false;
        }
        if now > self.move_since + self.move_timeout {
            self.motion_failed(now, io, Note::MotionTimeout);
        }
        false
    }

    /// A motion that will not complete (timed out or rejected): the configured reaction
    /// (`[watchdogs.motion_timeout]`).
    fn motion_failed(&mut self, now: Duration, io: &mut Io, note: Note) {
        match self.p.motion_timeout_reaction {
            Reaction::SafeStop | Reaction::Pause => self.safe_stop(now, io, SafeCause::Fault, note),
            Reaction::AbortPlant => {
                let _ = io.arm.command(ArmCommand::StopAndClear);
                self.fail_plant(now, io, PlantStatus::DriverFault, note);
            }
            Reaction::Log => {
                self.move_since = now;
                self.note(now, io, note);
            }
        }
    }

    fn camera_pose(&self, q: &Joints) -> Isometry3<f64> {
        self.env.kin.fk(q) * self.p.t_f_c
    }

    /// Joint state at `t` by linear interpolation of the recorded history (§1.4 note).
    fn q_at(&self, t: Duration) -> Joints {
        let mut prev: Option<&(Duration, Joints)> = None;
        for s in self.arm_hist.iter() {
            if s.0 >= t {
                return match prev {
                    Some(p) if s.0 > p.0 => {
                        let a = (t - p.0).as_secs_f64() / (s.0 - p.0).as_secs_f64();
                        let mut q = [0.0; 6];
                        for (j, qj) in q.iter_mut().enumerate() {
                            *qj = p.1[j] + (s.1[j] - p.1[j]) * a;
                        }
                        q
                    }
                    _ => s.1,
                };
            }
            prev = Some(s);
        }
        prev.map(|p| p.1).unwrap_or_else(|| self.q_now())
    }

    /// Odometry (m) at `t`, interpolated in the feedback history; the newest value when `t` is
    /// after it, the oldest kept one when before. A detection is ~1-3 camera periods old when it
    /// arrives; at 0.2 m/s that is several centimetres of travel the stop must not overshoot.
    fn odom_at(&self, t: Duration) -> f64 {
        let mut prev: Option<&(Duration, f64)> = None;
        for s in self.odom_hist.iter() {
            if s.0 >= t {
                return match prev {
                    Some(p) if s.0 > p.0 => {
                        let a = (t - p.0).as_secs_f64() / (s.0 - p.0).as_secs_f64();
                        p.1 + (s.1 - p.1) * a
                    }
                    _ => s.1,
                };
            }
            prev = Some(s);
        }
        prev.map(|p| p.1).unwrap_or_else(|| self.odom_m())
    }

    fn poll_detector(&mut self, now: Duration, io: &mut Io) -> bool {
        if now < self.next_detect {
            return false;
        }
        self.next_detect = now + self.p.detect_period;
        if io.detector.detect(now, &mut self.detections).is_err() {
            self.detections.clear();
        }
        if self.p.every_detection {
            for i in 0..self.detections.len() {
                let d = self.detections[i];
                let t_b_m = self.camera_pose(&self.q_at(d.stamp)) * d.t_c_m;
                self.emit(
                    io,
                    Telemetry::Marker {
                        t: d.stamp,
                        id: d.id,
                        t_c_m: pose7(&d.t_c_m),
                        t_b_m: pose7(&t_b_m),
                    },
                );
            }
        }
        true
    }

    fn registered_unprocessed(&self) -> Option<MarkerDetection> {
        self.detections
            .iter()
            .copied()
            .find(|d| self.p.registry_entry(d.id).is_some() && !self.processed.contains(&d.id))
    }

    fn summary(&self, now: Duration, status: PlantStatus) -> Option<PlantSummary> {
        let c = self.cur?;
        let mut phase_ms = [0u64; N_GROUPS];
        for (o, d) in phase_ms.iter_mut().zip(c.phase_ms.iter()) {
            *o = d.as_millis() as u64;
        }
        Some(PlantSummary {
            plant: c.idx,
            marker_id: c.marker_id,
            plant_name_index: c.entry.plant_name_index,
            status,
            t_b_p: c.t_b_p,
            marker_std_m: c.std_m,
            marker_samples: c.samples,
            stage1_views: c.stage1_views,
            stage2_views: c.stage2_views,
            stage2_rounds: c.rounds,
            phase_ms,
            started: c.started,
            ended: now,
            approach: c.approach,
        })
    }

    /// Failure branch for the current plant: record, report, travel pose, next plant.
    fn fail_plant(&mut self, now: Duration, io: &mut Io, status: PlantStatus, note: Note) {
        if !self.plant_open() {
            self.note(now, io, note); // already reported: nothing to close
            return;
        }
        self.counters.plants_failed += 1;
        if self.p.after_plant_failure == AfterFailure::EndMission {
            self.end_after_plant = true;
        }
        self.abandon_async(io);
        self.enter(now, io, Phase::Report, note);
        self.finish_plant(now, io, status);
    }

    /// Drops outstanding job/capture expectations; late answers are counted stale (frames
    /// returned to the pool).
    fn abandon_async(&mut self, io: &Io) {
        self.await_job = None;
        self.job_inbox.clear();
        self.drop_retry_job(io);
        self.await_cap = None;
        while let Some(p) = self.cap_inbox.pop_front() {
            if let Ok((h, _)) = p.item.outcome {
                io.pool.release(h);
            }
        }
    }

    /// Drops the job waiting for queue room; a cloud frame it carries goes back to the pool.
    /// A plant's record (`FinishPlant`) is kept: it is sent when there is room.
    fn drop_retry_job(&mut self, io: &Io) {
        match self.retry_job.take() {
            Some(Job::FilterAndMerge { frame, .. }) => io.pool.release(frame),
            Some(j @ Job::FinishPlant { .. }) => self.retry_job = Some(j),
            _ => {}
        }
    }

    /// A plant is being measured and its record has not gone out.
    fn plant_open(&self) -> bool {
        self.cur.is_some_and(|c| !c.reported)
    }

    /// Sends the current plant's record, once (a plant already reported is left as it is).
    fn finish_plant(&mut self, now: Duration, io: &mut Io, status: PlantStatus) {
        if self.cur.is_some_and(|c| c.reported) {
            return;
        }
        if let Some(c) = self.cur.as_mut() {
            c.reported = true;
        }
        if let Some(s) = self.summary(now, status) {
            if !self.submit(now, io, Job::FinishPlant { summary: s }) {
                // retried from `retry_job` next tick
            }
        }
    }

    fn safe_stop(&mut self, now: Duration, io: &mut Io, cause: SafeCause, note: Note) {
        let _ = io.ugv.command(UgvCommand::Stop);
        self.send_arm_stop(io);
        self.safe_cause = cause;
        self.fault_clear_since = None;
        self.enter(now, io, Phase::SafeStop, note);
    }

    /// Arm `StopAndClear`; refused by the driver (mailbox full, Listen Node down) it is
    /// counted and left pending, re-sent every SafeStop tick until taken.
    fn send_arm_stop(&mut self, io: &mut Io) {
        let ok = io.arm.command(ArmCommand::StopAndClear).is_ok();
        if !ok {
            self.counters.arm_stop_refused += 1;
        }
        self.arm_stop_pending = !ok;
    }

    /// End of row: the next registered plant that was neither processed nor seen gets a
    /// `NotSeen` record (one per call; the caller waits for its job). `false` when none is left
    /// (or the mission stopped early on purpose: plant limit / time limit / end-mission policy).
    fn report_not_seen(&mut self, now: Duration, io: &mut Io) -> bool {
        let limit_hit = self.p.max_plants > 0 && self.processed.len() as u32 >= self.p.max_plants;
        if limit_hit || self.end_after_plant || self.processed.is_full() {
            return false;
        }
        let Some(entry) = self
            .p
            .registry
            .iter()
            .copied()
            .find(|e| !self.processed.contains(&e.marker_id))
        else {
            return false;
        };
        self.start_plant_record(now, entry.marker_id);
        self.counters.plants_failed += 1;
        self.finish_plant(now, io, PlantStatus::NotSeen);
        if let Some(c) = self.cur.take() {
            let _ = self.processed.push(c.marker_id);
        }
        true
    }

    fn next_plant_or_end(&mut self, now: Duration, io: &mut Io) {
        if let Some(c) = self.cur.take() {
            let _ = self.processed.push(c.marker_id);
        }
        self.counters.plants_done = self.processed.len() as u32;
        let limit_hit = self.p.max_plants > 0 && self.processed.len() as u32 >= self.p.max_plants;
        if limit_hit || self.end_after_plant {
            self.enter(now, io, Phase::EndOfRow, Note::None);
        } else {
            self.start_drive(now, io);
        }
    }

    fn start_drive(&mut self, now: Duration, io: &mut Io) {
        if self.odom_start.is_none() && self.ugv.is_some() {
            // The row is measured from the first drive (Init sets it; a fault during Init
            // recovers straight into a drive).
            self.odom_start = Some(self.odom_m());
        }
        if self.send_drive(now, io) {
            self.enter(now, io, Phase::DriveRow, Note::None);
        }
    }

    /// Sends (or refreshes) the cruise command after the envelope check; on a refusal or a
    /// UGV fault it goes to SafeStop and returns `false`.
    fn send_drive(&mut self, now: Duration, io: &mut Io) -> bool {
        let q = self.q_now();
        let moving = self.arm.is_none_or(|a| a.moving);
        // Backing up to an overshot marker, and re-positioning, at half the cruise speed.
        let v = if self.drive_dir < 0.0 || self.relocating {
            0.5 * self.p.ugv_cruise_mps * self.drive_dir.signum()
        } else {
            self.p.ugv_cruise_mps
        };
        if let Err(vi) = self.env.check_ugv_motion(v, 0.0, &q, moving) {
            self.counters.safety_refusals += 1;
            self.safe_stop(now, io, SafeCause::Violation, Note::Violation(vi));
            return false;
        }
        if io
            .ugv
            .command(UgvCommand::Motion {
                linear_mps: v,
                angular_radps: 0.0,
            })
            .is_err()
        {
            self.safe_stop(now, io, SafeCause::Fault, Note::UgvFault);
            return false;
        }
        self.drive_refresh_at = now + DRIVE_REFRESH;
        true
    }

    fn odom_m(&self) -> f64 {
        self.ugv
            .map(|u| 0.5 * (u.odom_left_m + u.odom_right_m))
            .unwrap_or(0.0)
    }

    // ------------------------------------------------------------------ inputs

    fn read_inputs(&mut self, now: Duration, io: &mut Io) {
        if let Some(a) = io.arm.state() {
            if self.arm.is_none_or(|o| o.stamp != a.stamp) {
                if self.arm_hist.is_full() {
                    let _ = self.arm_hist.pop_front();
                }
                let _ = self.arm_hist.push_back((a.stamp, a.q_rad));
            }
            self.arm = Some(a);
        }
        if let Some(u) = io.ugv.feedback() {
            if self.odom_hist.back().is_none_or(|b| u.stamp > b.0) {
                if self.odom_hist.is_full() {
                    let _ = self.odom_hist.pop_front();
                }
                let _ = self
                    .odom_hist
                    .push_back((u.stamp, 0.5 * (u.odom_left_m + u.odom_right_m)));
            }
            self.ugv = Some(u);
        }
        while let Some(r) = io.links.results.pop() {
            match self.await_job {
                Some((seq, _, submit)) if seq == r.seq => {
                    let deliver_at = if self.virtual_clock {
                        let c = &self.p.virtual_costs;
                        let cost = c.job_fixed
                            + Duration::from_nanos(r.quanta.saturating_mul(c.ns_per_quantum));
                        self.planner_model.deliver_at(submit, cost)
                    } else {
                        now
                    };
                    if self
                        .job_inbox
                        .push_back(Pending {
                            deliver_at,
                            item: r,
                        })
                        .is_err()
                    {
                        self.counters.stale_results += 1;
                    }
                }
                _ => {
                    if self.virtual_clock {
                        // Keep the worker model in step even for abandoned jobs.
                        let c = &self.p.virtual_costs;
                        let cost = c.job_fixed
                            + Duration::from_nanos(r.quanta.saturating_mul(c.ns_per_quantum));
                        let _ = self.planner_model.deliver_at(now, cost);
                    }
                    self.counters.stale_results += 1;
                }
            }
        }
        while let Some(f) = io.links.frames.pop() {
            match self.await_cap {
                Some((seq, submit)) if seq == f.seq => {
                    let deliver_at = if self.virtual_clock {
                        self.camera_model
                            .deliver_at(submit, self.p.virtual_costs.capture)
                    } else {
                        now
                    };
                    if let Err(p) = self.cap_inbox.push_back(Pending {
                        deliver_at,
                        item: f,
                    }) {
                        if let Ok((h, _)) = p.item.outcome {
                            io.pool.release(h);
                        }
                    }
                }
                _ => {
                    if let Ok((h, _)) = f.outcome {
                        io.pool.release(h);
                    }
                    self.counters.stale_results += 1;
                }
            }
        }
    }

    fn log_periodic(&mut self, now: Duration, io: &Io) {
        if now >= self.next_joint_log {
            self.next_joint_log = now + self.p.joint_log_period;
            if let Some(a) = self.arm {
                let flange = pose7(&self.env.kin.fk(&a.q_rad));
                self.emit(
                    io,
                    Telemetry::Joint {
                        t: now,
                        q_rad: a.q_rad,
                        flange,
                        moving: a.moving,
                    },
                );
            }
        }
        if now >= self.next_ugv_log {
            self.next_ugv_log = now + self.p.ugv_log_period;
            if let Some(u) = self.ugv {
                let odom_m = self.odom_m();
                self.emit(
                    io,
                    Telemetry::Ugv {
                        t: now,
                        linear_mps: u.linear_mps,
                        angular_radps: u.angular_radps,
                        odom_m,
                    },
                );
            }
        }
        if now >= self.next_counter_log {
            self.next_counter_log = now + self.p.summary_period;
            let c = self.counters;
            self.emit(
                io,
                Telemetry::Counters {
                    t: now,
                    pool_exhausted: io.pool.exhaustion_count(),
                    jobs_full: io.links.jobs_full.load(Ordering::Relaxed),
                    captures_full: io.links.captures_full.load(Ordering::Relaxed),
                    telemetry_dropped: c.telemetry_dropped,
                    safety_refusals: c.safety_refusals,
                    watchdog_trips: c.watchdog_trips,
                },
            );
        }
    }

    /// Watchdogs + device fault flags. Returns `true` when the mission step must be held.
    fn supervise(&mut self, now: Duration, io: &mut Io) -> bool {
        if matches!(self.phase, Phase::Done | Phase::SafeStop) {
            return false;
        }
        if io.links.shutdown.load(Ordering::Acquire) {
            // Only a dying worker sets it while the mission runs (`ShutdownOnPanic`).
            self.abandon_async(io);
            self.safe_stop(now, io, SafeCause::Fault, Note::WorkerLost);
            return true;
        }
        if io.links.stop_requested.load(Ordering::Acquire) {
            self.end_after_plant = true;
            self.safe_stop(now, io, SafeCause::StopRequested, Note::StopRequested);
            return true;
        }
        let inputs = WatchInputs {
            ugv_stamp: self.ugv.map(|u| u.stamp),
            arm_stamp: self.arm.map(|a| a.stamp),
            capture_since: self.await_cap.map(|c| c.1),
            job_since: self.await_job.map(|j| j.2),
        };
        let trip = self.wd.check(now, &inputs);
        let arm_fault = self.arm.is_some_and(|a| a.error);
        let arm_out_of_range = self.arm.is_some_and(|a| a.out_of_range);
        let ugv_fault = self
            .ugv
            .is_some_and(|u| u.vehicle_state != VehicleState::Normal);
        if arm_fault {
            self.safe_stop(now, io, SafeCause::Fault, Note::ArmFault);
            return true;
        }
        if arm_out_of_range {
            // The joints the envelope checks against can no longer be trusted (issue 4 flags
            // them, the safety rule "nothing moves without the envelope check" applies).
            self.safe_stop(now, io, SafeCause::Fault, Note::ArmOutOfRange);
            return true;
        }
        if ugv_fault {
            self.safe_stop(now, io, SafeCause::Fault, Note::UgvFault);
            return true;
        }
        let Some(t) = trip else {
            self.tripped = None;
            return false;
        };
        let reaction = match t {
            WatchdogTrip::UgvFeedback { .. } | WatchdogTrip::UgvNeverSeen => self.p.reactions[0],
            WatchdogTrip::ArmState { .. } | WatchdogTrip::ArmNeverSeen => self.p.reactions[1],
            WatchdogTrip::CameraFrame { .. } => self.p.reactions[2],
            WatchdogTrip::PlannerJob { .. } => self.p.reactions[3],
        };
        if matches!(
            t,
            WatchdogTrip::UgvFeedback { .. }
                | WatchdogTrip::UgvNeverSeen
                | WatchdogTrip::ArmState { .. }
                | WatchdogTrip::ArmNeverSeen
        ) {
            // Whatever the reaction: no UGV motion on stale feedback (idempotent, non-blocking;
            // a drive resumes on its next refresh once the input is fresh).
            let _ = io.ugv.command(UgvCommand::Stop);
        }
        let first = self.tripped.is_none();
        self.tripped = Some(t);
        if first {
            self.counters.watchdog_trips += 1;
        }
        match reaction {
            Reaction::SafeStop => {
                self.safe_stop(now, io, SafeCause::Fault, Note::Watchdog(t));
                true
            }
            Reaction::Pause => {
                // The mission holds (no new step) until the input is fresh again; the pause is
                // recorded once per trip.
                if first {
                    self.note(now, io, Note::Watchdog(t));
                }
                true
            }
            Reaction::AbortPlant => {
                // (check-config allows it for the camera and planner watchdogs only: a stale
                // arm state / UGV feedback is never answered by moving on.)
                self.await_cap = None;
                if self.plant_open() && self.phase != Phase::Report {
                    let _ = io.ugv.command(UgvCommand::Stop);
                    self.send_arm_stop(io);
                    self.fail_plant(now, io, PlantStatus::DriverFault, Note::Watchdog(t));
                    true
                } else if self.phase == Phase::Report
                    && matches!(t, WatchdogTrip::PlannerJob { .. })
                {
                    // The plant's report job itself is overdue: the plant is closed without
                    // it (waiting would hold the row for good; its late answer is stale).
                    self.await_job = None;
                    self.retry_job = None; // a FinishPlant still waiting for room (no frame)
                    self.job_inbox.clear();
                    if first {
                        self.note(now, io, Note::Watchdog(t));
                    }
                    self.to_travel(now, io);
                    true
                } else {
                    self.await_job = None;
                    true
                }
            }
            Reaction::Log => {
                if first {
                    self.note(now, io, Note::Watchdog(t));
                }
                false
            }
        }
    }

    /// A planner job that panicked (the planner thread caught it and serves the next job):
    /// the plant closes as [`PlantStatus::PlannerFault`] with what was measured, and the row
    /// goes on — the arm is stopped first when it moves (its path to the travel pose is
    /// checked from where it stops). The record job's own panic is answered by the record the
    /// planner wrote from the summary; the Report phase takes that answer as usual. Returns
    /// `true` when this tick's step is done.
    fn on_planner_panic(&mut self, now: Duration, io: &mut Io) -> bool {
        let panicked = self.job_inbox.front().is_some_and(|p| {
            p.deliver_at <= now
                && p.item.status == JobStatus::Panicked
                && p.item.kind != JobKind::FinishPlant
        });
        if !panicked {
            return false;
        }
        let Some(r) = self.take_result(now) else {
            return false;
        };
        self.log_job(now, io, &r);
        if self.arm.is_some_and(|a| a.moving) {
            self.send_arm_stop(io);
        }
        self.fail_plant(
            now,
            io,
            PlantStatus::PlannerFault,
            Note::PlannerPanic { kind: r.kind },
        );
        true
    }

    // ------------------------------------------------------------------ the tick

    /// One tick of the mission at process time `now`.
    pub fn step(&mut self, now: Duration, io: &mut Io) -> TickControl {
        if !self.running {
            self.running = true;
            self.started = now;
            self.phase_since = now;
            self.wd = Watchdogs::new(self.wd.limits, now);
        }
        self.read_inputs(now, io);
        self.log_periodic(now, io);
        // Faults and watchdogs first, every tick, even while a job waits for queue room.
        if self.supervise(now, io) {
            return TickControl::Continue;
        }
        if self.on_planner_panic(now, io) {
            return TickControl::Continue;
        }
        if let Some(job) = self.retry_job.take() {
            if !self.submit(now, io, job) {
                return TickControl::Continue;
            }
        }
        if let Some(max) = self.p.max_duration {
            let over = now > self.started + max
                && !matches!(
                    self.phase,
                    Phase::EndOfRow | Phase::Done | Phase::SafeStop | Phase::Report
                );
            if over && self.cur.is_some_and(|c| c.reported) {
                // Reported already (on its way to the travel pose): the row ends after it.
                if !self.end_after_plant {
                    self.end_after_plant = true;
                    self.note(now, io, Note::MissionTimeLimit);
                }
            } else if over {
                self.end_after_plant = true;
                if self.plant_open() {
                    let _ = io.ugv.command(UgvCommand::Stop);
                    self.send_arm_stop(io);
                    self.fail_plant(now, io, PlantStatus::Aborted, Note::MissionTimeLimit);
                } else {
                    let _ = io.ugv.command(UgvCommand::Stop);
                    self.enter(now, io, Phase::EndOfRow, Note::MissionTimeLimit);
                }
                return TickControl::Continue;
            }
        }
        self.step_phase(now, io)
    }

    fn step_phase(&mut self, now: Duration, io: &mut Io) -> TickControl {
        match self.phase {
            Phase::Init => self.on_init(now, io),
            Phase::DriveRow => self.on_drive(now, io),
            Phase::StopUgv => {
                let stopped = self
                    .ugv
                    .is_some_and(|u| u.linear_mps.abs() < self.p.ugv_stopped_mps);
                if stopped && self.reloc_plant.is_some() {
                    let (t_b_p, odom_then) = self.reloc_plant.take().expect("checked");
                    let dx = self.odom_m() - odom_then;
                    let t_b_p_now = Translation3::new(-dx, 0.0, 0.0) * t_b_p;
                    let (std_m, samples) = self.cur.map_or(([0.0; 3], 0), |c| (c.std_m, c.samples));
                    self.begin_plant(now, io, t_b_p_now, std_m, samples);
                } else if stopped && self.reloc_marker.is_some() {
                    // Dead-reckon the board along the row (x of {B} = driving direction).
                    let (t_b_m, odom_then) = self.reloc_marker.take().expect("checked");
                    let dx = self.odom_m() - odom_then;
                    let t_b_m_now = Translation3::new(-dx, 0.0, 0.0) * t_b_m;
                    self.plan_closer_view_at(now, io, t_b_m_now);
                } else if stopped {
                    let q = self.p.q_init;
                    if self.command_move(now, io, q, self.p.move_speed_frac) {
                        self.enter(now, io, Phase::ToQinit, Note::None);
                    }
                }
            }
            Phase::ToQinit => {
                if self.move_settled(now, io) {
                    let mut q = self.p.q_init;
                    q[0] = self.p.sweep_end_j1_rad;
                    if self.command_move(now, io, q, self.p.sweep_speed_frac) {
                        self.tmf = None;
                        self.enter(now, io, Phase::Sweep, Note::None);
                    }
                }
            }
            Phase::Sweep => self.on_sweep(now, io),
            Phase::SweepStopping => {
                if self.arm.is_some_and(|a| !a.moving) {
                    self.plan_closer_view(now, io);
                }
            }
            Phase::PlanCloserView => {
                if let Some(r) = self.take_result(now) {
                    self.log_job(now, io, &r);
                    match r.payload {
                        Payload::Ik { q: Some(q) } => {
                            let speed = self.p.move_speed_frac;
                            match self.env.check_arm_move(&self.q_now(), &q, speed) {
                                // A planned pose outside the envelope is a planning failure of
                                // this plant (skip it), not a command violation.
                                Err(straight) => self.fail_plant(
                                    now,
                                    io,
                                    PlantStatus::IkFailure,
                                    Note::EnvelopeSkipped { view: 0, straight },
                                ),
                                Ok(()) => {
                                    if self.command_move(now, io, q, speed) {
                                        self.enter(now, io, Phase::ToCloserView, Note::None);
                                    }
                                }
                            }
                        }
                        _ => {
                            // The closer view is out of reach from here: move the UGV so the
                            // marker comes abeam of the arm, then sweep again.
                            self.relocate_or_fail(
                                now,
                                io,
                                true,
                                PlantStatus::IkFailure,
                                Note::IkInfeasible { view: 0 },
                            )
                        }
                    }
                }
            }
            Phase::ToCloserView => {
                if self.move_settled(now, io) {
                    self.avg.clear();
                    self.avg_retries = 0;
                    self.avg_started = now;
                    self.last_det_stamp = None;
                    self.enter(now, io, Phase::Averaging, Note::None);
                }
            }
            Phase::Averaging => self.on_averaging(now, io),
            Phase::BeginPlant => {
                if let Some(r) = self.take_result(now) {
                    self.log_job(now, io, &r);
                    self.view_index = 0;
                    self.enter(now, io, Phase::Stage1Plan, Note::None);
                    self.plan_head_on(now, io);
                }
            }
            Phase::Stage1Plan => self.on_stage1_plan(now, io),
            Phase::Stage1Move | Phase::Stage2Move => {
                if self.move_settled(now, io) {
                    if let Some((q, speed)) = self.pending_legs.pop() {
                        // At a detour's waypoint: its next leg (command_move checks it again).
                        self.command_move(now, io, q, speed);
                    } else if self.request_capture(now, io) {
                        let next = if self.phase == Phase::Stage1Move {
                            Phase::Stage1Capture
                        } else {
                            Phase::Stage2Capture
                        };
                        self.enter(now, io, next, Note::None);
                    }
                }
            }
            Phase::Stage1Capture | Phase::Stage2Capture => self.on_capture(now, io),
            Phase::Stage1Merge => self.on_stage1_merge(now, io),
            Phase::Occlusion => self.on_occlusion(now, io),
            Phase::Stage2Rank | Phase::OverheadPlan => {
                if let Some(r) = self.take_result(now) {
                    self.log_job(now, io, &r);
                    self.targets.clear();
                    let mut candidates = 0;
                    if let Payload::Ranked {
                        targets,
                        n_candidates,
                    } = r.payload
                    {
                        self.targets = targets;
                        candidates = n_candidates;
                    }
                    self.target_i = 0;
                    self.overhead_visiting = self.phase == Phase::OverheadPlan;
                    if self.overhead_visiting {
                        let reachable = self.targets.len() as u8;
                        self.note(
                            now,
                            io,
                            Note::OverheadViews {
                                candidates,
                                reachable,
                            },
                        );
                    }
                    self.next_stage2_target(now, io);
                }
            }
            Phase::Stage2Merge => {
                if let Some(r) = self.take_result(now) {
                    self.log_job(now, io, &r);
                    self.log_merge(now, io, &r);
                    self.target_i += 1;
                    self.next_stage2_target(now, io);
                }
            }
            Phase::Segment => {
                if let Some(r) = self.take_result(now) {
                    self.log_job(now, io, &r);
                    match (self.p.approach_speed_frac, self.cur) {
                        (Some(_), Some(c)) => {
                            let seed = self.q_now();
                            if self.submit(now, io, Job::PlanApproach { plant: c.idx, seed }) {
                                self.enter(now, io, Phase::ApproachPlan, Note::None);
                            }
                        }
                        _ => {
                            self.enter(now, io, Phase::Report, Note::None);
                            self.finish_plant(now, io, PlantStatus::Done);
                        }
                    }
                }
            }
            Phase::ApproachPlan => {
                if let Some(r) = self.take_result(now) {
                    self.log_job(now, io, &r);
                    self.on_approach_plan(now, io, r.payload);
                }
            }
            Phase::ApproachPre => {
                if self.move_settled(now, io) {
                    let touch = self.approach_q.map(|(_, t)| t);
                    self.approach_leg(now, io, touch, Phase::ApproachTouch);
                }
            }
            Phase::ApproachTouch => {
                if self.move_settled(now, io) {
                    if let Some(a) = self.cur.as_mut().and_then(|c| c.approach.as_mut()) {
                        a.outcome = ApproachOutcome::Reached;
                    }
                    let pre = self.approach_q.map(|(p, _)| p);
                    self.approach_leg(now, io, pre, Phase::ApproachRetreat);
                }
            }
            Phase::ApproachRetreat => {
                if self.move_settled(now, io) {
                    self.approach_q = None;
                    self.enter(now, io, Phase::Report, Note::None);
                    self.finish_plant(now, io, PlantStatus::Done);
                }
            }
            Phase::Report => {
                if self.await_job.is_none() && self.retry_job.is_none() && self.cur.is_none() {
                    // nothing to report (no plant)
                    self.to_travel(now, io);
                } else if let Some(r) = self.take_result(now) {
                    if r.kind == JobKind::FinishPlant {
                        self.log_job(now, io, &r);
                        self.to_travel(now, io);
                    }
                }
            }
            Phase::ToTravel => {
                if self.move_settled(now, io) {
                    if let Some((q, speed)) = self.pending_legs.pop() {
                        // At a detour's waypoint: its next leg (checked again).
                        self.command_move(now, io, q, speed);
                    } else {
                        self.next_plant_or_end(now, io);
                    }
                }
            }
            Phase::Relocate => {
                if self.move_settled(now, io) {
                    let shift = self.pending_shift_m;
                    self.stop_at_odom = Some(self.odom_m() + shift);
                    self.drive_dir = if shift < 0.0 { -1.0 } else { 1.0 };
                    self.relocating = true;
                    self.start_drive(now, io);
                }
            }
            Phase::EndOfRow => {
                if let Some(r) = self.take_result(now) {
                    self.log_job(now, io, &r);
                }
                if self
                    .ugv
                    .is_none_or(|u| u.linear_mps.abs() < self.p.ugv_stopped_mps)
                    && self.await_job.is_none()
                    && self.retry_job.is_none()
                    && !self.report_not_seen(now, io)
                {
                    let odom_m = self.odom_m() - self.odom_start.unwrap_or(0.0);
                    self.enter(now, io, Phase::Done, Note::EndOfRow { odom_m });
                }
            }
            Phase::SafeStop => self.on_safe_stop(now, io),
            Phase::Done => return TickControl::Stop,
        }
        TickControl::Continue
    }

    fn log_job(&mut self, now: Duration, io: &Io, r: &JobResult) {
        let wall_us = if self.virtual_clock {
            0
        } else {
            r.wall_ns / 1000
        };
        self.emit(
            io,
            Telemetry::Job {
                t: now,
                kind: r.kind,
                status: r.status,
                quanta: r.quanta,
                wall_us,
            },
        );
    }

    fn on_init(&mut self, now: Duration, io: &mut Io) {
        if !self.ugv_enabled {
            let _ = io.ugv.command(UgvCommand::EnableCanControl);
            self.ugv_enabled = true;
        }
        if self.arm.is_none() || self.ugv.is_none() {
            return; // watchdogs cover devices that never report
        }
        if !self.init_move_sent {
            // Only now: the path to the travel pose is checked from the arm's reported joints.
            self.init_move_sent = true;
            let q = self.p.q_travel;
            if !self.command_move(now, io, q, self.p.move_speed_frac) {
                return;
            }
        }
        if self.move_settled(now, io) {
            self.odom_start = Some(self.odom_m());
            self.start_drive(now, io);
        }
    }

    /// Opens the record of the plant of registered board `marker_id` (the current plant).
    fn start_plant_record(&mut self, now: Duration, marker_id: u32) {
        let Some(entry) = self.p.registry_entry(marker_id).copied() else {
            return;
        };
        self.cur = Some(CurPlant {
            idx: self.next_plant_idx,
            marker_id,
            entry,
            workspace: false,
            t_b_p: None,
            std_m: [0.0; 3],
            samples: 0,
            stage1_views: 0,
            stage2_views: 0,
            rounds: 0,
            n_global: 0,
            started: now,
            phase_ms: [Duration::ZERO; N_GROUPS],
            approach: None,
            relocations: 0,
            reported: false,
        });
        self.next_plant_idx += 1;
    }

    fn on_drive(&mut self, now: Duration, io: &mut Io) {
        let travelled = self.odom_m() - self.odom_start.unwrap_or(0.0);
        if travelled >= self.p.row_length_m {
            let _ = io.ugv.command(UgvCommand::Stop);
            self.enter(
                now,
                io,
                Phase::EndOfRow,
                Note::EndOfRow { odom_m: travelled },
            );
            return;
        }
        if let Some(stop) = self.stop_at_odom {
            let reached = if self.drive_dir < 0.0 {
                self.odom_m() <= stop
            } else {
                self.odom_m() >= stop
            };
            if reached {
                self.search_from_odom = Some(self.odom_m());
                self.stop_at_odom = None;
                self.drive_dir = 1.0;
                self.relocating = false;
                let _ = io.ugv.command(UgvCommand::Stop);
                self.enter(now, io, Phase::StopUgv, Note::None);
                return;
            }
        }
        // Search stop (not in the thesis): no board detected on the way for `search_gap_m` (a
        // board hidden from the travel pose by its plant's leaves): stop and sweep here.
        let from = *self.search_from_odom.get_or_insert(self.odom_m());
        if self.stop_at_odom.is_none()
            && self.p.search_gap_m > 0.0
            && self.odom_m() - from >= self.p.search_gap_m
        {
            self.search_from_odom = Some(self.odom_m());
            self.search_retries = 0;
            self.cur = None;
            self.target_marker = None;
            self.target_seen = None;
            let _ = io.ugv.command(UgvCommand::Stop);
            self.enter(now, io, Phase::StopUgv, Note::SearchStop);
            return;
        }
        // The UGV link stops a motion that is not refreshed (its command-refresh watchdog,
        // 250 ms by default, inside the vehicle's own 500 ms one): re-send it, re-checked.
        if now >= self.drive_refresh_at && !self.send_drive(now, io) {
            return;
        }
        if self.poll_detector(now, io) {
            // Nearest registered, unprocessed marker ahead (a nearer one seen later wins).
            let mut best: Option<(MarkerDetection, f64)> = None;
            for d in self.detections.iter().copied() {
                if self.target_marker == Some(d.id) && self.cur.is_some() {
                    // The newest sighting of the board being approached.
                    let t_b_m = self.camera_pose(&self.q_at(d.stamp)) * d.t_c_m;
                    self.target_seen = Some((t_b_m, self.odom_at(d.stamp)));
                }
                if self.p.registry_entry(d.id).is_none() || self.processed.contains(&d.id) {
                    continue;
                }
                // Along-row position on the odometry axis (detections have different ages).
                let x = (self.camera_pose(&self.q_at(d.stamp)) * d.t_c_m)
                    .translation
                    .x
                    + self.odom_at(d.stamp);
                if best.is_none_or(|(_, bx)| x < bx) {
                    best = Some((d, x));
                }
            }
            let pending_ahead = self.stop_at_odom.map(|s| s + self.p.stop_x_offset_m);
            let take = match (best, pending_ahead) {
                (Some((d, x)), Some(p)) => {
                    (x < p - 0.05 && self.cur.is_none_or(|c| c.marker_id != d.id)).then_some(d)
                }
                (Some((d, _)), None) => Some(d),
                _ => None,
            };
            if let Some(d) = take {
                if self.cur.is_some() {
                    // Re-target: the plant record is replaced before anything was done with it.
                    self.next_plant_idx -= 1;
                }
                // §2 step 2: stop with the marker abeam of the arm base. The detection gives the
                // marker's x in {B} (driving direction); dead-reckon the rest on odometry.
                let t_b_m = self.camera_pose(&self.q_at(d.stamp)) * d.t_c_m;
                let ahead = t_b_m.translation.x - self.p.stop_x_offset_m;
                // Dead-reckoned from where the UGV was when the frame was taken.
                let stop = self.odom_at(d.stamp) + ahead;
                self.stop_at_odom = Some(stop);
                // A marker first seen after its stop point was passed (occluded by leaves on
                // the way): back up to it rather than measure from a pose the arm cannot reach.
                let dir = if stop < self.odom_m() - REVERSE_TOLERANCE_M {
                    -1.0
                } else {
                    1.0
                };
                if dir != self.drive_dir {
                    self.drive_dir = dir;
                    self.drive_refresh_at = now; // re-command at once in the new direction
                }
                self.start_plant_record(now, d.id);
                self.target_marker = Some(d.id);
                self.target_seen = Some((t_b_m, self.odom_at(d.stamp)));
                self.reloc_marker = None;
                self.reloc_plant = None;
                self.q_found = None;
                self.avg_at_sweep_pose = false;
                self.emit(
                    io,
                    Telemetry::Marker {
                        t: d.stamp,
                        id: d.id,
                        t_c_m: pose7(&d.t_c_m),
                        t_b_m: pose7(&t_b_m),
                    },
                );
            }
        }
    }

    fn on_sweep(&mut self, now: Duration, io: &mut Io) {
        if self.poll_detector(now, io) {
            // The marker the UGV stopped for (neighbours ahead are seen first on the way).
            let target = self.target_marker;
            let found = self
                .detections
                .iter()
                .copied()
                .find(|d| Some(d.id) == target)
                .or_else(|| {
                    if target.is_none() {
                        self.registered_unprocessed()
                    } else {
                        None
                    }
                });
            if let Some(d) = found {
                let _ = io.arm.command(ArmCommand::StopAndClear);
                self.tmf = Some((d.stamp, d.t_c_m));
                let q_seen = self.q_at(d.stamp);
                let t_b_m = self.camera_pose(&q_seen) * d.t_c_m;
                self.target_seen = Some((t_b_m, self.odom_at(d.stamp)));
                self.q_found = Some(q_seen);
                self.avg_at_sweep_pose = false;
                if let Some(c) = &mut self.cur {
                    if c.marker_id != d.id {
                        c.marker_id = d.id;
                        c.entry = *self.p.registry_entry(d.id).expect("checked registered");
                    }
                } else {
                    // Found by a search stop.
                    self.start_plant_record(now, d.id);
                    self.target_marker = Some(d.id);
                }
                self.enter(now, io, Phase::SweepStopping, Note::None);
                return;
            }
        }
        if self.move_settled(now, io) {
            if self.cur.is_none() {
                // A search stop found nothing. The board of a plant missed on the way is most
                // likely just abeam or behind (it stood ~one spacing ahead of the last stop):
                // sweep again half a relocation step further back, up to `relocate_max` times,
                // then travel pose and drive on.
                if self.search_retries < self.p.relocate_max {
                    self.search_retries += 1;
                    let shift = -0.5 * self.p.relocate_step_m;
                    self.start_relocation(now, io, self.search_retries, shift);
                    return;
                }
                let q = self.p.q_travel;
                if self.command_move(now, io, q, self.p.move_speed_frac) {
                    self.enter(now, io, Phase::ToTravel, Note::None);
                }
                return;
            }
            // Not seen over the whole sweep (a leaf in front of the board): look again from
            // another UGV position.
            self.relocate_or_fail(now, io, false, PlantStatus::NoMarker, Note::None);
        }
    }

    /// Bounded re-localization (not in the thesis, whose operator re-placed the UGV by hand):
    /// up to `relocate_max` times per plant the arm goes to its travel pose and the UGV shifts
    /// along the row. A marker the sweep did not see (leaves of its own plant in front of the
    /// board) is looked for again with the board at `relocate_unseen_x_m` in `{B}` (from its
    /// last detection on the way; without one: `-relocate_step_m`, then `+2 relocate_step_m`).
    /// A marker seen but whose closer view is out of reach or hidden (`seen`; its latest
    /// sighting `target_seen`) is brought to `relocate_marker_x_m` and the closer view is
    /// planned from its dead-reckoned pose without a new sweep. Each attempt is recorded (`Note::Relocate`);
    /// when they are spent the plant fails with `status` / `note`.
    fn relocate_or_fail(
        &mut self,
        now: Duration,
        io: &mut Io,
        seen: bool,
        status: PlantStatus,
        note: Note,
    ) {
        let max = self.p.relocate_max;
        let step = self.p.relocate_step_m;
        let odom = self.odom_m();
        let known_x = self
            .target_seen
            .map(|(t_b_m, odom_then)| t_b_m.translation.x - (odom - odom_then));
        let seen = if seen { self.target_seen } else { None };
        let Some(c) = &mut self.cur else {
            self.fail_plant(now, io, status, note);
            return;
        };
        if c.relocations >= max {
            self.fail_plant(now, io, status, note);
            return;
        }
        c.relocations += 1;
        let attempt = c.relocations;
        let shift = match (seen, known_x) {
            (Some(_), Some(x)) => x - self.p.relocate_marker_x_m,
            (None, Some(x)) if (x - self.p.relocate_unseen_x_m).abs() > 0.02 => {
                x - self.p.relocate_unseen_x_m
            }
            _ if attempt == 1 => -step,
            _ => 2.0 * step,
        };
        self.reloc_marker = seen;
        self.q_found = None; // the UGV moves
        self.avg_at_sweep_pose = false;
        self.start_relocation(now, io, attempt, shift);
    }

    /// Arm to the travel pose (Relocate phase); the UGV shifts `shift_m` once it is there.
    fn start_relocation(&mut self, now: Duration, io: &mut Io, attempt: u8, shift_m: f64) {
        self.pending_shift_m = shift_m;
        self.counters.relocations += 1;
        let q = self.p.q_travel;
        if self.command_move(now, io, q, self.p.move_speed_frac) {
            self.enter(
                now,
                io,
                Phase::Relocate,
                Note::Relocate { attempt, shift_m },
            );
        }
    }

    fn plan_closer_view(&mut self, now: Duration, io: &mut Io) {
        let Some((stamp, t_c_m)) = self.tmf else {
            self.fail_plant(now, io, PlantStatus::NoMarker, Note::None);
            return;
        };
        // Eq 6.2 – 6.4.
        let t_b_m = self.camera_pose(&self.q_at(stamp)) * t_c_m;
        self.emit(
            io,
            Telemetry::Marker {
                t: stamp,
                id: self.cur.map_or(0, |c| c.marker_id),
                t_c_m: pose7(&t_c_m),
                t_b_m: pose7(&t_b_m),
            },
        );
        self.plan_closer_view_at(now, io, t_b_m);
    }

    /// Closer marker view (Eq 6.3) for a board at `t_b_m`, planned by the IK job.
    fn plan_closer_view_at(&mut self, now: Duration, io: &mut Io, t_b_m: Isometry3<f64>) {
        let Some(c) = self.cur else { return };
        let rot = rx(-std::f64::consts::FRAC_PI_2) * rx(self.p.closer_view_pitch_rad);
        let t_mp_cmv =
            Isometry3::from_parts(Translation3::new(0.0, -self.p.r_cmv_m, self.p.h_cmv_m), rot);
        let t_b_cmv = t_b_m * c.entry.t_m_mprime * t_mp_cmv;
        let seed = self.q_now();
        if self.submit(
            now,
            io,
            Job::IkCamera {
                t_b_c: t_b_cmv,
                seed,
            },
        ) {
            self.enter(now, io, Phase::PlanCloserView, Note::None);
        }
    }

    fn on_averaging(&mut self, now: Duration, io: &mut Io) {
        if now > self.avg_started + self.p.averaging_timeout {
            if !self.avg_at_sweep_pose {
                if let Some(q) = self.q_found {
                    // Closer view hidden (a leaf between it and the board): average from the
                    // pose that found the board (further away, so noisier; the std gate holds).
                    self.avg_at_sweep_pose = true;
                    self.note(now, io, Note::AveragingTimeout);
                    if self.command_move(now, io, q, self.p.move_speed_frac) {
                        self.enter(now, io, Phase::ToCloserView, Note::AverageAtSweepPose);
                    }
                    return;
                }
            }
            // The board is hidden from the closer view: plan it from another UGV position.
            self.relocate_or_fail(now, io, true, PlantStatus::NoMarker, Note::AveragingTimeout);
            return;
        }
        if !self.poll_detector(now, io) {
            return;
        }
        let Some(c) = self.cur else { return };
        if let Some(d) = self.detections.iter().find(|d| d.id == c.marker_id) {
            if self.last_det_stamp != Some(d.stamp) {
                self.last_det_stamp = Some(d.stamp);
                self.avg.push(d.t_c_m);
            }
        }
        if self.avg.len() < self.p.n_avg {
            return;
        }
        let Some(m) = self.avg.average() else { return };
        let ok = m.std_m.iter().all(|s| *s <= self.p.max_position_std_m);
        self.emit(
            io,
            Telemetry::Phase {
                t: now,
                plant: Some(c.idx),
                marker_id: Some(c.marker_id),
                phase: Phase::Averaging,
                note: Note::MarkerStd {
                    std_m: m.std_m,
                    accepted: ok,
                },
            },
        );
        if !ok {
            self.avg.clear();
            self.avg_retries += 1;
            if self.avg_retries > self.p.max_average_retries {
                self.fail_plant(
                    now,
                    io,
                    PlantStatus::MarkerUnstable,
                    Note::MarkerStd {
                        std_m: m.std_m,
                        accepted: false,
                    },
                );
            }
            return;
        }
        // Eq 6.7 – 6.8 (the arm is still: q_still = current joints).
        let t_b_p = self.camera_pose(&self.q_now()) * m.t_c_mavg * c.entry.t_m_p;
        if let Some(cp) = &mut self.cur {
            cp.std_m = m.std_m;
            cp.samples = m.n as u16;
        }
        let off = t_b_p.translation.x - self.p.relocate_marker_x_m;
        if off.abs() > self.p.relocate_plant_tolerance_m
            && c.relocations < self.p.relocate_max
            && self.reloc_plant.is_none()
        {
            // Localized, but too far along the row for the head-on viewpoints: shift the UGV
            // and carry the averaged pose over on odometry.
            self.reloc_plant = Some((t_b_p, self.odom_m()));
            if let Some(cp) = &mut self.cur {
                cp.relocations += 1;
            }
            self.start_relocation(now, io, c.relocations + 1, off);
            return;
        }
        self.begin_plant(now, io, t_b_p, m.std_m, m.n as u16);
    }

    /// Plant pose known (§3.13 step 7): record it and start the plant workspace.
    fn begin_plant(
        &mut self,
        now: Duration,
        io: &mut Io,
        t_b_p: Isometry3<f64>,
        std_m: [f64; 3],
        samples: u16,
    ) {
        let Some(c) = self.cur else { return };
        if let Some(cp) = &mut self.cur {
            cp.t_b_p = Some(t_b_p);
            cp.workspace = true;
        }
        self.overhead_planned = false;
        self.overhead_visiting = false;
        let m = (std_m, samples);
        self.emit(
            io,
            Telemetry::PlantPose {
                t: now,
                plant: c.idx,
                marker_id: c.marker_id,
                t_b_p: pose7(&t_b_p),
                std_m: m.0,
                samples: m.1,
            },
        );
        if self.submit(
            now,
            io,
            Job::BeginPlant {
                plant: c.idx,
                marker_id: c.marker_id,
                t_b_p,
            },
        ) {
            self.enter(now, io, Phase::BeginPlant, Note::None);
        }
    }

    fn plan_head_on(&mut self, now: Duration, io: &mut Io) {
        let Some(c) = self.cur else { return };
        let seed = self.q_now();
        let _ = self.submit(
            now,
            io,
            Job::HeadOnView {
                plant: c.idx,
                index: self.view_index,
                seed,
            },
        );
    }

    fn on_stage1_plan(&mut self, now: Duration, io: &mut Io) {
        let Some(r) = self.take_result(now) else {
            return;
        };
        self.log_job(now, io, &r);
        match r.payload {
            Payload::HeadOn {
                exhausted: true, ..
            } => self.end_stage1(now, io, false),
            Payload::HeadOn { q: Some(q), .. } => {
                let v = self.view_index;
                match self.move_to_view(now, io, q, self.p.move_speed_frac, v) {
                    ViewMove::Commanded => self.enter(now, io, Phase::Stage1Move, Note::None),
                    ViewMove::Refused => {}
                    ViewMove::OutsideEnvelope(straight) => {
                        self.note(now, io, Note::EnvelopeSkipped { view: v, straight });
                        self.view_index += 1;
                        self.plan_head_on(now, io);
                    }
                }
            }
            _ => {
                let v = self.view_index;
                self.note(now, io, Note::IkInfeasible { view: v });
                self.view_index += 1;
                self.plan_head_on(now, io);
            }
        }
    }

    /// Records `note` against the current phase without changing it.
    fn note(&mut self, now: Duration, io: &Io, note: Note) {
        self.emit(
            io,
            Telemetry::Phase {
                t: now,
                plant: self.cur.map(|c| c.idx),
                marker_id: self.cur.map(|c| c.marker_id),
                phase: self.phase,
                note,
            },
        );
    }

    fn on_capture(&mut self, now: Duration, io: &mut Io) {
        let Some(f) = self.take_capture(now) else {
            return;
        };
        let Some(c) = self.cur else {
            if let Ok((h, _)) = f.outcome {
                io.pool.release(h);
            }
            return;
        };
        let stage1 = self.phase == Phase::Stage1Capture;
        match f.outcome {
            Ok((frame, meta)) => {
                let view = if stage1 {
                    self.view_index
                } else {
                    self.target_i as u16
                };
                let stage = if stage1 {
                    Stage::Stage1
                } else if self.overhead_visiting {
                    Stage::Overhead
                } else {
                    Stage::Stage2
                };
                self.emit(
                    io,
                    Telemetry::Capture {
                        t: now,
                        plant: c.idx,
                        stage,
                        view,
                        seq: meta.seq,
                        n_points: meta.n_points as u32,
                        q_rad: f.q,
                    },
                );
                let t_b_c = self.camera_pose(&f.q);
                let job = Job::FilterAndMerge {
                    plant: c.idx,
                    frame,
                    t_b_c,
                    stage,
                    view,
                };
                self.submit(now, io, job);
                let next = if stage1 {
                    Phase::Stage1Merge
                } else {
                    Phase::Stage2Merge
                };
                self.enter(now, io, next, Note::None);
            }
            Err(e) => {
                self.counters.capture_failures += 1;
                self.note(now, io, Note::Capture(e));
                if stage1 {
                    self.view_index += 1;
                    self.enter(now, io, Phase::Stage1Plan, Note::None);
                    self.plan_head_on(now, io);
                } else {
                    self.target_i += 1;
                    self.next_stage2_target(now, io);
                }
            }
        }
    }

    fn log_merge(&mut self, now: Duration, io: &Io, r: &JobResult) {
        if let (
            Payload::Merged {
                height_m,
                n_global,
                rmsd_m,
                ..
            },
            Some(c),
        ) = (&r.payload, &mut self.cur)
        {
            c.n_global = *n_global;
            if self.phase == Phase::Stage1Merge {
                c.stage1_views += 1;
            } else {
                c.stage2_views += 1;
            }
            let t = Telemetry::Height {
                t: now,
                plant: c.idx,
                view: if self.phase == Phase::Stage1Merge {
                    self.view_index
                } else {
                    self.target_i as u16
                },
                height_m: *height_m,
                n_global: *n_global,
                rmsd_m: *rmsd_m,
            };
            self.emit(io, t);
        }
    }

    fn on_stage1_merge(&mut self, now: Duration, io: &mut Io) {
        let Some(r) = self.take_result(now) else {
            return;
        };
        self.log_job(now, io, &r);
        self.log_merge(now, io, &r);
        let stop = match &r.payload {
            Payload::Merged { stage1_stop, .. } => *stage1_stop,
            _ => None,
        };
        match stop {
            Some(s) => self.end_stage1(now, io, s == Stage1Stop::EmptyCloud),
            None => {
                self.view_index += 1;
                self.enter(now, io, Phase::Stage1Plan, Note::None);
                self.plan_head_on(now, io);
            }
        }
    }

    fn end_stage1(&mut self, now: Duration, io: &mut Io, empty: bool) {
        self.note(now, io, Note::Stage1Stop { empty });
        let Some(c) = self.cur else { return };
        if c.n_global == 0 {
            let status = if c.stage1_views == 0 && !empty {
                PlantStatus::IkFailure
            } else {
                PlantStatus::EmptyClouds
            };
            self.fail_plant(now, io, status, Note::None);
            return;
        }
        self.round = 0;
        self.start_occlusion(now, io);
    }

    fn start_occlusion(&mut self, now: Duration, io: &mut Io) {
        let Some(c) = self.cur else { return };
        let round = self.round;
        self.submit(
            now,
            io,
            Job::OcclusionCheck {
                plant: c.idx,
                round,
            },
        );
        self.enter(now, io, Phase::Occlusion, Note::None);
    }

    fn on_occlusion(&mut self, now: Duration, io: &mut Io) {
        let Some(r) = self.take_result(now) else {
            return;
        };
        self.log_job(now, io, &r);
        let Some(c) = self.cur else { return };
        let Payload::Occlusion {
            valid_stem,
            meets_target,
            eta_sp,
            stem_score,
            d_adj_m,
            regions,
            same_as_previous,
        } = r.payload
        else {
            self.fail_plant(now, io, PlantStatus::PlannerBudget, Note::None);
            return;
        };
        let mut arr = [(0.0f32, 0.0f32); MAX_REGIONS];
        for (o, r) in arr.iter_mut().zip(regions.iter()) {
            *o = *r;
        }
        self.emit(
            io,
            Telemetry::Occlusion {
                t: now,
                plant: c.idx,
                round: self.round,
                valid_stem,
                eta_sp,
                stem_score,
                d_adj_m,
                n_regions: regions.len() as u8,
                regions: arr,
            },
        );
        let success = meets_target && regions.is_empty();
        let no_progress = self.round > 0 && same_as_previous;
        let out_of_rounds = u32::from(self.round) >= self.p.n_round_max;
        if success || no_progress || out_of_rounds {
            self.note(
                now,
                io,
                Note::Stage2End {
                    success,
                    no_progress,
                    rounds: self.round,
                },
            );
            self.start_segment(now, io);
            return;
        }
        let seed = self.q_now();
        let round = self.round;
        self.submit(
            now,
            io,
            Job::RankViewpoints {
                plant: c.idx,
                round,
                seed,
            },
        );
        self.enter(now, io, Phase::Stage2Rank, Note::None);
    }

    fn next_stage2_target(&mut self, now: Duration, io: &mut Io) {
        let speed = self.p.move_speed_frac;
        while self.target_i < self.targets.len() {
            let q = self.targets[self.target_i].0;
            let v = self.target_i as u16;
            match self.move_to_view(now, io, q, speed, v) {
                ViewMove::Commanded => {
                    self.enter(now, io, Phase::Stage2Move, Note::None);
                    return;
                }
                ViewMove::Refused => return,
                ViewMove::OutsideEnvelope(straight) => {
                    self.note(now, io, Note::EnvelopeSkipped { view: v, straight });
                    self.target_i += 1;
                }
            }
        }
        if self.overhead_visiting {
            // The overhead views are the last views of the plant.
            self.overhead_visiting = false;
            self.start_segment(now, io);
            return;
        }
        // Round finished (§3.15: re-run the check).
        self.round += 1;
        if let Some(c) = &mut self.cur {
            c.rounds = self.round;
        }
        self.start_occlusion(now, io);
    }

    /// One guarded leg of the petiole approach (touch or retreat) at the approach speed.
    fn approach_leg(&mut self, now: Duration, io: &mut Io, target: Option<Joints>, next: Phase) {
        let speed = self.p.approach_speed_frac.unwrap_or(0.05);
        if let Some(q) = target {
            if self.command_move(now, io, q, speed) {
                self.enter(now, io, next, Note::None);
            }
        }
    }

    /// The planned petiole approach: both poses are envelope-checked before anything moves; an
    /// approach that cannot be done is recorded and the plant is reported as phenotyped.
    fn on_approach_plan(&mut self, now: Duration, io: &mut Io, payload: Payload) {
        let mut refusal = Note::None;
        let (outcome, petiole, target, plan) = match payload {
            Payload::Approach {
                petiole: None,
                target_b_m,
                ..
            } => (ApproachOutcome::NoPetiole, None, target_b_m, None),
            Payload::Approach {
                petiole,
                target_b_m,
                pre: Some(pre),
                touch: Some(touch),
            } => {
                let speed = self.p.approach_speed_frac.unwrap_or(0.05);
                let from = self.q_now();
                let checked = self
                    .env
                    .check_arm_move(&from, &pre, self.p.move_speed_frac)
                    .and_then(|_| self.env.check_arm_move(&pre, &touch, speed));
                if let Err(v) = checked {
                    refusal = Note::Violation(v);
                }
                if checked.is_ok() {
                    (
                        ApproachOutcome::PlannerFailed, // replaced by Reached at the touch
                        petiole,
                        target_b_m,
                        Some((pre, touch)),
                    )
                } else {
                    self.counters.safety_refusals += 1;
                    (ApproachOutcome::EnvelopeRefused, petiole, target_b_m, None)
                }
            }
            Payload::Approach {
                petiole,
                target_b_m,
                ..
            } => (ApproachOutcome::IkInfeasible, petiole, target_b_m, None),
            _ => (ApproachOutcome::PlannerFailed, None, [f64::NAN; 3], None),
        };
        if let Some(c) = self.cur.as_mut() {
            c.approach = Some(ApproachSummary {
                petiole,
                target_b_m: target,
                outcome,
            });
        }
        match plan {
            Some((pre, touch)) => {
                self.approach_q = Some((pre, touch));
                if self.command_move(now, io, pre, self.p.move_speed_frac) {
                    self.enter(now, io, Phase::ApproachPre, Note::None);
                }
            }
            None => {
                self.enter(now, io, Phase::Report, refusal);
                self.finish_plant(now, io, PlantStatus::Done);
            }
        }
    }

    /// Stage 2 is over: the overhead views first (once, when configured), then §3.12.
    fn start_segment(&mut self, now: Duration, io: &mut Io) {
        let Some(c) = self.cur else { return };
        if self.p.overhead_views && !self.overhead_planned {
            self.overhead_planned = true;
            let seed = self.q_now();
            self.submit(now, io, Job::OverheadViews { plant: c.idx, seed });
            self.enter(now, io, Phase::OverheadPlan, Note::None);
            return;
        }
        self.submit(now, io, Job::Segment { plant: c.idx });
        self.enter(now, io, Phase::Segment, Note::None);
    }

    #[allow(clippy::wrong_self_convention)] // a mission step ("go to travel pose"), not a conversion
    fn to_travel(&mut self, now: Duration, io: &mut Io) {
        let (q, speed) = (self.p.q_travel, self.p.move_speed_frac);
        // Round a detour when the straight path would leave the envelope ([`Self::route`]: a
        // view's arm configuration can sweep the tool through `ugv_body` on the way back, as
        // on the way there). Blocked every way: the straight move is refused (SafeStop).
        if let Route::Detour {
            retrace,
            search_pose,
        } = self.route(q, speed)
        {
            if self.start_detour(now, io, q, speed, retrace, search_pose) {
                // (entering ToTravel keeps the queued legs)
                let note = Note::Detour {
                    to: MoveTarget::Travel,
                    retrace: retrace.is_some(),
                    search_pose,
                };
                self.enter(now, io, Phase::ToTravel, note);
            }
        } else if self.command_move(now, io, q, speed) {
            self.enter(now, io, Phase::ToTravel, Note::None);
        }
    }

    fn on_safe_stop(&mut self, now: Duration, io: &mut Io) {
        // Keep commanding zero motion (idempotent, non-blocking); an arm stop the driver did
        // not take is sent again until it does.
        let _ = io.ugv.command(UgvCommand::Stop);
        if self.arm_stop_pending {
            self.send_arm_stop(io);
        }
        if io.links.shutdown.load(Ordering::Acquire) {
            // A worker died: no other job will be answered. The plant in progress is closed all
            // the same: its record job waits in the queue, and the run writes the record from
            // the summary when no planner serves it (`run::records_left_in_queue`).
            self.abandon_async(io);
            if self.plant_open() {
                self.finish_plant(now, io, PlantStatus::WorkerLost);
                self.counters.plants_failed += 1;
            }
            self.enter(now, io, Phase::Done, Note::WorkerLost);
            return;
        }
        if let Some(r) = self.take_result(now) {
            self.log_job(now, io, &r);
        }
        // Close the plant record once (no motion involved); a plant already reported (SafeStop
        // in Report / ToTravel) keeps its record and its pending FinishPlant.
        if self.plant_open() {
            self.abandon_async(io);
            let status = if self.safe_cause == SafeCause::StopRequested {
                PlantStatus::Aborted
            } else {
                PlantStatus::DriverFault
            };
            self.finish_plant(now, io, status);
            self.counters.plants_failed += 1;
        }
        if let Some(c) = self.cur.take() {
            let _ = self.processed.push(c.marker_id);
        }
        // A planner that never answers must not hold the SafeStop for good (recovery, or the
        // end of the run within systemd's stop timeout): the wait is bounded.
        if self.await_job.is_some() && now >= self.phase_since + SAFE_STOP_JOB_WAIT {
            self.counters.safe_stop_job_abandoned += 1;
            self.abandon_async(io);
            self.retry_job = None;
        }
        if self.safe_cause == SafeCause::Fault && io.links.stop_requested.load(Ordering::Acquire) {
            // A stop asked for while a fault held the mission: no recovery, the row ends here.
            self.end_after_plant = true;
            self.safe_cause = SafeCause::StopRequested;
            self.note(now, io, Note::StopRequested);
        }
        if matches!(
            self.safe_cause,
            SafeCause::Violation | SafeCause::StopRequested
        ) {
            if self.await_job.is_none() {
                self.enter(now, io, Phase::Done, Note::None);
            }
            return;
        }
        let inputs = WatchInputs {
            ugv_stamp: self.ugv.map(|u| u.stamp),
            arm_stamp: self.arm.map(|a| a.stamp),
            capture_since: None,
            job_since: None,
        };
        let healthy = self.wd.check(now, &inputs).is_none()
            && !self.arm_stop_pending
            && self
                .arm
                .is_some_and(|a| !a.error && !a.out_of_range && !a.moving)
            && self
                .ugv
                .is_some_and(|u| u.vehicle_state == VehicleState::Normal);
        if !healthy {
            self.fault_clear_since = None;
            return;
        }
        let since = *self.fault_clear_since.get_or_insert(now);
        if now < since + self.p.recovery_hold || self.await_job.is_some() {
            return;
        }
        match self.p.after_recovery {
            AfterFailure::NextPlant => {
                let _ = io.ugv.command(UgvCommand::ClearErrors);
                let _ = io.ugv.command(UgvCommand::EnableCanControl);
                self.to_travel(now, io);
            }
            AfterFailure::EndMission => self.enter(now, io, Phase::Done, Note::None),
        }
    }
}

/// Rotation helper re-exported for tests (closer-view orientation, Eq 6.3).
pub fn closer_view_rotation(pitch_rad: f64) -> Rotation3<f64> {
    (rx(-std::f64::consts::FRAC_PI_2) * rx(pitch_rad)).to_rotation_matrix()
}
