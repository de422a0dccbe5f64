//! Issue 6 node-count rules of the `Organs` node rule (not in the thesis, ALGORITHMS.md §3.12
//! extended): the blade split (`leaf_split_tol_m`), the azimuth gate on attachment merging
//! (`node_merge_azimuth_deg`) and the petiole–leaf pairing (`node_pair_m`), each on a small
//! hand-built cloud where the rule's answer differs from the answer without it; and the fruit-stalk
//! rule (`fruit.stalk_m`).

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

/// The offsets `(u, v)` of a disc of radius `r` on a grid of `STEP_M`.
fn disc_offsets(r: f32) -> impl Iterator<Item = (f32, f32)> {
    let n = (r / STEP_M).ceil() as i32;
    (-n..=n)
        .flat_map(move |i| (-n..=n).map(move |j| (i as f32 * STEP_M, j as f32 * STEP_M)))
        .filter(move |(u, v)| u * u + v * v <= r * r)
}

/// A flat horizontal disc blade of radius `r` centred at `(cx, cy, z)`.
fn disc(pts: &mut Vec<Point3<f32>>, cx: f32, cy: f32, z: f32, r: f32) {
    pts.extend(disc_offsets(r).map(|(x, y)| Point3::new(cx + x, cy + y, z)));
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

/// The default config and a copy with one rule switched off by `off`.
fn default_and_without(off: impl FnOnce(&mut SegmentConfig)) -> (SegmentConfig, SegmentConfig) {
    let cfg = SegmentConfig::default();
    let mut without = cfg.clone();
    off(&mut without);
    (cfg, without)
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
    let (cfg, off) = default_and_without(|c| c.leaf_split_tol_m = 0.0);
    assert!(cfg.leaf_split_tol_m > 0.0);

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
    let (cfg, by_height) = default_and_without(|c| c.node_merge_azimuth_deg = 180.0);
    assert!(cfg.node_merge_azimuth_deg < 180.0);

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
    let (cfg, off) = default_and_without(|c| c.node_pair_m = 0.0);
    assert!(cfg.node_pair_m > 0.03);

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

/// A straight tube (not vertical) of radius `r` from `a` to `b`: rings of `ring` points every
/// `step_m`.
fn ring_tube(
    pts: &mut Vec<Point3<f32>>,
    (a, b): (Point3<f32>, Point3<f32>),
    r: f32,
    ring: usize,
    step_m: f32,
) {
    let d = b - a;
    let len = d.norm();
    let u = d / len;
    let v = u.cross(&nalgebra::Vector3::z()).normalize();
    let w = u.cross(&v);
    let mut s = 0.0;
    while s <= len {
        for k in 0..ring {
            let t = k as f32 * std::f32::consts::TAU / ring as f32;
            pts.push(a + u * s + (v * t.cos() + w * t.sin()) * r);
        }
        s += step_m;
    }
}

/// A tube of radius 1.2 mm from `a` to `b`.
fn tube(pts: &mut Vec<Point3<f32>>, a: Point3<f32>, b: Point3<f32>) {
    ring_tube(pts, (a, b), 0.0012, 6, 0.001);
}

/// A sphere of radius `r` about `c`, sampled on a latitude-longitude grid at about `STEP_M`.
fn sphere(pts: &mut Vec<Point3<f32>>, c: Point3<f32>, r: f32) {
    let n_lat = (std::f32::consts::PI * r / STEP_M).ceil() as i32;
    for i in 0..=n_lat {
        let th = std::f32::consts::PI * i as f32 / n_lat as f32;
        let ring = (std::f32::consts::TAU * r * th.sin() / STEP_M)
            .ceil()
            .max(1.0) as i32;
        for j in 0..ring {
            let ph = std::f32::consts::TAU * j as f32 / ring as f32;
            pts.push(
                c + nalgebra::Vector3::new(th.sin() * ph.cos(), th.sin() * ph.sin(), th.cos()) * r,
            );
        }
    }
}

/// `fruit.stalk_m`: a fruit hangs from a thin stalk that leaves the stem like a petiole. With
/// the rule the stalk is the fruit's (label other) and the plant has its one real node; without
/// it the stalk is a petiole and a second node.
#[test]
fn a_fruit_stalk_is_not_a_node() {
    let (cfg, off) = default_and_without(|c| c.fruit.stalk_m = 0.0);
    assert!(cfg.fruit.stalk_m > 0.0 && cfg.fruit.max_radius_m > 0.0);

    let mut pts = Vec::new();
    let st = stem(&mut pts);
    // The real node: a petiole out along +x at z = 0.2 m and its blade at the tip.
    petiole_along_x(&mut pts, 0.004, 0.06, 0.20);
    disc(&mut pts, 0.09, 0.0, 0.20, 0.03);
    // The fruit on the other side, its stalk from the stem at z = 0.37 m to the fruit's top.
    let (c, r) = (Point3::new(-0.065f32, 0.0, 0.30), 0.035f32);
    sphere(&mut pts, c, r);
    let stalk_start = pts.len();
    tube(
        &mut pts,
        Point3::new(-0.004, 0.0, 0.37),
        Point3::new(-0.062, 0.0, 0.337),
    );
    let stalk: Vec<usize> = (stalk_start..pts.len()).collect();

    let with = segment(pts.clone(), &st, &cfg);
    let without = segment(pts, &st, &off);
    assert_eq!(
        with.fruits.len(),
        1,
        "the fruit is found: {:?}",
        with.fruits
    );
    assert_eq!(without.fruits.len(), 1);
    assert_eq!(
        without.node_heights_m.len(),
        2,
        "{:?}",
        without.node_heights_m
    );
    assert_eq!(without.petioles.len(), 2);
    assert_eq!(with.node_heights_m.len(), 1, "{:?}", with.node_heights_m);
    assert_eq!(with.petioles.len(), 1);
    // Beyond the stem's shell (r_pet_l) the stalk is the fruit's.
    let beyond: Vec<usize> = stalk
        .iter()
        .copied()
        .filter(|&i| with.labels[i] != planner::plant::LABEL_STEM)
        .collect();
    assert!(beyond.len() * 2 > stalk.len());
    // (A few points where the stalk meets the fruit are not thin: too few for a leaf.)
    let other = beyond
        .iter()
        .filter(|&&i| with.labels[i] == planner::plant::LABEL_OTHER)
        .count();
    assert!(
        other * 20 >= beyond.len() * 19,
        "stalk other {other} of {}",
        beyond.len()
    );
    assert!(beyond.iter().all(|&i| with.labels[i] != LABEL_PETIOLE));
    assert!(beyond.iter().any(|&i| without.labels[i] == LABEL_PETIOLE));
}

/// An upright tube of radius `r` along `(x, y)` from `z0` to `z1` (16 points per ring, 2 mm
/// apart).
fn upright_tube(pts: &mut Vec<Point3<f32>>, x: f32, y: f32, (z0, z1): (f32, f32), r: f32) {
    let mut z = z0;
    while z <= z1 {
        for k in 0..16 {
            let a = k as f32 * std::f32::consts::TAU / 16.0;
            pts.push(Point3::new(x + r * a.cos(), y + r * a.sin(), z));
        }
        z += 0.002;
    }
}

/// An upright elliptic blade in the plane `y = cy`, centred at `(cx, cy, cz)`, semi-axes
/// `half_x` across and `half_z` up.
fn upright_ellipse(
    pts: &mut Vec<Point3<f32>>,
    (cx, cy, cz): (f32, f32, f32),
    half_x: f32,
    half_z: f32,
) {
    let r = half_x.max(half_z);
    pts.extend(
        disc_offsets(r)
            .filter(|(u, v)| (u / half_x).powi(2) + (v / half_z).powi(2) <= 1.0)
            .map(|(u, v)| Point3::new(cx + u, cy, cz + v)),
    );
}

/// An upright rectangular blade in the plane `y = cy`: `x` in `cx -+ half_w`, `z` in `z0..z1`.
fn upright_strip(
    pts: &mut Vec<Point3<f32>>,
    (cx, cy): (f32, f32),
    half_w: f32,
    (z0, z1): (f32, f32),
) {
    let mut z = z0;
    while z <= z1 {
        let mut x = -half_w;
        while x <= half_w {
            pts.push(Point3::new(cx + x, cy, z));
            x += STEP_M;
        }
        z += STEP_M;
    }
}

/// `stem_piece_*`: a stretch of stem SEA missed, 3 cm off the axis (beyond `axis_stem_m`), is a
/// thin upright line near the stem. Without the rule it is a leaf cluster and a node of its
/// own; with it, stem, and the plant keeps its other nodes. Three leaf clusters just as near
/// the axis each fail exactly one of the shape tests and stay leaves: a small upright oval blade
/// (thin and upright, not a line), a thick line sloping at 45 deg (not upright) and an upright
/// strip 3 cm wide (a line, upright, not thin); and a stretch like the stem's 10 cm from the axis
/// stays a leaf too.
#[test]
fn a_missed_stem_stretch_is_stem_not_a_node() {
    let (cfg, off) = default_and_without(|c| c.stem_piece_max_radial_m = 0.0);
    assert!(cfg.stem_piece_max_radial_m >= 0.06 && cfg.axis_stem_m < 0.03);

    let mut pts = Vec::new();
    let st = stem(&mut pts);
    petiole_along_x(&mut pts, 0.004, 0.06, 0.20);
    disc(&mut pts, 0.09, 0.0, 0.20, 0.03);
    let mark = |pts: &Vec<Point3<f32>>, from: usize| (from..pts.len()).collect::<Vec<usize>>();
    let s0 = pts.len();
    upright_tube(&mut pts, -0.03, 0.0, (0.30, 0.36), 0.005);
    let piece = mark(&pts, s0);
    let s0 = pts.len();
    upright_ellipse(&mut pts, (0.0, 0.03, 0.44), 0.008, 0.010);
    let sheet = mark(&pts, s0);
    let s0 = pts.len();
    ring_tube(
        &mut pts,
        (Point3::new(0.0, 0.03, 0.10), Point3::new(0.04, 0.03, 0.14)),
        0.005,
        16,
        0.002,
    );
    let sloping = mark(&pts, s0);
    let s0 = pts.len();
    upright_strip(&mut pts, (0.0, -0.03), 0.015, (0.05, 0.13));
    let wide = mark(&pts, s0);
    // A thin upright line too far from the axis (a neighbour's stem, a support string).
    let s0 = pts.len();
    upright_tube(&mut pts, 0.0, 0.10, (0.25, 0.31), 0.005);
    let far = mark(&pts, s0);
    assert!(far.iter().all(|&i| pts[i].x.hypot(pts[i].y) > 0.09));
    // The others all within the rule's distance of the axis, beyond the stem's shell.
    for ix in [&piece, &sheet, &sloping, &wide] {
        assert!(ix.iter().all(|&i| pts[i].x.hypot(pts[i].y) <= 0.066));
        assert!(ix.iter().all(|&i| pts[i].x.hypot(pts[i].y) > 0.02));
    }

    let with = segment(pts.clone(), &st, &cfg);
    let without = segment(pts, &st, &off);
    let share = |seg: &Segmentation, ix: &[usize], label: u8| {
        ix.iter().filter(|&&i| seg.labels[i] == label).count() as f64 / ix.len() as f64
    };
    assert!(
        share(&without, &piece, LABEL_LEAF) > 0.9,
        "without the rule the stretch is leaf: {}",
        share(&without, &piece, LABEL_LEAF)
    );
    assert_eq!(share(&with, &piece, planner::plant::LABEL_STEM), 1.0);
    for (name, ix) in [
        ("oval", &sheet),
        ("sloping", &sloping),
        ("wide", &wide),
        ("far", &far),
    ] {
        for seg in [&with, &without] {
            assert!(
                share(seg, ix, LABEL_LEAF) > 0.9,
                "the {name} blade stays a leaf: {}",
                share(seg, ix, LABEL_LEAF)
            );
        }
    }
    assert_eq!(
        without.node_heights_m.len(),
        with.node_heights_m.len() + 1,
        "with {:?} without {:?}",
        with.node_heights_m,
        without.node_heights_m
    );
    assert_eq!(without.leaves.len(), with.leaves.len() + 1);
    assert!(with
        .node_heights_m
        .iter()
        .all(|z| !(0.29..=0.37).contains(z)));
    assert!(with.stem_points > without.stem_points);
}

/// `node_blade_join_m`: one floating blade (no petiole, not reaching the stem) cut in two by a
/// 15 mm hidden strip (wider than `tol_org` = 10 mm, so two leaf clusters) is one node with
/// the join and two without; two whole blades side by side the same way, 15 mm apart, are
/// two nodes with it too, because together they are wider than one blade
/// (`node_blade_max_width_m`), and one node only when that limit is lifted.
#[test]
fn a_floating_blade_cut_by_a_hidden_strip_is_one_node() {
    let cfg = SegmentConfig {
        node_blade_join_m: 0.02,
        ..SegmentConfig::default()
    };
    let mut off = cfg.clone();
    off.node_blade_join_m = 0.0;
    let mut pts = Vec::new();
    let st = stem(&mut pts);
    let (cx, z, r) = (0.12f32, 0.3f32, 0.04f32);
    pts.extend(
        disc_offsets(r)
            .filter(|(u, _)| u.abs() >= 0.0075)
            .map(|(u, v)| Point3::new(cx + u, v, z)),
    );
    let with = segment(pts.clone(), &st, &cfg);
    let without = segment(pts, &st, &off);
    assert_eq!(
        (count(&with, LABEL_LEAF), count(&without, LABEL_LEAF)),
        (2, 2),
        "the strip splits the blade into two clusters either way"
    );
    assert_eq!((with.nodes(), without.nodes()), (1, 2));

    let mut pts = Vec::new();
    let st = stem(&mut pts);
    disc(&mut pts, 0.10, 0.0, z, 0.05);
    disc(&mut pts, 0.215, 0.0, z, 0.05);
    let two = segment(pts.clone(), &st, &cfg);
    assert_eq!((count(&two, LABEL_LEAF), two.nodes()), (2, 2));
    let mut wide = cfg.clone();
    wide.node_blade_max_width_m = 1.0;
    assert_eq!(segment(pts, &st, &wide).nodes(), 1);
}

/// `neighbour_above_top_m`: a blade floating 0.14 m over the top of a 0.5 m stem, touching no
/// petiole (a taller far-side plant's leaf reaching across), is set aside as the neighbour's
/// with the rule and counted as a node without it; a blade 3 cm over the top (an own top leaf
/// whose petiole was hidden) is counted either way.
#[test]
fn a_blade_floating_far_above_the_stem_top_is_the_neighbours() {
    let cfg = SegmentConfig {
        neighbour_stems_xy_m: vec![[0.0, 0.20]],
        neighbour_above_top_m: 0.08,
        ..SegmentConfig::default()
    };
    let mut off = cfg.clone();
    off.neighbour_above_top_m = 0.0;
    for (z, theirs) in [(0.64f32, true), (0.53, false)] {
        let mut pts = Vec::new();
        let st = stem(&mut pts);
        // beside the axis (x = 5 cm) so it is not a stem piece; flat, so no droop cue holds
        disc(&mut pts, 0.05, 0.0, z, 0.04);
        let with = segment(pts.clone(), &st, &cfg);
        let without = segment(pts, &st, &off);
        assert_eq!(without.neighbour_leaves.len(), 0, "z {z}");
        assert_eq!(without.nodes(), 1, "z {z}");
        assert_eq!(with.neighbour_leaves.len(), usize::from(theirs), "z {z}");
        assert_eq!(with.nodes(), usize::from(!theirs), "z {z}");
    }
}
