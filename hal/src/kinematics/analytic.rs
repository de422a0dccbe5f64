//! Closed-form inverse kinematics of the TM5-900 (issue 4, IK performance).
//!
//! The vendor DH table (`dh.rs`) has the UR-style "offset wrist" structure: alpha =
//! (-90, 0, 0, 90, 90, 0) deg, a = (0, a2, a3, 0, 0, 0), d = (d1, 0, 0, d4, d5, d6), i.e. joints
//! 2, 3 and 4 turn about parallel axes and the wrist is not spherical. Such an arm has up to eight
//! closed-form solutions (shoulder x wrist x elbow), derived here for the link convention
//! `Rz(theta + q) Tz(d) Tx(a) Rx(alpha)`. Writing `t_i = theta_i + q_i` for the full DH angle:
//!
//! 1. `w = p - d6 z6` (origin of frame 5). Frame 1's z axis (the common axis direction of
//!    joints 2-4) is `(-sin t1, cos t1, 0)` and `w` lies at the height `d2 + d3 + d4` along it:
//!    `r sin(phi - t1) = d234` with `w_xy = r (cos phi, sin phi)` -> two values of `t1`.
//! 2. With `M = R_01(t1)^T R` the wrist obeys `M Rx(180) = Rz(s) Ry(-t5) Rz(-t6)`, a ZYZ Euler
//!    decomposition, `s = t2 + t3 + t4`: two values of `t5` (the wrist flip); at the wrist
//!    singularity (`sin t5 = 0`) only `s -/+ t6` is defined and `t6` is taken from the caller's hint.
//! 3. The origin of frame 4 in frame 1 is `p1 - Rz(s) Rx(90) (d6 sin t5, -d6 cos t5, d5)`; its xy
//!    part is the planar 2R problem `a2 e^{i t2} + a3 e^{i (t2 + t3)}` -> two values of `t3`
//!    (the elbow), then `t2` and `t4 = s - t2 - t3`.
//!
//! The solution is exact for the nominal table and for DeltaDH corrections of theta, a and d of
//! the joints that carry them (`is_exact`); corrections of alpha, beta or a non-zero a1/a4/a5/a6
//! break the structure, and the solutions are then starting points for a numerical refinement
//! (`IkSolver` does that). No allocation, a few dozen flops and ~12 transcendental calls per
//! solution.

use super::dh::Tm5Kinematics;
use crate::types::Joints;
use nalgebra::{Isometry3, Matrix3, Vector3};
use std::f64::consts::PI;

/// Most closed-form solutions of one pose.
pub const MAX_ANALYTIC: usize = 8;

/// Below this `|sin t5|` the wrist is treated as singular (`t6` from the hint). The orientation
/// error this introduces is below the threshold itself (radians).
const WRIST_SINGULAR: f64 = 1e-7;

/// Elbow reach tolerance (in cos t3) of an approximate model: ~1e-3 covers DeltaDH errors of a
/// few mm at the stretched elbow.
const APPROX_REACH_TOL: f64 = 1e-3;

/// Shoulder tolerance of an approximate model, m.
const APPROX_SHOULDER_TOL_M: f64 = 5e-3;

/// DH structure the closed form assumes: alpha per joint, deg.
const ALPHA_DEG: [f64; 6] = [-90.0, 0.0, 0.0, 90.0, 90.0, 0.0];

/// Closed-form solver for the TM5-900 geometry (built from a [`Tm5Kinematics`]).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Tm5Analytic {
    d1: f64,
    a2: f64,
    a3: f64,
    d234: f64,
    d5: f64,
    d6: f64,
    /// Full DH angle offsets `theta + delta.theta + offset`, rad.
    theta: [f64; 6],
    exact: bool,
    /// How far beyond the elbow's reach (in cos t3) a target still gives the stretched /
    /// folded elbow: rounding only for an exact model; for an approximate one, its model error.
    reach_tol: f64,
    /// Likewise for the shoulder (wrist centre inside the |d234| cylinder), m.
    shoulder_tol_m: f64,
}

/// Wraps into (-pi, pi].
#[inline]
pub(crate) fn wrap_pi(v: f64) -> f64 {
    let w = (v + PI).rem_euclid(2.0 * PI) - PI;
    if w <= -PI {
        w + 2.0 * PI
    } else {
        w
    }
}

impl Tm5Analytic {
    pub fn new(kin: &Tm5Kinematics) -> Self {
        let a = |i: usize| (kin.dh[i].a_mm + kin.delta[i].a_mm) * 1e-3;
        let d = |i: usize| (kin.dh[i].d_mm + kin.delta[i].d_mm) * 1e-3;
        let exact = (0..6).all(|i| {
            kin.dh[i].alpha_deg + kin.delta[i].alpha_deg == ALPHA_DEG[i]
                && kin.delta[i].beta_deg == 0.0
        }) && [0, 3, 4, 5].iter().all(|&i| a(i) == 0.0);
        Tm5Analytic {
            d1: d(0),
            a2: a(1),
            a3: a(2),
            d234: d(1) + d(2) + d(3),
            d5: d(4),
            d6: d(5),
            theta: core::array::from_fn(|i| {
                (kin.dh[i].theta_deg + kin.delta[i].theta_deg + kin.dh[i].offset_deg).to_radians()
            }),
            exact,
            reach_tol: if exact { 1e-12 } else { APPROX_REACH_TOL },
            shoulder_tol_m: if exact { 0.0 } else { APPROX_SHOULDER_TOL_M },
        }
    }

