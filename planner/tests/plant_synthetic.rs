//! Ground-truth tests of SEA, the occlusion check, the optimizer and organ segmentation on
//! seeded synthetic plants (issue 3, ALGORITHMS.md §3.8–§3.12).

use nalgebra::{Isometry3, Point3};
use planner::plant::occlusion::occlusion_check;
use planner::plant::optimizer::rank_viewpoints;
use planner::plant::pipeline::{analyze, AnalyzeConfig};
use planner::plant::sea::{SeaConfig, SeaIndex, StemExtractor};
use planner::plant::viewpoints::{cylinder_viewpoints, CylinderConfig};
use planner::plant::{OcclusionConfig, OptimizerConfig, LABEL_LEAF, LABEL_PETIOLE, LABEL_STEM};
use planner::synth::{SynthPlant, SynthPlantParams};
use planner::{Budget, Cloud, Status};

fn plant(points: usize, seed: u64) -> SynthPlant {
    SynthPlant::generate(
        &SynthPlantParams {
            points,
            ..Default::default()
        },
        seed,
    )
}

/// Recall/precision of stem points, full resolution: a point is predicted stem when its P_d1
/// voxel is in the SEA stem.
fn stem_recall_precision(cloud: &Cloud, index: &SeaIndex, stem: &[usize]) -> (f64, f64) {
    let mut in_stem = vec![false; index.d1.len()];
    for &i in stem {
        in_stem[i] = true;
    }
    let labels = cloud.labels().unwrap();
    let (mut tp, mut fp, mut fn_) = (0usize, 0usize, 0usize);
    for (i, &m) in index.map.iter().enumerate() {
        let pred = m != u32::MAX && in_stem[m as usize];
        let truth = labels[i] == LABEL_STEM;
        match (pred, truth) {
            (true, true) => tp += 1,
            (true, false) => fp += 1,
            (false, true) => fn_ += 1,
            _ => {}
        }
    }
    (
        tp as f64 / (tp + fn_) as f64,
        tp as f64 / (tp + fp).max(1) as f64,
    )
}

#[test]
fn sea_finds_the_stem_with_95_recall_90_precision() {
    for seed in [1, 2, 3] {
        let p = plant(60_000, seed);
        let cfg = SeaConfig::default();
        let index = SeaIndex::build(&p.cloud, &cfg).unwrap();
        let out = StemExtractor::new(cfg).extract(&index, Budget::UNLIMITED);
        assert_eq!(out.status, Status::Done);
        let r = out.result;
        assert!(r.candidates.len() > 3, "one candidate per start point");
        let (recall, precision) = stem_recall_precision(&p.cloud, &index, r.stem_indices());
        println!(
            "seed {seed}: {} candidates, eta {:.3}, S {:.1}, recall {recall:.3}, precision {precision:.3}",
            r.candidates.len(),
            r.eta_sp(),
            r.score()
        );
        assert!(recall >= 0.95, "recall {recall}");
        assert!(precision >= 0.90, "precision {precision}");
        assert!(r.eta_sp() >= 0.85);
    }
}

/// SEA's densification reaches only `d_ip` from the greedy chain, which runs up one side of the
/// stem surface: recall needs `d_ip >= stem diameter`. With the thesis `d_ip = 5 mm` a 8 mm stem
/// is only partly captured (measured, printed); with `d_ip = 9 mm` it is captured again.
#[test]
fn sea_recall_needs_d_ip_at_least_the_stem_diameter() {
    let p = SynthPlant::generate(
        &SynthPlantParams {
            points: 60_000,
            stem_radius_m: 0.004,
            ..Default::default()
        },
        31,
    );
    let mut rp = Vec::new();
    for d_ip in [0.005, 0.009] {
        let cfg = SeaConfig {
            d_ip_m: d_ip,
            ..Default::default()
        };
        let index = SeaIndex::build(&p.cloud, &cfg).unwrap();
        let r = StemExtractor::new(cfg)
            .extract(&index, Budget::UNLIMITED)
            .result;
        let (recall, precision) = stem_recall_precision(&p.cloud, &index, r.stem_indices());
        println!("8 mm stem, d_ip {d_ip}: recall {recall:.3} precision {precision:.3}");
        rp.push((recall, precision));
    }
    assert!(rp[0].0 < 0.95, "thin densification misses the far side");
    assert!(rp[1].0 >= 0.95 && rp[1].1 >= 0.90, "{:?}", rp[1]);
}

