//! Typed configuration of the simulated greenhouse (serde, every field has a default so an empty
//! TOML table gives the reference world). Geometry follows ALGORITHMS.md §2 / §6.6; the layout is
//! documented in [`crate::sim`].

use crate::kinematics::DeltaDh;
use serde::{Deserialize, Serialize};

/// Everything the simulated rig needs. `SimConfig::default()` is the reference row.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, Default)]
#[serde(default)]
pub struct SimConfig {
    pub world: WorldConfig,
    pub plant: PlantConfig,
    pub camera: CameraConfig,
    pub markers: MarkerConfig,
    pub arm: ArmConfig,
    pub ugv: UgvConfig,
}

/// Row layout (ALGORITHMS.md §2): one hydroponic platform along +x of `{G}`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct WorldConfig {
    /// Platform length along +x, m (4 m).
    pub platform_length_m: f64,
    /// Platform width along y, m (0.35 m); centred on y = 0.
    pub platform_width_m: f64,
    /// Height of the top shelf bars that hold the strings, m (1.8 m platform).
    pub shelf_z_m: f64,
    /// Height of the white foam top = plant base (`{P}` origin z), m.
    pub foam_top_z_m: f64,
    /// Plant slots per side (6–8).
    pub slots_per_side: usize,
    /// Populate the far (+y) side too (neighbour plants behind the target row).
    pub both_sides: bool,
    /// |y| of the strings from the platform centre line, m.
    pub string_offset_y_m: f64,
    /// Aisle width, m (1.12–1.9); the next platform's edge is drawn as a shelf bar.
    pub aisle_width_m: f64,
    /// ArUco board edge length, m (square board lying flat on the foam).
    pub board_size_m: f64,
    /// Board centre in `{P}` (x, y), m; the board lies on the foam top, face up.
    pub board_offset_p_m: [f64; 2],
    /// Put each board on the side of its stem (x = +-`board_offset_p_m[0]`) that its plant's
    /// organs hide less from the aisle (see [`crate::sim::world::board_offset_p`]).
    pub board_clear_side: bool,
    /// Plants are trimmed so that no organ exceeds this height above the foam, m (1.56 m).
    pub plant_cap_m: f64,
}

impl Default for WorldConfig {
    fn default() -> Self {
        WorldConfig {
            platform_length_m: 4.0,
            platform_width_m: 0.35,
            shelf_z_m: 1.80,
            foam_top_z_m: 0.22,
            slots_per_side: 7,
            both_sides: true,
            string_offset_y_m: 0.10,
            aisle_width_m: 1.5,
            board_size_m: 0.10,
            board_offset_p_m: [0.10, -0.02],
            board_clear_side: true,
            plant_cap_m: 1.56,
        }
    }
}

/// Procedural melon plant parameters (issue 5 "World").
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct PlantConfig {
    /// Plant height range (m) for random plants.
    pub height_range_m: [f64; 2],
    /// Override the height of every plant (m), e.g. for a benchmark.
    pub fixed_height_m: Option<f64>,
    pub nodes_range: [usize; 2],
    pub internode_range_m: [f64; 2],
    pub stem_radius_range_m: [f64; 2],
    /// Lateral sway amplitude of the stem around its string, m.
    pub sway_amplitude_m: [f64; 2],
    pub petiole_length_range_m: [f64; 2],
    pub petiole_radius_range_m: [f64; 2],
    pub petiole_rise_range_deg: [f64; 2],
    pub leaf_width_range_m: [f64; 2],
    /// Probability that a node's leaf is placed in front of the stem (towards −y of `{P}`).
    pub front_leaf_prob: f64,
    /// Probability of a fruit (at one node in 10..=13).
    pub fruit_prob: f64,
    pub fruit_radius_range_m: [f64; 2],
    /// Leaf mesh resolution: angular and radial subdivisions.
    pub leaf_segments: [usize; 2],
}

impl Default for PlantConfig {
    fn default() -> Self {
        PlantConfig {
            height_range_m: [0.35, 1.56],
            fixed_height_m: None,
            nodes_range: [8, 25],
            internode_range_m: [0.04, 0.08],
            stem_radius_range_m: [0.004, 0.006],
            sway_amplitude_m: [0.004, 0.012],
            petiole_length_range_m: [0.06, 0.15],
            petiole_radius_range_m: [0.002, 0.003],
            petiole_rise_range_deg: [20.0, 60.0],
            leaf_width_range_m: [0.08, 0.18],
            front_leaf_prob: 0.2,
            fruit_prob: 0.5,
            fruit_radius_range_m: [0.04, 0.065],
            leaf_segments: [16, 3],
        }
    }
}

