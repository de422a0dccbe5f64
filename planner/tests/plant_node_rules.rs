//! Issue 6 node-count rules of the `Organs` node rule (not in the thesis, ALGORITHMS.md §3.12
//! extended): the blade split (`leaf_split_tol_m`), the azimuth gate on attachment merging
//! (`node_merge_azimuth_deg`) and the petiole–leaf pairing (`node_pair_m`), each on a small
//! hand-built cloud where the rule's answer differs from the answer without it.

use nalgebra::Point3;
use planner::plant::{segment_organs, SegmentConfig, Segmentation, LABEL_LEAF, LABEL_PETIOLE};
use planner::Cloud;

/// Grid spacing of the hand-built organs (m): well inside every tolerance below.
const STEP_M: f32 = 0.0015;

/// An upright stem: a tube of radius 3 mm along x = y = 0 from z = 0 to 0.5 m.
fn stem(pts: &mut Vec<Point3<f32>>) -> Vec<usize> {
    let start = pts.len();
    let mut z = 0.0f32;
    while z <= 0.5 {
        for k in 0..8 {
            let a = k as f32 * std::f32::consts::TAU / 8.0;
            pts.push(Point3::new(0.003 * a.cos(), 0.003 * a.sin(), z));
        }
        z += 0.002;
    }
    (start..pts.len()).collect()
}

/// A flat horizontal disc blade of radius `r` centred at `(cx, cy, z)`.
fn disc(pts: &mut Vec<Point3<f32>>, cx: f32, cy: f32, z: f32, r: f32) {
    let n = (r / STEP_M).ceil() as i32;
    for i in -n..=n {
        for j in -n..=n {
            let (x, y) = (i as f32 * STEP_M, j as f32 * STEP_M);
            if x * x + y * y <= r * r {
                pts.push(Point3::new(cx + x, cy + y, z));
            }
        }
    }
}

/// A straight petiole: a tube of radius 1.2 mm from `(x0, 0, z)` to `(x1, 0, z)`.
fn petiole_along_x(pts: &mut Vec<Point3<f32>>, x0: f32, x1: f32, z: f32) {
    let mut x = x0;
    while x <= x1 {
        for k in 0..6 {
            let a = k as f32 * std::f32::consts::TAU / 6.0;
            pts.push(Point3::new(x, 0.0012 * a.cos(), z + 0.0012 * a.sin()));
        }
        x += 0.001;
    }
}

fn segment(pts: Vec<Point3<f32>>, stem: &[usize], cfg: &SegmentConfig) -> Segmentation {
    segment_organs(&Cloud::from_points(pts), stem, None, cfg)
}

fn count(seg: &Segmentation, label: u8) -> usize {
    match label {
        LABEL_LEAF => seg.leaves.len(),
        LABEL_PETIOLE => seg.petioles.len(),
        _ => unreachable!(),
    }
}

/// Two blades 7 mm apart edge to edge (inside `tol_org` = 10 mm, outside the 5 mm split
/// tolerance) are one leaf cluster at `tol_org` and two with the split; a small blade beside a
/// large one (under `leaf_split_min_fraction` of it) stays with it.
#[test]
fn touching_blades_split_and_a_small_lobe_does_not() {
    let cfg = SegmentConfig::default();
    assert!(cfg.leaf_split_tol_m > 0.0);
    let mut off = cfg.clone();
    off.leaf_split_tol_m = 0.0;

    let mut pts = Vec::new();
    let st = stem(&mut pts);
    let (r, gap) = (0.025f32, 0.007f32);
    disc(&mut pts, 0.08, -(r + gap / 2.0), 0.30, r);
    disc(&mut pts, 0.08, r + gap / 2.0, 0.30, r);
    let with = segment(pts.clone(), &st, &cfg);
    let without = segment(pts, &st, &off);
    assert_eq!(count(&without, LABEL_LEAF), 1, "one cluster at tol_org");
    assert_eq!(count(&with, LABEL_LEAF), 2, "two blades after the split");
    let sizes: Vec<u64> = with.leaves.iter().map(|l| l.points).collect();
    assert!(
        sizes.iter().all(|&s| s >= cfg.leaf_split_min_points as u64),
        "{sizes:?}"
    );

    // A 50 mm blade with a 16 mm one 7 mm off its edge: the small part holds more than
    // `leaf_split_min_points` but under a fifth of the large one, so no split.
    let mut pts = Vec::new();
    let st = stem(&mut pts);
    disc(&mut pts, 0.10, 0.0, 0.30, 0.05);
    disc(&mut pts, 0.10, 0.05 + gap + 0.016, 0.30, 0.016);
    let small = segment(pts.clone(), &st, &cfg);
    assert_eq!(count(&small, LABEL_LEAF), 1);
    let mut no_fraction = cfg.clone();
    no_fraction.leaf_split_min_fraction = 0.0;
    assert_eq!(
        count(&segment(pts, &st, &no_fraction), LABEL_LEAF),
        2,
        "the small part is above leaf_split_min_points: only the fraction keeps it"
    );
}

