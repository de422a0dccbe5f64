//! The simulated D435's visibility pass (primitive-major, with conservative per-primitive pixel
//! spans and hoisted ray-primitive kernels, issue 5 render benchmark) must give the closest-hit
//! depth of a plain per-pixel ray cast through the BVH (`SimWorld::cast`), for ordinary views
//! and for awkward ones (camera close to / inside scene geometry, primitives crossing the camera
//! plane, looking up, rolled).
//!
//! Bit-for-bit except for rare pixels where f32 round-off of a primitive test matters: e.g. the
//! capsule test reports a hit a few tens of micrometres off the capsule (cancellation in its
//! quadratic for a far ray origin), which the ray cast keeps while the visibility pass has
//! already culled the primitive by its bounding box; or a grazing ray's BVH box test disagrees
//! with the primitive's own. These differences are pre-existing (the visibility pass before the
//! span/kernel optimisation gives the same frames bit for bit) and must stay rare.

use hal::sim::{view_pose, CameraMount, SimConfig, SimDepthCamera, SimShared, SimWorld, View};
use hal::DepthCamera;
use nalgebra::{Isometry3, Point3, Translation3, UnitQuaternion, Vector3};
use std::sync::Arc;

fn check(seed: u64, width: u32, height: u32, n_odd: usize) {
    let mut cfg = SimConfig::default();
    cfg.camera.width = width;
    cfg.camera.height = height;
    let world = Arc::new(SimWorld::new(&cfg.world, &cfg.plant, seed));
    let shared = Arc::new(SimShared::new([0.0; 6], cfg.ugv.start_xy_yaw));
    let mut cam = SimDepthCamera::new(
        world.clone(),
        shared,
        CameraMount::from_config(&cfg),
        &cfg.camera,
        seed,
    );
    let intr = cam.intrinsics();
    let (w, h) = (intr.width as usize, intr.height as usize);
    let dirs: Vec<Vector3<f32>> = (0..w * h)
        .map(|i| {
            let (u, v) = ((i % w) as f64, (i / w) as f64);
            Vector3::new(
                ((u - intr.cx) / intr.fx) as f32,
                ((v - intr.cy) / intr.fy) as f32,
                1.0,
            )
        })
        .collect();
    let mut poses = Vec::new();
    for v in [View::HeadOn, View::Side, View::Top] {
        poses.push(view_pose(&world, 2, v).unwrap());
    }
    let base = view_pose(&world, 2, View::HeadOn).unwrap();
    for k in 0..n_odd {
        let f = k as f64;
        let rot = UnitQuaternion::from_axis_angle(&Vector3::x_axis(), 0.4 * f - 1.0)
            * UnitQuaternion::from_axis_angle(&Vector3::z_axis(), 0.7 * f);
        poses.push(
            base * Isometry3::from_parts(Translation3::new(0.1 * f, 0.15 * f, -0.1 * f), rot),
        );
        // walking towards (and through) the platform
        poses.push(Isometry3::from_parts(
            Translation3::from(
                base.translation.vector + base.rotation * Vector3::new(0.0, 0.0, 0.3 * f),
            ),
            base.rotation,
        ));
    }
    let n = cam.max_points();
    let mut pts = vec![Point3::origin(); n];
    let mut cols = vec![[0u8; 3]; n];
    let (zmin, zmax) = (cfg.camera.min_range_m as f32, cfg.camera.max_range_m as f32);
    for (pi, pose) in poses.iter().enumerate() {
        cam.render_from(pose, &mut pts, &mut cols).unwrap();
        let depth = cam.last_depth();
        let tf = pose.cast::<f32>();
        let rot = tf.rotation.to_rotation_matrix();
        let o = tf.translation.vector;
        let mut returns = 0;
        let (mut inexact, mut big, mut presence) = (0usize, 0usize, 0usize);
        for (i, d) in dirs.iter().enumerate() {
            let dg = rot * d;
            let want = match world.cast(&o, &dg, 1e-3, zmax) {
                Some((t, _)) if t >= zmin => t,
                _ => 0.0,
            };
            returns += usize::from(want > 0.0);
            let got = depth[i];
            if got.to_bits() == want.to_bits() {
                continue;
            }
            if (got > 0.0) != (want > 0.0) {
                presence += 1; // a near-zmin return on one side only
                continue;
            }
            inexact += 1;
            big += usize::from((got - want).abs() >= 1e-4);
        }
        println!("pose {pi}: {inexact} inexact ({big} by >= 0.1 mm), {presence} with / without a return, of {}", w * h);
        assert!(
            inexact * 500 <= w * h && big * 2000 <= w * h && presence * 2000 <= w * h,
            "pose {pi}: {inexact} inexact pixels ({big} by >= 0.1 mm), {presence} with / without a return"
        );
        if pi < 3 {
            assert!(returns > w * h / 10, "pose {pi}: only {returns} returns");
        }
    }
}

#[test]
fn visibility_pass_matches_the_bvh_ray_cast() {
    check(3, 320, 180, 6);
}

#[test]
fn visibility_pass_matches_the_bvh_ray_cast_full_resolution() {
    check(7, 848, 480, 2);
}
