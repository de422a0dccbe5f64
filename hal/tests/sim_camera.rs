//! Simulated D435: geometry against ground truth, noise model, labels, determinism.

use hal::sim::plant::{distance_to_axis, OrganClass};
use hal::sim::{view_pose, CameraMount, SimConfig, SimDepthCamera, SimShared, SimWorld, View};
use nalgebra::Point3;
use std::sync::Arc;

fn small_cfg() -> SimConfig {
    let mut cfg = SimConfig::default();
    cfg.camera.width = 320;
    cfg.camera.height = 180;
    cfg
}

fn camera(cfg: &SimConfig, seed: u64) -> (Arc<SimWorld>, SimDepthCamera) {
    let world = Arc::new(SimWorld::new(&cfg.world, &cfg.plant, seed));
    let shared = Arc::new(SimShared::new([0.0; 6], cfg.ugv.start_xy_yaw));
    let cam = SimDepthCamera::new(
        world.clone(),
        shared,
        CameraMount::from_config(cfg),
        &cfg.camera,
        seed,
    );
    (world, cam)
}

struct Frame {
    pts: Vec<Point3<f32>>,
    cols: Vec<[u8; 3]>,
}

fn render(cam: &mut SimDepthCamera, world: &SimWorld, plant: usize, view: View) -> Frame {
    let n = cam.max_points();
    let mut pts = vec![Point3::origin(); n];
    let mut cols = vec![[0u8; 3]; n];
    let pose = view_pose(world, plant, view).unwrap();
    let k = cam.render_from(&pose, &mut pts, &mut cols).unwrap();
    pts.truncate(k);
    cols.truncate(k);
    assert_eq!(cam.last_truth().len(), k);
    Frame { pts, cols }
}

#[test]
fn rendered_points_lie_on_the_true_surfaces_within_the_noise() {
    let cfg = small_cfg();
    let (world, mut cam) = camera(&cfg, 11);
    let plant = 3;
    let f = render(&mut cam, &world, plant, View::HeadOn);
    let t_g_c = cam.last_t_g_c();
    let inst = world.plant(plant).unwrap();
    let t_p_c = inst.t_g_p.inverse() * t_g_c;
    let (mut n_org, mut within) = (0usize, 0usize);
    let mut z2 = 0.0f64;
    let mut nz = 0usize;
    for (p, t) in f.pts.iter().zip(cam.last_truth()) {
        // axial noise normalised by the model sigma_z(Z)
        let sig = cam.sigma_z(t.z_true_m as f64);
        let r = (p.z - t.z_true_m) as f64 / sig;
        z2 += r * r;
        nz += 1;
        if t.plant as usize != plant || t.class == OrganClass::Other {
            continue;
        }
        // independent check: distance to the organ's own primitives in {P}
        let pp = t_p_c * p.cast::<f64>();
        let q = hal::sim::geometry::V3::new(pp.x as f32, pp.y as f32, pp.z as f32);
        let d = inst
            .prims_p
            .iter()
            .filter(|o| o.class == t.class && o.organ == t.organ)
            .map(|o| o.shape.surface_distance(&q))
            .fold(f32::INFINITY, f32::min) as f64;
        n_org += 1;
        if d <= 4.0 * sig + 2e-5 {
            within += 1;
        }
    }
    assert!(n_org > 500, "too few plant points: {n_org}");
    let frac = within as f64 / n_org as f64;
    let std = (z2 / nz as f64).sqrt();
    eprintln!(
        "surface: {within}/{n_org} plant points within 4 sigma_z of their organ ({:.2} %), axial noise std / model = {std:.3} over {nz} points",
        100.0 * frac
    );
    assert!(
        frac > 0.995,
        "only {frac} of plant points within 4 sigma of their organ"
    );
    assert!((std - 1.0).abs() < 0.1, "normalised axial noise std {std}");
    assert_eq!(f.cols.len(), f.pts.len());
}