#[test]
fn sea_budget_stops_after_the_chain_quota() {
    let p = plant(20_000, 4);
    let cfg = SeaConfig::default();
    let index = SeaIndex::build(&p.cloud, &cfg).unwrap();
    let out = StemExtractor::new(cfg).extract(&index, Budget::quanta(2));
    assert_eq!(out.status, Status::BudgetExhausted);
    assert_eq!(out.result.candidates.len(), 2);
}

#[test]
fn occlusion_check_finds_a_removed_6cm_band_within_one_bin() {
    let (lo, hi) = (0.36, 0.42);
    let params = SynthPlantParams {
        points: 60_000,
        stem_gap_m: Some((lo, hi)),
        ..Default::default()
    };
    let p = SynthPlant::generate(&params, 11);
    let sea = SeaConfig::default();
    let occ_cfg = OcclusionConfig::default();
    let index = SeaIndex::build(&p.cloud, &sea).unwrap();
    let out = occlusion_check(&index, &sea, &occ_cfg, Budget::UNLIMITED);
    assert_eq!(out.status, Status::Done, "{:?}", out.result.attempts);
    let rep = out.result;
    println!("attempts {:?}", rep.attempts);
    println!("regions {:?}", rep.regions);
    assert!(
        rep.d_adj_m() > 0.06 - 1e-9,
        "a 6 cm gap needs d_adj > 6 cm, got {}",
        rep.d_adj_m()
    );
    let w = occ_cfg.bin_width_m;
    let hit = rep
        .relevant
        .iter()
        .find(|r| r.lo_m < hi && r.hi_m > lo)
        .expect("a relevant region overlapping the band");
    assert!((hit.lo_m - lo).abs() <= w + 1e-9, "lo {} vs {lo}", hit.lo_m);
    assert!((hit.hi_m - hi).abs() <= w + 1e-9, "hi {} vs {hi}", hit.hi_m);
    // The intact plant: the mu - sigma rule still flags short dips of the voxelised stem ([E21]
    // warns about this), but none as long as the 6-bin gap.
    let p = plant(60_000, 11);
    let index = SeaIndex::build(&p.cloud, &sea).unwrap();
    let rep = occlusion_check(&index, &sea, &occ_cfg, Budget::UNLIMITED).result;
    assert!(rep.accepted);
    assert!(
        rep.d_adj_m() < 0.03,
        "intact stem accepted early, d_adj {}",
        rep.d_adj_m()
    );
    println!("intact: {:?}", rep.regions);
    assert!(
        rep.regions.iter().all(|r| r.last_bin - r.first_bin < 3),
        "{:?}",
        rep.regions
    );
}

/// The §3.9 `d_adj` schedule takes a budget of SEA chains over all its attempts and returns an
/// `Outcome`: on the 6 cm gap plant (accepted only once `d_adj` bridges the gap) a budget
/// of one attempt's chains plus one stops in the second attempt, unaccepted, without regions.
#[test]
fn occlusion_check_budget_spans_the_d_adj_schedule() {
    let params = SynthPlantParams {
        points: 30_000,
        stem_gap_m: Some((0.36, 0.42)),
        ..Default::default()
    };
    let p = SynthPlant::generate(&params, 11);
    let sea = SeaConfig::default();
    let occ_cfg = OcclusionConfig::default();
    let index = SeaIndex::build(&p.cloud, &sea).unwrap();
    let full = occlusion_check(&index, &sea, &occ_cfg, Budget::UNLIMITED);
    assert_eq!(full.status, Status::Done);
    assert!(full.result.attempts.len() > 2, "{:?}", full.result.attempts);
    let per_attempt = StemExtractor::new(sea)
        .extract(&index, Budget::UNLIMITED)
        .result
        .candidates
        .len() as u64;
    let out = occlusion_check(&index, &sea, &occ_cfg, Budget::quanta(per_attempt + 1));
    assert_eq!(out.status, Status::BudgetExhausted);
    // `BudgetMeter::used` also counts the one refused charge that detects exhaustion.
    assert!(out.quanta_used > per_attempt && out.quanta_used <= per_attempt + 2);
    assert_eq!(out.result.attempts.len(), 2, "{:?}", out.result.attempts);
    assert!(!out.result.accepted && out.result.regions.is_empty());
    assert!(full.quanta_used > out.quanta_used);
}

