//! Spatial primitives against brute-force references (issue 2 §4): ECE, voxel grid, k-NN and
//! radius search, and the thesis's k-d tree example.

mod core_common;

use nalgebra::{Point3, Vector3};
use planner::outcome::Status;
use planner::spatial::ece::euclidean_clusters_brute_force;
use planner::spatial::{
    euclidean_clusters, euclidean_clusters_budgeted, voxel_downsample, voxel_downsample_with_map,
    within_tolerance, EceParams, KdIndex, KdTreeReference, NnTree,
};
use planner::{Budget, Channels, Cloud};
use proptest::prelude::*;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use std::collections::BTreeMap;

fn random_cloud(n: usize, extent: f32, seed: u64) -> Cloud {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    Cloud::from_points(
        (0..n)
            .map(|_| {
                Point3::new(
                    rng.gen_range(-extent..extent),
                    rng.gen_range(-extent..extent),
                    rng.gen_range(-extent..extent),
                )
            })
            .collect(),
    )
}

/// Points on a lattice of spacing exactly `tol` (exact in binary): every lattice neighbour is a
/// tie at the boundary; with random holes so that components vary.
fn lattice_with_ties(seed: u64, tol: f32) -> Cloud {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut pts = Vec::new();
    for x in -6..6 {
        for y in -6..6 {
            for z in -2..2 {
                if rng.gen_bool(0.45) {
                    pts.push(Point3::new(x as f32 * tol, y as f32 * tol, z as f32 * tol));
                }
            }
        }
    }
    // A few points a hair beyond the boundary and non-finite points.
    pts.push(Point3::new(100.0, 0.0, 0.0));
    pts.push(Point3::new(100.0 + tol * 1.000_001, 0.0, 0.0));
    pts.push(Point3::new(f32::NAN, 0.0, 0.0));
    Cloud::from_points(pts)
}

#[test]
fn ece_matches_brute_force_on_random_clouds() {
    for seed in 0..12 {
        let n = 200 + 150 * seed as usize;
        let c = random_cloud(n, 0.25, seed);
        for (tol, min) in [(0.02f32, 1usize), (0.035, 3), (0.05, 10)] {
            let p = EceParams::new(tol, min);
            let fast = euclidean_clusters(&c, &p);
            let slow = euclidean_clusters_brute_force(&c, &p);
            assert_eq!(fast, slow, "seed {seed} tol {tol}");
        }
    }
}

#[test]
fn ece_matches_brute_force_on_dense_plants_and_clumps() {
    // Many points per sub-cell (the fast path joins a sub-cell without distance tests) and
    // tolerances from "everything splits" to "one plant".
    let plant = core_common::bench_plant(3_000, 0.001, 5);
    for tol in [0.0015f32, 0.003, 0.006, 0.01, 0.03] {
        let p = EceParams::new(tol, 1);
        let fast = euclidean_clusters(&plant, &p);
        assert_eq!(
            fast,
            euclidean_clusters_brute_force(&plant, &p),
            "tol {tol}"
        );
    }
    // Tight clumps whose gaps are just below / above the tolerance along every axis direction
    // (so the +-2 sub-cell neighbourhood, diagonals included, decides).
    let mut rng = ChaCha8Rng::seed_from_u64(9);
    let tol = 0.01f32;
    let mut pts = Vec::new();
    for k in 0..60 {
        let centre = Point3::new(
            (k % 4) as f32 * 0.05,
            ((k / 4) % 4) as f32 * 0.05,
            (k / 16) as f32 * 0.05,
        );
        let dir =
            Vector3::new(rng.gen_range(-1.0..1.0f32), rng.gen_range(-1.0..1.0), 1.0).normalize();
        let gap = tol * if k % 2 == 0 { 0.999 } else { 1.001 };
        for _ in 0..8 {
            let j = Vector3::new(
                rng.gen_range(-1e-6..1e-6f32),
                rng.gen_range(-1e-6..1e-6),
                rng.gen_range(-1e-6..1e-6),
            );
            pts.push(centre + j);
        }
        pts.push(centre + dir * gap);
        pts.push(centre + dir * (2.0 * gap));
    }
    let clumps = Cloud::from_points(pts);
    let p = EceParams::new(tol, 1);
    let fast = euclidean_clusters(&clumps, &p);
    assert_eq!(fast, euclidean_clusters_brute_force(&clumps, &p));
    // Gaps of 0.999 tol join (one cluster per clump), gaps of 1.001 tol do not (three).
    assert_eq!(fast.len(), 30 + 30 * 3);
}

