//! Building report types from what the run produced: the planner thread's per-plant
//! [`PlantRecord`], simulation truth, and the flight log's tick histograms.

use super::types::*;
use crate::flightlog::{HistogramRecord, TickHistograms};
use crate::planner_thread::record::PlantRecord;
use crate::queues::{PlantStatus, Stage};

impl From<PlantStatus> for PlantOutcome {
    fn from(s: PlantStatus) -> Self {
        match s {
            PlantStatus::Done => PlantOutcome::Done,
            PlantStatus::NoMarker => PlantOutcome::NoMarker,
            PlantStatus::MarkerUnstable => PlantOutcome::MarkerUnstable,
            PlantStatus::IkFailure => PlantOutcome::IkFailure,
            PlantStatus::EmptyClouds => PlantOutcome::EmptyClouds,
            PlantStatus::PlannerBudget => PlantOutcome::PlannerBudget,
            PlantStatus::DriverFault => PlantOutcome::DriverFault,
            PlantStatus::Aborted => PlantOutcome::Aborted,
            PlantStatus::NotSeen => PlantOutcome::NotSeen,
            PlantStatus::PlannerFault => PlantOutcome::PlannerFault,
            PlantStatus::WorkerLost => PlantOutcome::WorkerLost,
        }
    }
}

fn organ(o: &crate::planner_thread::record::Organ, with_b: bool) -> OrganReport {
    OrganReport {
        centroid_p_m: o.centroid_p_m,
        centroid_b_m: with_b.then_some(o.centroid_b_m),
        points: o.points,
        extent_m: o.extent_m,
    }
}

fn zhist(h: &planner::plant::StemHistogram) -> ZHistogram {
    ZHistogram {
        z0_m: h.z0_m,
        bin_m: h.bin_width_m,
        counts: h.counts.clone(),
    }
}