#[test]
fn optimizer_prefers_the_unblocked_viewpoint() {
    let (lo, hi) = (0.30, 0.36);
    let params = SynthPlantParams {
        points: 40_000,
        stem_gap_m: Some((lo, hi)),
        ..Default::default()
    };
    let mut p = SynthPlant::generate(&params, 5);
    let stem: Vec<Point3<f32>> = p
        .cloud
        .points()
        .iter()
        .zip(p.cloud.labels().unwrap())
        .filter(|(_, &l)| l == LABEL_STEM)
        .map(|(q, _)| *q)
        .collect();
    let vps = cylinder_viewpoints(lo, hi, &CylinderConfig::default());
    let poses: Vec<Isometry3<f64>> = vps.iter().map(|v| v.t_p_vp).collect();
    let cfg = OptimizerConfig::default();
    let before = rank_viewpoints(&p.cloud, &stem, lo, hi, &poses, &cfg, Budget::UNLIMITED).result;
    let bi_of = |r: &[planner::plant::RankedViewpoint], c: usize| {
        r.iter().find(|x| x.candidate == c).unwrap().blocking_index
    };
    // A blocking leaf: a 10 x 10 cm sheet between the gap and the viewpoint at 240 deg.
    let az = 240f64.to_radians();
    let (c, s) = (az.cos(), az.sin());
    for i in 0..40 {
        for j in 0..40 {
            let u = -0.05 + 0.1 * i as f64 / 39.0;
            let z = 0.28 + 0.1 * j as f64 / 39.0;
            let (x, y) = (0.15 * c - u * s, 0.15 * s + u * c);
            p.cloud
                .push(Point3::new(x as f32, y as f32, z as f32))
                .unwrap();
        }
    }
    let out = rank_viewpoints(
        &p.cloud,
        &stem,
        lo,
        hi,
        &poses,
        &OptimizerConfig::default(),
        Budget::UNLIMITED,
    );
    assert_eq!(out.status, Status::Done);
    let ranked = out.result;
    println!("before {before:?}\nafter {ranked:?}");
    // Each of the 3 sight segments crosses the 2.5 mm-pitch sheet: ~12 points each.
    assert!(
        bi_of(&ranked, 1) >= bi_of(&before, 1) + 20,
        "the sheet blocks 240 deg"
    );
    assert_eq!(ranked[0].blocking_index, 0);
    assert_ne!(ranked[0].candidate, 1, "an unblocked viewpoint ranks first");
    let pos = |r: &[planner::plant::RankedViewpoint], c: usize| {
        r.iter().position(|x| x.candidate == c).unwrap()
    };
    assert!(
        pos(&ranked, 1) > pos(&before, 1),
        "the blocked viewpoint drops in the ranking"
    );
    for r in &ranked {
        if r.candidate != 1 {
            assert_eq!(
                r.blocking_index,
                bi_of(&before, r.candidate),
                "other sight lines unaffected"
            );
        }
    }
    // Budget: 2 viewpoints only.
    let out = rank_viewpoints(
        &p.cloud,
        &stem,
        lo,
        hi,
        &poses,
        &OptimizerConfig::default(),
        Budget::quanta(2),
    );
    assert_eq!(out.status, Status::BudgetExhausted);
    assert_eq!(out.result.len(), 2);
}