    /// The model has exactly the closed-form structure: the solutions are exact (to rounding).
    pub fn is_exact(&self) -> bool {
        self.exact
    }

    /// All closed-form solutions of the flange pose `T_B_F`, each joint wrapped to (-pi, pi]
    /// (joint limits are not applied). At the wrist singularity (tool axis parallel to joints
    /// 2-4) the solutions form a one-parameter family; two members are returned per branch: the
    /// one with joint 6 = `hint[5]` and the one with `q2 + q3 + q4` as in `hint`.
    /// Returns how many entries of `out` were written (0 = out of reach of the geometry) and
    /// whether a singular branch was met.
    pub fn solve(
        &self,
        target: &Isometry3<f64>,
        hint: &Joints,
        out: &mut [Joints; MAX_ANALYTIC],
    ) -> (usize, bool) {
        let r_t: Matrix3<f64> = *target.rotation.to_rotation_matrix().matrix();
        let p = target.translation.vector;
        let z6 = r_t.column(2).into_owned();
        let w = p - z6 * self.d6;
        let r = w.x.hypot(w.y);
        // the shoulder: the wrist centre must lie outside the cylinder of radius |d234|
        if !r.is_finite() || r <= self.d234.abs() - self.shoulder_tol_m || r == 0.0 {
            return (0, false);
        }
        let phi = w.y.atan2(w.x);
        let asn = (self.d234 / r).clamp(-1.0, 1.0).asin();
        let mut n = 0;
        let mut any_singular = false;
        let t6_hint = hint[5] + self.theta[5];
        let s_hint = hint[1] + hint[2] + hint[3] + self.theta[1] + self.theta[2] + self.theta[3];
        for t1 in [phi - asn, phi - PI + asn] {
            let (s1, c1) = t1.sin_cos();
            // R_01 = Rz(t1) Rx(-90)
            let r01 = Matrix3::new(c1, 0.0, -s1, s1, 0.0, c1, 0.0, -1.0, 0.0);
            let m = r01.transpose() * r_t;
            let p1 = r01.transpose() * (p - Vector3::new(0.0, 0.0, self.d1));
            let cb = (-m[(2, 2)]).clamp(-1.0, 1.0);
            let b0 = cb.acos();
            let sing = b0.sin() < WRIST_SINGULAR;
            any_singular |= sing;
            // Non-singular: the two wrist branches (sign of t5). Singular (b = 0 or pi, the
            // wrist branches coincide): M Rx(180) = Rz(a) Ry(b) Rz(c) fixes only a + c (b = 0)
            // or a - c (b = pi); member 1 takes t6 from the hint, member 2 takes s from it.
            for (k, sign) in [1.0f64, -1.0].into_iter().enumerate() {
                let (b, a, c) = if sing {
                    let b = if cb > 0.0 { 0.0 } else { PI };
                    let sum = if cb > 0.0 {
                        m[(1, 0)].atan2(m[(0, 0)]) // a + c
                    } else {
                        (-m[(1, 0)]).atan2(-m[(0, 0)]) // a - c
                    };
                    let sgn = if cb > 0.0 { 1.0 } else { -1.0 };
                    if k == 0 {
                        let c = -t6_hint;
                        (b, sum - sgn * c, c)
                    } else {
                        let a = s_hint;
                        (b, a, sgn * (sum - a))
                    }
                } else {
                    let b = sign * b0;
                    (
                        b,
                        (-sign * m[(1, 2)]).atan2(-sign * m[(0, 2)]),
                        (-sign * m[(2, 1)]).atan2(-sign * m[(2, 0)]),
                    )
                };
                let (t5, t6, s) = (-b, -c, a);
                let s5 = t5.sin();
                let (ss, cs) = s.sin_cos();
                // Rz(s) Rx(90) (d6 s5, -d6 c5, d5) = Rz(s) (d6 s5, -d5, -d6 c5)
                let (vx, vy) = (self.d6 * s5, -self.d5);
                let x = p1.x - (cs * vx - ss * vy);
                let y = p1.y - (ss * vx + cs * vy);
                let den = 2.0 * self.a2 * self.a3;
                let dcos = (x * x + y * y - self.a2 * self.a2 - self.a3 * self.a3) / den;
                if dcos.is_nan() || dcos.abs() > 1.0 + self.reach_tol {
                    continue;
                }
                let t3a = dcos.clamp(-1.0, 1.0).acos();
                let elbows = if t3a == 0.0 || t3a == PI { 1 } else { 2 };
                for t3 in [t3a, -t3a].into_iter().take(elbows) {
                    let (s3, c3) = t3.sin_cos();
                    let t2 = y.atan2(x) - (self.a3 * s3).atan2(self.a2 + self.a3 * c3);
                    let t4 = s - t2 - t3;
                    let t = [t1, t2, t3, t4, t5, t6];
                    out[n] = core::array::from_fn(|i| wrap_pi(t[i] - self.theta[i]));
                    n += 1;
                }
            }
        }
        (n, any_singular)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::kinematics::DeltaDh;
    use rand::{Rng, SeedableRng};

    fn close_mod_2pi(a: &Joints, b: &Joints) -> bool {
        a.iter().zip(b).all(|(x, y)| wrap_pi(x - y).abs() < 1e-7)
    }

    fn check(kin: &Tm5Kinematics, n_poses: usize, seed: u64) {
        let an = Tm5Analytic::new(kin);
        assert!(an.is_exact());
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
        let mut out = [[0.0; 6]; MAX_ANALYTIC];
        for _ in 0..n_poses {
            let q: Joints = core::array::from_fn(|_| rng.gen_range(-PI..PI));
            let t = kin.fk(&q);
            let (n, _) = an.solve(&t, &q, &mut out);
            assert!(n >= 1, "no solution for {q:?}");
            // the generating joints are among the solutions
            assert!(
                out[..n].iter().any(|s| close_mod_2pi(s, &q)),
                "{q:?} not in {:?}",
                &out[..n]
            );
            // and every solution reproduces the pose
            for s in &out[..n] {
                let ts = kin.fk(s);
                let dp = (ts.translation.vector - t.translation.vector).norm();
                let dr = ts.rotation.angle_to(&t.rotation);
                assert!(dp < 1e-9 && dr < 1e-9, "{s:?}: {dp} m {dr} rad");
            }
        }
    }

    #[test]
    fn closed_form_recovers_generating_joints() {
        check(&Tm5Kinematics::default(), 2000, 11);
    }

    #[test]
    fn closed_form_exact_with_theta_a_d_corrections() {
        let mut d = [DeltaDh::default(); 6];
        d[0].theta_deg = 0.07;
        d[1].a_mm = 0.3;
        d[1].theta_deg = -0.05;
        d[2].a_mm = -0.2;
        d[2].d_mm = 0.15;
        d[3].d_mm = -0.1;
        d[4].theta_deg = 0.1;
        d[5].d_mm = 0.2;
        check(&Tm5Kinematics::with_delta(d), 1000, 12);
    }

    #[test]
    fn eight_solutions_in_general_position() {
        let kin = Tm5Kinematics::default();
        let an = Tm5Analytic::new(&kin);
        let mut out = [[0.0; 6]; MAX_ANALYTIC];
        // a pose close to the base: all shoulder/wrist/elbow branches reach it
        let q = [0.3, -0.5, 2.2, 0.2, 0.9, -0.5];
        let (n, sing) = an.solve(&kin.fk(&q), &[0.0; 6], &mut out);
        assert_eq!((n, sing), (8, false));
        for i in 0..8 {
            for j in 0..i {
                assert!(
                    !close_mod_2pi(&out[i], &out[j]),
                    "branches {i} and {j} coincide"
                );
            }
        }
    }

    #[test]
    fn wrist_singularity_uses_hint() {
        let kin = Tm5Kinematics::default();
        let an = Tm5Analytic::new(&kin);
        for q5 in [0.0, PI] {
            let q = [0.3, -0.4, 1.1, 0.2, q5, -0.5];
            let t = kin.fk(&q);
            let mut out = [[0.0; 6]; MAX_ANALYTIC];
            // hint: q2..q4 of the generating joints, a different q6
            let mut hint = q;
            hint[5] = 0.4;
            let (n, sing) = an.solve(&t, &hint, &mut out);
            assert!(n >= 1 && sing);
            let singular = |s: &Joints| s[4].sin().abs() < 1e-6;
            assert!(out[..n].iter().any(singular));
            // the member keeping q2 + q3 + q4 is the generating configuration
            assert!(
                out[..n].iter().any(|s| close_mod_2pi(s, &q)),
                "{:?}",
                &out[..n]
            );
            for s in &out[..n] {
                let ts = kin.fk(s);
                assert!((ts.translation.vector - t.translation.vector).norm() < 1e-9);
                assert!(ts.rotation.angle_to(&t.rotation) < 1e-9);
            }
        }
    }

    #[test]
    fn out_of_reach_gives_none() {
        let an = Tm5Analytic::new(&Tm5Kinematics::default());
        let mut out = [[0.0; 6]; MAX_ANALYTIC];
        let far = Isometry3::translation(3.0, 0.0, 0.5);
        assert_eq!(an.solve(&far, &[0.0; 6], &mut out), (0, false));
    }

    #[test]
    fn alpha_or_beta_corrections_are_not_exact() {
        let mut d = [DeltaDh::default(); 6];
        d[1].beta_deg = 0.01;
        assert!(!Tm5Analytic::new(&Tm5Kinematics::with_delta(d)).is_exact());
        let mut d = [DeltaDh::default(); 6];
        d[2].alpha_deg = -0.02;
        assert!(!Tm5Analytic::new(&Tm5Kinematics::with_delta(d)).is_exact());
    }
}
