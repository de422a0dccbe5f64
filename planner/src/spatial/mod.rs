//! Spatial primitives (ALGORITHMS.md §3.3): k-d tree queries, voxel grid, Euclidean clustering.

pub mod ece;
pub mod kd;
pub mod voxel;

pub use ece::{euclidean_clusters, EceParams};
pub use kd::KdIndex;
pub use voxel::{voxel_downsample, voxel_downsample_with_map};