/// Two blades leaving the stem at the same height on opposite sides (both reaching within
/// `node_attach_m` of the axis) are two nodes with the azimuth gate, one by height alone.
#[test]
fn opposite_blades_at_one_height_are_two_nodes() {
    let cfg = SegmentConfig::default();
    assert!(cfg.node_merge_azimuth_deg < 180.0);
    let mut by_height = cfg.clone();
    by_height.node_merge_azimuth_deg = 180.0;

    let mut pts = Vec::new();
    let st = stem(&mut pts);
    disc(&mut pts, 0.045, 0.0, 0.30, 0.024);
    disc(&mut pts, -0.045, 0.0, 0.305, 0.024);
    let gated = segment(pts.clone(), &st, &cfg);
    let merged = segment(pts, &st, &by_height);
    assert_eq!(count(&gated, LABEL_LEAF), 2);
    assert_eq!(merged.node_heights_m.len(), 1, "{:?}", merged.node_organs);
    assert_eq!(gated.node_heights_m.len(), 2, "{:?}", gated.node_organs);
}

/// A petiole whose blade lies 30 mm beyond its tip, out along it (the blade's base hidden):
/// farther than the leaf–petiole link (`2 tol_org`) and `node_join_m`, so without the pairing
/// the petiole and the blade are two nodes; with `node_pair_m` they are one. A blade off to
/// the side of the petiole's direction is not paired.
#[test]
fn a_petiole_and_its_detached_blade_are_one_node() {
    let cfg = SegmentConfig::default();
    assert!(cfg.node_pair_m > 0.03);
    let mut off = cfg.clone();
    off.node_pair_m = 0.0;

    let build = |blade_xy: (f32, f32)| {
        let mut pts = Vec::new();
        let st = stem(&mut pts);
        petiole_along_x(&mut pts, 0.004, 0.06, 0.20);
        disc(&mut pts, blade_xy.0, blade_xy.1, 0.19, 0.025);
        (pts, st)
    };
    // Nearest blade point 30 mm beyond the petiole's tip (x = 0.06), along +x.
    let (pts, st) = build((0.06 + 0.03 + 0.025, 0.0));
    let paired = segment(pts.clone(), &st, &cfg);
    let apart = segment(pts, &st, &off);
    assert_eq!(count(&paired, LABEL_PETIOLE), 1, "the tube is a petiole");
    assert_eq!(count(&paired, LABEL_LEAF), 1);
    assert_eq!(apart.node_heights_m.len(), 2, "{:?}", apart.node_organs);
    assert_eq!(paired.node_heights_m.len(), 1, "{:?}", paired.node_organs);

    // A blade as near the tip (44.5 mm to its nearest point) but seen from the stem 67 deg
    // off the petiole's direction: not paired.
    let (pts, st) = build((0.025, 0.06));
    let aside = segment(pts, &st, &cfg);
    assert_eq!(aside.node_heights_m.len(), 2, "{:?}", aside.node_organs);
}
