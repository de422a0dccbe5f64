//! Point-cloud algorithms of the phenotyping pipeline (ALGORITHMS.md §3).
//!
//! Pure: no I/O threads, no wall clock inside results. Time limits come in as a [`Budget`];
//! every bounded algorithm returns an [`Outcome`] holding its best result so far.
//!
//! Frames and units follow ALGORITHMS.md §1: metres, radians in code, `T_A_B` maps B into A.

pub mod cloud;
pub mod outcome;
pub mod pca;
pub mod rigid;
pub mod spatial;

pub use cloud::{Channels, Cloud, CloudFull};
pub use outcome::{Budget, BudgetMeter, Outcome, Status};
pub mod calib;
pub mod io;
pub mod plant;
pub mod registration;
pub mod synth;
