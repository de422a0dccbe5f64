//! Spatial primitives (ALGORITHMS.md §3.3): k-d tree queries, voxel grid, Euclidean clustering.

pub mod ece;
pub mod grid;
pub mod kd;
pub mod kd_reference;
pub mod nn;
pub(crate) mod pool;
pub mod voxel;

pub use ece::{euclidean_clusters, euclidean_clusters_budgeted, within_tolerance, EceParams};
pub use kd::KdIndex;
pub use kd_reference::KdTreeReference;
pub use nn::NnTree;
pub use voxel::{voxel_downsample, voxel_downsample_with_map};
