//! Kabsch/Umeyama rigid fit without scale, source onto target, with reflection guard
//! (ALGORITHMS.md §3.4, erratum E8).

use nalgebra::{Isometry3, Matrix3, Point3, Rotation3, Translation3, UnitQuaternion, Vector3};

/// Best rigid `T` minimising `sum ||T s_k - t_k||^2` over matched pairs; `None` for < 3 pairs
/// or a degenerate (collinear) configuration.
pub fn kabsch(
    pairs: impl IntoIterator<Item = (Point3<f64>, Point3<f64>)> + Clone,
) -> Option<Isometry3<f64>> {
    let mut n = 0usize;
    let mut sb = Vector3::zeros();
    let mut tb = Vector3::zeros();
    for (s, t) in pairs.clone() {
        sb += s.coords;
        tb += t.coords;
        n += 1;
    }
    if n < 3 {
        return None;
    }
    sb /= n as f64;
    tb /= n as f64;
    let mut h = Matrix3::zeros();
    for (s, t) in pairs {
        h += (s.coords - sb) * (t.coords - tb).transpose();
    }
    kabsch_from_moments(&h, &sb, &tb)
}

/// Kabsch from the centred cross-covariance `H = sum (s - s_bar)(t - t_bar)^T` and centroids.
pub fn kabsch_from_moments(
    h: &Matrix3<f64>,
    s_bar: &Vector3<f64>,
    t_bar: &Vector3<f64>,
) -> Option<Isometry3<f64>> {
    let svd = h.svd(true, true);
    let u = svd.u?;
    let v_t = svd.v_t?;
    let sv = svd.singular_values;
    let smax = sv.max();
    if smax.is_nan() || smax <= 0.0 || sv.iter().filter(|&&x| x > smax * 1e-12).count() < 2 {
        return None;
    }
    let v = v_t.transpose();
    let d = (v * u.transpose()).determinant().signum();
    let dm = Matrix3::from_diagonal(&Vector3::new(1.0, 1.0, d));
    let r = v * dm * u.transpose();
    let rot = UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(r));
    let t = t_bar - rot * s_bar;
    Some(Isometry3::from_parts(Translation3::from(t), rot))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn recovers_known_motion_and_guards_reflection() {
        let src: Vec<Point3<f64>> = vec![
            Point3::new(0.0, 0.0, 0.0),
            Point3::new(1.0, 0.0, 0.0),
            Point3::new(0.0, 2.0, 0.0),
            Point3::new(0.0, 0.0, 3.0),
            Point3::new(1.0, 1.0, 1.0),
        ];
        let truth = Isometry3::new(Vector3::new(0.1, -0.2, 0.3), Vector3::new(0.2, -0.1, 0.4));
        let pairs: Vec<_> = src.iter().map(|s| (*s, truth * s)).collect();
        let est = kabsch(pairs.iter().copied()).unwrap();
        assert!((est.to_homogeneous() - truth.to_homogeneous()).norm() < 1e-9);
        assert!(est.rotation.to_rotation_matrix().matrix().determinant() > 0.0);
        assert!(kabsch(pairs[..2].iter().copied()).is_none());
    }
}