#[test]
fn ece_boundary_ties_are_inclusive_and_identical() {
    for (seed, tol) in [(1u64, 0.5f32), (2, 0.25), (3, 0.01), (4, 0.003)] {
        let c = lattice_with_ties(seed, tol);
        let p = EceParams {
            tolerance_m: tol,
            min_size: 1,
            max_size: 40,
        };
        let fast = euclidean_clusters(&c, &p);
        assert_eq!(fast, euclidean_clusters_brute_force(&c, &p), "tol {tol}");
    }
    // Inclusive: two points exactly tol apart are one cluster; a hair more, two.
    let tie = Cloud::from_points(vec![Point3::new(0.0, 0.0, 0.0), Point3::new(0.5, 0.0, 0.0)]);
    assert!(within_tolerance(&tie.points()[0], &tie.points()[1], 0.5));
    assert_eq!(
        euclidean_clusters(&tie, &EceParams::new(0.5, 1)),
        vec![vec![0, 1]]
    );
    assert_eq!(
        euclidean_clusters(&tie, &EceParams::new(0.499_99, 1)).len(),
        2
    );
}

#[test]
fn ece_and_voxels_far_from_the_origin_and_extreme_tolerances() {
    // Cell indices beyond i64 (floor saturates): distinct far points must not share a cell,
    // on any axis and sign, and nothing panics (review finding).
    for p in [
        [0.0f32, 1e17, 0.0],
        [0.0, 0.0, 1e17],
        [-1e17, 0.0, 0.0],
        [1e17, 0.0, 0.0],
    ] {
        let far = Cloud::from_points(vec![
            Point3::new(p[0], p[1], p[2]),
            Point3::new(2.0 * p[0], 2.0 * p[1], 2.0 * p[2]),
        ]);
        let e = EceParams::new(0.01, 1);
        assert_eq!(
            euclidean_clusters(&far, &e),
            euclidean_clusters_brute_force(&far, &e),
            "{p:?}"
        );
        assert_eq!(euclidean_clusters(&far, &e).len(), 2, "{p:?}");
        assert_eq!(voxel_downsample(&far, 0.005).len(), 2, "{p:?}");
        // ... also behind a first point near the origin (the voxel fast path's reference).
        let mut pts = vec![Point3::new(0.0, 0.0, 0.0)];
        pts.extend_from_slice(far.points());
        assert_eq!(
            voxel_downsample(&Cloud::from_points(pts), 0.005).len(),
            3,
            "{p:?}"
        );
    }
    // Negative tolerance joins nothing; an overflowing one is the largest finite-square one.
    let pair = Cloud::from_points(vec![
        Point3::new(0.0, 0.0, 0.0),
        Point3::new(0.005, 0.0, 0.0),
    ]);
    for tol in [-0.01f32, f32::NEG_INFINITY] {
        let e = EceParams::new(tol, 1);
        assert_eq!(euclidean_clusters(&pair, &e).len(), 2, "{tol}");
        assert_eq!(euclidean_clusters_brute_force(&pair, &e).len(), 2, "{tol}");
    }
    let wide = Cloud::from_points(vec![
        Point3::new(0.0, 0.0, 0.0),
        Point3::new(1e19, 0.0, 0.0),
        Point3::new(1e20, 0.0, 0.0),
    ]);
    for tol in [2e19f32, f32::INFINITY] {
        let e = EceParams::new(tol, 1);
        let fast = euclidean_clusters(&wide, &e);
        assert_eq!(fast, euclidean_clusters_brute_force(&wide, &e), "{tol}");
        assert_eq!(fast, vec![vec![0, 1], vec![2]], "{tol}");
    }
}