#[test]
fn segmentation_labels_95_percent_and_counts_every_node() {
    for seed in [21, 22] {
        let p = plant(60_000, seed);
        let rep = analyze(&p.cloud, &AnalyzeConfig::default());
        let truth = p.cloud.labels().unwrap();
        let correct = rep.labels.iter().zip(truth).filter(|(a, b)| a == b).count();
        let acc = correct as f64 / truth.len() as f64;
        let per = |l: u8| {
            let n = truth.iter().filter(|&&t| t == l).count();
            let c = rep
                .labels
                .iter()
                .zip(truth)
                .filter(|(a, &b)| b == l && **a == l)
                .count();
            c as f64 / n as f64
        };
        println!(
            "seed {seed}: accuracy {acc:.4} stem {:.3} petiole {:.3} leaf {:.3}; nodes {} leaves {} timings {:?}",
            per(LABEL_STEM),
            per(LABEL_PETIOLE),
            per(LABEL_LEAF),
            rep.nodes,
            rep.leaves.len(),
            rep.timings_ms
        );
        assert!(acc >= 0.95, "accuracy {acc}");
        assert_eq!(rep.nodes, p.truth.nodes.len(), "node count exact");
        assert_eq!(rep.leaves.len(), p.truth.leaves);
        // Leaf centroids near the true blade centres (within a leaf radius / 2).
        for node in &p.truth.nodes {
            let c = node.leaf_center_m;
            let best = rep
                .leaves
                .iter()
                .map(|l| {
                    ((l.centroid_m[0] - c[0]).powi(2)
                        + (l.centroid_m[1] - c[1]).powi(2)
                        + (l.centroid_m[2] - c[2]).powi(2))
                    .sqrt()
                })
                .fold(f64::INFINITY, f64::min);
            assert!(best < 0.03, "leaf centroid off by {best}");
        }
        assert!((rep.height_m - p.truth.height_m).abs() < 1e-6);
    }
}

/// Issue 6: a blade hangs in front of the stem base and the stem behind it is missing (as on the
/// simulated melons, where the thesis SEA then starts every chain on a leaf and the shell rule
/// labels the blade parts near the stem as petiole). The default segmentation (shape-based
/// petioles, sheet-avoiding SEA with root-axis start points) must still find the stem, label at
/// least 95 % of the points (the thesis configuration, printed alongside, gets ~88 %) and find
/// exactly the true petioles (ALGORITHMS.md §3.12).
#[test]
fn segmentation_survives_a_leaf_hiding_the_stem_base() {
    let mut rim_off_petioles = Vec::new();
    for seed in [31, 32] {
        let p = SynthPlant::generate(
            &SynthPlantParams {
                points: 60_000,
                stem_gap_m: Some((0.0, 0.16)),
                occluding_leaf_z_m: vec![0.08],
                ..Default::default()
            },
            seed,
        );
        let truth = p.cloud.labels().unwrap();
        let n_true = p.truth.nodes.len();
        let acc = |labels: &[u8]| {
            labels.iter().zip(truth).filter(|(a, b)| a == b).count() as f64 / truth.len() as f64
        };
        let mut thesis = AnalyzeConfig::default();
        thesis.sea.shape_radius_m = 0.0;
        thesis.sea.axis_start_radius_m = 0.0;
        thesis.sea.axis_max_offset_m = 0.0;
        thesis.segment.petiole_rule = planner::plant::segment::PetioleRule::Shell;
        thesis.segment.fruit.max_radius_m = 0.0;
        let old = analyze(&p.cloud, &thesis);
        let rep = analyze(&p.cloud, &AnalyzeConfig::default());
        println!(
            "seed {seed}: accuracy {:.4} (thesis {:.4}), eta_sp {:.3} (thesis {:.3}), nodes {} (thesis {}) of {} at {:?}, {:.0} ms",
            acc(&rep.labels),
            acc(&old.labels),
            rep.stem.eta_sp,
            old.stem.eta_sp,
            rep.nodes,
            old.nodes,
            p.truth.nodes.len(),
            rep.node_heights_m,
            rep.timings_ms.total
        );
        assert!(
            rep.stem.accepted && rep.stem.eta_sp >= 0.85,
            "{:?}",
            rep.stem
        );
        assert!(acc(&rep.labels) >= 0.95, "accuracy {}", acc(&rep.labels));
        // Every petiole found, and nothing else: the occluding blade's rim near the root is
        // thin and long and (with `petiole_attach_axis`, the stem axis interpolated through the
        // missing stretch) near the stem, but it borders its blade along its whole length
        // (`petiole_max_sheet_contact`). Without that test the rim passes as one or more
        // petioles (40 seeds: exact 1 of 40; with it 40 of 40, measured 2026-12-13).
        assert_eq!(rep.petioles.len(), n_true, "petiole clusters");
        let mut no_rim = AnalyzeConfig::default();
        no_rim.segment.petiole_max_sheet_contact = 1.0;
        rim_off_petioles.push((analyze(&p.cloud, &no_rim).petioles.len(), n_true));
        // Thesis node rule (petiole count), also with petiole distances to the SEA stem only.
        let mut petioles = AnalyzeConfig::default();
        petioles.segment.node_rule = planner::plant::NodeRule::Petioles;
        assert_eq!(analyze(&p.cloud, &petioles).nodes, n_true, "petiole rule");
        petioles.segment.petiole_attach_axis = false;
        let pet = analyze(&p.cloud, &petioles);
        assert_eq!(pet.nodes, n_true, "petiole rule, SEA-stem attachment");
        // Defaults (`Organs`): the extra blade belongs to no node of this synthetic plant (its
        // generator gives it no petiole), but it touches no petiole and does not reach the stem,
        // which is exactly how a leaf whose petiole is hidden looks; the rule counts such a
        // leaf as a node by design (`node_count_exact_with_petioles_missing` needs that), so
        // the count is exactly one above the truth (40 of 40 seeds, measured 2026-12-13).
        assert_eq!(rep.nodes, n_true + 1, "nodes {:?}", rep.node_heights_m);
        assert!(
            rep.fruits.is_empty(),
            "no fruit on this plant: {:?}",
            rep.fruits
        );
    }
    assert!(
        rim_off_petioles.iter().any(|&(n, t)| n > t),
        "without the rim test the blade rim passes as a petiole: {rim_off_petioles:?}"
    );
}

