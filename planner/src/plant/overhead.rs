//! Overhead viewpoints before organ segmentation (not in the thesis; issue 6 node count).
//!
//! Every viewpoint of Stage 1 (§3.14) and Stage 2 (§3.10) lies on the aisle side of the plant
//! (`theta` in 180..360 deg, camera at most `h_s_th` high). A node whose petiole and leaf leave
//! the stem away from the aisle can then be hidden behind the plant's own blades from all of
//! them, and segmentation cannot count what the merged cloud does not hold. Blades are roughly
//! horizontal, so a camera *above* the plant top, looking down, sees their upper faces whichever
//! way they point. [`overhead_viewpoints`] places such cameras relative to the plant height
//! measured in Stage 1; the mission visits the IK-feasible ones and merges them like Stage 2
//! frames (§3.7).

use nalgebra::{Isometry3, Point3, Vector3};

/// One overhead camera, relative to the measured plant height `h` (all in `{P}`).
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct OverheadView {
    /// Camera height above the plant top, m: eye z = `h + above_top_m`.
    pub above_top_m: f64,
    /// Camera offset towards the aisle (−y of `{P}`), m: eye y = `−back_m`.
    pub back_m: f64,
    /// The optical axis passes through the stem axis at `look_at_frac * h`.
    pub look_at_frac: f64,
    /// Visited only when no view before it in the list is reachable (the arm's IK reaches
    /// neither roll): a second placement for the plants the first misses. Default `false`.
    #[serde(default)]
    pub fallback: bool,
}

/// The two rolls of an overhead view about its optical axis, tried in this order: image "up"
/// towards +y of `{P}` (away from the aisle), then towards −y. The arm often reaches only one.
pub const ROLLS: usize = 2;

/// Optical-frame pose (`+z` forward, `+y` image down) looking from `eye` at `target`, with
/// `up` as the image's up direction (must not be parallel to the view direction).
pub fn look_at(eye: &Point3<f64>, target: &Point3<f64>, up: &Vector3<f64>) -> Isometry3<f64> {
    // nalgebra's observer frame has +y along `up`; the optical frame's +y is image down.
    Isometry3::face_towards(eye, target, &-up)
}

/// Camera poses `T_P_C` of `view` for a plant `h_plant_m` high, one per roll ([`ROLLS`]).
/// `None` when the pose is degenerate (non-finite input, or a view direction along ±y, where
/// the roll is undefined).
pub fn overhead_poses(h_plant_m: f64, view: &OverheadView) -> Option<[Isometry3<f64>; ROLLS]> {
    let eye = Point3::new(0.0, -view.back_m, h_plant_m + view.above_top_m);
    let target = Point3::new(0.0, 0.0, view.look_at_frac * h_plant_m);
    let d = target - eye;
    if !(eye.coords.iter().chain(target.coords.iter())).all(|v| v.is_finite())
        || d.norm() < 1e-6
        || d.normalize().cross(&Vector3::y()).norm() < 1e-6
    {
        return None;
    }
    Some([
        look_at(&eye, &target, &Vector3::y()),
        look_at(&eye, &target, &-Vector3::y()),
    ])
}

/// All configured overhead views of a plant `h_plant_m` high, each with its rolls, in
/// configuration order (degenerate ones left out).
pub fn overhead_viewpoints(
    h_plant_m: f64,
    views: &[OverheadView],
) -> Vec<(usize, [Isometry3<f64>; ROLLS])> {
    views
        .iter()
        .enumerate()
        .filter_map(|(i, v)| overhead_poses(h_plant_m, v).map(|p| (i, p)))
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    const V: OverheadView = OverheadView {
        above_top_m: 0.2,
        back_m: 0.1,
        look_at_frac: 0.4,
        fallback: false,
    };

    #[test]
    fn the_camera_sits_above_the_top_and_looks_down_through_the_stem_axis() {
        let h = 0.7;
        let poses = overhead_poses(h, &V).unwrap();
        for t in poses {
            let eye = t.translation.vector;
            assert!((eye - Vector3::new(0.0, -0.1, 0.9)).norm() < 1e-12);
            let z = t.rotation * Vector3::z();
            assert!(z.z < -0.9, "looks down: {z:?}");
            // The optical axis hits x = y = 0 at 0.4 h.
            let s = -eye.y / z.y;
            let hit = eye + z * s;
            assert!(
                hit.x.abs() < 1e-12 && (hit.z - 0.28).abs() < 1e-9,
                "{hit:?}"
            );
        }
        // The two rolls are the same axis, image rotated by 180 deg.
        let (a, b) = (poses[0].rotation, poses[1].rotation);
        assert!(((a * Vector3::z()) - (b * Vector3::z())).norm() < 1e-12);
        assert!(((a * Vector3::x()) + (b * Vector3::x())).norm() < 1e-12);
        // Image up (-y of the optical frame) points away from the aisle for the first roll.
        assert!((a * -Vector3::y()).y > 0.0 && (b * -Vector3::y()).y < 0.0);
    }

    #[test]
    fn degenerate_views_are_left_out() {
        // Eye level with the look-at point: the view runs along +y.
        let level = OverheadView {
            above_top_m: -0.42,
            ..V
        };
        assert!(overhead_poses(0.7, &level).is_none());
        assert!(overhead_poses(f64::NAN, &V).is_none());
        // Straight down (no offset) is fine: the roll is still defined by +-y.
        let down = overhead_poses(0.7, &OverheadView { back_m: 0.0, ..V }).unwrap();
        assert!(((down[0].rotation * Vector3::z()) + Vector3::z()).norm() < 1e-12);
        let vs = overhead_viewpoints(0.7, &[level, V]);
        assert_eq!(vs.len(), 1);
        assert_eq!(vs[0].0, 1);
    }
}