#[test]
fn ece_order_size_limits_and_degenerate_tolerances() {
    // Sizes 3, 5, 3, 1 built left to right; the 3-clusters are ordered by smallest index.
    let mut pts = Vec::new();
    for (k, size) in [3usize, 5, 3, 1].iter().enumerate() {
        for j in 0..*size {
            pts.push(Point3::new(k as f32 * 10.0 + j as f32 * 0.1, 0.0, 0.0));
        }
    }
    let c = Cloud::from_points(pts);
    let out = euclidean_clusters(&c, &EceParams::new(0.15, 2));
    assert_eq!(
        out,
        vec![vec![3, 4, 5, 6, 7], vec![0, 1, 2], vec![8, 9, 10]]
    );
    let capped = euclidean_clusters(
        &c,
        &EceParams {
            tolerance_m: 0.15,
            min_size: 1,
            max_size: 4,
        },
    );
    assert_eq!(capped, vec![vec![0, 1, 2], vec![8, 9, 10], vec![11]]);
    // Zero tolerance joins only coincident points; NaN tolerance joins nothing.
    let dup = Cloud::from_points(vec![Point3::new(1.0, 1.0, 1.0); 3]);
    assert_eq!(
        euclidean_clusters(&dup, &EceParams::new(0.0, 1)),
        vec![vec![0, 1, 2]]
    );
    assert_eq!(
        euclidean_clusters(&dup, &EceParams::new(f32::NAN, 1)).len(),
        3
    );
    // Huge extent (beyond the packed grid) takes the general path with the same answer.
    let wide = Cloud::from_points(vec![
        Point3::new(-1e6, 0.0, 0.0),
        Point3::new(-1e6 + 0.0625, 0.0, 0.0),
        Point3::new(1e6, 0.0, 0.0),
    ]);
    let p = EceParams::new(0.0625, 1);
    assert_eq!(
        euclidean_clusters(&wide, &p),
        euclidean_clusters_brute_force(&wide, &p)
    );
    assert_eq!(euclidean_clusters(&wide, &p)[0], vec![0, 1]);
}

#[test]
fn ece_budget_exhausts_with_a_finer_partition() {
    let c = core_common::bench_plant(20_000, 0.001, 11);
    let p = EceParams::new(0.01, 1);
    let full = euclidean_clusters_budgeted(&c, &p, Budget::UNLIMITED);
    assert_eq!(full.status, Status::Done);
    let part = euclidean_clusters_budgeted(&c, &p, Budget::quanta(5_000));
    assert_eq!(part.status, Status::BudgetExhausted);
    assert!(part.result.len() > full.result.len());
    assert_eq!(
        part,
        euclidean_clusters_budgeted(&c, &p, Budget::quanta(5_000))
    );
    // Every partial cluster lies inside one full cluster.
    let mut id = vec![usize::MAX; c.len()];
    for (k, cl) in full.result.iter().enumerate() {
        for &i in cl {
            id[i] = k;
        }
    }
    for cl in &part.result {
        assert!(cl.iter().all(|&i| id[i] == id[cl[0]]));
    }
}

