//! ICP and scan-to-model merging against ground truth (issue 2 §4).

mod core_common;

use core_common::{bench_plant, motion, moved, pose_error};
use nalgebra::{Isometry3, Point3};
use planner::outcome::{FailReason, Status};
use planner::registration::{icp, merge_scan, IcpParams, IcpTarget, MergeParams};
use planner::rigid::kabsch;
use planner::spatial::KdIndex;
use planner::{Budget, Cloud};

/// Source = truth^-1 * target, so ICP from identity must find `truth`.
fn setup(points: usize, noise: f64, seed: u64) -> (Cloud, Cloud, Isometry3<f64>) {
    let target = bench_plant(points, noise, seed);
    let truth = motion(2.0, 0.01);
    let source = moved(&target, &truth.inverse());
    (source, target, truth)
}

fn tight() -> IcpParams {
    IcpParams {
        max_corr_m: 0.05,
        max_iters: 300,
        eps_rmse_m: 1e-12,
        threads: 0,
    }
}

#[test]
fn recovers_2deg_1cm_on_noise_free_cloud() {
    let (source, target, truth) = setup(20_000, 0.0, 1);
    let tgt = IcpTarget::new(target.points());
    let out = icp(
        source.points(),
        &tgt,
        &Isometry3::identity(),
        &tight(),
        Budget::UNLIMITED,
    );
    assert_eq!(out.status, Status::Done);
    let (rot_deg, trans_m) = pose_error(&out.result.transform, &truth);
    assert!(rot_deg < 0.01, "rotation error {rot_deg} deg");
    assert!(trans_m < 1e-4, "translation error {trans_m} m");
    assert!(out.result.rmse_m < 1e-5, "rmse {}", out.result.rmse_m);
    assert!(out.result.fitness > 0.999);
    // Exact reuse saves searches once converging.
    let passes = out.result.iterations as u64 + 1;
    assert!(
        out.result.searches < passes * source.len() as u64 * 4 / 5,
        "{:?}",
        out.result
    );
}

#[test]
fn reaches_noise_floor_on_noisy_clouds() {
    // Independent noise on both clouds: 1 mm on a plant sampled twice with different seeds.
    let target = bench_plant(30_000, 0.001, 2);
    let truth = motion(2.0, 0.01);
    let source = moved(&bench_plant(30_000, 0.001, 3), &truth.inverse());
    let tgt = IcpTarget::new(target.points());
    let params = IcpParams {
        max_corr_m: 0.02,
        max_iters: 100,
        eps_rmse_m: 1e-9,
        threads: 0,
    };
    let out = icp(
        source.points(),
        &tgt,
        &Isometry3::identity(),
        &params,
        Budget::UNLIMITED,
    );
    assert_eq!(out.status, Status::Done);
    // The floor: ICP's own metric evaluated at the true motion.
    let at_truth = icp(
        source.points(),
        &tgt,
        &truth,
        &IcpParams {
            max_iters: 0,
            ..params
        },
        Budget::UNLIMITED,
    );
    let floor = at_truth.result.rmse_m;
    assert!(floor > 0.0005, "noise floor {floor}");
    assert!(
        out.result.rmse_m <= floor * 1.001,
        "rmse {} vs floor {floor}",
        out.result.rmse_m
    );
    let (rot_deg, trans_m) = pose_error(&out.result.transform, &truth);
    assert!(rot_deg < 0.1, "rotation error {rot_deg} deg");
    assert!(trans_m < 1e-3, "translation error {trans_m} m");
}