/// Simulated D435 depth stream (ALGORITHMS.md §3.1, §6.6).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct CameraConfig {
    pub width: u32,
    pub height: u32,
    /// Focal length in pixels at 848 px width (scaled with `width`).
    pub fx_at_848_px: f64,
    pub min_range_m: f64,
    pub max_range_m: f64,
    /// Stereo baseline B, m.
    pub baseline_m: f64,
    /// Disparity noise sigma_d, px: sigma_z = Z^2 sigma_d / (f B).
    pub sigma_disparity_px: f64,
    /// Drop returns whose incidence angle to the surface normal exceeds this, deg.
    pub grazing_max_deg: f64,
    /// Above this incidence the dropout probability ramps from 0 to 1 at `grazing_max_deg`.
    pub grazing_soft_deg: f64,
    /// Relative depth jump to a neighbour pixel that counts as a depth edge.
    pub edge_jump_rel: f64,
    /// Dropout probability at depth edges (the farther side is dropped).
    pub edge_dropout_prob: f64,
    /// Random dropout probability per pixel.
    pub random_dropout_prob: f64,
    /// Multiplicative per-pixel brightness jitter (uniform +-).
    pub brightness_jitter: f64,
    /// Ambient light fraction.
    pub ambient: f64,
    /// Nominal hand-eye `T_F_C` (translation m, then rotation as roll-pitch-yaw rad) — what the
    /// control process is configured with.
    pub t_f_c_xyz_m: [f64; 3],
    pub t_f_c_rpy_rad: [f64; 3],
    /// True hand-eye error applied on top of the nominal one (`T_F_C_true = T_F_C * E`),
    /// translation m and rpy rad, so that ICP has real work.
    pub hand_eye_error_xyz_m: [f64; 3],
    pub hand_eye_error_rpy_rad: [f64; 3],
}

impl Default for CameraConfig {
    fn default() -> Self {
        CameraConfig {
            width: 848,
            height: 480,
            fx_at_848_px: 424.0,
            min_range_m: 0.2,
            max_range_m: 3.0,
            baseline_m: 0.05,
            sigma_disparity_px: 0.08,
            grazing_max_deg: 84.0,
            grazing_soft_deg: 75.0,
            edge_jump_rel: 0.04,
            edge_dropout_prob: 0.6,
            random_dropout_prob: 0.003,
            brightness_jitter: 0.04,
            ambient: 0.35,
            t_f_c_xyz_m: [0.0, -0.06, 0.04],
            t_f_c_rpy_rad: [0.0, 0.0, 0.0],
            hand_eye_error_xyz_m: [0.0; 3],
            hand_eye_error_rpy_rad: [0.0; 3],
        }
    }
}

/// ArUco detection model, calibrated to Table 7.7 (ALGORITHMS.md §6.2).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct MarkerConfig {
    /// Per-axis position std at `ref_distance_m` (2 mm at ~1.1 m); scales with (d/d_ref)^2,
    /// giving ~0.4 mm at 0.5 m (the closer view).
    pub sigma_pos_ref_m: f64,
    pub ref_distance_m: f64,
    /// Rotation noise std (per axis, rad) at `ref_distance_m`, same scaling.
    pub sigma_rot_ref_rad: f64,
    /// Systematic (per board, seeded) position bias magnitude at `ref_distance_m`, same scaling
    /// (the far view is biased, Table 7.7).
    pub bias_ref_m: f64,
    /// Probability a visible board is missed in a frame.
    pub false_negative_prob: f64,
    pub max_distance_m: f64,
    /// The board must face the camera: angle between its normal and the direction to the camera.
    pub max_view_angle_deg: f64,
    /// Minimum apparent board size in pixels.
    pub min_size_px: f64,
}

impl Default for MarkerConfig {
    fn default() -> Self {
        MarkerConfig {
            sigma_pos_ref_m: 0.002,
            ref_distance_m: 1.1,
            sigma_rot_ref_rad: 0.01,
            bias_ref_m: 0.006,
            false_negative_prob: 0.0,
            max_distance_m: 2.0,
            max_view_angle_deg: 75.0,
            min_size_px: 20.0,
        }
    }
}

/// Simulated TM5-900 (ALGORITHMS.md §6.6).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct ArmConfig {
    /// Initial joints, rad (default: q_init of Eq 6.1).
    pub q_start_rad: [f64; 6],
    /// Ramp time of the trapezoidal profile, s (same for all joints).
    pub accel_time_s: f64,
    /// True kinematic error of the simulated robot vs the nominal DH (the camera renders with
    /// the true model, the arm reports nominal FK) so ICP has real work.
    pub true_delta_dh: [DeltaDh; 6],
    /// Motion queue depth.
    pub queue_len: usize,
    /// Arm base `T_U_B` on the UGV: translation m, yaw rad.
    pub t_u_b_xyz_m: [f64; 3],
    pub t_u_b_yaw_rad: f64,
}

impl Default for ArmConfig {
    fn default() -> Self {
        let d = std::f64::consts::PI / 180.0;
        ArmConfig {
            q_start_rad: [-90.0 * d, -30.0 * d, 135.0 * d, -75.0 * d, 90.0 * d, 0.0],
            accel_time_s: 0.3,
            true_delta_dh: [DeltaDh::default(); 6],
            queue_len: 16,
            t_u_b_xyz_m: [0.0, 0.15, 0.40],
            t_u_b_yaw_rad: 0.0,
        }
    }
}

/// Simulated AgileX UGV (protocol V2 semantics).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct UgvConfig {
    /// Start pose in `{G}`: x, y (aisle lane), yaw.
    pub start_xy_yaw: [f64; 3],
    pub max_linear_mps: f64,
    pub max_angular_radps: f64,
    pub accel_mps2: f64,
    pub angular_accel_radps2: f64,
    /// Vehicle-side command watchdog, s (500 ms).
    pub watchdog_s: f64,
    /// Track separation for the odometry, m.
    pub track_width_m: f64,
    pub battery_v: f64,
}

impl Default for UgvConfig {
    fn default() -> Self {
        UgvConfig {
            start_xy_yaw: [-0.5, -0.80, 0.0],
            max_linear_mps: 1.5,
            max_angular_radps: 1.0,
            accel_mps2: 0.5,
            angular_accel_radps2: 1.0,
            watchdog_s: 0.5,
            track_width_m: 0.45,
            battery_v: 26.1,
        }
    }
}
