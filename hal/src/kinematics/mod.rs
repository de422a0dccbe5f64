//! TM5-900 kinematics from the vendor DH table (issue: hal drivers). Forward kinematics here;
//! numerical IK lives in `ik.rs`.

pub mod dh;

pub use dh::{DeltaDh, DhJoint, Tm5Kinematics, TM5_900_DH};
