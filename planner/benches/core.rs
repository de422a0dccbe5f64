//! Criterion benches of the geometric core on the issue-2 synthetic plant (1.5 m stem, petioles,
//! 20 leaves, 1 mm noise; ICP source = an independent sample moved 2 deg / 1 cm):
//! voxel 5 mm on 300k, ICP 300k and 50k (2 cm, 30 iterations, eps 1e-6 m), ECE 1 cm on 300k,
//! k-d build 300k, 100k 1-NN queries on 300k (kiddo `KdIndex`, the exact `NnTree` that ICP
//! uses, and its batch call `nearest_batch` on 1 and 2 threads). Run:
//! `cargo bench -p planner --bench core`.

#[path = "../tests/core_common/mod.rs"]
mod core_common;

use core_common::{bench_plant, motion, moved};
use criterion::{criterion_group, criterion_main, Criterion};
use nalgebra::Isometry3;
use planner::registration::{icp, IcpParams, IcpTarget};
use planner::spatial::{euclidean_clusters, voxel_downsample, EceParams, KdIndex, NnTree};
use planner::Budget;
use std::hint::black_box;

fn benches(c: &mut Criterion) {
    let target = bench_plant(300_000, 0.001, 1);
    let source = moved(
        &bench_plant(300_000, 0.001, 2),
        &motion(2.0, 0.01).inverse(),
    );
    let target50 = bench_plant(50_000, 0.001, 1);
    let source50 = moved(&bench_plant(50_000, 0.001, 2), &motion(2.0, 0.01).inverse());
    let params = IcpParams {
        max_corr_m: 0.02,
        max_iters: 30,
        eps_rmse_m: 1e-6,
        threads: 0,
    };

    let mut g = c.benchmark_group("core");
    g.sample_size(10);
    g.bench_function("voxel_5mm_300k", |b| {
        b.iter(|| black_box(voxel_downsample(&target, 0.005)))
    });
    g.bench_function("kd_build_300k", |b| {
        b.iter(|| black_box(KdIndex::build(target.points())))
    });
    let index = KdIndex::build(target.points());
    let queries: Vec<_> = source
        .points()
        .iter()
        .step_by(3)
        .take(100_000)
        .copied()
        .collect();
    g.bench_function("nn1_100k_on_300k_1thread", |b| {
        b.iter(|| {
            let mut s = 0.0f64;
            for q in &queries {
                s += index.nearest(q).map_or(0.0, |x| x.1 as f64);
            }
            black_box(s)
        })
    });
    g.bench_function("nntree_build_300k", |b| {
        b.iter(|| black_box(NnTree::build(target.points())))
    });
    let nn = NnTree::build(target.points());
    g.bench_function("nn1_100k_on_300k_1thread_nntree", |b| {
        b.iter(|| {
            let mut s = 0.0f64;
            for q in &queries {
                s += nn.nearest(q).map_or(0.0, |x| x.1 as f64);
            }
            black_box(s)
        })
    });
    let nnb = NnTree::build_with_leaf(target.points(), planner::spatial::nn::BATCH_LEAF);
    let mut out = Vec::new();
    for threads in [1, 2] {
        g.bench_function(
            format!("nn1_100k_on_300k_{threads}thread_nntree_batch"),
            |b| {
                b.iter(|| {
                    nnb.nearest_batch(&queries, &mut out, threads);
                    black_box(out.len())
                })
            },
        );
    }
    g.bench_function("ece_1cm_300k", |b| {
        b.iter(|| black_box(euclidean_clusters(&target, &EceParams::new(0.01, 50))))
    });
    g.bench_function("icp_50k_2cm_30it", |b| {
        b.iter(|| {
            let t = IcpTarget::new(target50.points());
            black_box(icp(
                source50.points(),
                &t,
                &Isometry3::identity(),
                &params,
                Budget::UNLIMITED,
            ))
        })
    });
    g.bench_function("icp_300k_2cm_30it", |b| {
        b.iter(|| {
            let t = IcpTarget::new(target.points());
            black_box(icp(
                source.points(),
                &t,
                &Isometry3::identity(),
                &params,
                Budget::UNLIMITED,
            ))
        })
    });
    g.finish();
}

criterion_group!(core, benches);
criterion_main!(core);
