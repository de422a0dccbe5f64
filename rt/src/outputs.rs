//! Run outputs written by `phenobot run`: `report.json` (issue 6 fields), `report.md`, and the
//! accuracy summary against simulated ground truth. (The richer report/figures of `rt::report`
//! plug in here when they land.)

use crate::config::Config;
use crate::logger::LogRecord;
use crate::planner_thread::record::PlantRecord;
use crate::queues::PlantStatus;
use crate::run::RunResult;
use crate::telemetry::Telemetry;
use serde_json::json;
use std::path::Path;

/// Ground-truth comparison of a run (simulation).
#[derive(Clone, Debug, Default, PartialEq, serde::Serialize)]
pub struct Accuracy {
    pub plants: usize,
    pub plants_done: usize,
    pub median_height_err_m: Option<f64>,
    pub nodes_exact_frac: Option<f64>,
    pub leaf_count_exact_frac: Option<f64>,
    /// Point-weighted mean organ label accuracy over the plants.
    pub organ_accuracy: Option<f64>,
    /// Fraction of plants with final eta_sp >= 0.85.
    pub eta_sp_ok_frac: Option<f64>,
    pub height_errors_m: Vec<f64>,
}

fn median(v: &mut [f64]) -> Option<f64> {
    if v.is_empty() {
        return None;
    }
    v.sort_by(f64::total_cmp);
    let n = v.len();
    Some(if n % 2 == 1 {
        v[n / 2]
    } else {
        0.5 * (v[n / 2 - 1] + v[n / 2])
    })
}

/// Compares the records with the ground truth (by marker id).
pub fn accuracy(res: &RunResult) -> Accuracy {
    let mut a = Accuracy {
        plants: res.truth.len(),
        ..Default::default()
    };
    let mut herr = Vec::new();
    let (mut nodes_ok, mut leaves_ok, mut n_seg) = (0usize, 0usize, 0usize);
    let (mut acc_sum, mut acc_w) = (0.0, 0.0);
    let (mut eta_ok, mut n_eta) = (0usize, 0usize);
    for r in &res.records {
        if r.status == PlantStatus::Done {
            a.plants_done += 1;
        }
        let Some(t) = res.truth.iter().find(|t| t.marker_id == r.marker_id) else {
            continue;
        };
        if let Some(h) = r.height_m {
            herr.push((h - t.height_m).abs());
        }
        if let (Some(n), Some(l)) = (r.nodes, r.leaf_count) {
            n_seg += 1;
            nodes_ok += usize::from(n == t.nodes);
            leaves_ok += usize::from(l == t.leaf_count);
        }
        if let Some(o) = r.organ_accuracy {
            acc_sum += o * r.n_global as f64;
            acc_w += r.n_global as f64;
        }
        if let Some(e) = r.eta_sp_final {
            n_eta += 1;
            eta_ok += usize::from(e >= 0.85);
        }
    }
    a.height_errors_m = herr.clone();
    a.median_height_err_m = median(&mut herr);
    if n_seg > 0 {
        a.nodes_exact_frac = Some(nodes_ok as f64 / n_seg as f64);
        a.leaf_count_exact_frac = Some(leaves_ok as f64 / n_seg as f64);
    }
    if acc_w > 0.0 {
        a.organ_accuracy = Some(acc_sum / acc_w);
    }
    if n_eta > 0 {
        a.eta_sp_ok_frac = Some(eta_ok as f64 / n_eta as f64);
    }
    a
}