#[test]
fn bit_identical_for_any_thread_count_and_repeat() {
    let (source, target, _) = setup(15_000, 0.001, 4);
    let tgt = IcpTarget::new(target.points());
    let run = |threads| {
        let p = IcpParams {
            max_corr_m: 0.02,
            max_iters: 30,
            eps_rmse_m: 1e-9,
            threads,
        };
        icp(
            source.points(),
            &tgt,
            &Isometry3::identity(),
            &p,
            Budget::UNLIMITED,
        )
    };
    let a = run(1);
    let b = run(2);
    let c = run(3);
    let m = |o: &planner::Outcome<planner::registration::IcpResult>| {
        o.result
            .transform
            .to_homogeneous()
            .as_slice()
            .iter()
            .map(|x| x.to_bits())
            .collect::<Vec<_>>()
    };
    assert_eq!(m(&a), m(&b));
    assert_eq!(m(&a), m(&c));
    assert_eq!(a, b);
    assert_eq!(a, run(1));
}

/// Plain ICP (§3.4) with a full tree search per point per iteration and `rigid::kabsch`.
fn reference_icp(
    src: &[Point3<f32>],
    tgt: &[Point3<f32>],
    max_corr: f64,
    iters: usize,
) -> Isometry3<f64> {
    let index = KdIndex::build(tgt);
    let mut t = Isometry3::identity();
    for _ in 0..iters {
        let mut pairs = Vec::new();
        for s in src {
            let q = t * Point3::new(s.x as f64, s.y as f64, s.z as f64);
            let (j, _) = index
                .nearest(&Point3::new(q.x as f32, q.y as f32, q.z as f32))
                .unwrap();
            let p = tgt[j];
            let tp = Point3::new(p.x as f64, p.y as f64, p.z as f64);
            if (q - tp).norm() < max_corr {
                pairs.push((q, tp));
            }
        }
        let d = kabsch(pairs.iter().copied()).unwrap();
        t = d * t;
    }
    t
}

#[test]
fn correspondence_reuse_matches_plain_icp() {
    let (source, target, _) = setup(6_000, 0.001, 5);
    let tgt = IcpTarget::new(target.points());
    let p = IcpParams {
        max_corr_m: 0.02,
        max_iters: 15,
        eps_rmse_m: 0.0,
        threads: 2,
    };
    let fast = icp(
        source.points(),
        &tgt,
        &Isometry3::identity(),
        &p,
        Budget::UNLIMITED,
    );
    assert_eq!(fast.result.iterations, 15);
    let slow = reference_icp(source.points(), target.points(), 0.02, 15);
    let (rot_deg, trans_m) = pose_error(&fast.result.transform, &slow);
    assert!(
        rot_deg < 1e-6 && trans_m < 1e-8,
        "{rot_deg} deg {trans_m} m"
    );
}

#[test]
fn budget_stops_deterministically_with_best_so_far() {
    let (source, target, truth) = setup(8_000, 0.0, 6);
    let tgt = IcpTarget::new(target.points());
    let n = source.len() as u64;
    let budget = Budget::quanta(n * 5 + 10);
    let a = icp(
        source.points(),
        &tgt,
        &Isometry3::identity(),
        &tight(),
        budget,
    );
    let b = icp(
        source.points(),
        &tgt,
        &Isometry3::identity(),
        &tight(),
        budget,
    );
    assert_eq!(a.status, Status::BudgetExhausted);
    assert_eq!(a, b);
    assert_eq!(a.result.iterations, 5);
    // Better than the start, not yet converged.
    let (r0, t0) = pose_error(&Isometry3::identity(), &truth);
    let (r, t) = pose_error(&a.result.transform, &truth);
    assert!(r < r0 && t < t0);
}

#[test]
fn failures_are_typed() {
    let (source, target, _) = setup(2_000, 0.0, 7);
    let tgt = IcpTarget::new(target.points());
    let empty = IcpTarget::new(&[]);
    let p = IcpParams::default();
    let o = icp(
        source.points(),
        &empty,
        &Isometry3::identity(),
        &p,
        Budget::UNLIMITED,
    );
    assert_eq!(o.status, Status::Failed(FailReason::EmptyInput));
    let far = Isometry3::translation(10.0, 0.0, 0.0);
    let o = icp(source.points(), &tgt, &far, &p, Budget::UNLIMITED);
    assert!(matches!(
        o.status,
        Status::Failed(FailReason::TooFewPoints { needed: 3, got: 0 })
    ));
}

