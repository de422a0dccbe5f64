//! `phenotool bench icp|voxel|ece|knn`: times one planner-core operation (issue 2 §3) and prints
//! one JSON line with `median_ms`, `min_ms`, `threads` and the result. File reading (or the
//! synthetic generation) is excluded from the timing; ICP timing includes the target's tree
//! build, k-NN reports build and query times separately (1-NN: the exact `NnTree`'s batch call
//! `nearest_batch`, query reordering included, with one `NnTree::nearest` per query and the
//! kiddo-based `KdIndex` timed in the same run, repeats interleaved, for comparison).
//!
//! Inputs are PLY, PCD or XYZ files (non-finite points dropped), or `--synthetic N`: the issue's
//! plant-like cloud (1.5 m stem, petioles, 20 leaves, `--noise-m`, default 1 mm) made with
//! `planner::synth`, and for ICP / k-NN queries its copy moved by 2 deg / 1 cm.

use anyhow::{bail, Context};
use nalgebra::{Isometry3, Point3, Translation3, Unit, UnitQuaternion, Vector3};
use planner::registration::{icp as run_icp, IcpParams, IcpTarget};
use planner::spatial::{euclidean_clusters_budgeted, voxel_downsample, EceParams, KdIndex, NnTree};
use planner::synth::{SynthPlant, SynthPlantParams};
use planner::{Budget, Cloud};
use serde_json::json;
use std::time::Instant;

/// Input selection shared by the commands.
#[derive(clap::Args, Clone, Debug)]
pub struct Input {
    /// Cloud file (PLY, PCD, XYZ/TXT).
    #[arg(long)]
    pub input: Option<String>,
    /// Instead of a file: the synthetic benchmark plant with this many points.
    #[arg(long)]
    pub synthetic: Option<usize>,
    /// Noise (sigma, m) of the synthetic plant.
    #[arg(long, default_value_t = 0.001)]
    pub noise_m: f64,
    /// Seed of the synthetic plant.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
}

#[derive(clap::Args)]
pub struct IcpArgs {
    /// Source cloud (moved onto the target).
    #[arg(long)]
    pub source: Option<String>,
    /// Target cloud.
    #[arg(long)]
    pub target: Option<String>,
    /// Synthetic target with this many points; source = an independent sample moved 2 deg / 1 cm.
    #[arg(long)]
    pub synthetic: Option<usize>,
    #[arg(long, default_value_t = 0.001)]
    pub noise_m: f64,
    #[arg(long, default_value_t = 0.02)]
    pub max_corr_m: f64,
    #[arg(long, default_value_t = 30)]
    pub iters: usize,
    /// Convergence: stop when the RMSE changes by less than this (0 = run all iterations).
    #[arg(long, default_value_t = 1e-6)]
    pub eps_m: f64,
    #[arg(long, default_value_t = 5)]
    pub repeat: usize,
    /// Worker threads (0 = all cores).
    #[arg(long, default_value_t = 0)]
    pub threads: usize,
}

#[derive(clap::Args)]
pub struct VoxelArgs {
    #[command(flatten)]
    pub input: Input,
    #[arg(long, default_value_t = 0.005)]
    pub leaf_m: f32,
    #[arg(long, default_value_t = 5)]
    pub repeat: usize,
}

#[derive(clap::Args)]
pub struct EceArgs {
    #[command(flatten)]
    pub input: Input,
    #[arg(long, default_value_t = 0.01)]
    pub tol_m: f32,
    #[arg(long, default_value_t = 50)]
    pub min_size: usize,
    #[arg(long)]
    pub max_size: Option<usize>,
    #[arg(long, default_value_t = 5)]
    pub repeat: usize,
}

#[derive(clap::Args)]
pub struct KnnArgs {
    #[command(flatten)]
    pub input: Input,
    /// Query cloud (default: `--queries` points strided from the input, moved 2 deg / 1 cm).
    #[arg(long)]
    pub query_file: Option<String>,
    #[arg(long, default_value_t = 100_000)]
    pub queries: usize,
    #[arg(long, default_value_t = 1)]
    pub k: usize,
    #[arg(long, default_value_t = 5)]
    pub repeat: usize,
    /// Worker threads for the queries (0 = all cores).
    #[arg(long, default_value_t = 0)]
    pub threads: usize,
}