impl PlantReport {
    /// Report of one plant from the planner thread's record. `id` is the plant name (registry
    /// or simulated slot); `truth` is the simulation ground truth when known.
    pub fn from_record(rec: &PlantRecord, id: &str, truth: Option<Truth>) -> PlantReport {
        let mut r = PlantReport::new(id, u32::from(rec.plant), rec.marker_id, rec.status.into());
        if rec.status == PlantStatus::Done && rec.height_m.is_some() && rec.nodes.is_none() {
            r.status = PlantOutcome::Incomplete;
            r.status_detail = "no segmentation result".into();
        } else if rec.status == PlantStatus::PlannerFault && !rec.planner_faults.is_empty() {
            r.status_detail = format!("planner job panicked: {}", rec.planner_faults.join("; "));
        } else if rec.status != PlantStatus::Done {
            r.status_detail = format!("{:?}", rec.status);
        }
        r.height_m = rec.height_m;
        r.nodes = rec.nodes.map(|n| n as u32);
        r.leaf_count = rec.leaf_count.map(|n| n as u32);
        r.neighbour_leaves = rec.neighbour_leaves.map(|n| n as u32);
        let with_b = rec.t_b_p.is_some();
        r.leaves = rec.leaves.iter().map(|o| organ(o, with_b)).collect();
        r.petioles = rec.petioles.iter().map(|o| organ(o, with_b)).collect();
        r.node_organs = rec.node_organs.clone();
        r.eta_sp_stage1 = rec.eta_sp_stage1;
        r.eta_sp_final = rec.eta_sp_final;
        r.eta_sp_final_all_points = rec.eta_sp_final_all_points;
        r.stem_score_before = rec.stem_score_stage1;
        r.stem_score_after = rec.stem_score_final;
        r.d_adj_m = rec.rounds.last().map(|o| o.d_adj_m);
        r.t_b_p = rec.t_b_p;
        r.marker_std_m = (rec.marker_samples > 0).then_some(rec.marker_std_m);
        r.stage1 = rec
            .stage1_heights_m
            .iter()
            .enumerate()
            .map(|(i, h)| HeadOnSample {
                view: i as u16,
                view_h_m: rec.head_on_h_m.get(i).copied().unwrap_or(f64::NAN),
                height_m: *h,
            })
            .collect();
        for o in &rec.rounds {
            for reg in &o.regions_m {
                let relevant = o
                    .relevant_m
                    .iter()
                    .any(|x| (x[0] - reg[0]).abs() < 1e-9 && (x[1] - reg[1]).abs() < 1e-9);
                r.occluded_regions.push(RegionReport {
                    round: o.round,
                    z_lo_m: reg[0],
                    z_hi_m: reg[1],
                    relevant,
                });
            }
        }
        r.stem_hist_before = rec
            .rounds
            .first()
            .and_then(|o| o.histogram.as_ref())
            .map(zhist);
        r.stem_hist_after = if rec.rounds.len() > 1 {
            rec.rounds
                .last()
                .and_then(|o| o.histogram.as_ref())
                .map(zhist)
        } else {
            None
        };
        r.viewpoints = rec
            .views
            .iter()
            .map(|v| ViewpointReport {
                stage: match v.stage {
                    Stage::Stage1 => 1,
                    Stage::Stage2 => 2,
                    Stage::Overhead => 3,
                },
                round: None,
                index: v.index,
                region_m: v.region_m,
                camera_p_m: [v.t_p_c[0], v.t_p_c[1], v.t_p_c[2]],
                blocking_index: v.blocking_index.map(f64::from),
                points: u64::from(v.n_filtered),
            })
            .collect();
        r.phase_ms = rec
            .phase_ms
            .iter()
            .map(|(k, v)| (k.clone(), *v as f64))
            .collect();
        r.clouds = rec.clouds.clone();
        r.organ_accuracy = rec.organ_accuracy;
        r.approach = rec.approach.map(|a| ApproachReport {
            petiole: a.petiole.map_or(u32::MAX, u32::from),
            target_b_m: a.target_b_m,
            reached: a.outcome == crate::queues::ApproachOutcome::Reached,
            detail: format!("{:?}", a.outcome),
        });
        r.empty_frames = u32::from(rec.empty_frames);
        r.budget_exhausted = rec.budget_exhausted.clone();
        r.planner_faults = rec.planner_faults.clone();
        if r.status == PlantOutcome::Done && rec.empty_frames > 0 {
            // Issue 7 scenario 8: stage 1 ended on the §3.14 empty-cloud rule because the
            // camera delivered nothing; the results cover only what was seen.
            r.status = PlantOutcome::Incomplete;
            r.status_detail = format!(
                "the camera delivered {} empty frame(s); results cover the views before them",
                rec.empty_frames
            );
        }
        r.truth = truth.map(|t| Truth {
            nodes_seen: rec.nodes_seen.or(t.nodes_seen),
            ..t
        });
        r
    }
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

fn frac(num: usize, den: usize) -> Option<f64> {
    (den > 0).then(|| num as f64 / den as f64)
}

impl AccuracySummary {
    /// Accuracy over the plants with ground truth; `None` when no plant has truth.
    /// A plant without a result (e.g. no height) counts as wrong for the fractions.
    pub fn compute(plants: &[PlantReport], eta_sp_th: f64) -> Option<AccuracySummary> {
        let with: Vec<&PlantReport> = plants.iter().filter(|p| p.truth.is_some()).collect();
        if with.is_empty() {
            return None;
        }
        let mut herr: Vec<f64> = Vec::new();
        let (mut nodes_ok, mut leaves_ok, mut eta_ok, mut eta_all_ok) = (0, 0, 0, 0);
        let mut acc = Vec::new();
        let mut node_err = Vec::new();
        // Plants with `truth.nodes_seen` known, those whose every node was seen, and the exact
        // counts among the latter.
        let (mut seen_known, mut all_seen, mut all_seen_ok) = (0, 0, 0);
        for p in &with {
            let t = p.truth.as_ref().unwrap_or_else(|| unreachable!());
            if let Some(h) = p.height_m {
                herr.push((h - t.height_m).abs());
            }
            if p.nodes == Some(t.nodes) {
                nodes_ok += 1;
            }
            if let Some(seen) = t.nodes_seen {
                seen_known += 1;
                if seen >= t.nodes {
                    all_seen += 1;
                    all_seen_ok += usize::from(p.nodes == Some(t.nodes));
                }
            }
            if let Some(k) = p.nodes {
                node_err.push(k.abs_diff(t.nodes) as f64);
            }
            if p.leaf_count == Some(t.leaf_count) {
                leaves_ok += 1;
            }
            if p.eta_sp_final.is_some_and(|e| e >= eta_sp_th) {
                eta_ok += 1;
            }
            if p.eta_sp_final_all_points.is_some_and(|e| e >= eta_sp_th) {
                eta_all_ok += 1;
            }
            if let Some(a) = p.organ_accuracy {
                acc.push(a);
            }
        }
        let n = with.len();
        let max_err = herr
            .iter()
            .copied()
            .fold(None, |m: Option<f64>, x| Some(m.map_or(x, |m| m.max(x))));
        Some(AccuracySummary {
            plants_with_truth: n as u32,
            median_height_error_m: median(&mut herr),
            max_height_error_m: max_err,
            nodes_exact_frac: frac(nodes_ok, n),
            nodes_abs_error_mean: (!node_err.is_empty())
                .then(|| node_err.iter().sum::<f64>() / node_err.len() as f64),
            nodes_all_seen_frac: frac(all_seen, seen_known),
            nodes_exact_all_seen_frac: frac(all_seen_ok, all_seen),
            leaf_count_exact_frac: frac(leaves_ok, n),
            organ_accuracy_mean: (!acc.is_empty())
                .then(|| acc.iter().sum::<f64>() / acc.len() as f64),
            eta_sp_ok_frac: frac(eta_ok, n),
            eta_sp_all_points_ok_frac: frac(eta_all_ok, n),
        })
    }
}

fn us(ns: u64) -> f64 {
    ns as f64 / 1e3
}

impl TimingReport {
    pub fn from_histograms(t: &TickHistograms) -> TimingReport {
        let l = &t.lateness;
        let w = &t.work;
        TimingReport {
            rate_hz: t.rate_hz,
            ticks: t.ticks,
            overruns: t.overruns,
            skipped: t.skipped,
            lateness_p50_us: us(l.percentile_ns(0.5)),
            lateness_p99_us: us(l.percentile_ns(0.99)),
            lateness_p999_us: us(l.percentile_ns(0.999)),
            lateness_max_us: us(l.max_ns),
            work_p50_us: us(w.percentile_ns(0.5)),
            work_p99_us: us(w.percentile_ns(0.99)),
            work_p999_us: us(w.percentile_ns(0.999)),
            work_max_us: us(w.max_ns),
            work_cpu_p99_us: (t.work_cpu.n > 0).then(|| us(t.work_cpu.percentile_ns(0.99))),
            work_cpu_p999_us: (t.work_cpu.n > 0).then(|| us(t.work_cpu.percentile_ns(0.999))),
            work_cpu_max_us: (t.work_cpu.n > 0).then(|| us(t.work_cpu.max_ns)),
            bare_sleep_p99_us: t
                .bare_sleep
                .as_ref()
                .map(|b: &HistogramRecord| us(b.percentile_ns(0.99))),
            canary_p99_us: t
                .bare_sleep_concurrent
                .as_ref()
                .map(|b: &HistogramRecord| us(b.percentile_ns(0.99))),
            slowest_ticks: Vec::new(),
        }
    }

    /// [`Self::from_histograms`] with the run's costliest ticks.
    pub fn with_slow_ticks(mut self, s: &crate::flightlog::SlowTicksRecord) -> TimingReport {
        self.slowest_ticks = s.ticks.iter().map(SlowTickReport::from).collect();
        self
    }
}

impl From<&crate::flightlog::SlowTickEntry> for SlowTickReport {
    fn from(t: &crate::flightlog::SlowTickEntry) -> Self {
        let name =
            |p: Option<crate::mission::phase::Phase>| p.map_or("?", |p| p.name()).to_string();
        SlowTickReport {
            index: t.index,
            at_s: t.at.as_secs_f64(),
            work_us: t.work.as_nanos() as f64 / 1e3,
            work_cpu_us: t.work_cpu.map(|c| c.as_nanos() as f64 / 1e3),
            phase_before: name(t.phase_before),
            phase_after: name(t.phase_after),
        }
    }
}