/// The literal §3.11 blocking index (the pre-grid brute force of `optimizer.rs`), kept here as
/// an independent reference: every cloud point against the three sight segments of every
/// candidate, returning `(candidate, BI)` sorted by (BI, |theta - 270 deg|).
fn reference_ranking(
    cloud: &Cloud,
    stem: &[Point3<f32>],
    h_l: f64,
    h_u: f64,
    poses: &[Isometry3<f64>],
    cfg: &OptimizerConfig,
) -> Vec<(usize, usize)> {
    use nalgebra::Vector3;
    let [a, b, c] = planner::plant::optimizer::gap_targets(stem, h_l, h_u, cfg.slab_m).unwrap();
    let pts: Vec<Vector3<f64>> = cloud
        .points()
        .iter()
        .map(|p| Vector3::new(p.x as f64, p.y as f64, p.z as f64))
        .collect();
    let (db2, ex2) = (cfg.d_block_m.powi(2), cfg.r_excl_m.powi(2));
    let mut out: Vec<(usize, usize, f64)> = poses
        .iter()
        .enumerate()
        .map(|(i, t)| {
            let d = Point3::from(t.translation.vector);
            let corners = [a, b, c, d];
            let lo = corners
                .iter()
                .fold(Vector3::repeat(f64::INFINITY), |m, p| m.inf(&p.coords))
                .add_scalar(-cfg.d_block_m);
            let hi = corners
                .iter()
                .fold(Vector3::repeat(f64::NEG_INFINITY), |m, p| m.sup(&p.coords))
                .add_scalar(cfg.d_block_m);
            let bi = pts
                .iter()
                .filter(|q| (0..3).all(|k| q[k] >= lo[k] && q[k] <= hi[k]))
                .filter(|q| {
                    [a, b, c].iter().any(|x| {
                        let v = d - x;
                        let l2 = v.norm_squared();
                        let w = *q - x.coords;
                        if w.norm_squared() < ex2 {
                            return false;
                        }
                        let t = if l2 > 0.0 {
                            (w.dot(&v) / l2).clamp(0.0, 1.0)
                        } else {
                            0.0
                        };
                        (w - v * t).norm_squared() < db2
                    })
                })
                .count();
            let mut theta = d.y.atan2(d.x);
            if theta < 0.0 {
                theta += std::f64::consts::TAU;
            }
            (i, bi, (theta - 1.5 * std::f64::consts::PI).abs())
        })
        .collect();
    out.sort_by(|x, y| x.1.cmp(&y.1).then(x.2.total_cmp(&y.2)));
    out.into_iter().map(|(i, bi, _)| (i, bi)).collect()
}