#[derive(clap::Args)]
pub struct ExportArgs {
    /// Points of the synthetic plant.
    #[arg(long, default_value_t = 300_000)]
    pub synthetic: usize,
    #[arg(long, default_value_t = 0.001)]
    pub noise_m: f64,
    /// k-NN queries (strided from the target, moved 2 deg / 1 cm, as `bench knn` makes them).
    #[arg(long, default_value_t = 100_000)]
    pub queries: usize,
    /// Output folder (created).
    #[arg(long)]
    pub out: std::path::PathBuf,
}

fn threads(requested: usize) -> usize {
    if requested > 0 {
        requested
    } else {
        std::thread::available_parallelism().map_or(1, |n| n.get())
    }
}

/// The issue-2 benchmark plant.
pub fn bench_plant(points: usize, noise_m: f64, seed: u64) -> Cloud {
    SynthPlant::generate(&SynthPlantParams::issue2_benchmark(points, noise_m), seed).cloud
}

/// The issue's "2 deg / 1 cm" motion (tilted axis, oblique direction).
pub fn bench_motion() -> Isometry3<f64> {
    let axis = Unit::new_normalize(Vector3::new(0.3, -0.5, 0.81));
    let dir = Vector3::new(0.6, 0.7, -0.39).normalize();
    Isometry3::from_parts(
        Translation3::from(dir * 0.01),
        UnitQuaternion::from_axis_angle(&axis, 2f64.to_radians()),
    )
}

fn load(path: &str) -> anyhow::Result<Cloud> {
    planner::io::read_cloud_file(path).with_context(|| format!("reading {path}"))
}

fn load_input(i: &Input) -> anyhow::Result<(Cloud, String)> {
    match (&i.input, i.synthetic) {
        (Some(p), None) => Ok((load(p)?, p.clone())),
        (None, Some(n)) => Ok((
            bench_plant(n, i.noise_m, i.seed),
            format!("synthetic:{n}:noise={}", i.noise_m),
        )),
        _ => bail!("give exactly one of --input FILE or --synthetic N"),
    }
}

/// The default k-NN queries: `n` points strided from `cloud`, moved by [`bench_motion`].
fn knn_queries(cloud: &Cloud, n: usize) -> Cloud {
    let mut q = Cloud::from_points(
        (0..n)
            .map(|i| cloud.points()[(i as u64 * cloud.len() as u64 / n.max(1) as u64) as usize])
            .collect(),
    );
    q.transform(&bench_motion());
    q
}

/// The ICP benchmark pair of `--synthetic n`: (source, target), the source an independent
/// sample moved by the inverse of [`bench_motion`].
fn icp_pair(n: usize, noise_m: f64) -> (Cloud, Cloud) {
    let target = bench_plant(n, noise_m, 1);
    let mut source = bench_plant(n, noise_m, 2);
    source.transform(&bench_motion().inverse());
    (source, target)
}

/// `bench export`: `target.ply` (the `--synthetic` input of every bench, seed 1),
/// `icp_source.ply` (the ICP source) and `knn_queries.ply`, binary little-endian float xyz.
pub fn export(a: ExportArgs) -> anyhow::Result<()> {
    std::fs::create_dir_all(&a.out).with_context(|| format!("creating {}", a.out.display()))?;
    let (source, target) = icp_pair(a.synthetic, a.noise_m);
    let queries = knn_queries(&target, a.queries);
    for (name, c) in [
        ("target.ply", &target),
        ("icp_source.ply", &source),
        ("knn_queries.ply", &queries),
    ] {
        let p = a.out.join(name);
        planner::io::write_ply_file(&p, c).with_context(|| format!("writing {}", p.display()))?;
    }
    println!(
        "{}",
        json!({"op": "export", "out": a.out, "synthetic": a.synthetic, "noise_m": a.noise_m,
               "target_points": target.len(), "icp_source_points": source.len(),
               "knn_queries": queries.len()})
    );
    Ok(())
}

/// Median and minimum of `ms` (sorted in place).
fn median_min(ms: &mut [f64]) -> (f64, f64) {
    ms.sort_by(f64::total_cmp);
    let n = ms.len();
    let median = if n % 2 == 1 {
        ms[n / 2]
    } else {
        0.5 * (ms[n / 2 - 1] + ms[n / 2])
    };
    (median, ms[0])
}

