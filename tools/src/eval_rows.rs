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
use std::path::PathBuf;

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
    let p = pool(&reports, a.eta_sp_th, a.outlier_m)?;
    println!("{}", p.json);
    eprintln!("{}", p.line);
    Ok(())
}

/// Pooled figures: the JSON line and a one-line summary.
pub struct Pooled {
    pub json: serde_json::Value,
    pub line: String,
}

/// Pools the plants with ground truth of `reports` (`(name, report)`).
pub fn pool(
    reports: &[(String, RunReport)],
    eta_sp_th: f64,
    outlier_m: f64,
) -> anyhow::Result<Pooled> {
    let mut with: Vec<(Option<u64>, &PlantReport)> = Vec::new();
    let mut rows = Vec::new();
    for (name, r) in reports {
        let row = AccuracySummary::compute(&r.plants, eta_sp_th);
        rows.push(json!({
            "report": name, "seed": r.seed, "plants": r.plants.len(),
            "nodes_exact_frac": row.as_ref().and_then(|s| s.nodes_exact_frac),
            "median_height_error_m": row.as_ref().and_then(|s| s.median_height_error_m),
        }));
        with.extend(
            r.plants
                .iter()
                .filter(|p| p.truth.is_some())
                .map(|p| (r.seed, p)),
        );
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
         eta_sp >= {} on {} (against max_z of all points: {})",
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
    );
    let json = json!({
        "op": "eval-rows", "rows": reports.len(), "plants": list.len(), "done": done,
        "nodes_exact": nodes_exact, "nodes_abs_error_sum": node_err_sum,
        "leaf_count_exact": leaves_exact, "eta_sp_ok": eta_ok,
        "eta_sp_all_points_ok": eta_all_ok, "eta_sp_th": eta_sp_th,
        "summary": s, "height_outliers": outliers, "per_row": rows,
    });
    Ok(Pooled { json, line })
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
        let p = pool(&rows, 0.85, 0.02).unwrap();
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
        assert!(pool(&[row(3, vec![])], 0.85, 0.02).is_err());
    }
}
