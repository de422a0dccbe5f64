//! `phenotool bench sea|segment`: time the plant pipeline on a cloud file or a synthetic plant;
//! prints one JSON line with per-run times (ms) and their median/min/max.
//!
//! `sea` times SEA + occlusion check (incl. the d1 voxelisation and index), then the occlusion-free
//! optimizer ranking 50 cylinder viewpoints (the 20 ms target); `segment` times the whole
//! analysis (voxelisation, SEA + occlusion, segmentation), i.e. the 150 ms target.
//!
//! `--plant thesis` (default) is the seeded thesis-sized plant (`SynthPlantParams::default`,
//! 0.6 m); `--plant issue2` is the issue-2 benchmark plant (`SynthPlantParams::issue2_benchmark`,
//! 1.5 m, 20 nodes, 1 mm noise) shared with `phenotool bench icp|voxel|ece|knn`.

use anyhow::Context;
use planner::io::read_cloud_file;
use planner::plant::occlusion::occlusion_check;
use planner::plant::pipeline::{analyze, AnalyzeConfig};
use planner::plant::sea::SeaIndex;
use planner::synth::{SynthPlant, SynthPlantParams};
use planner::{Budget, Cloud};
use std::path::PathBuf;
use std::time::Instant;

#[derive(clap::Args)]
pub struct SeaArgs {
    /// Cloud file (metres, z up); default: a seeded synthetic plant of --points points.
    #[arg(long)]
    pub input: Option<PathBuf>,
    #[arg(long, default_value_t = 300_000)]
    pub points: usize,
    #[arg(long, default_value_t = 20)]
    pub runs: usize,
    /// Multiply the thesis lengths (see `phenotool analyze`).
    #[arg(long, default_value_t = 1.0)]
    pub length_scale: f64,
    /// Synthetic plant when no --input: `thesis` (0.6 m) or `issue2` (1.5 m benchmark plant).
    #[arg(long, value_enum, default_value_t = PlantKind::Thesis)]
    pub plant: PlantKind,
}

#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum PlantKind {
    Thesis,
    Issue2,
}

#[derive(clap::Args)]
pub struct SegmentArgs {
    #[command(flatten)]
    pub common: SeaArgs,
}

fn load(a: &SeaArgs) -> anyhow::Result<(Cloud, String)> {
    Ok(match &a.input {
        Some(p) => (
            read_cloud_file(p).with_context(|| format!("reading {}", p.display()))?,
            p.display().to_string(),
        ),
        None => {
            let (params, tag) = match a.plant {
                PlantKind::Thesis => (
                    SynthPlantParams {
                        points: a.points,
                        ..Default::default()
                    },
                    "",
                ),
                PlantKind::Issue2 => (
                    SynthPlantParams::issue2_benchmark(a.points, 0.001),
                    ":issue2",
                ),
            };
            (
                SynthPlant::generate(&params, 1).cloud,
                format!("synthetic{tag}:{}", a.points),
            )
        }
    })
}

fn stats(name: &str, input: &str, n: usize, times: &mut [f64], extra: serde_json::Value) {
    let raw = times.to_vec();
    times.sort_by(f64::total_cmp);
    let line = serde_json::json!({
        "bench": name,
        "input": input,
        "points": n,
        "runs": times.len(),
        "median_ms": times[times.len() / 2],
        "min_ms": times[0],
        "max_ms": times[times.len() - 1],
        "times_ms": raw,
        "result": extra,
    });
    println!("{line}");
}

pub fn sea(a: SeaArgs) -> anyhow::Result<()> {
    let (cloud, name) = load(&a)?;
    let cfg = AnalyzeConfig {
        length_scale: a.length_scale,
        ..Default::default()
    };
    let (sea_cfg, occ_cfg, _) = cfg.effective();
    let mut times = Vec::new();
    let mut last = serde_json::Value::Null;
    for _ in 0..a.runs.max(1) {
        let t = Instant::now();
        let index = SeaIndex::build(&cloud, &sea_cfg).map_err(|e| anyhow::anyhow!("{e}"))?;
        let occ = occlusion_check(&index, &sea_cfg, &occ_cfg, Budget::UNLIMITED);
        times.push(t.elapsed().as_secs_f64() * 1e3);
        last = serde_json::json!({
            "points_d1": index.d1.len(),
            "eta_sp": occ.result.eta_sp(),
            "score": occ.result.score(),
            "d_adj_m": occ.result.d_adj_m(),
            "regions": occ.result.regions.len(),
        });
    }
    stats("sea", &name, cloud.len(), &mut times, last);
    // Optimizer: 50 cylinder viewpoints (5 layers x 10) for the gap 0.30..0.36 m against the
    // whole cloud, stem = the SEA stem of the last run (voxel centroids).
    let index = SeaIndex::build(&cloud, &sea_cfg).map_err(|e| anyhow::anyhow!("{e}"))?;
    let occ = occlusion_check(&index, &sea_cfg, &occ_cfg, Budget::UNLIMITED).result;
    let stem: Vec<nalgebra::Point3<f32>> = occ
        .sea
        .stem_indices()
        .iter()
        .map(|&i| index.d1.points()[i])
        .collect();
    let vp_cfg = planner::plant::CylinderConfig {
        n_layers: 5,
        n_per_layer: 10,
        ..Default::default()
    };
    let poses: Vec<nalgebra::Isometry3<f64>> =
        planner::plant::cylinder_viewpoints(0.30, 0.36, &vp_cfg)
            .iter()
            .map(|v| v.t_p_vp)
            .collect();
    let mut times = Vec::new();
    let mut ranked = Vec::new();
    for _ in 0..a.runs.max(1) {
        let t = Instant::now();
        let r = planner::plant::rank_viewpoints(
            &cloud,
            &stem,
            0.30,
            0.36,
            &poses,
            &Default::default(),
            Budget::UNLIMITED,
        );
        times.push(t.elapsed().as_secs_f64() * 1e3);
        ranked = r.result;
    }
    let bis: Vec<usize> = ranked.iter().map(|r| r.blocking_index).collect();
    stats(
        "optimizer_50_viewpoints",
        &name,
        cloud.len(),
        &mut times,
        serde_json::json!({
            "viewpoints": poses.len(),
            "best_bi": bis.first().copied().unwrap_or(0),
            "worst_bi": bis.last().copied().unwrap_or(0),
            "total_bi": bis.iter().sum::<usize>(),
            "threads": std::thread::available_parallelism().map_or(1, |n| n.get()),
        }),
    );
    Ok(())
}

pub fn segment(a: SegmentArgs) -> anyhow::Result<()> {
    let a = a.common;
    let (cloud, name) = load(&a)?;
    let cfg = AnalyzeConfig {
        length_scale: a.length_scale,
        ..Default::default()
    };
    let mut times = Vec::new();
    let mut last = serde_json::Value::Null;
    for _ in 0..a.runs.max(1) {
        let t = Instant::now();
        let rep = analyze(&cloud, &cfg);
        times.push(t.elapsed().as_secs_f64() * 1e3);
        last = serde_json::json!({
            "nodes": rep.nodes,
            "leaves": rep.leaves.len(),
            "timings_ms": rep.timings_ms,
        });
    }
    stats("segment", &name, cloud.len(), &mut times, last);
    Ok(())
}