fn labelled_stem(p: &SynthPlant) -> Vec<Point3<f32>> {
    p.cloud
        .points()
        .iter()
        .zip(p.cloud.labels().unwrap())
        .filter(|(_, &l)| l == LABEL_STEM)
        .map(|(q, _)| *q)
        .collect()
}

/// The accelerated optimizer (grid walk, parallel workers) returns exactly the brute-force
/// blocking indices and the same ranking, on several synthetic plants, gaps, sectors and
/// parameter sets (thesis-literal `r_excl = 0`, a wide `d_block`).
#[test]
fn optimizer_equals_the_brute_force_reference_on_synthetic_plants() {
    let cases: Vec<(SynthPlantParams, u64, (f64, f64))> = vec![
        (
            SynthPlantParams {
                points: 60_000,
                stem_gap_m: Some((0.30, 0.36)),
                ..Default::default()
            },
            11,
            (0.30, 0.36),
        ),
        (
            SynthPlantParams {
                points: 150_000,
                clutter_points: 5_000,
                stem_gap_m: Some((0.20, 0.25)),
                ..Default::default()
            },
            12,
            (0.20, 0.25),
        ),
        (
            SynthPlantParams {
                stem_gap_m: Some((0.70, 0.78)),
                ..SynthPlantParams::issue2_benchmark(120_000, 0.001)
            },
            13,
            (0.70, 0.78),
        ),
    ];
    let configs = [
        OptimizerConfig::default(),
        OptimizerConfig {
            r_excl_m: 0.0,
            ..Default::default()
        },
        OptimizerConfig {
            d_block_m: 0.015,
            r_excl_m: 0.03,
            ..Default::default()
        },
    ];
    let sectors = [
        CylinderConfig {
            n_layers: 5,
            n_per_layer: 10,
            ..Default::default()
        },
        CylinderConfig {
            n_layers: 2,
            n_per_layer: 12,
            r_obv_m: 0.25,
            theta_start_deg: 0.0,
            theta_end_deg: 360.0,
        },
    ];
    let mut nonzero = 0;
    for (params, seed, (lo, hi)) in &cases {
        let p = SynthPlant::generate(params, *seed);
        let stem = labelled_stem(&p);
        for vp in &sectors {
            let poses: Vec<Isometry3<f64>> = cylinder_viewpoints(*lo, *hi, vp)
                .iter()
                .map(|v| v.t_p_vp)
                .collect();
            for cfg in &configs {
                let want = reference_ranking(&p.cloud, &stem, *lo, *hi, &poses, cfg);
                let out =
                    rank_viewpoints(&p.cloud, &stem, *lo, *hi, &poses, cfg, Budget::UNLIMITED);
                assert_eq!(out.status, Status::Done);
                let got: Vec<(usize, usize)> = out
                    .result
                    .iter()
                    .map(|r| (r.candidate, r.blocking_index))
                    .collect();
                assert_eq!(got, want, "seed {seed} gap {lo}..{hi} {cfg:?} {vp:?}");
                nonzero += want.iter().filter(|x| x.1 > 0).count();
            }
        }
    }
    assert!(
        nonzero > 50,
        "the comparison must involve blocked sight lines"
    );
}

