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
    let leaf_instances = cloud
        .instances()
        .map(|ti| leaf_instance_agreement(&truth, ti, &rep.labels, &rep.instances));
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
        "leaf_instances": leaf_instances,
        "status": rep.status,
        "ms": rep.timings_ms.total,
    });
    println!("{}", serde_json::to_string(&out)?);
    Ok(())
}

/// How predicted leaf instances cover the true leaves (truth `instance` column): a true leaf is
/// split when more than one predicted leaf instance holds at least `SHARE` of its points; a
/// predicted leaf is merged when it holds at least `SHARE` of more than one true leaf; leaves of
/// other plants (neighbours reaching into the ROI) are counted apart — truth calls them "leaf",
/// so they are right for the organ accuracy but each is a node / leaf too many.
fn leaf_instance_agreement(
    truth_label: &[u8],
    truth_inst: &[u32],
    pred_label: &[u8],
    pred_inst: &[u32],
) -> serde_json::Value {
    use std::collections::BTreeMap;
    const SHARE: f64 = 0.1;
    // (true leaf, predicted leaf) -> points
    let mut pair: BTreeMap<(u32, u32), u64> = BTreeMap::new();
    let mut t_total: BTreeMap<u32, u64> = BTreeMap::new();
    for i in 0..truth_label.len().min(pred_label.len()) {
        if truth_label[i] != LABEL_LEAF || truth_inst[i] == 0 {
            continue;
        }
        *t_total.entry(truth_inst[i]).or_default() += 1;
        if pred_label[i] == LABEL_LEAF && pred_inst[i] != 0 {
            *pair.entry((truth_inst[i], pred_inst[i])).or_default() += 1;
        }
    }
    let mut parts: BTreeMap<u32, u32> = BTreeMap::new();
    let mut covers: BTreeMap<u32, u32> = BTreeMap::new();
    for (&(t, p), &n) in &pair {
        if n as f64 >= SHARE * t_total[&t] as f64 {
            *parts.entry(t).or_default() += 1;
            *covers.entry(p).or_default() += 1;
        }
    }
    // The plant the cloud is of: the owner of most true stem points (sim instance ids are
    // `(plant + 1) * 1000 + organ`, `hal::sim::PointTruth::instance_id`).
    let mut stem_owner: BTreeMap<u32, u64> = BTreeMap::new();
    for (l, t) in truth_label.iter().zip(truth_inst) {
        if *l == LABEL_STEM && *t != 0 {
            *stem_owner.entry(t / 1000).or_default() += 1;
        }
    }
    let own = stem_owner.iter().max_by_key(|e| *e.1).map(|e| *e.0);
    let foreign = t_total
        .keys()
        .filter(|t| own.is_some_and(|o| **t / 1000 != o))
        .count();
    serde_json::json!({
        "true_leaves": t_total.len(),
        "true_leaves_of_other_plants": foreign,
        "true_leaves_split": parts.values().filter(|&&k| k > 1).count(),
        "true_leaves_unmatched": t_total.len() - parts.len(),
        "predicted_leaves_merging": covers.values().filter(|&&k| k > 1).count(),
        "parts_per_true_leaf": parts.values().collect::<Vec<_>>(),
    })
}