/// Reference voxel filter: BTreeMap keyed by f64 floor, sums in input order.
fn voxel_reference(c: &Cloud, leaf: f32) -> Vec<(Point3<f32>, [u8; 3])> {
    type Acc = ([f64; 3], [u32; 3], u32);
    let mut m: BTreeMap<(i64, i64, i64), Acc> = BTreeMap::new();
    for (i, p) in c.points().iter().enumerate() {
        if !p.x.is_finite() || !p.y.is_finite() || !p.z.is_finite() {
            continue;
        }
        let l = leaf as f64;
        let k = (
            (p.x as f64 / l).floor() as i64,
            (p.y as f64 / l).floor() as i64,
            (p.z as f64 / l).floor() as i64,
        );
        let e = m.entry(k).or_insert(([0.0; 3], [0; 3], 0));
        e.0[0] += p.x as f64;
        e.0[1] += p.y as f64;
        e.0[2] += p.z as f64;
        let rgb = c.colors().map_or([0; 3], |cs| cs[i]);
        for (acc, v) in e.1.iter_mut().zip(rgb) {
            *acc += v as u32;
        }
        e.2 += 1;
    }
    m.values()
        .map(|(s, cs, n)| {
            let nf = *n as f64;
            (
                Point3::new((s[0] / nf) as f32, (s[1] / nf) as f32, (s[2] / nf) as f32),
                cs.map(|v| (v as f64 / nf).round() as u8),
            )
        })
        .collect()
}

#[test]
fn voxel_counts_and_centroids_match_reference() {
    let mut rng = ChaCha8Rng::seed_from_u64(5);
    let mut c = Cloud::new(Channels::XYZ_RGB);
    for _ in 0..20_000 {
        let p = Point3::new(
            rng.gen_range(-0.3f32..0.3),
            rng.gen_range(-0.3f32..0.3),
            rng.gen_range(0.0f32..1.5),
        );
        c.push_rgb(p, [rng.gen(), rng.gen(), rng.gen()]).unwrap();
    }
    // Points exactly on voxel faces and a NaN.
    c.push_rgb(Point3::new(0.0, 0.0, 0.005), [1, 2, 3]).unwrap();
    c.push_rgb(Point3::new(-0.005, 0.01, 0.0), [1, 2, 3])
        .unwrap();
    c.push_rgb(Point3::new(f32::NAN, 0.0, 0.0), [1, 2, 3])
        .unwrap();
    for leaf in [0.005f32, 0.02, 0.1] {
        let (d, map) = voxel_downsample_with_map(&c, leaf);
        // The map-less entry point gives the same cloud.
        assert_eq!(voxel_downsample(&c, leaf), d, "leaf {leaf}");
        let r = voxel_reference(&c, leaf);
        assert_eq!(d.len(), r.len(), "leaf {leaf}");
        for (k, (p, rgb)) in r.iter().enumerate() {
            assert_eq!(d.points()[k], *p);
            assert_eq!(d.colors().unwrap()[k], *rgb);
        }
        // The map points each input at the voxel containing it.
        for (i, &v) in map.iter().enumerate() {
            let p = c.points()[i];
            if !p.x.is_finite() {
                assert_eq!(v, u32::MAX);
                continue;
            }
            let q = d.points()[v as usize];
            assert!(
                (p - q).abs().max() <= leaf * 1.0001,
                "{p:?} in voxel at {q:?}"
            );
        }
    }
}

fn brute_knn(pts: &[Point3<f32>], q: &Point3<f32>, k: usize) -> Vec<f32> {
    let mut d: Vec<f32> = pts.iter().map(|p| (p - q).norm_squared().sqrt()).collect();
    d.sort_by(f32::total_cmp);
    d.truncate(k);
    d
}