/// The issue-3 speed case itself (300k points, 50 viewpoints, SEA-free labelled stem): same
/// counts and ranking as the brute force, and the unblocked viewpoints rank first.
#[test]
fn optimizer_equals_the_reference_on_the_300k_benchmark_plant() {
    for params in [
        SynthPlantParams {
            points: 300_000,
            stem_gap_m: Some((0.30, 0.36)),
            ..Default::default()
        },
        SynthPlantParams {
            stem_gap_m: Some((0.30, 0.36)),
            ..SynthPlantParams::issue2_benchmark(300_000, 0.001)
        },
    ] {
        let p = SynthPlant::generate(&params, 1);
        let stem = labelled_stem(&p);
        let poses: Vec<Isometry3<f64>> = cylinder_viewpoints(
            0.30,
            0.36,
            &CylinderConfig {
                n_layers: 5,
                n_per_layer: 10,
                ..Default::default()
            },
        )
        .iter()
        .map(|v| v.t_p_vp)
        .collect();
        let cfg = OptimizerConfig::default();
        let want = reference_ranking(&p.cloud, &stem, 0.30, 0.36, &poses, &cfg);
        let got: Vec<(usize, usize)> =
            rank_viewpoints(&p.cloud, &stem, 0.30, 0.36, &poses, &cfg, Budget::UNLIMITED)
                .result
                .iter()
                .map(|r| (r.candidate, r.blocking_index))
                .collect();
        assert_eq!(got, want);
        assert!(
            want.last().unwrap().1 > want[0].1,
            "some sight lines are blocked"
        );
    }
}

/// Issue 6: the petioles of some nodes are not in the cloud (occluded; on the simulated melons
/// the shape rule also misses many petioles). The thesis node rule (petiole clusters) then
/// under-counts; the default `Organs` rule still counts those nodes through their leaves.
#[test]
fn node_count_exact_with_petioles_missing() {
    use planner::plant::NodeRule;
    for seed in [21, 22] {
        let p = plant(60_000, seed);
        let n_nodes = p.truth.nodes.len();
        // Drop every point of the petioles of nodes 1, 3 and 4 (instance = node + 1).
        let gone = [2u32, 4, 5];
        let labels = p.cloud.labels().unwrap();
        let inst = p.cloud.instances().unwrap();
        let keep: Vec<usize> = (0..p.cloud.len())
            .filter(|&i| !(labels[i] == LABEL_PETIOLE && gone.contains(&inst[i])))
            .collect();
        let cloud = p.cloud.select(&keep);
        let rep = analyze(&cloud, &AnalyzeConfig::default());
        let mut thesis = AnalyzeConfig::default();
        thesis.segment.node_rule = NodeRule::Petioles;
        let old = analyze(&cloud, &thesis);
        println!(
            "seed {seed}: nodes {} (petiole rule {}) of {n_nodes}, heights {:?}",
            rep.nodes, old.nodes, rep.node_heights_m
        );
        assert!(
            old.nodes < n_nodes,
            "the petiole count misses the removed petioles"
        );
        assert_eq!(rep.nodes, n_nodes, "node count exact");
        // Every true node has a node height near it (a leaf-only node: its blade's lowest
        // attachment or centroid, up to a petiole rise above the node).
        for node in &p.truth.nodes {
            let best = rep
                .node_heights_m
                .iter()
                .map(|z| z - node.z_m)
                .fold(f64::INFINITY, |b, d| if d.abs() < b.abs() { d } else { b });
            assert!(best.abs() < 0.15, "node at {} off by {best}", node.z_m);
        }
    }
}

