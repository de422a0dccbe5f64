//! Criterion benches of the plant pipeline on seeded 300k-point synthetic plants (issue 3):
//! SEA + occlusion check + segmentation < 150 ms; optimizer ranking 50 viewpoints < 20 ms.
//!
//! Groups: `plant_300k` is the thesis-sized plant (`SynthPlantParams::default`, 0.6 m, the plant
//! of `phenotool bench sea|segment`) with a 6 cm stem gap at 0.30..0.36 m; `issue2_300k` is the
//! issue-2 benchmark plant (`SynthPlantParams::issue2_benchmark`, 1.5 m, 20 nodes, 1 mm noise)
//! with the same gap. The optimizer ranks 50 cylinder viewpoints (5 layers x 10) for that gap
//! against the whole cloud, stem = the labelled stem points.
//! Run: `cargo bench -p planner --bench plant -- --warm-up-time 1 --measurement-time 3`.

use criterion::{criterion_group, criterion_main, Criterion};
use nalgebra::{Isometry3, Point3};
use planner::plant::occlusion::occlusion_check;
use planner::plant::optimizer::{rank_viewpoints, OptimizerConfig};
use planner::plant::pipeline::{analyze, AnalyzeConfig};
use planner::plant::sea::SeaIndex;
use planner::plant::viewpoints::{cylinder_viewpoints, CylinderConfig};
use planner::plant::LABEL_STEM;
use planner::synth::{SynthPlant, SynthPlantParams};
use planner::Budget;
use std::hint::black_box;

const GAP: (f64, f64) = (0.30, 0.36);

fn plants() -> [(&'static str, SynthPlant); 2] {
    [
        (
            "plant_300k",
            SynthPlant::generate(
                &SynthPlantParams {
                    points: 300_000,
                    stem_gap_m: Some(GAP),
                    ..Default::default()
                },
                1,
            ),
        ),
        (
            "issue2_300k",
            SynthPlant::generate(
                &SynthPlantParams {
                    stem_gap_m: Some(GAP),
                    ..SynthPlantParams::issue2_benchmark(300_000, 0.001)
                },
                1,
            ),
        ),
    ]
}

fn benches(c: &mut Criterion) {
    let cfg = AnalyzeConfig::default();
    let (sea, occ, _) = cfg.effective();
    let vp_cfg = CylinderConfig {
        n_layers: 5,
        n_per_layer: 10,
        ..Default::default()
    };
    let poses: Vec<Isometry3<f64>> = cylinder_viewpoints(GAP.0, GAP.1, &vp_cfg)
        .iter()
        .map(|v| v.t_p_vp)
        .collect();
    assert_eq!(poses.len(), 50);
    for (name, p) in plants() {
        let mut g = c.benchmark_group(name);
        g.sample_size(20);
        g.bench_function("sea_occlusion_segmentation", |b| {
            b.iter(|| black_box(analyze(black_box(&p.cloud), &cfg)))
        });
        g.bench_function("sea_occlusion", |b| {
            b.iter(|| {
                let index = SeaIndex::build(&p.cloud, &sea).unwrap();
                black_box(occlusion_check(&index, &sea, &occ, Budget::UNLIMITED))
            })
        });
        let stem: Vec<Point3<f32>> = p
            .cloud
            .points()
            .iter()
            .zip(p.cloud.labels().unwrap())
            .filter(|(_, &l)| l == LABEL_STEM)
            .map(|(q, _)| *q)
            .collect();
        g.bench_function("optimizer_50_viewpoints", |b| {
            b.iter(|| {
                black_box(rank_viewpoints(
                    &p.cloud,
                    &stem,
                    GAP.0,
                    GAP.1,
                    &poses,
                    &OptimizerConfig::default(),
                    Budget::UNLIMITED,
                ))
            })
        });
        g.finish();
    }
}

criterion_group!(plant, benches);
criterion_main!(plant);