#[test]
fn knn_and_radius_match_brute_force() {
    let c = random_cloud(3_000, 0.5, 9);
    let pts = c.points();
    let idx = KdIndex::build(pts);
    let queries = random_cloud(200, 0.6, 10);
    let mut out = Vec::new();
    for q in queries.points().iter().chain(&pts[..50]) {
        for k in [1usize, 5, 17] {
            out.clear();
            idx.knn(q, k, &mut out);
            let got: Vec<f32> = out.iter().map(|x| x.1).collect();
            let want = brute_knn(pts, q, k);
            assert_eq!(got.len(), want.len());
            for (g, w) in got.iter().zip(&want) {
                assert!((g - w).abs() <= 1e-6, "{g} vs {w}");
            }
            for &(i, d) in &out {
                assert!(((pts[i] - q).norm() - d).abs() <= 1e-6);
            }
        }
        let (i, d) = idx.nearest(q).unwrap();
        assert!((d - brute_knn(pts, q, 1)[0]).abs() <= 1e-6);
        assert!(((pts[i] - q).norm() - d).abs() <= 1e-6);
        // Radius search: inclusive on the f32 squared distance.
        let r = 0.07f32;
        let mut within = Vec::new();
        idx.within(q, r, &mut within);
        within.sort_unstable();
        let want: Vec<usize> = (0..pts.len())
            .filter(|&j| {
                let d = pts[j] - q;
                d.x * d.x + d.y * d.y + d.z * d.z <= r * r
            })
            .collect();
        assert_eq!(within, want);
    }
    // Boundary tie: a point exactly at the radius is included.
    let two = KdIndex::build(&[Point3::new(0.0, 0.0, 0.0), Point3::new(0.25, 0.0, 0.0)]);
    let mut w = Vec::new();
    two.within(&Point3::new(0.0, 0.0, 0.0), 0.25, &mut w);
    w.sort_unstable();
    assert_eq!(w, vec![0, 1]);
    assert!(KdIndex::build(&[]).nearest(&Point3::origin()).is_none());
}

#[test]
fn thesis_kd_tree_example_has_root_5_9() {
    let pts = [[1.0, 3.0], [2.0, 7.0], [5.0, 9.0], [8.0, 2.0], [9.0, 5.0]];
    let t = KdTreeReference::<2>::build(&pts);
    assert_eq!(t.root_point(), Some([5.0, 9.0]));
    let root = &t.nodes[t.root.unwrap()];
    assert_eq!(root.axis, 0);
    // Left of x = 5: (1,3), (2,7) split on y at the upper median (2,7); right: (9,5) over (8,2).
    assert_eq!(t.nodes[root.left.unwrap()].point, [2.0, 7.0]);
    assert_eq!(t.nodes[root.right.unwrap()].point, [9.0, 5.0]);
    // Pruned search equals brute force on random 3-D points.
    let mut rng = ChaCha8Rng::seed_from_u64(3);
    let p3: Vec<[f64; 3]> = (0..500)
        .map(|_| [rng.gen(), rng.gen(), rng.gen()])
        .collect();
    let t3 = KdTreeReference::<3>::build(&p3);
    for _ in 0..100 {
        let q = [rng.gen(), rng.gen(), rng.gen()];
        let (i, d) = t3.nearest(&q).unwrap();
        let best = p3
            .iter()
            .map(|p| ((p[0] - q[0]).powi(2) + (p[1] - q[1]).powi(2) + (p[2] - q[2]).powi(2)).sqrt())
            .fold(f64::INFINITY, f64::min);
        assert_eq!(d, best);
        let pi = p3[i];
        assert_eq!(
            ((pi[0] - q[0]).powi(2) + (pi[1] - q[1]).powi(2) + (pi[2] - q[2]).powi(2)).sqrt(),
            d
        );
    }
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(64))]

    /// Random small clouds with coordinates on a coarse grid (many exact ties).
    #[test]
    fn ece_equals_brute_force_prop(
        coords in proptest::collection::vec((0i32..12, 0i32..12, 0i32..4), 1..120),
        tol_steps in 1u32..5,
        min_size in 1usize..4,
    ) {
        let step = 0.125f32;
        let c = Cloud::from_points(coords.iter().map(|&(x, y, z)| Point3::new(x as f32 * step, y as f32 * step, z as f32 * step)).collect());
        let p = EceParams::new(step * tol_steps as f32, min_size);
        prop_assert_eq!(euclidean_clusters(&c, &p), euclidean_clusters_brute_force(&c, &p));
    }
}

