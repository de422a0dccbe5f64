//! Vendor DH model of the TM5-900 (ALGORITHMS.md §1.4, Eq 6.16).
//!
//! Per joint (mm, deg): theta, alpha, a, d, offset, lower, upper;
//! link transform `Rz(theta + q) * Tz(d) * Tx(a) * Rx(alpha)`. Optional per-robot DeltaDH
//! correction (theta, alpha, a, d, beta) is added to the nominal values; beta (a rotation about
//! the link y axis, used by TM for parallel-axis calibration) is applied as a trailing `Ry(beta)`.

use crate::types::Joints;
use nalgebra::{Isometry3, Translation3, UnitQuaternion, Vector3};

/// One DH row in vendor units (mm, deg).
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct DhJoint {
    pub theta_deg: f64,
    pub alpha_deg: f64,
    pub a_mm: f64,
    pub d_mm: f64,
    pub offset_deg: f64,
    pub lower_deg: f64,
    pub upper_deg: f64,
}

/// Per-joint calibration correction (mm, deg), added to the nominal row.
#[derive(Clone, Copy, Debug, Default, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct DeltaDh {
    pub theta_deg: f64,
    pub alpha_deg: f64,
    pub a_mm: f64,
    pub d_mm: f64,
    pub beta_deg: f64,
}

const fn row(t: f64, al: f64, a: f64, d: f64, off: f64, lo: f64, up: f64) -> DhJoint {
    DhJoint {
        theta_deg: t,
        alpha_deg: al,
        a_mm: a,
        d_mm: d,
        offset_deg: off,
        lower_deg: lo,
        upper_deg: up,
    }
}

/// The vendor table (issue text).
pub const TM5_900_DH: [DhJoint; 6] = [
    row(0.0, -90.0, 0.0, 145.2, 0.0, -270.0, 270.0),
    row(-90.0, 0.0, 429.0, 0.0, 0.0, -180.0, 180.0),
    row(0.0, 0.0, 411.5, 0.0, 0.0, -155.0, 155.0),
    row(90.0, 90.0, 0.0, -122.3, 0.0, -180.0, 180.0),
    row(0.0, 90.0, 0.0, 106.0, 0.0, -180.0, 180.0),
    row(0.0, 0.0, 0.0, 113.15, 0.0, -270.0, 270.0),
];

/// Vendor joint speed limits, deg/s (J1-J3 180, J4-J6 225).
pub const TM5_900_MAX_SPEED_DEG_S: [f64; 6] = [180.0, 180.0, 180.0, 225.0, 225.0, 225.0];

/// Forward kinematics of a 6-joint DH arm (TM5-900 by default).
#[derive(Clone, Debug, PartialEq)]
pub struct Tm5Kinematics {
    pub dh: [DhJoint; 6],
    pub delta: [DeltaDh; 6],
}

impl Default for Tm5Kinematics {
    fn default() -> Self {
        Tm5Kinematics {
            dh: TM5_900_DH,
            delta: [DeltaDh::default(); 6],
        }
    }
}

impl Tm5Kinematics {
    pub fn with_delta(delta: [DeltaDh; 6]) -> Self {
        Tm5Kinematics {
            dh: TM5_900_DH,
            delta,
        }
    }

    /// Joint limits in radians `(lower, upper)`.
    pub fn limits_rad(&self) -> [(f64, f64); 6] {
        self.dh
            .map(|j| (j.lower_deg.to_radians(), j.upper_deg.to_radians()))
    }

    /// Link transform `T_{i-1}_i(q_i)`.
    pub fn link(&self, i: usize, q_rad: f64) -> Isometry3<f64> {
        let j = &self.dh[i];
        let dd = &self.delta[i];
        let theta = (j.theta_deg + dd.theta_deg + j.offset_deg).to_radians() + q_rad;
        let alpha = (j.alpha_deg + dd.alpha_deg).to_radians();
        let a = (j.a_mm + dd.a_mm) * 1e-3;
        let d = (j.d_mm + dd.d_mm) * 1e-3;
        let rz = UnitQuaternion::from_axis_angle(&Vector3::z_axis(), theta);
        let rx = UnitQuaternion::from_axis_angle(&Vector3::x_axis(), alpha);
        // Rz(theta) Tz(d) Tx(a) Rx(alpha) = [Rz | (0,0,d)] [I | (a,0,0)] [Rx | 0]
        let t = Vector3::new(0.0, 0.0, d) + rz * Vector3::new(a, 0.0, 0.0);
        let mut iso = Isometry3::from_parts(Translation3::from(t), rz * rx);
        if dd.beta_deg != 0.0 {
            iso *= UnitQuaternion::from_axis_angle(&Vector3::y_axis(), dd.beta_deg.to_radians());
        }
        iso
    }

    /// Flange pose `T_B_F(q)` (Eq 6.16).
    pub fn fk(&self, q_rad: &Joints) -> Isometry3<f64> {
        let mut t = Isometry3::identity();
        for (i, q) in q_rad.iter().enumerate() {
            t *= self.link(i, *q);
        }
        t
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn fk_vendor_test_vectors() {
        let k = Tm5Kinematics::default();
        let t0 = k.fk(&[0.0; 6]);
        let p0 = t0.translation.vector;
        assert!(
            (p0 - Vector3::new(0.0, -0.23545, 1.0917)).norm() < 1e-6,
            "{p0:?}"
        );
        let q = [0.0, 0.0, 90f64.to_radians(), 0.0, 90f64.to_radians(), 0.0];
        let t = k.fk(&q);
        let p = t.translation.vector;
        assert!(
            (p - Vector3::new(0.5175, -0.1223, 0.46105)).norm() < 1e-6,
            "{p:?}"
        );
        let z = t.rotation * Vector3::z();
        assert!(
            (z - Vector3::new(0.0, 0.0, -1.0)).norm() < 1e-9,
            "tool z {z:?}"
        );
    }
}
