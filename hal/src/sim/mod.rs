//! Simulated greenhouse behind the `hal` traits (issue 5), deterministic per seed.
//!
//! # Layout (frames of ALGORITHMS.md §1.3)
//! * `{G}`: greenhouse frame on the floor (z = 0), z up. One hydroponic platform runs along +x
//!   from x = 0 to `platform_length_m` (4 m), centred on y = 0, `platform_width_m` (0.35 m) wide.
//!   Its white foam top (the plant base) is at `foam_top_z_m` (0.22 m); aluminium top bars at
//!   `shelf_z_m` (1.8 m, the platform height) hold the vertical guide strings, so plants are
//!   trimmed at `plant_cap_m` = 1.56 m above the foam (the "shelf" of §3.6).
//! * Plant slots: `slots_per_side` (7) per side at x = (k + 0.5) L / n; the aisle side (side 0)
//!   has its strings at y = −`string_offset_y_m`, the far side (side 1) at +y with its `{P}` yawed
//!   by 180° (each plant's robot side is its own aisle). Plant index = side * n + slot; marker id
//!   = index + 1.
//! * `{P_i}`: at the stem base on the foam, z up along the string, x along the row, robot on −y.
//! * ArUco board per plant: a square board lying flat on the foam next to the stem, face up
//!   (`T_M_M'` = identity, §3.13), centre at `board_offset_p_m` in `{P}`, axes parallel to `{P}`
//!   so `T_M_P` is a pure translation, as in the thesis lab.
//! * The UGV drives in the aisle at y = `ugv.start_xy_yaw[1]` (−0.8 m) along +x; the arm base
//!   `{B}` sits on it at `T_U_B` (0, 0.15, 0.40) m, so `T_G_B = T_G_U * T_U_B`.
//! * The next platform across the aisle and the floor are drawn as background.
//!
//! # Concurrency
//! The world is immutable (`Arc<SimWorld>`). Live state (true joint angles, UGV pose) is shared
//! through [`shared::SimShared`]: seqlock cells of atomics, single writer (the device that owns
//! the state), wait-free writes, lock-free reads. No mutex anywhere.

#![allow(clippy::needless_range_loop)] // fixed-size joint and pixel loops read better indexed

pub mod arm;
pub mod bvh;
pub mod camera;
pub mod config;
pub mod geometry;
pub mod marker;
pub mod mount;
pub mod plant;
pub mod ply;
pub mod rig;
pub mod shared;
pub mod ugv;
pub mod views;
pub mod world;

pub use arm::SimArm;
pub use camera::{d435_intrinsics, PointTruth, SimDepthCamera};
pub use config::*;
pub use marker::SimMarkerDetector;
pub use mount::CameraMount;
pub use plant::{OrganClass, PlantTruth};
pub use rig::{SimRig, SimTruth};
pub use shared::SimShared;
pub use ugv::SimUgv;
pub use views::{view_pose, View};
pub use world::{MarkerEntry, PlantInstance, SimWorld};