/// Brute-force nearest neighbours under the documented order: (f32 `dx*dx + dy*dy + dz*dz`,
/// input index), finite points only.
fn brute_sorted(pts: &[Point3<f32>], q: &[f32; 3]) -> Vec<(f32, u32)> {
    let mut v: Vec<(f32, u32)> = pts
        .iter()
        .enumerate()
        .filter(|(_, p)| p.x.is_finite() && p.y.is_finite() && p.z.is_finite())
        .map(|(i, p)| {
            let dx = p.x - q[0];
            let dy = p.y - q[1];
            let dz = p.z - q[2];
            (dx * dx + dy * dy + dz * dz, i as u32)
        })
        .collect();
    v.sort_by(|a, b| a.0.total_cmp(&b.0).then(a.1.cmp(&b.1)));
    v
}

fn check_nn_tree(pts: &[Point3<f32>], queries: &[[f32; 3]]) {
    let t = NnTree::build(pts);
    for q in queries {
        let want = brute_sorted(pts, q);
        let got = t.nearest_sq(q).unwrap();
        assert_eq!(got, (want[0].1, want[0].0), "1-NN of {q:?}");
        // Hints never change the answer.
        for hint in [0u32, 7, 3 * 4 * 5 + 1, u32::MAX] {
            if let Some(c) = t.nearest_slot(q, f32::INFINITY, hint) {
                assert_eq!((t.id(c.slot), c.d2), (want[0].1, want[0].0));
            }
        }
        // k nearest, unbounded and bounded (inclusive), missing entries carry the bound.
        let k4 = t.nearest_k_slots::<4>(q, f32::INFINITY);
        for (j, c) in k4.iter().enumerate() {
            match want.get(j) {
                Some(&(d2, id)) => {
                    assert_eq!((c.d2, t.id(c.slot)), (d2, id), "{j}-th of {q:?}");
                    assert_eq!(t.point(c.slot), {
                        let p = pts[id as usize];
                        [p.x, p.y, p.z]
                    });
                }
                None => assert_eq!(c.slot, planner::spatial::nn::NONE),
            }
        }
        if want.len() > 2 {
            let bound = want[2].0;
            let kb = t.nearest_k_slots::<8>(q, bound);
            let inside: Vec<_> = want.iter().filter(|w| w.0 <= bound).take(8).collect();
            for (j, c) in kb.iter().enumerate() {
                match inside.get(j) {
                    Some(&&(d2, id)) => assert_eq!((c.d2, t.id(c.slot)), (d2, id)),
                    None => assert_eq!((c.slot, c.d2), (planner::spatial::nn::NONE, bound)),
                }
            }
            // A bound that is the exact k-th distance (as ICP derives it) gives the same set.
            let k3 = t.nearest_k_slots::<3>(q, want[2].0);
            assert_eq!(k3.map(|c| t.id(c.slot)), [want[0].1, want[1].1, want[2].1]);
            // Warm-started from any point's leaf (near, far, invalid): the same answer, at the
            // exact k-th distance and at a looser bound.
            let far = t.nearest_k_slots::<1>(&[q[0] + 5.0, q[1] - 5.0, q[2] + 5.0], f32::INFINITY);
            for hint in [k4[0].slot, k4[3].slot, far[0].slot, 5, u32::MAX] {
                for bound in [want[2].0, 4.0 * want[2].0 + 1e-3] {
                    let got = t.nearest_k_slots_near::<3>(q, bound, hint);
                    let inside: Vec<_> = want.iter().filter(|w| w.0 <= bound).take(3).collect();
                    for (j, c) in got.iter().enumerate() {
                        match inside.get(j) {
                            Some(&&(d2, id)) => assert_eq!(
                                (c.d2, t.id(c.slot)),
                                (d2, id),
                                "{j}-th of {q:?}, hint {hint}, bound {bound}"
                            ),
                            None => assert_eq!(c.slot, planner::spatial::nn::NONE),
                        }
                    }
                }
            }
        }
    }
}

