//! TM5-900 kinematics from the vendor DH table (issue: hal drivers). Forward kinematics in
//! `dh.rs`; numerical IK in `ik.rs`.

pub mod dh;
pub mod ik;

pub use dh::{DeltaDh, DhJoint, Tm5Kinematics, TM5_900_DH};
pub use ik::{IkConfig, IkError, IkSolution, IkSolver};
