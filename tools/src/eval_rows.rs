//! `phenotool eval-rows`: the issue-6 accuracy figures over several simulated rows at once
//! (the `accuracy` of each `report.json` is per row; this pools the plants of all of them).
//!
//! ```sh
//! for s in $(seq 1 10); do phenobot run --seed $s --out out/s$s; done
//! phenotool eval-rows out/s*/report.json
//! ```

use anyhow::Context;
use rt::report::{AccuracySummary, PlantReport, RunReport};
use serde_json::json;
use std::path::{Path, PathBuf};

#[derive(clap::Args)]
pub struct Args {
    /// `report.json` files of simulated runs (plants without ground truth are left out).
    #[arg(required = true)]
    pub reports: Vec<PathBuf>,
    /// `eta_sp` threshold of the Stage 2 criterion (`[planner.occlusion] eta_sp_th`).
    #[arg(long, default_value_t = 0.85)]
    pub eta_sp_th: f64,
    /// Absolute height error (m) above which a plant is listed as an outlier.
    #[arg(long, default_value_t = 0.02)]
    pub outlier_m: f64,
    /// Re-segment every plant's merged cloud (its `clouds/plantNN_truth.ply`) with this rt
    /// config's `[planner.*]` parameters, as `eval-seg` does, and pool those node, leaf and
    /// organ figures instead of the run's (heights and eta_sp stay as the run measured them).
    /// Segmentation does not steer the mission, so this is the run's result under other
    /// segmentation settings, in seconds instead of a re-run.
    #[arg(long, value_name = "CONFIG")]
    pub resegment: Option<PathBuf>,
}

pub fn run(a: Args) -> anyhow::Result<()> {
    let mut reports = Vec::new();
    for path in &a.reports {
        let text =
            std::fs::read_to_string(path).with_context(|| format!("reading {}", path.display()))?;
        let r: RunReport = serde_json::from_str(&text)
            .with_context(|| format!("{}: not a phenobot report.json", path.display()))?;
        reports.push((path.display().to_string(), r));
    }
    let preds = match &a.resegment {
        None => None,
        Some(cfg) => {
            let acfg = crate::eval_seg::analyze_config_of(cfg)?;
            let mut all: Predictions = Vec::new();
            for (name, r) in &mut reports {
                let dir = Path::new(name.as_str()).parent().unwrap_or(Path::new("."));
                let mut row = Vec::new();
                for p in r.plants.iter_mut() {
                    row.push(match p.truth {
                        Some(_) => Some(
                            resegment(dir, p, &acfg)
                                .with_context(|| format!("{name}: {}", p.id))?,
                        ),
                        None => None,
                    });
                }
                all.push(row);
            }
            Some(all)
        }
    };
    let p = pool(&reports, a.eta_sp_th, a.outlier_m, preds.as_ref())?;
    println!("{}", p.json);
    eprintln!("{}", p.line);
    Ok(())
}

/// Pooled figures: the JSON line and a one-line summary.
pub struct Pooled {
    pub json: serde_json::Value,
    pub line: String,
}

