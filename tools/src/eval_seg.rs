//! `phenotool eval-seg TRUTH_PLY`: the rt planner's final analysis (ALGORITHMS.md §3.16: SEA,
//! occlusion check, organ segmentation, with the parameters of an rt config) on a merged cloud
//! that carries ground-truth organ labels (the `clouds/plantNN_truth.ply` a simulated
//! `phenobot run` writes), and the confusion matrix of the predicted against the true labels.
//! Prints one JSON object.
//!
//! Truth classes other than stem / petiole / leaf (fruit, other) count as "other", exactly as the
//! run report's `organ_accuracy` does.

use anyhow::{bail, Context};
use nalgebra::Isometry3;
use planner::io::read_cloud_file;
use planner::plant::pipeline::analyze;
use planner::plant::{LABEL_LEAF, LABEL_OTHER, LABEL_PETIOLE, LABEL_STEM};
use std::path::PathBuf;

#[derive(clap::Args)]
pub struct Args {
    /// Merged cloud in `{P_i}` with the ground-truth `label` column.
    pub cloud: PathBuf,
    /// rt config whose `[planner.*]` parameters are used.
    #[arg(long, default_value = "config/default.toml")]
    pub config: PathBuf,
}

const CLASSES: [(&str, u8); 4] = [
    ("other", LABEL_OTHER),
    ("stem", LABEL_STEM),
    ("petiole", LABEL_PETIOLE),
    ("leaf", LABEL_LEAF),
];

fn class_index(l: u8) -> usize {
    CLASSES.iter().position(|c| c.1 == l).unwrap_or(0)
}

pub fn run(a: Args) -> anyhow::Result<()> {
    let cfg = rt::config::load(&a.config).with_context(|| format!("{}", a.config.display()))?;
    let settings = rt::setup::planner_settings(&cfg, Isometry3::identity(), None, true, true);
    let cloud = read_cloud_file(&a.cloud).with_context(|| format!("{}", a.cloud.display()))?;
    let Some(truth) = cloud.labels().map(|l| l.to_vec()) else {
        bail!("{}: no `label` column", a.cloud.display());
    };
    let mut acfg = settings.analyze.clone();
    acfg.filter = None;
    let rep = analyze(&cloud, &acfg);
    // confusion[truth][predicted], in full-resolution points.
    let mut confusion = [[0u64; 4]; 4];
    for (t, p) in truth.iter().zip(rep.labels.iter()) {
        confusion[class_index(*t)][class_index(*p)] += 1;
    }
    let total: u64 = confusion.iter().flatten().sum();
    let correct: u64 = (0..4).map(|i| confusion[i][i]).sum();
    let rows: serde_json::Map<String, serde_json::Value> = CLASSES
        .iter()
        .enumerate()
        .map(|(i, (name, _))| {
            let row: serde_json::Map<String, serde_json::Value> = CLASSES
                .iter()
                .enumerate()
                .map(|(j, (pn, _))| (pn.to_string(), confusion[i][j].into()))
                .collect();
            (name.to_string(), row.into())
        })
        .collect();
    let out = serde_json::json!({
        "cloud": a.cloud.display().to_string(),
        "points": total,
        "organ_accuracy": if total > 0 { correct as f64 / total as f64 } else { f64::NAN },
        "confusion_truth_to_predicted": rows,
        "height_m": rep.height_m,
        "eta_sp": rep.stem.eta_sp,
        "stem_accepted": rep.stem.accepted,
        "nodes": rep.nodes,
        "node_heights_m": rep.node_heights_m.iter().map(|z| (z * 1000.0).round() / 1000.0).collect::<Vec<_>>(),
        "leaves": rep.leaves.len(),
        "status": rep.status,
        "ms": rep.timings_ms.total,
    });
    println!("{}", serde_json::to_string(&out)?);
    Ok(())
}
