//! Safety envelope guard: every arm target and UGV command passes [`Envelope`] before it reaches
//! a driver (ARCHITECTURE.md "Safety guard"; issue 6). A refusal is a [`Violation`] and the
//! mission goes to SafeStop (zero UGV motion + arm `StopAndClearBuffer`).
//!
//! Checks (all allocation-free, cheap enough for the tick):
//! * joint limits shrunk by a margin, on the target;
//! * joint speed cap: `speed_frac` x vendor joint speed <= configured cap per joint;
//! * keep-out boxes in `{B}` (virtual wall, shelf, UGV body): the flange, the camera and every
//!   link origin must stay outside, checked at the target and at `path_samples` intermediate
//!   points of the joint-space straight line from the current joints (the TM PTP "JPP" path);
//! * UGV: motion only when the arm is in its travel pose (within a tolerance) and not moving,
//!   linear/angular speeds under their caps.

use hal::kinematics::Tm5Kinematics;
use hal::Joints;
use nalgebra::{Isometry3, Point3};

/// Axis-aligned keep-out box in `{B}` (metres).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct KeepOutBox {
    pub name: &'static str,
    pub min: Point3<f64>,
    pub max: Point3<f64>,
}

impl KeepOutBox {
    pub fn contains(&self, p: &Point3<f64>) -> bool {
        (0..3).all(|i| p[i] >= self.min[i] && p[i] <= self.max[i])
    }
}

/// Maximum keep-out boxes.
pub const MAX_BOXES: usize = 8;

/// The envelope parameters (from config).
#[derive(Clone, Debug)]
pub struct Envelope {
    pub kin: Tm5Kinematics,
    /// `T_F_C` (hand-eye) to check the camera body too.
    pub t_f_c: Isometry3<f64>,
    pub joint_margin_rad: f64,
    /// Per-joint speed cap, rad/s.
    pub joint_speed_cap_radps: [f64; 6],
    /// Vendor joint speed limits, rad/s (speed_frac 1.0).
    pub joint_speed_max_radps: [f64; 6],
    pub keep_out: heapless::Vec<KeepOutBox, MAX_BOXES>,
    pub path_samples: usize,
    pub q_travel: Joints,
    pub travel_tol_rad: f64,
    pub ugv_max_linear_mps: f64,
    pub ugv_max_angular_radps: f64,
}

/// Why a command was refused.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub enum Violation {
    JointLimit { joint: u8, value_rad: f64 },
    JointSpeed { joint: u8, radps: f64 },
    KeepOut { box_index: u8, sample: u8 },
    NonFinite,
    UgvArmNotInTravelPose { max_dev_rad: f64 },
    UgvArmMoving,
    UgvSpeed { linear_mps: f64, angular_radps: f64 },
}

impl Envelope {
    /// Checks a joint move from `from` to `to` at `speed_frac`.
    pub fn check_arm_move(
        &self,
        from: &Joints,
        to: &Joints,
        speed_frac: f64,
    ) -> Result<(), Violation> {
        if !speed_frac.is_finite() || to.iter().any(|v| !v.is_finite()) {
            return Err(Violation::NonFinite);
        }
        let limits = self.kin.limits_rad();
        for (j, (&v, (lo, hi))) in to.iter().zip(limits.iter()).enumerate() {
            if v < lo + self.joint_margin_rad || v > hi - self.joint_margin_rad {
                return Err(Violation::JointLimit {
                    joint: j as u8,
                    value_rad: v,
                });
            }
        }
        for j in 0..6 {
            let radps = speed_frac.abs() * self.joint_speed_max_radps[j];
            if radps > self.joint_speed_cap_radps[j] {
                return Err(Violation::JointSpeed {
                    joint: j as u8,
                    radps,
                });
            }
        }
        let n = self.path_samples.max(1);
        for s in 1..=n {
            let t = s as f64 / n as f64;
            let mut q = [0.0; 6];
            for j in 0..6 {
                q[j] = from[j] + (to[j] - from[j]) * t;
            }
            if let Some(b) = self.first_keep_out_hit(&q) {
                return Err(Violation::KeepOut {
                    box_index: b as u8,
                    sample: s.min(255) as u8,
                });
            }
        }
        Ok(())
    }

    /// Index of the first keep-out box containing a link origin, the flange or the camera at `q`.
    pub fn first_keep_out_hit(&self, q: &Joints) -> Option<usize> {
        if self.keep_out.is_empty() {
            return None;
        }
        let mut t = Isometry3::identity();
        for (i, qi) in q.iter().enumerate() {
            t *= self.kin.link(i, *qi);
            let p = Point3::from(t.translation.vector);
            // Joints 1-2 sit on the base; their origins are inside the UGV body by design.
            if i >= 2 {
                if let Some(b) = self.keep_out.iter().position(|b| b.contains(&p)) {
                    return Some(b);
                }
            }
        }
        let cam = t * self.t_f_c;
        let pc = Point3::from(cam.translation.vector);
        self.keep_out.iter().position(|b| b.contains(&pc))
    }