/// Pools the plants with ground truth of `reports` (`(name, report)`); the node errors are
/// matched against `preds` (`--resegment`) where given, else against the runs' `organs` clouds.
pub fn pool(
    reports: &[(String, RunReport)],
    eta_sp_th: f64,
    outlier_m: f64,
    preds: Option<&Predictions>,
) -> anyhow::Result<Pooled> {
    let mut with: Vec<(Option<u64>, &PlantReport)> = Vec::new();
    let mut rows = Vec::new();
    let mut node_errors = NodeErrors::default();
    for (ri, (name, r)) in reports.iter().enumerate() {
        let dir = Path::new(name).parent().unwrap_or(Path::new("."));
        let row = AccuracySummary::compute(&r.plants, eta_sp_th);
        rows.push(json!({
            "report": name, "seed": r.seed, "plants": r.plants.len(),
            "nodes_exact_frac": row.as_ref().and_then(|s| s.nodes_exact_frac),
            "median_height_error_m": row.as_ref().and_then(|s| s.median_height_error_m),
        }));
        for (pi, p) in r
            .plants
            .iter()
            .enumerate()
            .filter(|(_, p)| p.truth.is_some())
        {
            let pred = preds.and_then(|x| x.get(ri)?.get(pi)?.as_ref());
            node_errors.add(dir, p, pred);
            with.push((r.seed, p));
        }
    }
    anyhow::ensure!(
        !with.is_empty(),
        "no plant with ground truth in the reports (simulated runs only)"
    );
    let list: Vec<PlantReport> = with.iter().map(|(_, p)| (*p).clone()).collect();
    let s = AccuracySummary::compute(&list, eta_sp_th)
        .unwrap_or_else(|| unreachable!("plants with truth exist"));
    // Counts from the summary's fractions (one definition of "exact" and "ok": rt's).
    let n = list.len() as f64;
    let count = |frac: Option<f64>| (frac.unwrap_or(0.0) * n).round() as usize;
    let nodes_exact = count(s.nodes_exact_frac);
    let leaves_exact = count(s.leaf_count_exact_frac);
    let eta_ok = count(s.eta_sp_ok_frac);
    let eta_all_ok = count(s.eta_sp_all_points_ok_frac);
    let done = list.iter().filter(|p| p.status.as_str() == "done").count();
    let node_err_sum: u32 = list
        .iter()
        .filter_map(|p| Some(p.nodes?.abs_diff(p.truth.as_ref()?.nodes)))
        .sum();
    let outliers: Vec<_> = with
        .iter()
        .filter_map(|(seed, p)| {
            let e = p.height_m? - p.truth.as_ref()?.height_m;
            (e.abs() > outlier_m).then(|| json!({"seed": seed, "plant": p.id, "error_m": e}))
        })
        .collect();
    let line = format!(
        "{} rows, {} plants ({} done): nodes exact {} ({:.0} %, sum |error| {}), leaf count exact {}, \
         median height error {:.2} mm (max {:.1} mm, {} over {:.0} mm), organ labels {:.1} %, \
         eta_sp >= {} on {} (against max_z of all points: {}); {}",
        reports.len(),
        list.len(),
        done,
        nodes_exact,
        100.0 * s.nodes_exact_frac.unwrap_or(0.0),
        node_err_sum,
        leaves_exact,
        1e3 * s.median_height_error_m.unwrap_or(f64::NAN),
        1e3 * s.max_height_error_m.unwrap_or(f64::NAN),
        outliers.len(),
        1e3 * outlier_m,
        100.0 * s.organ_accuracy_mean.unwrap_or(f64::NAN),
        eta_sp_th,
        eta_ok,
        eta_all_ok,
        node_errors.line(),
    );
    let json = json!({
        "op": "eval-rows", "rows": reports.len(), "plants": list.len(), "done": done,
        "nodes_exact": nodes_exact, "nodes_abs_error_sum": node_err_sum,
        "leaf_count_exact": leaves_exact, "eta_sp_ok": eta_ok,
        "eta_sp_all_points_ok": eta_all_ok, "eta_sp_th": eta_sp_th,
        "summary": s, "height_outliers": outliers, "per_row": rows,
        "node_errors": node_errors.json(),
    });
    Ok(Pooled { json, line })
}

/// Per report, per plant: the `(labels, instances)` of a `--resegment` analysis of its merged
/// cloud (`None`: the plant has no truth).
type Predictions = Vec<Vec<Option<(Vec<u8>, Vec<u32>)>>>;