#[test]
fn merge_passes_first_frame_then_registers_and_keeps_every_point() {
    let (source, target, truth) = setup(10_000, 0.0, 8);
    let mut model = Cloud::bounded(40_000, target.channels());
    let params = MergeParams {
        icp: tight(),
        voxel_leaf_m: None,
    };
    let first = merge_scan(
        &mut model,
        &target,
        &Isometry3::identity(),
        &params,
        Budget::UNLIMITED,
    )
    .unwrap();
    assert!(first.result.first_frame);
    assert_eq!(first.result.transform, Isometry3::identity());
    assert_eq!(model.len(), target.len());
    // A scan with 100 extra far-away outliers: all merged, overlap reflects them.
    let mut scan = source.clone();
    for k in 0..100 {
        scan.push(Point3::new(5.0 + k as f32, 5.0, 5.0)).unwrap();
    }
    let second = merge_scan(
        &mut model,
        &scan,
        &Isometry3::identity(),
        &params,
        Budget::UNLIMITED,
    )
    .unwrap();
    assert!(second.is_done());
    let r = second.result;
    assert_eq!(model.len(), target.len() + scan.len());
    let expect_overlap = source.len() as f64 / scan.len() as f64;
    assert!(
        (r.overlap - expect_overlap).abs() < 1e-3,
        "overlap {}",
        r.overlap
    );
    assert!(r.rmse_m < 1e-5);
    let (rot_deg, trans_m) = pose_error(&r.transform, &truth);
    assert!(rot_deg < 0.01 && trans_m < 1e-4, "{rot_deg} {trans_m}");
    // Merged scan points sit on the model.
    let last = model.points()[target.len()];
    let idx = KdIndex::build(&model.points()[..target.len()]);
    assert!(idx.nearest(&last).unwrap().1 < 1e-4);
    // Full bounded model reports it.
    let mut small = Cloud::bounded(10, target.channels());
    assert!(merge_scan(
        &mut small,
        &target,
        &Isometry3::identity(),
        &params,
        Budget::UNLIMITED
    )
    .is_err());
}

#[test]
fn merge_with_voxel_bounds_growth_and_failed_merge_keeps_model() {
    let (source, target, _) = setup(10_000, 0.001, 9);
    let mut model = Cloud::new(target.channels());
    let params = MergeParams {
        icp: IcpParams {
            max_corr_m: 0.02,
            ..IcpParams::default()
        },
        voxel_leaf_m: Some(0.004),
    };
    merge_scan(
        &mut model,
        &target,
        &Isometry3::identity(),
        &params,
        Budget::UNLIMITED,
    )
    .unwrap();
    let after_first = model.len();
    assert!(after_first < target.len());
    merge_scan(
        &mut model,
        &source,
        &Isometry3::identity(),
        &params,
        Budget::UNLIMITED,
    )
    .unwrap();
    // Same surface again: the downsampled model grows only a little.
    assert!(
        model.len() < after_first * 13 / 10,
        "{} vs {after_first}",
        model.len()
    );
    let before = model.clone();
    let far = moved(&source, &Isometry3::translation(3.0, 0.0, 0.0));
    let o = merge_scan(
        &mut model,
        &far,
        &Isometry3::identity(),
        &params,
        Budget::UNLIMITED,
    )
    .unwrap();
    assert!(matches!(o.status, Status::Failed(_)));
    assert!(!o.result.merged);
    assert_eq!(model, before);
}

fn shared(rel: &str) -> Option<std::path::PathBuf> {
    let p =
        std::path::Path::new(concat!(env!("CARGO_MANIFEST_DIR"), "/../../shared/data/")).join(rel);
    if p.exists() {
        Some(p)
    } else {
        println!("SKIP: {} not present", p.display());
        None
    }
}

