//! Plain data exchanged between the control process and the hardware (no allocation).

use nalgebra::Isometry3;
use std::time::Duration;

/// Six joint angles, radians (TM5-900 J1..J6).
pub type Joints = [f64; 6];

/// Latest arm state snapshot.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ArmState {
    /// Monotonic time the sample was taken (the `Clock` of the process).
    pub stamp: Duration,
    pub q_rad: Joints,
    /// Flange pose `T_B_F` reported by the controller (or computed by FK).
    pub t_b_f: Isometry3<f64>,
    /// The arm is executing motion.
    pub moving: bool,
    /// The controller reports an error (TM discrete input 7201).
    pub error: bool,
    /// The TMflow project is running (discrete input 7202).
    pub project_running: bool,
    /// The newest status sample held a value no sane controller reports (a joint beyond its
    /// limit, a NaN / infinite joint or pose, a pose beyond reach; issue 4 "Bad input and
    /// faults"). A non-finite sample never replaces `q_rad` / `stamp`: they stay at the last
    /// finite sample, so its age grows.
    pub out_of_range: bool,
    /// Highest completed motion tag (`QueueTag`); 0 = none yet.
    pub completed_tag: u32,
    /// Highest motion tag the controller rejected for good (Listen Node `ERROR`, or `CPERR`
    /// beyond the retry cap): that motion will never complete; 0 = none.
    pub failed_tag: u32,
}

/// Commands the control process sends to the arm.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum ArmCommand {
    /// Point-to-point joint move; `speed_frac` in (0, 1] of the vendor joint speed limits.
    /// Completion is reported through `ArmState::completed_tag == tag`.
    MoveJoints {
        target_rad: Joints,
        speed_frac: f64,
        tag: u32,
    },
    /// `StopAndClearBuffer()`: stop now and drop queued motion.
    StopAndClear,
    Pause,
    Resume,
}

/// AgileX vehicle state (0x211 byte 0).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default, serde::Serialize, serde::Deserialize)]
pub enum VehicleState {
    #[default]
    Normal,
    EStop,
    Exception,
}

/// Latest UGV feedback snapshot (AgileX protocol V2 frames 0x211 / 0x221 / 0x311).
#[derive(Clone, Copy, Debug, PartialEq, Default)]
pub struct UgvFeedback {
    /// When the newest feedback frame arrived.
    pub stamp: Duration,
    pub vehicle_state: VehicleState,
    /// Control mode byte (0 standby, 1 CAN command).
    pub control_mode: u8,
    pub battery_v: f64,
    pub error_bits: u16,
    pub linear_mps: f64,
    pub angular_radps: f64,
    /// Odometry of the left/right track, metres.
    pub odom_left_m: f64,
    pub odom_right_m: f64,
    /// Count of rolling-counter gaps seen on 0x211 since start.
    pub rolling_gaps: u32,
}

/// Commands to the UGV.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum UgvCommand {
    /// 0x421 = 0x01: accept CAN commands.
    EnableCanControl,
    /// 0x111 motion; the link repeats it every 20 ms until changed or stopped.
    Motion { linear_mps: f64, angular_radps: f64 },
    /// Zero motion and stop repeating.
    Stop,
    /// 0x441: clear errors.
    ClearErrors,
}

/// Pinhole intrinsics plus Brown–Conrady distortion (ALGORITHMS.md §3.1).
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Intrinsics {
    pub width: u32,
    pub height: u32,
    pub fx: f64,
    pub fy: f64,
    pub cx: f64,
    pub cy: f64,
    /// (k1, k2, p1, p2, k3)
    pub distortion: [f64; 5],
}

/// What a camera capture produced (the points are in the caller's buffer).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct FrameMeta {
    /// Image timestamp on the process clock.
    pub stamp: Duration,
    /// Number of points written (camera optical frame `{C}`, metres).
    pub n_points: usize,
    /// Running frame counter of the camera.
    pub seq: u64,
}

/// One detected fiducial board.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct MarkerDetection {
    pub id: u32,
    /// Board pose in the camera optical frame, `T_C_M`.
    pub t_c_m: Isometry3<f64>,
    pub stamp: Duration,
}