/// `--resegment`: replaces `p`'s node count, leaf count, organ accuracy and node organs by those
/// of a fresh analysis of its merged truth cloud; returns that analysis' labels and instances
/// (the run's own `organs` cloud is left as it is).
fn resegment(
    dir: &Path,
    p: &mut PlantReport,
    acfg: &planner::plant::pipeline::AnalyzeConfig,
) -> anyhow::Result<(Vec<u8>, Vec<u32>)> {
    let Some(truth) = find_cloud(dir, p, "truth") else {
        anyhow::bail!("no truth cloud (run with mission.write_clouds)");
    };
    let cloud =
        planner::io::read_cloud_file(&truth).with_context(|| truth.display().to_string())?;
    let rep = planner::plant::pipeline::analyze(&cloud, acfg);
    let t_labels = cloud
        .labels()
        .with_context(|| format!("{}: no label column", truth.display()))?;
    let c = crate::eval_seg::confusion(t_labels, &rep.labels);
    let total: u64 = c.iter().flatten().sum();
    let correct: u64 = (0..4).map(|i| c[i][i]).sum();
    p.nodes = Some(rep.nodes as u32);
    p.leaf_count = Some(rep.leaves.len() as u32);
    p.organ_accuracy = (total > 0).then(|| correct as f64 / total as f64);
    p.node_organs = rep.node_organs;
    Ok((rep.labels, rep.instances))
}

/// The run's `plantNN_<kind>.ply` of `p` (listed in its `clouds`), under `dir`.
fn find_cloud(dir: &Path, p: &PlantReport, kind: &str) -> Option<PathBuf> {
    p.clouds
        .iter()
        .find(|c| c.ends_with(&format!("_{kind}.ply")))
        .map(|c| dir.join(c))
}

/// Where the node counts go wrong, pooled over plants: [`crate::eval_seg::node_agreement`] of
/// each plant's `node_organs` on its `organs` cloud against the simulator's per-point organ
/// instances in its `truth` cloud (same points, same order). Errors of opposite sign cancel in
/// an exact count; these do not.
#[derive(Debug, Default)]
struct NodeErrors {
    /// Plants whose two clouds were read and matched.
    plants: usize,
    /// Plants with truth whose clouds were missing or did not match (not counted below).
    skipped: usize,
    predicted: u64,
    /// Counted nodes made only of other plants' organs (or of no organ: stem, fruit).
    foreign: u64,
    /// Counted nodes holding more than one true node.
    merging: u64,
    /// True nodes counted as more than one node.
    split: u64,
    /// True nodes with points in the cloud that no counted node holds.
    missed_seen: u64,
    /// True nodes with no point in the cloud.
    unseen: u64,
    /// Plants with none of the errors above: counted right node by node.
    clean: usize,
}

impl NodeErrors {
    /// Matches `p`'s counted nodes against its truth cloud: the predicted labels / instances of
    /// `pred` (`--resegment`), else of the run's `organs` cloud.
    fn add(&mut self, dir: &Path, p: &PlantReport, pred: Option<&(Vec<u8>, Vec<u32>)>) {
        let Some(Ok(t)) = find_cloud(dir, p, "truth").map(|f| planner::io::read_cloud_file(&f))
        else {
            self.skipped += 1;
            return;
        };
        let organs = match pred {
            Some(_) => None,
            None => match find_cloud(dir, p, "organs").map(|f| planner::io::read_cloud_file(&f)) {
                Some(Ok(o)) => Some(o),
                _ => {
                    self.skipped += 1;
                    return;
                }
            },
        };
        let predicted = match (pred, &organs) {
            (Some((l, i)), _) => Some((l.as_slice(), i.as_slice())),
            (None, Some(o)) => o.labels().zip(o.instances()),
            (None, None) => None,
        };
        let (Some(tl), Some(ti), Some((ol, oi))) = (t.labels(), t.instances(), predicted) else {
            self.skipped += 1;
            return;
        };
        if tl.len() != ol.len() {
            self.skipped += 1;
            return;
        }
        let v = crate::eval_seg::node_agreement(tl, ti, ol, oi, &p.node_organs);
        let n = |k: &str| v[k].as_u64().unwrap_or(0);
        let true_nodes = p.truth.as_ref().map_or(0, |t| u64::from(t.nodes));
        self.plants += 1;
        self.predicted += n("predicted");
        self.foreign += n("foreign");
        self.merging += n("merging");
        self.split += n("split");
        let missed = v["missed"].as_array().map_or(0, |m| m.len() as u64);
        self.missed_seen += missed;
        let unseen = true_nodes.saturating_sub(n("true_nodes_seen"));
        self.unseen += unseen;
        let errors = n("foreign") + n("merging") + n("split") + missed + unseen;
        self.clean += usize::from(errors == 0);
    }

