//! `phenotool analyze CLOUD`: the offline plant pipeline (issue 3) on one merged plant cloud.
//!
//! Steps: read (PLY / PCD / XYZ-TXT via `planner::io`, non-finite points kept so `--labels`
//! lists every input point) -> scale to metres (`--units`, `--scale`) -> rotate the up axis to
//! +z (`--up`, `auto` = `planner::plant::scale::estimate_up_axis`) -> shift so the lowest point is
//! z = 0 (the root level of `{P_i}`) -> `planner::plant::pipeline::analyze` with the thesis
//! lengths rescaled to the plant size (`planner::plant::scale::auto_length_scale`, unless
//! `--length-scale` is given; with the automatic scale, retried at `--rescale` multiples while no
//! stem is accepted, `analyze_rescaling`) -> JSON report (+ optional labelled PLY in input order).
//!
//! Centroids and regions in the JSON are in the analysis frame: metres, +z up, z = 0 at the
//! lowest point, x/y = the input's horizontal axes after the up rotation and scaling.

use anyhow::{bail, Context};
use planner::io::{read_cloud_file_with, write_ply_file, ReadOptions};
use planner::plant::filter::PlantFilterConfig;
use planner::plant::pipeline::{analyze, analyze_rescaling, AnalyzeConfig};
use planner::plant::scale::{auto_length_scale, estimate_up_axis, up_rotation, ScaleConfig};
use planner::Channels;
use std::path::PathBuf;

#[derive(clap::Args)]
pub struct Args {
    /// Merged plant cloud (.ply, .pcd, .xyz/.txt).
    pub cloud: PathBuf,
    /// Units of the file's coordinates.
    #[arg(long, default_value = "m", value_parser = ["m", "mm"])]
    pub units: String,
    /// Explicit factor to metres (overrides --units).
    #[arg(long)]
    pub scale: Option<f64>,
    /// Up axis of the file: x|y|z|-x|-y|-z|auto.
    #[arg(long, default_value = "z", allow_hyphen_values = true)]
    pub up: String,
    /// HSV colour filter (Table 7.4) + ECE noise removal before the analysis (needs colour).
    #[arg(long, default_value = "off", value_parser = ["on", "off"])]
    pub hsv: String,
    /// Multiply the thesis lengths by this instead of the automatic plant-size factor.
    #[arg(long)]
    pub length_scale: Option<f64>,
    /// With the automatic factor: when no stem is accepted, retry at these multiples of it
    /// (comma-separated; empty = no retry). See `planner::plant::pipeline::analyze_rescaling`.
    #[arg(long, default_value = "1.5,2", value_delimiter = ',')]
    pub rescale: Vec<f64>,
    /// Re-densify the stem with the measured stem thickness (not in the thesis).
    #[arg(long, default_value = "off", value_parser = ["on", "off"])]
    pub adapt_stem: String,
    /// Write the JSON report here (default: stdout).
    #[arg(long)]
    pub json: Option<PathBuf>,
    /// Write every input point, in input order, with `label` and `instance` to this PLY.
    #[arg(long)]
    pub labels: Option<PathBuf>,
}

fn parse_up(s: &str) -> anyhow::Result<Option<(usize, bool)>> {
    Ok(Some(match s {
        "x" => (0, false),
        "y" => (1, false),
        "z" => (2, false),
        "-x" => (0, true),
        "-y" => (1, true),
        "-z" => (2, true),
        "auto" => return Ok(None),
        _ => bail!("--up must be x|y|z|-x|-y|-z|auto, got {s}"),
    }))
}

