//! Canonical camera poses around a plant (for `phenotool sim-frame`, tests and the benchmark).

use super::world::SimWorld;
use nalgebra::{Isometry3, Matrix3, Point3, Rotation3, Translation3, UnitQuaternion, Vector3};

/// Named views of a plant, in its frame `{P}` (robot side −y).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum View {
    /// From −y at mid height, far enough for the whole plant to fit the 59° vertical FOV.
    HeadOn,
    /// From above, looking down.
    Top,
    /// From the front-right (azimuth 315°), mid height.
    Side,
}

/// Optical-frame pose looking from `eye` at `target` (+z forward, +y image down, `up` world up).
pub fn look_at(eye: &Point3<f64>, target: &Point3<f64>, up: &Vector3<f64>) -> Isometry3<f64> {
    let z = (target - eye).normalize();
    let x = z.cross(up).normalize();
    let y = z.cross(&x);
    let r = Rotation3::from_matrix_unchecked(Matrix3::from_columns(&[x, y, z]));
    Isometry3::from_parts(
        Translation3::from(eye.coords),
        UnitQuaternion::from_rotation_matrix(&r),
    )
}

/// `T_P_C` of a view of a plant of height `h_m`.
pub fn view_in_plant(view: View, h_m: f64) -> Isometry3<f64> {
    let mid = (h_m * 0.5).max(0.15);
    let d = ((mid + 0.1) / 29.0f64.to_radians().tan()).max(0.5);
    let target = Point3::new(0.0, 0.0, mid);
    match view {
        View::HeadOn => look_at(&Point3::new(0.0, -d, mid), &target, &Vector3::z()),
        View::Side => look_at(&Point3::new(d * 0.7, -d * 0.7, mid), &target, &Vector3::z()),
        View::Top => look_at(
            &Point3::new(0.0, -0.05, h_m + 0.8),
            &Point3::new(0.0, 0.0, 0.0),
            &Vector3::y(),
        ),
    }
}

/// `T_G_C` of a view of plant `plant` of `world` (None if there is no such plant).
pub fn view_pose(world: &SimWorld, plant: usize, view: View) -> Option<Isometry3<f64>> {
    let p = world.plant(plant)?;
    Some(p.t_g_p * view_in_plant(view, p.truth.height_m))
}
