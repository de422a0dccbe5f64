//! The hardware traits (ARCHITECTURE.md "Hardware abstraction"). Every method is non-blocking:
//! state comes from the latest snapshot an I/O thread published, commands go into bounded
//! mailboxes that I/O threads drain. `step(now)` lets simulated devices integrate their
//! dynamics in lock-step with the control tick; real drivers ignore it.

use crate::types::*;
use nalgebra::Point3;
use std::time::Duration;

/// Errors a device reports to the control process.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
pub enum DeviceError {
    #[error("not connected: {0}")]
    NotConnected(&'static str),
    #[error("command mailbox full")]
    MailboxFull,
    #[error("device fault: {0}")]
    Fault(&'static str),
    #[error("no data yet")]
    NoData,
    #[error("capture failed: {0}")]
    Capture(&'static str),
}

/// The TM5-900 arm (or a simulation of it).
pub trait Arm: Send {
    /// Latest state snapshot; `None` before the first sample.
    fn state(&self) -> Option<ArmState>;
    /// Queues a command (non-blocking).
    fn command(&mut self, cmd: ArmCommand) -> Result<(), DeviceError>;
    /// Simulation hook: advance dynamics to `now`.
    fn step(&mut self, _now: Duration) {}
}

/// The tracked UGV (AgileX protocol V2, or a simulation).
pub trait Ugv: Send {
    fn feedback(&self) -> Option<UgvFeedback>;
    fn command(&mut self, cmd: UgvCommand) -> Result<(), DeviceError>;
    fn step(&mut self, _now: Duration) {}
}

/// A depth camera producing coloured clouds in its optical frame `{C}`.
pub trait DepthCamera: Send {
    fn intrinsics(&self) -> Intrinsics;
    /// Captures one frame into the caller's buffers (at most `points.len()` points; `colors`
    /// is either empty or as long as `points`). Never allocates on the caller's behalf.
    fn capture(
        &mut self,
        now: Duration,
        points: &mut [Point3<f32>],
        colors: &mut [[u8; 3]],
    ) -> Result<FrameMeta, DeviceError>;
}

/// ArUco board detection on the colour stream.
pub trait MarkerDetector: Send {
    /// Detections in the newest image, written into `out` (cleared first).
    fn detect(
        &mut self,
        now: Duration,
        out: &mut heapless::Vec<MarkerDetection, 8>,
    ) -> Result<(), DeviceError>;
}