/// Issue 6 (§3.12 extension, `SegmentConfig::axis_stem_m`): on the 1.5 m issue-2 benchmark
/// plant SEA's accepted stem covers under half of the stem (chains stop where leaves and
/// petioles crowd it); the left-out stretches used to become "leaf" clusters and extra nodes.
/// Points near the axis fitted to the SEA stem whose neighbourhood is an upright tube are stem:
/// recall then reaches the stem almost everywhere, precision stays, and so does every leaf.
#[test]
fn axis_stem_recovers_the_stem_sea_left_out() {
    let p = SynthPlant::generate(&SynthPlantParams::issue2_benchmark(100_000, 0.001), 1);
    let truth = p.cloud.labels().unwrap();
    let score = |labels: &[u8]| {
        let (mut tp, mut fp, mut fn_) = (0usize, 0usize, 0usize);
        for (&pr, &t) in labels.iter().zip(truth) {
            match (pr == LABEL_STEM, t == LABEL_STEM) {
                (true, true) => tp += 1,
                (true, false) => fp += 1,
                (false, true) => fn_ += 1,
                _ => {}
            }
        }
        let acc =
            labels.iter().zip(truth).filter(|(a, b)| a == b).count() as f64 / truth.len() as f64;
        (
            tp as f64 / (tp + fn_) as f64,
            tp as f64 / (tp + fp).max(1) as f64,
            acc,
        )
    };
    let mut off = AnalyzeConfig::default();
    off.segment.axis_stem_m = 0.0;
    let before = analyze(&p.cloud, &off);
    let after = analyze(&p.cloud, &AnalyzeConfig::default());
    let (r0, p0, a0) = score(&before.labels);
    let (r1, p1, a1) = score(&after.labels);
    println!(
        "stem recall {r0:.3} -> {r1:.3}, precision {p0:.3} -> {p1:.3}, accuracy {a0:.4} -> {a1:.4}, nodes {} -> {} of {}, leaves {} -> {}",
        before.nodes,
        after.nodes,
        p.truth.nodes.len(),
        before.leaves.len(),
        after.leaves.len()
    );
    assert!(
        r0 < 0.8,
        "SEA alone already finds the stem ({r0}): the test shows nothing"
    );
    assert!(r1 >= 0.95, "stem recall with the axis rule {r1}");
    assert!(p1 >= 0.9, "stem precision with the axis rule {p1}");
    assert!(a1 > a0 + 0.03, "accuracy {a0} -> {a1}");
    // No leaf point turned stem: the rule takes tubes, not blades.
    let leaf_lost = after
        .labels
        .iter()
        .zip(truth)
        .filter(|(&a, &t)| t == LABEL_LEAF && a == LABEL_STEM)
        .count();
    assert!(
        leaf_lost * 200 < truth.iter().filter(|&&t| t == LABEL_LEAF).count(),
        "{leaf_lost} leaf points labelled stem"
    );
    let n_true = p.truth.nodes.len() as i64;
    assert!(
        (after.nodes as i64 - n_true).abs() < (before.nodes as i64 - n_true).abs(),
        "node count {} -> {} of {n_true}",
        before.nodes,
        after.nodes
    );
}

/// Issue 6 (`SegmentConfig::node_join_m`): a leaf blade cut in two by a hidden strip (here an
/// 11 mm band across it removed, more than `tol_org`) gives a second leaf cluster that touches
/// no petiole and does not reach the stem; it joins its node instead of counting as one.
#[test]
fn a_blade_cut_in_two_is_one_node() {
    use planner::plant::NodeRule;
    for seed in [21, 22] {
        let p = plant(60_000, seed);
        let n_true = p.truth.nodes.len();
        let labels = p.cloud.labels().unwrap();
        let inst = p.cloud.instances().unwrap();
        let pts = p.cloud.points();
        // Cut the blades of nodes 1 and 3 (instance = node + 1) across their middle: radial
        // distance from the stem axis (x = y = 0) within 5.5 mm of the blade's median.
        let mut cut = vec![false; p.cloud.len()];
        for node in [1usize, 3] {
            let members: Vec<usize> = (0..p.cloud.len())
                .filter(|&i| labels[i] == LABEL_LEAF && inst[i] == node as u32 + 1)
                .collect();
            let r = |i: usize| (pts[i].x as f64).hypot(pts[i].y as f64);
            let mut rs: Vec<f64> = members.iter().map(|&i| r(i)).collect();
            rs.sort_by(f64::total_cmp);
            let mid = rs[rs.len() / 2];
            for &i in &members {
                cut[i] = (r(i) - mid).abs() <= 0.0055;
            }
        }
        let keep: Vec<usize> = (0..p.cloud.len()).filter(|&i| !cut[i]).collect();
        let cloud = p.cloud.select(&keep);
        let mut off = AnalyzeConfig::default();
        off.segment.node_join_m = 0.0;
        let split = analyze(&cloud, &off);
        let rep = analyze(&cloud, &AnalyzeConfig::default());
        println!(
            "seed {seed}: nodes {} (join off {}) of {n_true}, leaves {} (join off {})",
            rep.nodes,
            split.nodes,
            rep.leaves.len(),
            split.leaves.len()
        );
        assert_eq!(AnalyzeConfig::default().segment.node_rule, NodeRule::Organs);
        assert!(
            split.nodes > n_true,
            "without the join the cut blades count twice: {} of {n_true}",
            split.nodes
        );
        assert_eq!(rep.nodes, n_true, "node count exact");
    }
}
