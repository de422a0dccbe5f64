//! Resolved mission parameters for the rt thread: radians, `Duration`s and fixed-size tables
//! built once from the config (so the tick never parses or allocates).

use hal::Joints;
use nalgebra::Isometry3;
use std::time::Duration;

/// Maximum registered markers.
pub const MAX_MARKERS: usize = 64;

/// One marker registry entry (ALGORITHMS.md §3.13: `id -> plant_i, T_M_P`).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct RegistryEntry {
    pub marker_id: u32,
    /// Index of the plant name in the run's name table (report side).
    pub plant_name_index: u16,
    pub t_m_p: Isometry3<f64>,
    pub t_m_mprime: Isometry3<f64>,
}

/// Watchdog reaction (mirrors the config enum).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Reaction {
    SafeStop,
    Pause,
    AbortPlant,
    Log,
}

/// Plant failure / recovery policy.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum AfterFailure {
    NextPlant,
    EndMission,
}

/// Deterministic virtual-clock costs of asynchronous work (see `crate::queues` docs).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct VirtualCosts {
    pub capture: Duration,
    pub job_fixed: Duration,
    pub ns_per_quantum: u64,
}

/// Everything the mission state machine needs.
#[derive(Clone, Debug)]
pub struct MissionParams {
    pub q_init: Joints,
    pub q_travel: Joints,
    pub sweep_end_j1_rad: f64,
    pub sweep_speed_frac: f64,
    pub move_speed_frac: f64,
    pub n_avg: usize,
    pub closer_view_pitch_rad: f64,
    pub r_cmv_m: f64,
    pub h_cmv_m: f64,
    pub max_position_std_m: f64,
    pub max_average_retries: u32,
    pub averaging_timeout: Duration,
    pub settle: Duration,
    pub detect_period: Duration,
    pub ugv_cruise_mps: f64,
    /// |v| below which the UGV counts as stopped.
    pub ugv_stopped_mps: f64,
    pub row_length_m: f64,
    /// The UGV stops when the detected marker is this far ahead of the base along x of `{B}`.
    pub stop_x_offset_m: f64,
    /// Re-localization (`[mission] relocate_*`): attempts per plant, shift step, marker goal x.
    pub relocate_max: u8,
    pub relocate_step_m: f64,
    pub relocate_marker_x_m: f64,
    pub relocate_unseen_x_m: f64,
    pub relocate_plant_tolerance_m: f64,
    pub search_gap_m: f64,
    /// 0 = whole row.
    pub max_plants: u32,
    pub max_duration: Option<Duration>,
    pub after_plant_failure: AfterFailure,
    pub after_recovery: AfterFailure,
    pub n_round_max: u32,
    /// Visit the overhead views (`[stage2] overhead_views`) after the last Stage-2 round.
    pub overhead_views: bool,
    pub motion_timeout: Duration,
    pub motion_timeout_reaction: Reaction,
    pub t_f_c: Isometry3<f64>,
    pub registry: heapless::Vec<RegistryEntry, MAX_MARKERS>,
    pub joint_log_period: Duration,
    pub ugv_log_period: Duration,
    pub every_detection: bool,
    pub summary_period: Duration,
    pub virtual_costs: VirtualCosts,
    /// Watchdog reactions: ugv feedback, arm state, camera frame, planner job.
    pub reactions: [Reaction; 4],
    /// Time the fault must stay cleared before a SafeStop recovers.
    pub recovery_hold: Duration,
    /// Petiole approach after segmentation: `Some(speed fraction of the guarded moves)` when
    /// enabled (`[mission.petiole_approach]`).
    pub approach_speed_frac: Option<f64>,
}

impl MissionParams {
    pub fn registry_entry(&self, marker_id: u32) -> Option<&RegistryEntry> {
        self.registry.iter().find(|e| e.marker_id == marker_id)
    }
}