#[test]
fn prbonn_tomato_known_transform_is_recovered() {
    let Some(path) = shared("prbonn_4d_plant_registration/tomato_03-08.ply") else {
        return;
    };
    let day = planner::io::read_cloud_file(&path).unwrap();
    // Units are millimetres: 2 deg about the cloud's centroid and 10 mm; correspondence
    // distance 20 mm.
    let n = day.len() as f64;
    let c = day
        .points()
        .iter()
        .fold(nalgebra::Vector3::zeros(), |a, p| {
            a + nalgebra::Vector3::new(p.x as f64, p.y as f64, p.z as f64)
        })
        / n;
    let truth = Isometry3::translation(c.x, c.y, c.z)
        * motion(2.0, 10.0)
        * Isometry3::translation(-c.x, -c.y, -c.z);
    let every4: Vec<usize> = (0..day.len()).step_by(4).collect();
    let source = moved(&day.select(&every4), &truth.inverse());
    let tgt = IcpTarget::new(day.points());
    let params = IcpParams {
        max_corr_m: 20.0,
        max_iters: 200,
        eps_rmse_m: 1e-9,
        threads: 0,
    };
    let out = icp(
        source.points(),
        &tgt,
        &Isometry3::identity(),
        &params,
        Budget::UNLIMITED,
    );
    assert_eq!(out.status, Status::Done);
    let (rot_deg, trans) = pose_error(&out.result.transform, &truth);
    assert!(rot_deg < 0.01, "rotation error {rot_deg} deg");
    assert!(trans < 0.1, "translation error {trans} mm");
    assert!(out.result.fitness > 0.99);
}

#[test]
fn partial_overlap_reuse_matches_plain_icp_for_any_thread_count() {
    // Half of the target is missing and the correspondence distance is small: many source
    // points have no partner (the cache's skip path) and others are near the cut.
    let (source, target, _) = setup(8_000, 0.001, 7);
    let half: Vec<Point3<f32>> = target
        .points()
        .iter()
        .copied()
        .filter(|p| p.z < 0.8)
        .collect();
    let tgt = IcpTarget::new(&half);
    let run = |threads| {
        let p = IcpParams {
            max_corr_m: 0.006,
            max_iters: 12,
            eps_rmse_m: 0.0,
            threads,
        };
        icp(
            source.points(),
            &tgt,
            &Isometry3::identity(),
            &p,
            Budget::UNLIMITED,
        )
    };
    let a = run(1);
    assert_eq!(a, run(2));
    assert_eq!(a, run(3));
    assert!(a.result.fitness < 0.7, "fitness {}", a.result.fitness);
    let slow = reference_icp(source.points(), &half, 0.006, a.result.iterations);
    let (rot_deg, trans_m) = pose_error(&a.result.transform, &slow);
    assert!(
        rot_deg < 1e-6 && trans_m < 1e-8,
        "{rot_deg} deg {trans_m} m"
    );
}

#[test]
fn duplicated_target_points_tie_and_change_nothing() {
    // Every target point twice: each search and each reuse test meets exact ties (the
    // remembered points come in equidistant pairs), settled by input index. The pairs'
    // coordinates, hence the result, equal those of the plain target.
    let (source, target, _) = setup(5_000, 0.001, 9);
    let doubled: Vec<Point3<f32>> = target.points().iter().flat_map(|p| [*p, *p]).collect();
    let run = |pts: &[Point3<f32>], threads| {
        let p = IcpParams {
            max_corr_m: 0.02,
            max_iters: 12,
            eps_rmse_m: 0.0,
            threads,
        };
        icp(
            source.points(),
            &IcpTarget::new(pts),
            &Isometry3::identity(),
            &p,
            Budget::UNLIMITED,
        )
        .result
    };
    let plain = run(target.points(), 1);
    for threads in [1, 2, 3] {
        let d = run(&doubled, threads);
        assert_eq!(d.transform, plain.transform, "{threads} threads");
        assert_eq!(d.rmse_m, plain.rmse_m);
        assert_eq!(d.correspondences, plain.correspondences);
        assert_eq!(d.iterations, plain.iterations);
    }
}
