//! `phenotool analyze CLOUD`: the offline plant pipeline (issue 3) on one merged plant cloud.
//!
//! Steps: read (PLY / PCD / XYZ-TXT via `planner::io`, non-finite points kept so `--labels`
//! lists every input point) -> scale to metres (`--units`, `--scale`) -> rotate the up axis to
//! +z (`--up`; `auto` = the best 3 axes of `planner::plant::scale::estimate_up_axis`, the first
//! along which a stem is accepted, `planner::plant::pipeline::analyze_upright`) -> shift so the
//! lowest point is z = 0 (the root level of `{P_i}`) -> `planner::plant::pipeline::analyze` with the
//! thesis
//! lengths rescaled to the plant size (`planner::plant::scale::auto_length_scale`, unless
//! `--length-scale` is given; with the automatic scale, retried at `--rescale` multiples while no
//! stem is accepted, `analyze_rescaling`) -> JSON report (+ optional labelled PLY in input order).
//!
//! Centroids and regions in the JSON are in the analysis frame: metres, +z up, z = 0 at the
//! lowest point, x/y = the input's horizontal axes after the up rotation and scaling.

use anyhow::{bail, Context};
use planner::io::{read_cloud_file_with, write_ply_file, ReadOptions};
use planner::plant::filter::PlantFilterConfig;
use planner::plant::pipeline::{analyze_upright, AnalyzeConfig};
use planner::plant::scale::{auto_length_scale, estimate_up_axis, ScaleConfig};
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
    /// Up axis of the file: x|y|z|-x|-y|-z|auto (auto: the first of the 3 best shape-heuristic
    /// axes along which a stem is accepted).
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

/// `--up auto`: how many of the best-scoring up axes are analysed before giving up on a stem.
const UP_TRIES: usize = 3;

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
    let candidates: Vec<(usize, bool)> = match parse_up(&a.up)? {
        Some(ax) => vec![ax],
        None => estimate_up_axis(&work, 0.1)
            .iter()
            .take(UP_TRIES)
            .map(|s| (s.axis, s.negative))
            .collect(),
    };
    if a.rescale.iter().any(|f| !(f.is_finite() && *f > 0.0)) {
        bail!("--rescale must list positive factors");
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
        adapt_to_stem: a.adapt_stem == "on",
        ..Default::default()
    };
    let (up, report, axes_tried) =
        analyze_upright(&work, &candidates, &cfg, a.length_scale, &a.rescale)
            .context("no up-axis candidate")?;
    let (axis, negative) = (up.axis, up.negative);
    let (k_auto, plant_h, spacing) = auto_length_scale(&up.cloud, &ScaleConfig::default());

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
        "z_shift_m": up.z_shift_m,
        "up_candidates": candidates
            .iter()
            .map(|&(ax, neg)| format!("{}{}", if neg { "-" } else { "" }, ["x", "y", "z"][ax]))
            .collect::<Vec<_>>(),
        "up_axes_analysed": axes_tried,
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