#[test]
fn nn_tree_matches_brute_force_with_ties() {
    // Random clouds of sizes around the leaf boundaries, queries inside and outside.
    for (seed, n) in [
        (1u64, 1usize),
        (2, 3),
        (3, 16),
        (4, 17),
        (5, 100),
        (6, 1000),
        (7, 5000),
    ] {
        let c = random_cloud(n, 0.5, seed);
        let q = random_cloud(60, 0.8, seed + 100);
        let mut queries: Vec<[f32; 3]> = q.points().iter().map(|p| [p.x, p.y, p.z]).collect();
        queries.extend(c.points().iter().take(20).map(|p| [p.x, p.y, p.z]));
        check_nn_tree(c.points(), &queries);
    }
    // Lattice: many exactly equidistant points (lowest index must win), duplicates, NaN.
    let mut lat = lattice_with_ties(3, 0.25).points().to_vec();
    lat.extend_from_slice(&lat.clone()[..40]);
    let queries: Vec<[f32; 3]> = (0..200)
        .map(|i| {
            let f = |k: i32| (k as f32) * 0.125;
            [f(i % 13 - 6), f((i / 13) % 13 - 6), f(i % 5 - 2)]
        })
        .collect();
    check_nn_tree(&lat, &queries);
    // Empty and all-non-finite inputs.
    assert!(NnTree::build(&[]).nearest_sq(&[0.0; 3]).is_none());
    let bad = NnTree::build(&[Point3::new(f32::NAN, 0.0, 0.0)]);
    assert!(bad.is_empty() && bad.nearest(&Point3::origin()).is_none());
}

/// `NnTree::nearest_batch` on 1, 2 and 3 threads equals brute force (same tie rule) per query,
/// in query order.
fn check_nn_batch(pts: &[Point3<f32>], queries: &[Point3<f32>]) {
    let t = NnTree::build(pts);
    let want: Vec<Option<(u32, f32)>> = queries
        .iter()
        .map(|q| {
            brute_sorted(pts, &[q.x, q.y, q.z])
                .first()
                .map(|&(d2, id)| (id, d2))
        })
        .collect();
    let mut out = vec![Some((7, 7.0))];
    for threads in [1, 2, 3] {
        t.nearest_batch(queries, &mut out, threads);
        assert_eq!(out.len(), queries.len());
        for (j, (got, want)) in out.iter().zip(&want).enumerate() {
            assert_eq!(got, want, "query {j} {:?}, {threads} threads", queries[j]);
        }
    }
}

/// Points with coordinates on a grid of `step` (many exact ties), from small integer triples.
fn grid_points(c: &[(i32, i32, i32)], step: f32) -> Vec<Point3<f32>> {
    c.iter()
        .map(|&(x, y, z)| Point3::new(x as f32 * step, y as f32 * step, z as f32 * step))
        .collect()
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(48))]

    /// Batch queries on tie-heavy grid clouds (duplicates included), queries on and off the
    /// grid, including a dense block of queries (several chunks, long warm-start runs).
    #[test]
    fn nn_batch_equals_brute_force_prop(
        coords in proptest::collection::vec((0i32..10, 0i32..10, 0i32..4), 0..300),
        qs in proptest::collection::vec((-2i32..22, -2i32..22, -2i32..10), 0..200),
        dense in 0usize..3000,
    ) {
        let pts = grid_points(&coords, 0.25);
        let mut queries = grid_points(&qs, 0.125);
        queries.extend((0..dense).map(|i| {
            let f = i as f32;
            Point3::new((f * 0.37) % 2.6 - 0.1, (f * 0.011) % 2.6, (f * 0.173) % 1.1)
        }));
        check_nn_batch(&pts, &queries);
    }

    /// Degenerate clouds: all points equal, or collinear (with duplicates).
    #[test]
    fn nn_batch_degenerate_clouds_prop(
        n in 1usize..200,
        along in proptest::collection::vec(0i32..6, 1..200),
        qs in proptest::collection::vec((-3i32..9, -3i32..3, -3i32..3), 1..120),
    ) {
        let queries = grid_points(&qs, 0.5);
        check_nn_batch(&vec![Point3::new(0.5, -0.25, 2.0); n], &queries);
        let line: Vec<Point3<f32>> = along
            .iter()
            .map(|&k| Point3::new(k as f32, 2.0 * k as f32, -(k as f32)))
            .collect();
        check_nn_batch(&line, &queries);
    }
}