/// Runs `f` `repeat` times; returns (median_ms, min_ms, last result).
fn time<T>(repeat: usize, mut f: impl FnMut() -> T) -> (f64, f64, T) {
    let mut ms = Vec::new();
    let mut last = None;
    for _ in 0..repeat.max(1) {
        let t0 = Instant::now();
        let r = f();
        ms.push(t0.elapsed().as_secs_f64() * 1e3);
        last = Some(r);
    }
    ms.sort_by(f64::total_cmp);
    let median = if ms.len() % 2 == 1 {
        ms[ms.len() / 2]
    } else {
        0.5 * (ms[ms.len() / 2 - 1] + ms[ms.len() / 2])
    };
    (median, ms[0], last.expect("at least one run"))
}

pub fn icp(a: IcpArgs) -> anyhow::Result<()> {
    let (source, target, input) = match (&a.source, &a.target, a.synthetic) {
        (Some(s), Some(t), None) => (load(s)?, load(t)?, format!("{s} -> {t}")),
        (None, None, Some(n)) => {
            let (source, target) = icp_pair(n, a.noise_m);
            (source, target, format!("synthetic:{n}:noise={}", a.noise_m))
        }
        _ => bail!("give --source and --target, or --synthetic N"),
    };
    let params = IcpParams {
        max_corr_m: a.max_corr_m,
        max_iters: a.iters,
        eps_rmse_m: a.eps_m,
        threads: a.threads,
    };
    let (median, min, out) = time(a.repeat, || {
        let tgt = IcpTarget::new(target.points());
        run_icp(
            source.points(),
            &tgt,
            &Isometry3::identity(),
            &params,
            Budget::UNLIMITED,
        )
    });
    let r = out.result;
    let m = r.transform.to_homogeneous();
    let row_major: Vec<f64> = (0..4)
        .flat_map(|i| (0..4).map(move |j| (i, j)))
        .map(|(i, j)| m[(i, j)])
        .collect();
    let mut line = json!({
        "op": "icp", "input": input, "source_points": source.len(), "target_points": target.len(),
        "median_ms": median, "min_ms": min, "repeat": a.repeat, "threads": threads(a.threads),
        "max_corr_m": a.max_corr_m, "max_iters": a.iters, "eps_m": a.eps_m,
        "status": format!("{:?}", out.status),
        "transform": row_major, "rmse_m": r.rmse_m, "fitness": r.fitness,
        "iterations": r.iterations, "correspondences": r.correspondences, "searches": r.searches,
    });
    if a.synthetic.is_some() {
        let err = bench_motion().inverse() * r.transform;
        line["truth_error_deg"] = json!(err.rotation.angle().to_degrees());
        line["truth_error_m"] = json!(err.translation.vector.norm());
    }
    println!("{line}");
    Ok(())
}

pub fn voxel(a: VoxelArgs) -> anyhow::Result<()> {
    let (cloud, input) = load_input(&a.input)?;
    if a.leaf_m.is_nan() || a.leaf_m <= 0.0 {
        bail!("--leaf-m must be positive");
    }
    let (median, min, out) = time(a.repeat, || voxel_downsample(&cloud, a.leaf_m));
    println!(
        "{}",
        json!({
            "op": "voxel", "input": input, "points_in": cloud.len(), "leaf_m": a.leaf_m,
            "median_ms": median, "min_ms": min, "repeat": a.repeat, "threads": 1,
            "points_out": out.len(),
        })
    );
    Ok(())
}

pub fn ece(a: EceArgs) -> anyhow::Result<()> {
    let (cloud, input) = load_input(&a.input)?;
    let params = EceParams {
        tolerance_m: a.tol_m,
        min_size: a.min_size,
        max_size: a.max_size.unwrap_or(usize::MAX),
    };
    let (median, min, out) = time(a.repeat, || {
        euclidean_clusters_budgeted(&cloud, &params, Budget::UNLIMITED)
    });
    let sizes: Vec<usize> = out.result.iter().map(Vec::len).collect();
    println!(
        "{}",
        json!({
            "op": "ece", "input": input, "points_in": cloud.len(), "tol_m": a.tol_m,
            "min_size": a.min_size, "median_ms": median, "min_ms": min, "repeat": a.repeat,
            "threads": 1, "status": format!("{:?}", out.status),
            "clusters": sizes.len(), "sizes": sizes,
        })
    );
    Ok(())
}