fn plant_json(r: &PlantRecord, res: &RunResult) -> serde_json::Value {
    let truth = res.truth.iter().find(|t| t.marker_id == r.marker_id);
    let name = res
        .plant_names
        .get(r.plant_name_index as usize)
        .cloned()
        .unwrap_or_else(|| format!("marker_{}", r.marker_id));
    let mut v = json!({
        "id": name,
        "index": r.plant,
        "marker_id": r.marker_id,
        "status": format!("{:?}", r.status),
        "height_m": r.height_m,
        "nodes": r.nodes,
        "leaf_count": r.leaf_count,
        "leaves": r.leaves,
        "petioles": r.petioles,
        "eta_sp_stage1": r.eta_sp_stage1,
        "eta_sp_final": r.eta_sp_final,
        "stem_score_stage1": r.stem_score_stage1,
        "stem_score_final": r.stem_score_final,
        "occlusion_rounds": r.rounds,
        "viewpoints": r.views.len(),
        "stage1_views": r.stage1_views,
        "stage2_views": r.stage2_views,
        "views": r.views,
        "stage1_heights_m": r.stage1_heights_m,
        "t_b_p": r.t_b_p,
        "marker_std_m": r.marker_std_m,
        "phase_ms": r.phase_ms,
        "clouds": r.clouds,
        "organ_accuracy": r.organ_accuracy,
    });
    if let Some(t) = truth {
        v["truth"] = json!({"height_m": t.height_m, "nodes": t.nodes, "leaf_count": t.leaf_count});
    }
    v
}

/// Writes `report.json` and `report.md`; returns a short console summary.
pub fn write_outputs(cfg: &Config, dir: &Path, res: &RunResult) -> std::io::Result<String> {
    let acc = accuracy(res);
    let s = &res.stats;
    let timing = json!({
        "ticks": s.ticks,
        "overruns": s.overruns,
        "skipped_ticks": s.skipped_ticks,
        "work_p50_ns": s.work.percentile_ns(0.5),
        "work_p99_ns": s.work.percentile_ns(0.99),
        "work_p999_ns": s.work.percentile_ns(0.999),
        "work_max_ns": s.work.max_ns(),
        "lateness_p99_ns": s.lateness.percentile_ns(0.99),
        "lateness_max_ns": s.lateness.max_ns(),
        "lateness_counts": s.lateness.counts(),
    });
    let c = &res.counters;
    let report = json!({
        "seed": cfg.sim.seed,
        "clock": if res.virtual_clock { "virtual" } else { "real" },
        "rate_hz": res.rate_hz,
        "mission_s": res.mission_s,
        "wall_s": res.wall_s,
        "rt_setup": res.rt_setup.to_string(),
        "plants": res.records.iter().map(|r| plant_json(r, res)).collect::<Vec<_>>(),
        "organ_accuracy": acc.organ_accuracy,
        "accuracy": acc,
        "timing": timing,
        "faults": {
            "pool_exhausted": res.pool_exhausted,
            "telemetry_dropped": c.telemetry_dropped,
            "safety_refusals": c.safety_refusals,
            "watchdog_trips": c.watchdog_trips,
            "job_queue_full": c.job_queue_full,
            "capture_failures": c.capture_failures,
            "stale_results": c.stale_results,
        },
        "flight_log": {"path": res.log_path.file_name().map(|f| f.to_string_lossy().to_string()), "records": res.log.records, "bytes": res.log.bytes},
    });
    std::fs::write(
        dir.join("report.json"),
        serde_json::to_string_pretty(&report).unwrap_or_default(),
    )?;
    let mut md = String::from("# phenobot run report\n\n");
    md.push_str(&format!(
        "seed {} | clock {} | {} Hz | mission {:.1} s (wall {:.1} s)\n\n",
        cfg.sim.seed,
        if res.virtual_clock { "virtual" } else { "real" },
        res.rate_hz,
        res.mission_s,
        res.wall_s
    ));
    md.push_str("| plant | status | height m (truth) | nodes (truth) | leaves (truth) | eta_sp s1 -> final | views s1/s2 | organ acc |\n|---|---|---|---|---|---|---|---|\n");
    for r in &res.records {
        let t = res.truth.iter().find(|t| t.marker_id == r.marker_id);
        let f = |x: Option<f64>| x.map_or("-".to_string(), |v| format!("{v:.3}"));
        let u = |x: Option<usize>| x.map_or("-".to_string(), |v| v.to_string());
        md.push_str(&format!(
            "| {} | {:?} | {} ({}) | {} ({}) | {} ({}) | {} -> {} | {}/{} | {} |\n",
            r.plant,
            r.status,
            f(r.height_m),
            f(t.map(|t| t.height_m)),
            u(r.nodes),
            u(t.map(|t| t.nodes)),
            u(r.leaf_count),
            u(t.map(|t| t.leaf_count)),
            f(r.eta_sp_stage1),
            f(r.eta_sp_final),
            r.stage1_views,
            r.stage2_views,
            f(r.organ_accuracy),
        ));
    }
    md.push_str(&format!(
        "\nTick work p99.9 {:.1} us (max {:.1} us), lateness p99 {:.1} us, overruns {}, ticks {}\n",
        s.work.percentile_ns(0.999) as f64 / 1e3,
        s.work.max_ns() as f64 / 1e3,
        s.lateness.percentile_ns(0.99) as f64 / 1e3,
        s.overruns,
        s.ticks
    ));
    std::fs::write(dir.join("report.md"), md)?;
    Ok(format!(
        "done: {}/{} plants ok | median height error {} | nodes exact {} | organ labels {} | eta_sp>=0.85 {} | tick work p99.9 {:.1} us | report {}",
        acc.plants_done,
        res.records.len(),
        acc.median_height_err_m.map_or("-".into(), |v| format!("{:.1} mm", v * 1e3)),
        acc.nodes_exact_frac.map_or("-".into(), |v| format!("{:.0}%", v * 100.0)),
        acc.organ_accuracy.map_or("-".into(), |v| format!("{:.1}%", v * 100.0)),
        acc.eta_sp_ok_frac.map_or("-".into(), |v| format!("{:.0}%", v * 100.0)),
        s.work.percentile_ns(0.999) as f64 / 1e3,
        dir.join("report.json").display()
    ))
}