    /// Whether `q` is the travel pose (within tolerance).
    pub fn max_travel_dev_rad(&self, q: &Joints) -> f64 {
        q.iter()
            .zip(self.q_travel.iter())
            .map(|(a, b)| (a - b).abs())
            .fold(0.0, f64::max)
    }

    /// Checks a UGV motion command given the latest arm joints / moving flag.
    pub fn check_ugv_motion(
        &self,
        linear_mps: f64,
        angular_radps: f64,
        arm_q: &Joints,
        arm_moving: bool,
    ) -> Result<(), Violation> {
        if !linear_mps.is_finite() || !angular_radps.is_finite() {
            return Err(Violation::NonFinite);
        }
        if linear_mps == 0.0 && angular_radps == 0.0 {
            return Ok(()); // stopping is always allowed
        }
        if linear_mps.abs() > self.ugv_max_linear_mps
            || angular_radps.abs() > self.ugv_max_angular_radps
        {
            return Err(Violation::UgvSpeed {
                linear_mps,
                angular_radps,
            });
        }
        if arm_moving {
            return Err(Violation::UgvArmMoving);
        }
        let dev = self.max_travel_dev_rad(arm_q);
        if dev > self.travel_tol_rad {
            return Err(Violation::UgvArmNotInTravelPose { max_dev_rad: dev });
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use hal::kinematics::dh::TM5_900_MAX_SPEED_DEG_S;

    fn env() -> Envelope {
        let mut keep_out = heapless::Vec::new();
        // A virtual wall at y >= 0.9 m in {B}.
        keep_out
            .push(KeepOutBox {
                name: "virtual_wall",
                min: Point3::new(-5.0, 0.9, -5.0),
                max: Point3::new(5.0, 5.0, 5.0),
            })
            .unwrap();
        Envelope {
            kin: Tm5Kinematics::default(),
            t_f_c: Isometry3::identity(),
            joint_margin_rad: 2f64.to_radians(),
            joint_speed_cap_radps: [1.0; 6],
            joint_speed_max_radps: TM5_900_MAX_SPEED_DEG_S.map(|d| d.to_radians()),
            keep_out,
            path_samples: 8,
            q_travel: [0.0; 6],
            travel_tol_rad: 0.02,
            ugv_max_linear_mps: 0.5,
            ugv_max_angular_radps: 0.5,
        }
    }

    #[test]
    fn joint_limit_margin_and_speed_cap_refuse() {
        let e = env();
        let home = [0.0; 6];
        let mut q = home;
        q[2] = 154f64.to_radians(); // J3 limit 155 deg, margin 2 deg
        assert!(matches!(
            e.check_arm_move(&home, &q, 0.1),
            Err(Violation::JointLimit { joint: 2, .. })
        ));
        // speed_frac 0.5 of 180 deg/s = 1.57 rad/s > cap 1.0
        assert!(matches!(
            e.check_arm_move(&home, &home, 0.5),
            Err(Violation::JointSpeed { .. })
        ));
        assert!(e.check_arm_move(&home, &home, 0.1).is_ok());
        assert_eq!(
            e.check_arm_move(&home, &[f64::NAN; 6], 0.1),
            Err(Violation::NonFinite)
        );
    }

    #[test]
    fn keep_out_box_refuses_a_target_past_the_wall() {
        let e = env();
        // q = (0,0,90,0,90,0) puts the flange at (0.5175, -0.1223, 0.461); rotating J1 by +90 deg
        // swings it to y = +0.5175 - ... ; move the wall to catch it.
        let q1 = [0.0, 0.0, 90f64.to_radians(), 0.0, 90f64.to_radians(), 0.0];
        assert!(e.check_arm_move(&q1, &q1, 0.1).is_ok());
        let mut e2 = e.clone();
        e2.keep_out[0].min.y = 0.3;
        let mut q2 = q1;
        q2[0] = 90f64.to_radians();
        let fk = e2.kin.fk(&q2);
        assert!(fk.translation.y > 0.3, "{:?}", fk.translation);
        assert!(matches!(
            e2.check_arm_move(&q1, &q2, 0.1),
            Err(Violation::KeepOut { box_index: 0, .. })
        ));
    }

    #[test]
    fn ugv_moves_only_in_travel_pose() {
        let e = env();
        assert!(e.check_ugv_motion(0.2, 0.0, &[0.0; 6], false).is_ok());
        assert!(matches!(
            e.check_ugv_motion(0.2, 0.0, &[0.1, 0.0, 0.0, 0.0, 0.0, 0.0], false),
            Err(Violation::UgvArmNotInTravelPose { .. })
        ));
        assert_eq!(
            e.check_ugv_motion(0.2, 0.0, &[0.0; 6], true),
            Err(Violation::UgvArmMoving)
        );
        assert!(matches!(
            e.check_ugv_motion(0.9, 0.0, &[0.0; 6], false),
            Err(Violation::UgvSpeed { .. })
        ));
        assert!(
            e.check_ugv_motion(0.0, 0.0, &[1.0; 6], true).is_ok(),
            "stop always ok"
        );
    }
}
