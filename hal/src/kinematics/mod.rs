//! TM5-900 kinematics from the vendor DH table (issue: hal drivers). Forward kinematics in
//! `dh.rs`; closed-form IK in `analytic.rs`; the solver (closed form + LM
//! refinement + numerical fallback) in `ik.rs`.

pub mod analytic;
pub mod dh;
pub mod ik;

pub use analytic::Tm5Analytic;
pub use dh::{DeltaDh, DhJoint, Tm5Kinematics, TM5_900_DH};
pub use ik::{IkConfig, IkError, IkSolution, IkSolver};
