//! Hardware abstraction for phenobot: traits the control process talks to, the real drivers
//! (TM5-900 over Modbus TCP + Listen Node, AgileX UGV over CAN), arm kinematics and the
//! simulated greenhouse.
//!
//! The control thread reaches hardware only through the traits in [`traits`]: every call is
//! non-blocking (latest-value snapshots in, bounded mailboxes out). Drivers run their I/O on
//! their own threads. Frames and units follow ALGORITHMS.md §1 (metres, radians, `T_A_B`).

pub mod aruco;
pub mod clock;
pub mod d435;
pub mod kinematics;
pub mod traits;
pub mod types;

pub use clock::{Clock, RealClock, VirtualClock};
pub use traits::{Arm, DepthCamera, MarkerDetector, Ugv};
pub use types::*;
pub mod replay;
pub mod sim;
pub mod tm;
pub mod ugv;