    fn line(&self) -> String {
        format!(
            "node errors over {} plants ({} without any): {} of {} counted nodes foreign, {} merging; true nodes {} split, {} seen but missed, {} unseen{}",
            self.plants,
            self.clean,
            self.foreign,
            self.predicted,
            self.merging,
            self.split,
            self.missed_seen,
            self.unseen,
            if self.skipped > 0 {
                format!(" ({} plants without matching clouds)", self.skipped)
            } else {
                String::new()
            }
        )
    }

    fn json(&self) -> serde_json::Value {
        json!({
            "plants": self.plants, "skipped": self.skipped, "predicted": self.predicted,
            "foreign": self.foreign, "merging": self.merging, "split": self.split,
            "missed_seen": self.missed_seen, "unseen": self.unseen, "clean": self.clean,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rt::report::{PlantOutcome, Truth};

    fn plant(id: &str, nodes: u32, truth_nodes: u32, height_m: f64) -> PlantReport {
        let mut p = PlantReport::new(id, 0, 0, PlantOutcome::Done);
        p.nodes = Some(nodes);
        p.height_m = Some(height_m);
        p.truth = Some(Truth {
            height_m: 0.5,
            nodes: truth_nodes,
            leaf_count: 3,
            nodes_seen: None,
        });
        p
    }

    fn row(seed: u64, plants: Vec<PlantReport>) -> (String, RunReport) {
        let r = RunReport {
            version: String::new(),
            hal: "sim".into(),
            clock: "virtual".into(),
            seed: Some(seed),
            plants,
            accuracy: None,
            timing: None,
            faults: Default::default(),
            ended: String::new(),
        };
        (format!("s{seed}"), r)
    }

    #[test]
    fn pools_plants_across_rows() {
        let mut no_truth = plant("x", 1, 1, 0.5);
        no_truth.truth = None;
        // eta against the own top passes on a and b, against max_z(P) only on a.
        let (mut a, mut b) = (plant("a", 5, 5, 0.501), plant("b", 4, 5, 0.53));
        (a.eta_sp_final, a.eta_sp_final_all_points) = (Some(0.95), Some(0.9));
        (b.eta_sp_final, b.eta_sp_final_all_points) = (Some(0.9), Some(0.8));
        let rows = [
            row(1, vec![a, b]),
            row(2, vec![plant("a", 7, 7, 0.497), no_truth]),
        ];
        let p = pool(&rows, 0.85, 0.02, None).unwrap();
        assert_eq!(
            (&p.json["eta_sp_ok"], &p.json["eta_sp_all_points_ok"]),
            (&2.into(), &1.into())
        );
        // Three plants with truth (the one without is left out), two exact node counts.
        assert_eq!(
            (&p.json["plants"], &p.json["nodes_exact"]),
            (&3.into(), &2.into())
        );
        assert_eq!(p.json["nodes_abs_error_sum"], 1);
        // Pooled median of |errors| 1, 30, 3 mm is 3 mm (not a mean of per-row medians).
        let med = p.json["summary"]["median_height_error_m"].as_f64().unwrap();
        assert!((med - 0.003).abs() < 1e-9, "{med}");
        let out = p.json["height_outliers"].as_array().unwrap();
        assert_eq!(out.len(), 1);
        assert_eq!(out[0]["plant"], "b");
        assert!(pool(&[row(3, vec![])], 0.85, 0.02, None).is_err());
    }

    /// Node errors from a run folder's clouds: a plant whose truth has stem 1000, nodes 1001
    /// (petiole + leaf) and 1002 (leaf in two clusters), a third true node unseen, and a
    /// neighbour's leaf 2005; the count groups {P1, L1} (node 1), {L2} (the neighbour's leaf)
    /// and {L3, L4} (node 2): 3 counted for 3 true, exact, yet one foreign and one unseen.
    #[test]
    fn node_errors_from_the_clouds() {
        use planner::cloud::{Channels, Cloud};
        use planner::plant::segment::NodeOrgans;
        use planner::plant::{LABEL_LEAF, LABEL_PETIOLE, LABEL_STEM};
        let dir = std::env::temp_dir().join(format!("eval-rows-nodes-{}", std::process::id()));
        std::fs::create_dir_all(dir.join("clouds")).unwrap();
        // (truth label, truth instance, predicted label, predicted instance) per point.
        let pts: [(u8, u32, u8, u32); 8] = [
            (LABEL_STEM, 1000, LABEL_STEM, 1),
            (LABEL_STEM, 1000, LABEL_STEM, 1),
            (LABEL_PETIOLE, 1001, LABEL_PETIOLE, 1),
            (LABEL_LEAF, 1001, LABEL_LEAF, 1),
            (LABEL_LEAF, 2005, LABEL_LEAF, 2),
            (LABEL_LEAF, 1002, LABEL_LEAF, 3),
            (LABEL_LEAF, 1002, LABEL_LEAF, 4),
            (LABEL_LEAF, 1002, LABEL_LEAF, 4),
        ];
        let (mut t, mut o) = (Cloud::new(Channels::ALL), Cloud::new(Channels::ALL));
        for (k, &(tl, ti, pl, pi)) in pts.iter().enumerate() {
            let q = nalgebra::Point3::new(0.0, 0.0, k as f32 * 0.01);
            t.push_full(q, [0; 3], tl, ti).unwrap();
            o.push_full(q, [0; 3], pl, pi).unwrap();
        }
        planner::io::write_ply_file(dir.join("clouds/plant00_truth.ply"), &t).unwrap();
        planner::io::write_ply_file(dir.join("clouds/plant00_organs.ply"), &o).unwrap();
        let mut p = plant("a", 3, 3, 0.5);
        p.clouds = vec![
            "clouds/plant00_truth.ply".into(),
            "clouds/plant00_organs.ply".into(),
        ];
        let node = |petioles: Vec<u32>, leaves: Vec<u32>| NodeOrgans {
            height_m: 0.0,
            petioles,
            leaves,
        };
        p.node_organs = vec![
            node(vec![1], vec![1]),
            node(vec![], vec![2]),
            node(vec![], vec![3, 4]),
        ];
        let mut r = row(1, vec![p]).1;
        r.plants.push(plant("b", 2, 2, 0.5)); // no clouds: skipped
        let report = dir.join("report.json").display().to_string();
        let rows = [(report, r)];
        let got = pool(&rows, 0.85, 0.02, None).unwrap();
        let e = &got.json["node_errors"];
        assert_eq!(e["plants"], 1, "{e}");
        assert_eq!(e["clean"], 0, "exact, but one foreign and one unseen: {e}");
        assert_eq!(e["skipped"], 1, "{e}");
        assert_eq!(
            (&e["predicted"], &e["foreign"], &e["merging"]),
            (&3.into(), &1.into(), &0.into()),
            "{e}"
        );
        assert_eq!(
            (&e["split"], &e["missed_seen"], &e["unseen"]),
            (&0.into(), &0.into(), &1.into()),
            "{e}"
        );
        // `--resegment`: the same labels given as predictions, the organs cloud gone: the same
        // errors (without predictions that plant is now skipped).
        std::fs::remove_file(dir.join("clouds/plant00_organs.ply")).unwrap();
        let skipped = pool(&rows, 0.85, 0.02, None).unwrap();
        assert_eq!(skipped.json["node_errors"]["plants"], 0);
        let pred = (
            pts.iter().map(|p| p.2).collect::<Vec<_>>(),
            pts.iter().map(|p| p.3).collect::<Vec<_>>(),
        );
        let preds: Predictions = vec![vec![Some(pred), None]];
        let again = pool(&rows, 0.85, 0.02, Some(&preds)).unwrap();
        assert_eq!(again.json["node_errors"], got.json["node_errors"]);
        let _ = std::fs::remove_dir_all(&dir);
    }
}