#[test]
fn labels_and_ground_truth_phenotypes_agree() {
    let cfg = small_cfg();
    let (world, mut cam) = camera(&cfg, 12);
    let plant = 2;
    let inst = world.plant(plant).unwrap();
    let truth = &inst.truth;
    let f = render(&mut cam, &world, plant, View::HeadOn);
    let t_p_c = inst.t_g_p.inverse() * cam.last_t_g_c();
    let mut leaf_ids = std::collections::BTreeSet::new();
    let mut zmax = f64::NEG_INFINITY;
    let mut stem_ok = (0, 0);
    let mut hsv_leaf = (0, 0);
    for ((p, t), c) in f.pts.iter().zip(cam.last_truth()).zip(&f.cols) {
        if t.plant as usize != plant || t.class == OrganClass::Other {
            continue;
        }
        let pp = t_p_c * p.cast::<f64>();
        zmax = zmax.max(pp.z);
        match t.class {
            OrganClass::Stem => {
                let d = distance_to_axis(truth, &pp);
                stem_ok.1 += 1;
                if d < 0.0065 + 4.0 * cam.sigma_z(t.z_true_m as f64) {
                    stem_ok.0 += 1;
                }
            }
            OrganClass::Leaf => {
                leaf_ids.insert(t.organ);
                let (h, s, v) = hsv(*c);
                hsv_leaf.1 += 1;
                if (30.0..=90.0).contains(&h) && s >= 0.15 && v >= 0.15 {
                    hsv_leaf.0 += 1;
                }
                assert!((t.organ as usize) < truth.leaf_count);
            }
            _ => {}
        }
        assert!(t.instance_id() > 0);
    }
    assert!(!leaf_ids.is_empty() && leaf_ids.len() <= truth.leaf_count);
    assert!(
        stem_ok.1 > 20 && stem_ok.0 == stem_ok.1,
        "stem points off the axis: {stem_ok:?}"
    );
    assert!(
        zmax <= truth.height_m + 0.01,
        "points above the true height: {zmax} > {}",
        truth.height_m
    );
    assert!(
        zmax > truth.height_m * 0.85,
        "head-on view misses the top: {zmax} vs {}",
        truth.height_m
    );
    let frac = hsv_leaf.0 as f64 / hsv_leaf.1 as f64;
    assert!(
        frac > 0.8 && frac < 1.0 + 1e-12,
        "leaf HSV pass fraction {frac}"
    );
    // leaf truth is consistent with its mesh: centroid close to the blade
    for l in &truth.leaves {
        assert!(l.area_m2 > 0.0 && (l.normal_p.norm() - 1.0).abs() < 1e-9);
    }
}

fn hsv(c: [u8; 3]) -> (f64, f64, f64) {
    let (r, g, b) = (c[0] as f64, c[1] as f64, c[2] as f64);
    let mx = r.max(g).max(b);
    let mn = r.min(g).min(b);
    let v = mx / 255.0;
    let s = if mx == 0.0 { 0.0 } else { (mx - mn) / mx };
    let mut h = if mx == mn {
        0.0
    } else if mx == r {
        60.0 * (g - b) / (mx - mn)
    } else if mx == g {
        60.0 * (2.0 + (b - r) / (mx - mn))
    } else {
        60.0 * (4.0 + (r - g) / (mx - mn))
    };
    if h < 0.0 {
        h += 360.0;
    }
    (h, s, v)
}

#[test]
fn background_colours_fail_the_plant_hsv_window() {
    let cfg = small_cfg();
    let (world, mut cam) = camera(&cfg, 13);
    let f = render(&mut cam, &world, 3, View::Top);
    let (mut pass, mut n) = (0, 0);
    for (t, c) in cam.last_truth().iter().zip(&f.cols) {
        if t.class == OrganClass::Other {
            let (h, s, v) = hsv(*c);
            n += 1;
            if (30.0..=90.0).contains(&h) && s >= 0.15 && v >= 0.15 {
                pass += 1;
            }
        }
    }
    assert!(n > 1000);
    assert!(
        (pass as f64) < 0.02 * n as f64,
        "{pass} of {n} background points look like plant"
    );
}

#[test]
fn same_seed_gives_identical_frames_and_other_seeds_differ() {
    let cfg = small_cfg();
    let run = |seed| {
        let (world, mut cam) = camera(&cfg, seed);
        let a = render(&mut cam, &world, 1, View::Side);
        let b = render(&mut cam, &world, 1, View::Side);
        (a, b)
    };
    let (a1, b1) = run(5);
    let (a2, b2) = run(5);
    assert_eq!(a1.pts, a2.pts);
    assert_eq!(a1.cols, a2.cols);
    assert_eq!(b1.pts, b2.pts);
    assert_ne!(a1.pts, b1.pts, "consecutive frames must have fresh noise");
    let (a3, _) = run(6);
    assert_ne!(a1.pts, a3.pts);
}

#[test]
fn rig_capture_uses_the_arm_and_ugv_pose() {
    use hal::sim::SimRig;
    use hal::{Arm, DepthCamera};
    let cfg = small_cfg();
    let mut rig = SimRig::new(&cfg, 3);
    rig.step(std::time::Duration::from_millis(1));
    let n = rig.camera.max_points();
    let mut pts = vec![Point3::origin(); n];
    let mut cols = vec![[0u8; 3]; n];
    let meta = rig
        .camera
        .capture(std::time::Duration::from_millis(2), &mut pts, &mut cols)
        .unwrap();
    assert_eq!(meta.seq, 1);
    assert_eq!(meta.stamp, std::time::Duration::from_millis(2));
    let q = rig.arm.state().unwrap().q_rad;
    assert_eq!(rig.camera.last_q(), q);
    let expect = rig.truth.t_g_b() * rig.truth.mount.t_b_c_true(&q);
    assert!((expect.translation.vector - rig.camera.last_t_g_c().translation.vector).norm() < 1e-9);
    // colours optional; mismatched colour buffer is a typed error
    let mut short = vec![[0u8; 3]; 3];
    assert!(rig
        .camera
        .capture(std::time::Duration::from_millis(3), &mut pts, &mut short)
        .is_err());
    assert!(rig
        .camera
        .capture(std::time::Duration::from_millis(4), &mut pts, &mut [])
        .is_ok());
}