#[test]
fn nn_batch_edge_cases() {
    // Empty queries, empty tree, all-non-finite tree.
    let c = random_cloud(500, 0.5, 40);
    let t = NnTree::build(c.points());
    let mut out = vec![None; 3];
    t.nearest_batch(&[], &mut out, 2);
    assert!(out.is_empty());
    let q = random_cloud(10, 0.5, 41);
    NnTree::build(&[]).nearest_batch(q.points(), &mut out, 2);
    assert_eq!(out, vec![None; 10]);
    NnTree::build(&[Point3::new(f32::NAN, 0.0, 0.0)]).nearest_batch(q.points(), &mut out, 1);
    assert_eq!(out, vec![None; 10]);
    // Non-finite and far-away queries among ordinary ones answer as `nearest_sq` does.
    let mut qs = random_cloud(5000, 0.6, 42).points().to_vec();
    qs[10] = Point3::new(f32::NAN, 0.0, 0.0);
    qs[11] = Point3::new(f32::INFINITY, 0.0, 0.0);
    qs[12] = Point3::new(1e30, -1e30, 0.0);
    qs[13] = Point3::new(0.0, f32::NEG_INFINITY, f32::INFINITY);
    t.nearest_batch(&qs, &mut out, 2);
    for (q, got) in qs.iter().zip(&out) {
        assert_eq!(*got, t.nearest_sq(&[q.x, q.y, q.z]), "{q:?}");
    }
    // Random cloud with non-finite points mixed in, queries in and around it.
    let mut pts = random_cloud(3000, 0.5, 43).points().to_vec();
    pts[5] = Point3::new(0.0, f32::NAN, 0.0);
    pts[6] = Point3::new(f32::INFINITY, 0.0, 0.0);
    let qs = random_cloud(4000, 0.7, 44);
    check_nn_batch(&pts, qs.points());
    // A tree with one leaf (depth 0).
    check_nn_batch(&pts[..9], qs.points());
}

#[test]
fn nn_tree_agrees_with_kiddo_on_the_benchmark_plant() {
    let c = core_common::bench_plant(20_000, 0.001, 3);
    let moved = core_common::moved(&c, &core_common::motion(2.0, 0.01));
    let t = NnTree::build(c.points());
    let k = KdIndex::build(c.points());
    let mut batch = Vec::new();
    t.nearest_batch(moved.points(), &mut batch, 2);
    for (q, b) in moved.points().iter().zip(&batch) {
        let (i, d) = t.nearest(q).unwrap();
        let (_, dk) = k.nearest(q).unwrap();
        assert_eq!(d, dk);
        assert_eq!(b.map(|x| x.0 as usize), Some(i));
    }
}

#[test]
fn voxel_fallback_path_for_huge_extents_matches_reference() {
    // More than 2^20 voxels from the first point: the general (i64 key) path.
    let mut c = random_cloud(3_000, 0.2, 21);
    for p in [
        Point3::new(9_000.0, 0.0, 0.0),
        Point3::new(-9_000.0, 1.0, 0.0),
        Point3::new(0.0, 0.0, -7_000.0),
    ] {
        c.push(p).unwrap();
    }
    for leaf in [0.005f32, 0.05] {
        let (d, _) = voxel_downsample_with_map(&c, leaf);
        let r = voxel_reference(&c, leaf);
        assert_eq!(d.len(), r.len());
        for (k, (p, _)) in r.iter().enumerate() {
            assert_eq!(d.points()[k], *p);
        }
    }
}