pub fn knn(a: KnnArgs) -> anyhow::Result<()> {
    let (cloud, input) = load_input(&a.input)?;
    if cloud.is_empty() {
        bail!("empty input cloud");
    }
    let queries: Vec<Point3<f32>> = match &a.query_file {
        Some(p) => load(p)?.points().to_vec(),
        None => knn_queries(&cloud, a.queries).points().to_vec(),
    };
    let n_threads = threads(a.threads);
    // The product's exact 1-NN tree (`NnTree`, used by ICP) and, for comparison in the same
    // run, the kiddo-based `KdIndex` (radius search, k-NN).
    let (build_median, build_min, nn) = time(a.repeat, || {
        NnTree::build_with_leaf(cloud.points(), planner::spatial::nn::BATCH_LEAF)
    });
    let (kd_build_median, kd_build_min, index) = time(a.repeat, || KdIndex::build(cloud.points()));
    let chunk = 4096;
    let run = |use_nn: bool| {
        let chunks: Vec<&[Point3<f32>]> = queries.chunks(chunk).collect();
        let mut partial = vec![0.0f64; chunks.len()];
        std::thread::scope(|s| {
            type Slot<'a> = Vec<(&'a mut f64, &'a [Point3<f32>])>;
            let mut slots: Vec<Slot> = (0..n_threads).map(|_| Vec::new()).collect();
            for (k, (p, c)) in partial.iter_mut().zip(&chunks).enumerate() {
                slots[k % n_threads].push((p, c));
            }
            for job in slots {
                let (index, nn) = (&index, &nn);
                s.spawn(move || {
                    let mut out = Vec::with_capacity(a.k);
                    for (p, c) in job {
                        let mut acc = 0.0f64;
                        for q in c {
                            if a.k == 1 {
                                let d = if use_nn {
                                    nn.nearest(q)
                                } else {
                                    index.nearest(q)
                                };
                                acc += d.map_or(0.0, |x| x.1 as f64);
                            } else {
                                out.clear();
                                index.knn(q, a.k, &mut out);
                                acc += out.iter().map(|x| x.1 as f64).sum::<f64>();
                            }
                        }
                        *p = acc;
                    }
                });
            }
        });
        partial.iter().sum::<f64>()
    };
    // 1-NN, the product path: one `NnTree::nearest_batch` call (Morton ordering of the
    // queries, warm starts, back to query order, all inside the timed region).
    let batch = |out: &mut Vec<Option<(u32, f32)>>| {
        nn.nearest_batch(&queries, out, n_threads);
        // Same summation order as `run` (per chunk, then chunk partial sums in order).
        out.chunks(chunk)
            .map(|c| {
                c.iter().fold(0.0f64, |acc, r| {
                    acc + r.map_or(0.0, |(_, d2)| d2.sqrt() as f64)
                })
            })
            .collect::<Vec<f64>>()
            .iter()
            .sum::<f64>()
    };
    let mut out = Vec::new();
    // Interleaved repeats (batch, per-query, kiddo) so that load changes hit all three alike.
    let (mut t_b, mut t_q, mut t_k) = (Vec::new(), Vec::new(), Vec::new());
    let (mut sum, mut q_sum, mut kd_sum) = (0.0, 0.0, 0.0);
    for _ in 0..a.repeat.max(1) {
        if a.k == 1 {
            let (m, _, s) = time(1, || batch(&mut out));
            t_b.push(m);
            sum = s;
        }
        let (m, _, s) = time(1, || run(a.k == 1));
        t_q.push(m);
        q_sum = s;
        let (m, _, s) = time(1, || run(false));
        t_k.push(m);
        kd_sum = s;
    }
    if a.k != 1 {
        t_b = t_q.clone();
        sum = q_sum;
    }
    let (median, min) = median_min(&mut t_b);
    let (q_median, q_min) = median_min(&mut t_q);
    let (kd_median, kd_min) = median_min(&mut t_k);
    println!(
        "{}",
        json!({
            "op": "knn", "input": input, "points": cloud.len(), "queries": queries.len(), "k": a.k,
            "index": if a.k == 1 { "NnTree::nearest_batch" } else { "KdIndex(kiddo)" },
            "build_median_ms": build_median, "build_min_ms": build_min,
            // `NnTree` builds its two top subtrees in parallel whenever 2 cores exist.
            "build_threads": if threads(0) > 1 { 2 } else { 1 },
            "median_ms": median, "min_ms": min, "repeat": a.repeat, "threads": n_threads,
            "sum_dist": sum,
            "per_query_median_ms": q_median, "per_query_min_ms": q_min, "per_query_sum_dist": q_sum,
            "kiddo_build_median_ms": kd_build_median, "kiddo_build_min_ms": kd_build_min,
            "kiddo_median_ms": kd_median, "kiddo_min_ms": kd_min, "kiddo_sum_dist": kd_sum,
        })
    );
    Ok(())
}
