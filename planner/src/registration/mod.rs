//! Rigid registration (ALGORITHMS.md §3.4, §3.7): point-to-point ICP and scan-to-model merging.

pub mod icp;
pub mod merge;

pub use icp::{icp, IcpParams, IcpResult, IcpTarget};
pub use merge::{merge_scan, MergeParams, MergeReport};
