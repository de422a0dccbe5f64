//! Where the simulated camera is: `T_G_C = T_G_U * T_U_B * T_B_F_true(q) * T_F_C_true`
//! (ALGORITHMS.md §1.4, Eq 6.16-6.17). The *true* model may differ from the nominal one the
//! control process is configured with (DeltaDH error, hand-eye error) so registration has work.

use super::config::SimConfig;
use crate::kinematics::Tm5Kinematics;
use crate::types::Joints;
use nalgebra::{Isometry3, Translation3, UnitQuaternion, Vector3};

#[derive(Clone, Debug, PartialEq)]
pub struct CameraMount {
    /// The kinematics the simulated robot really has.
    pub kin_true: Tm5Kinematics,
    /// Arm base on the UGV.
    pub t_u_b: Isometry3<f64>,
    /// Hand-eye the control process is configured with.
    pub t_f_c_nominal: Isometry3<f64>,
    /// Hand-eye the camera really has (`T_F_C_nominal * E`).
    pub t_f_c_true: Isometry3<f64>,
}

pub fn iso_xyz_rpy(xyz: [f64; 3], rpy: [f64; 3]) -> Isometry3<f64> {
    Isometry3::from_parts(
        Translation3::new(xyz[0], xyz[1], xyz[2]),
        UnitQuaternion::from_euler_angles(rpy[0], rpy[1], rpy[2]),
    )
}

impl CameraMount {
    pub fn from_config(cfg: &SimConfig) -> Self {
        let nominal = iso_xyz_rpy(cfg.camera.t_f_c_xyz_m, cfg.camera.t_f_c_rpy_rad);
        let err = iso_xyz_rpy(
            cfg.camera.hand_eye_error_xyz_m,
            cfg.camera.hand_eye_error_rpy_rad,
        );
        let a = &cfg.arm;
        CameraMount {
            kin_true: Tm5Kinematics::with_delta(a.true_delta_dh),
            t_u_b: Isometry3::from_parts(
                Translation3::new(a.t_u_b_xyz_m[0], a.t_u_b_xyz_m[1], a.t_u_b_xyz_m[2]),
                UnitQuaternion::from_axis_angle(&Vector3::z_axis(), a.t_u_b_yaw_rad),
            ),
            t_f_c_nominal: nominal,
            t_f_c_true: nominal * err,
        }
    }

    /// True camera pose in the arm base frame, `T_B_C(q)`.
    pub fn t_b_c_true(&self, q: &Joints) -> Isometry3<f64> {
        self.kin_true.fk(q) * self.t_f_c_true
    }

    /// True camera pose in the greenhouse.
    pub fn t_g_c_true(&self, t_g_u: &Isometry3<f64>, q: &Joints) -> Isometry3<f64> {
        t_g_u * self.t_u_b * self.t_b_c_true(q)
    }
}
