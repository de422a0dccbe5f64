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
use rt::planner_thread::record::own_plant;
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

/// The analysis `eval-seg` (and `eval-rows --resegment`) runs on a saved merged cloud: the
/// `[planner.*]` analysis of the rt config file `path`, without the distance / colour / box
/// filter (the cloud was filtered when it was merged).
pub fn analyze_config_of(
    path: &std::path::Path,
) -> anyhow::Result<planner::plant::pipeline::AnalyzeConfig> {
    let cfg = rt::config::load(path).with_context(|| format!("{}", path.display()))?;
    let settings = rt::setup::planner_settings(&cfg, Isometry3::identity(), None, true, true);
    let mut acfg = settings.analyze;
    acfg.filter = None;
    Ok(acfg)
}

/// `confusion[truth][predicted]` over the four classes, in points (labels outside them count
/// as "other").
pub(crate) fn confusion(truth: &[u8], predicted: &[u8]) -> [[u64; 4]; 4] {
    let mut c = [[0u64; 4]; 4];
    for (t, p) in truth.iter().zip(predicted) {
        c[class_index(*t)][class_index(*p)] += 1;
    }
    c
}

pub fn run(a: Args) -> anyhow::Result<()> {
    let acfg = analyze_config_of(&a.config)?;
    let cloud = read_cloud_file(&a.cloud).with_context(|| format!("{}", a.cloud.display()))?;
    let Some(truth) = cloud.labels().map(|l| l.to_vec()) else {
        bail!("{}: no `label` column", a.cloud.display());
    };
    let rep = analyze(&cloud, &acfg);
    // in full-resolution points
    let confusion = confusion(&truth, &rep.labels);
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
    let node_truth = cloud
        .instances()
        .map(|ti| node_agreement(&truth, ti, &rep.labels, &rep.instances, &rep.node_organs));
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
        "node_truth": node_truth,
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
    let own = own_plant(truth_label, truth_inst);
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

/// How the predicted nodes (`node_organs`: petiole / leaf instances per node) cover the true
/// nodes (truth `instance` column: a node is an organ id of the own plant with petiole or leaf
/// points in the cloud). Each predicted cluster goes to the true organ holding most of its
/// points; a predicted node is `foreign` when all its clusters are other plants' (or no
/// organ's), `merging` when it holds more than one own node; a true node is `split` over more
/// than one predicted node, `missed` when in none.
pub(crate) fn node_agreement(
    truth_label: &[u8],
    truth_inst: &[u32],
    pred_label: &[u8],
    pred_inst: &[u32],
    nodes: &[planner::plant::segment::NodeOrgans],
) -> serde_json::Value {
    use std::collections::{BTreeMap, BTreeSet};
    let own = own_plant(truth_label, truth_inst);
    // (pred label, pred instance) -> true instance -> points
    let mut votes: BTreeMap<(u8, u32), BTreeMap<u32, u64>> = BTreeMap::new();
    let mut true_nodes: BTreeMap<u32, u64> = BTreeMap::new();
    for i in 0..truth_label.len().min(pred_label.len()) {
        let t = truth_inst[i];
        let organ_point = matches!(truth_label[i], LABEL_PETIOLE | LABEL_LEAF) && t != 0;
        if organ_point && own == Some(t / 1000) {
            *true_nodes.entry(t).or_default() += 1;
        }
        if matches!(pred_label[i], LABEL_PETIOLE | LABEL_LEAF) && pred_inst[i] != 0 {
            let key = if organ_point { t } else { 0 };
            *votes
                .entry((pred_label[i], pred_inst[i]))
                .or_default()
                .entry(key)
                .or_default() += 1;
        }
    }
    let owner = |key: (u8, u32)| -> u32 {
        votes
            .get(&key)
            .and_then(|m| m.iter().max_by_key(|e| *e.1).map(|e| *e.0))
            .unwrap_or(0)
    };
    let mut covered: BTreeMap<u32, u32> = BTreeMap::new();
    let (mut foreign, mut merging) = (0, 0);
    let mut per_node = Vec::new();
    for n in nodes {
        let members: BTreeSet<u32> = n
            .petioles
            .iter()
            .map(|&k| owner((LABEL_PETIOLE, k)))
            .chain(n.leaves.iter().map(|&k| owner((LABEL_LEAF, k))))
            .collect();
        let mine: Vec<u32> = members
            .iter()
            .copied()
            .filter(|t| *t != 0 && own == Some(t / 1000))
            .collect();
        if mine.is_empty() {
            foreign += 1;
        }
        if mine.len() > 1 {
            merging += 1;
        }
        for t in &mine {
            *covered.entry(*t).or_default() += 1;
        }
        let name = |t: u32| {
            if t != 0 && own == Some(t / 1000) {
                format!("{}", t % 1000)
            } else {
                format!("x{t}")
            }
        };
        // Every member cluster: its true organs holding >= 20 % of its points.
        let detail = |key: (u8, u32)| -> String {
            let m = &votes[&key];
            let total: u64 = m.values().sum();
            let parts: Vec<String> = m
                .iter()
                .filter(|e| *e.1 * 5 >= total)
                .map(|(t, k)| format!("{}:{}", name(*t), k))
                .collect();
            format!(
                "{}{}[{}]",
                if key.0 == LABEL_PETIOLE { "P" } else { "L" },
                key.1,
                parts.join(",")
            )
        };
        per_node.push(serde_json::json!({
            "z_m": (n.height_m * 1000.0).round() / 1000.0,
            "clusters": n.petioles.iter().map(|&k| detail((LABEL_PETIOLE, k)))
                .chain(n.leaves.iter().map(|&k| detail((LABEL_LEAF, k)))).collect::<Vec<_>>(),
            "true": members.iter().map(|&t| name(t)).collect::<Vec<_>>(),
        }));
    }
    serde_json::json!({
        "true_nodes_seen": true_nodes.len(),
        "true_node_points": true_nodes.iter().map(|(t, n)| (format!("{}", t % 1000), *n)).collect::<BTreeMap<_, _>>(),
        "predicted": nodes.len(),
        "foreign": foreign,
        "merging": merging,
        "split": covered.values().filter(|&&k| k > 1).count(),
        "missed": true_nodes.keys().filter(|t| !covered.contains_key(t)).map(|t| t % 1000).collect::<Vec<_>>(),
        "nodes": per_node,
    })
}