/// A summary of a flight log (`phenobot replay`).
pub fn log_summary(recs: &[LogRecord]) -> String {
    let mut n_phase = 0;
    let mut plants = std::collections::BTreeSet::new();
    let mut heights = 0;
    let mut jobs = 0;
    let mut config = false;
    let mut markers = 0;
    let mut first_markers = String::new();
    for r in recs {
        match r {
            LogRecord::Config(_) => config = true,
            LogRecord::Telemetry(Telemetry::Phase { plant, .. }) => {
                n_phase += 1;
                if let Some(p) = plant {
                    plants.insert(*p);
                }
            }
            LogRecord::Telemetry(Telemetry::Height { .. }) => heights += 1,
            LogRecord::Telemetry(Telemetry::Job { .. }) => jobs += 1,
            LogRecord::Telemetry(Telemetry::Joint { t, q_rad, .. })
                if (t.as_secs_f64() - 5.0).abs() < 0.01 =>
            {
                first_markers.push_str(&format!(
                    "\n  joints at {:.2} s: {:?}",
                    t.as_secs_f64(),
                    q_rad.map(f64::to_degrees)
                ));
            }
            LogRecord::Telemetry(Telemetry::Marker { t, id, t_b_m, .. }) => {
                markers += 1;
                if markers <= 12 {
                    first_markers.push_str(&format!(
                        "\n  marker {id} at {:.2} s: T_B_M xyz = [{:.3}, {:.3}, {:.3}]",
                        t.as_secs_f64(),
                        t_b_m[0],
                        t_b_m[1],
                        t_b_m[2]
                    ));
                }
            }
            _ => {}
        }
    }
    format!(
        "{} records (config first: {config}) | {n_phase} phase events | {} plants | {heights} height records | {jobs} planner jobs | {markers} marker detections{first_markers}",
        recs.len(),
        plants.len()
    )
}
