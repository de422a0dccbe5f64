//! SO(3) log / angle helpers (§3.2: `alpha = vee(log R)`).

use nalgebra::{Rotation3, UnitQuaternion, Vector3};

/// `vee(log R)` = axis * angle, angle in `[0, pi]`. Computed through the unit quaternion, which is
/// stable near 0 (first-order) and near pi (the quaternion's vector part gives the axis), the
/// cases §3.2 singles out.
pub fn log_so3(r: &Rotation3<f64>) -> Vector3<f64> {
    UnitQuaternion::from_rotation_matrix(r).scaled_axis()
}

/// Rotation angle of `R` in `[0, pi]`.
pub fn angle(r: &Rotation3<f64>) -> f64 {
    UnitQuaternion::from_rotation_matrix(r).angle()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn log_near_zero_and_pi() {
        let a = Vector3::new(0.3, -0.2, 0.9).normalize();
        for th in [1e-9, 0.5, std::f64::consts::PI - 1e-7] {
            let r = Rotation3::from_scaled_axis(a * th);
            let w = log_so3(&r);
            assert!((w.norm() - th).abs() < 1e-6, "{th}");
            assert!(w.normalize().dot(&a).abs() > 1.0 - 1e-6);
        }
    }
}