pub fn run(a: Args) -> anyhow::Result<()> {
    let opts = ReadOptions {
        keep_non_finite: true,
        ..Default::default()
    };
    let data = read_cloud_file_with(&a.cloud, &opts)
        .with_context(|| format!("reading {}", a.cloud.display()))?;
    let input = data.cloud;
    if input.is_empty() {
        bail!("{}: no points", a.cloud.display());
    }
    let to_m = a.scale.unwrap_or(if a.units == "mm" { 0.001 } else { 1.0 });
    if !(to_m.is_finite() && to_m > 0.0) {
        bail!("--scale must be positive");
    }
    // Working copy: metres, z up, lowest point at z = 0 (channels kept for HSV).
    let mut work = input.clone();
    work.set_label_channel(false);
    work.set_instance_channel(false);
    for p in work.points_mut() {
        *p *= to_m as f32;
    }
    let up_scores = match parse_up(&a.up)? {
        Some(ax) => vec![ax],
        None => estimate_up_axis(&work, 0.1)
            .iter()
            .map(|s| (s.axis, s.negative))
            .collect(),
    };
    let (axis, negative) = up_scores[0];
    let rot = up_rotation(axis, negative);
    work.transform(&nalgebra::Isometry3::from_parts(
        nalgebra::Translation3::identity(),
        nalgebra::UnitQuaternion::from_rotation_matrix(&rot),
    ));
    let z_min = work
        .points()
        .iter()
        .filter(|p| p.z.is_finite())
        .map(|p| p.z)
        .fold(f32::INFINITY, f32::min);
    for p in work.points_mut() {
        p.z -= z_min;
    }
    let (k_auto, plant_h, spacing) = auto_length_scale(&work, &ScaleConfig::default());
    let k = a.length_scale.unwrap_or(k_auto);
    if a.rescale.iter().any(|f| !(f.is_finite() && *f > 0.0)) {
        bail!("--rescale factors must be positive");
    }
    let filter = (a.hsv == "on").then(|| {
        if work.colors().is_none() {
            eprintln!("analyze: --hsv on but the cloud has no colour: HSV skipped");
        }
        PlantFilterConfig {
            edf_radius_m: None,
            roi: None,
            ..Default::default()
        }
    });
    let cfg = AnalyzeConfig {
        filter,
        length_scale: k,
        adapt_to_stem: a.adapt_stem == "on",
        ..Default::default()
    };
    let report = if a.length_scale.is_some() {
        analyze(&work, &cfg)
    } else {
        analyze_rescaling(&work, &cfg, &a.rescale)
    };

    let axis_name = format!(
        "{}{}",
        if negative { "-" } else { "" },
        ["x", "y", "z"][axis]
    );
    let mut json = serde_json::to_value(&report)?;
    json["input"] = serde_json::json!({
        "file": a.cloud.display().to_string(),
        "to_metres": to_m,
        "up_axis": axis_name,
        "up_requested": a.up,
        "z_shift_m": -(z_min as f64),
        "median_spacing_m": spacing,
        "extent_up_m": plant_h,
        "length_scale_auto": k_auto,
        "dropped_non_finite": data.dropped_non_finite,
    });
    let text = serde_json::to_string_pretty(&json)?;
    match &a.json {
        Some(p) => {
            std::fs::write(p, text + "\n").with_context(|| format!("writing {}", p.display()))?
        }
        None => println!("{text}"),
    }
    if let Some(p) = &a.labels {
        let mut out = input;
        out.set_label_channel(true);
        out.set_instance_channel(true);
        debug_assert!(out.channels().label && out.channels() != Channels::XYZ);
        out.labels_mut().unwrap().copy_from_slice(&report.labels);
        out.instances_mut()
            .unwrap()
            .copy_from_slice(&report.instances);
        write_ply_file(p, &out).with_context(|| format!("writing {}", p.display()))?;
    }
    eprintln!(
        "analyze: {} points, up {axis_name}, k {:.4}, height {:.4} m, stem eta {:.3} (accepted {}), nodes {}, leaves {}, {:.1} ms",
        report.points_in,
        report.length_scale,
        report.height_m,
        report.stem.eta_sp,
        report.stem.accepted,
        report.nodes,
        report.leaves.len(),
        report.timings_ms.total
    );
    Ok(())
}
