//! Criterion benches of the plant pipeline on a seeded 300k-point synthetic plant (issue 3):
//! SEA + occlusion check + segmentation < 150 ms; optimizer ranking 50 viewpoints < 20 ms.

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

fn plant_300k() -> SynthPlant {
    SynthPlant::generate(
        &SynthPlantParams {
            points: 300_000,
            stem_gap_m: Some((0.30, 0.36)),
            ..Default::default()
        },
        1,
    )
}

fn benches(c: &mut Criterion) {
    let p = plant_300k();
    let cfg = AnalyzeConfig::default();
    let (sea, occ, _) = cfg.effective();
    let mut g = c.benchmark_group("plant_300k");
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
    let vp_cfg = CylinderConfig {
        n_layers: 5,
        n_per_layer: 10,
        ..Default::default()
    };
    let poses: Vec<Isometry3<f64>> = cylinder_viewpoints(0.30, 0.36, &vp_cfg)
        .iter()
        .map(|v| v.t_p_vp)
        .collect();
    assert_eq!(poses.len(), 50);
    g.bench_function("optimizer_50_viewpoints", |b| {
        b.iter(|| {
            black_box(rank_viewpoints(
                &p.cloud,
                &stem,
                0.30,
                0.36,
                &poses,
                &OptimizerConfig::default(),
                Budget::UNLIMITED,
            ))
        })
    });
    g.finish();
}

criterion_group!(plant, benches);
criterion_main!(plant);
