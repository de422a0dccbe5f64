//! The per-run report schema (`report.json`; issue 6 "Flight log and outputs", ALGORITHMS.md
//! §3.16). Field names are the JSON keys. Also stored in the flight log (postcard), so: no
//! `skip_serializing_if` / `flatten`; absent values are `null`.

use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;

/// How a plant ended (JSON: `"done"`, `"no_marker"`, ...).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum PlantOutcome {
    /// Phenotyped completely.
    Done,
    /// Phenotyped, but a stage stopped early (e.g. empty frames): results are partial.
    Incomplete,
    /// Sweep ended without the marker (§3.13 step 2).
    NoMarker,
    /// Marker averaging std above the limit after the retries (§3.13).
    MarkerUnstable,
    /// No IK solution for a required pose.
    IkFailure,
    /// No usable points at all.
    EmptyClouds,
    /// A planner job ran out of budget with an unusable result.
    PlannerBudget,
    /// Arm / UGV / camera fault or a watchdog.
    DriverFault,
    /// The mission ended (time limit / end-mission policy) while the plant was in progress.
    Aborted,
    /// Registered, but its board was never detected on the drive along the row.
    NotSeen,
    /// A planner job of this plant panicked (`planner_faults` says which and why); what was
    /// measured before is kept.
    PlannerFault,
    /// A worker thread died while the plant was measured; the run ended (`ended: "worker_lost"`).
    WorkerLost,
}

impl PlantOutcome {
    pub fn as_str(self) -> &'static str {
        match self {
            PlantOutcome::Done => "done",
            PlantOutcome::Incomplete => "incomplete",
            PlantOutcome::NoMarker => "no_marker",
            PlantOutcome::MarkerUnstable => "marker_unstable",
            PlantOutcome::IkFailure => "ik_failure",
            PlantOutcome::EmptyClouds => "empty_clouds",
            PlantOutcome::PlannerBudget => "planner_budget",
            PlantOutcome::DriverFault => "driver_fault",
            PlantOutcome::Aborted => "aborted",
            PlantOutcome::NotSeen => "not_seen",
            PlantOutcome::PlannerFault => "planner_fault",
            PlantOutcome::WorkerLost => "worker_lost",
        }
    }
}

/// A segmented organ cluster (leaf or petiole), §3.12.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct OrganReport {
    /// Centroid in the plant frame `{P_i}`.
    pub centroid_p_m: [f64; 3],
    /// Centroid in the arm base frame `{B}` (null when `T_B_P` is unknown).
    pub centroid_b_m: Option<[f64; 3]>,
    pub points: u64,
    /// Axis-aligned extent in `{P_i}`.
    pub extent_m: [f64; 3],
}

/// One Stage-1 head-on viewpoint (§3.14).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct HeadOnSample {
    pub view: u16,
    /// Nominal viewpoint height `h[i]` in `{P_i}` (Eq 6.9).
    pub view_h_m: f64,
    /// Plant height of `P_global` after merging this view (Eq 6.20).
    pub height_m: f64,
}

/// One occluded stem region `[z_lo, z_hi]` in `{P_i}` found in a round (§3.9, §3.15).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct RegionReport {
    pub round: u8,
    pub z_lo_m: f64,
    pub z_hi_m: f64,
    /// Passed the relevance filter (re-planned).
    pub relevant: bool,
}

/// One viewpoint the arm visited.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ViewpointReport {
    /// 1 = head-on (§3.14), 2 = occlusion-driven (§3.15).
    pub stage: u8,
    /// Stage-2 round when known.
    pub round: Option<u8>,
    pub index: u16,
    /// Stage 2: the occluded region `[z_lo, z_hi]` in `{P_i}` this view was planned for.
    pub region_m: Option<[f64; 2]>,
    /// Camera position in `{P_i}`.
    pub camera_p_m: [f64; 3],
    /// Blocking index of the optimizer (§3.11), stage 2 only.
    pub blocking_index: Option<f64>,
    /// Filtered points this view contributed.
    pub points: u64,
}

/// Stem z-histogram of an occlusion check (§3.9): bins of `bin_m` from `z0_m`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ZHistogram {
    pub z0_m: f64,
    pub bin_m: f64,
    pub counts: Vec<u32>,
}

/// Simulation ground truth of one plant.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Truth {
    pub height_m: f64,
    pub nodes: u32,
    pub leaf_count: u32,
    /// True nodes with at least one petiole or leaf point in the merged cloud: the most any
    /// node count from the scans can find (the rest were never in view).
    #[serde(default)]
    pub nodes_seen: Option<u32>,
}

/// The optional downstream petiole approach (§7 "petiole cut trajectory").
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ApproachReport {
    pub petiole: u32,
    /// Touch / cut pose target in `{B}`.
    pub target_b_m: [f64; 3],
    pub reached: bool,
    pub detail: String,
}

/// Everything reported about one plant.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct PlantReport {
    /// Plant name from the marker registry (or the simulated slot name).
    pub id: String,
    /// Order in the run (0-based).
    pub index: u32,
    pub marker_id: u32,
    pub status: PlantOutcome,
    /// Why the status is not `done` (empty when done).
    pub status_detail: String,
    /// Final plant height (Eq 6.20 on the final cloud).
    pub height_m: Option<f64>,
    /// Node count (petiole cluster count, the §3.12 proxy).
    pub nodes: Option<u32>,
    pub leaf_count: Option<u32>,
    /// Leaf clusters in the cloud judged to be neighbouring plants' and not counted
    /// (`planner.segmentation.neighbour_stems_xy_m`).
    pub neighbour_leaves: Option<u32>,
    pub leaves: Vec<OrganReport>,
    pub petioles: Vec<OrganReport>,
    /// One entry per counted node, bottom up: its height in `{P_i}` (`height_m`: the lowest
    /// stem attachment of its clusters, else their lowest centroid) and its organ clusters as
    /// 1-based positions in `petioles` / `leaves` (the instance ids of the `organs` cloud).
    #[serde(default)]
    pub node_organs: Vec<planner::plant::segment::NodeOrgans>,
    /// Stem/plant height ratio at the first occlusion check (after Stage 1).
    pub eta_sp_stage1: Option<f64>,
    /// Stem/plant height ratio after Stage 2, the plant height being its own top (the
    /// reported `height_m`'s points: leaves set aside as a neighbour's excluded).
    pub eta_sp_final: Option<f64>,
    /// The same ratio as SEA computes it (Eq 5.18): `h_plant = max_z(P_global)`, a
    /// neighbour's leaf reaching over this plant's top included.
    pub eta_sp_final_all_points: Option<f64>,
    /// Stem score (Eq 5.16) before and after Stage 2.
    pub stem_score_before: Option<f64>,
    pub stem_score_after: Option<f64>,
    /// Accepted SEA neighbour radius `d_adj` of the final check.
    pub d_adj_m: Option<f64>,
    /// `T_B_P` as `[x, y, z, qx, qy, qz, qw]`.
    pub t_b_p: Option<[f64; 7]>,
    /// Per-axis std of the averaged marker positions (§3.13).
    pub marker_std_m: Option<[f64; 3]>,
    pub stage1: Vec<HeadOnSample>,
    pub occluded_regions: Vec<RegionReport>,
    pub viewpoints: Vec<ViewpointReport>,
    pub stem_hist_before: Option<ZHistogram>,
    pub stem_hist_after: Option<ZHistogram>,
    /// Mission-clock milliseconds per phase group (`drive`, `localization`, `stage1`, ...).
    pub phase_ms: BTreeMap<String, f64>,
    /// Cloud files (relative to the run folder): merged, stem, organ-labelled.
    pub clouds: Vec<String>,
    pub approach: Option<ApproachReport>,
    /// Simulation only.
    pub truth: Option<Truth>,
    /// Fraction of points with the correct organ label (simulation only).
    pub organ_accuracy: Option<f64>,
    /// Frames the camera delivered empty (a camera fault; the plant is then `incomplete`).
    pub empty_frames: u32,
    /// Planner jobs that stopped at their budget (their best-so-far result was used).
    pub budget_exhausted: Vec<String>,
    /// Planner jobs of this plant that panicked: `"<job kind>: <panic message>"`.
    #[serde(default)]
    pub planner_faults: Vec<String>,
}

impl PlantReport {
    /// An empty report for a plant (status filled in by the caller).
    pub fn new(id: impl Into<String>, index: u32, marker_id: u32, status: PlantOutcome) -> Self {
        PlantReport {
            id: id.into(),
            index,
            marker_id,
            status,
            status_detail: String::new(),
            height_m: None,
            nodes: None,
            leaf_count: None,
            neighbour_leaves: None,
            leaves: Vec::new(),
            petioles: Vec::new(),
            node_organs: Vec::new(),
            eta_sp_stage1: None,
            eta_sp_final: None,
            eta_sp_final_all_points: None,
            stem_score_before: None,
            stem_score_after: None,
            d_adj_m: None,
            t_b_p: None,
            marker_std_m: None,
            stage1: Vec::new(),
            occluded_regions: Vec::new(),
            viewpoints: Vec::new(),
            stem_hist_before: None,
            stem_hist_after: None,
            phase_ms: BTreeMap::new(),
            clouds: Vec::new(),
            approach: None,
            truth: None,
            organ_accuracy: None,
            empty_frames: 0,
            budget_exhausted: Vec::new(),
            planner_faults: Vec::new(),
        }
    }
}

/// Accuracy against simulation ground truth over the plants that have it (issue 6 criteria).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct AccuracySummary {
    pub plants_with_truth: u32,
    pub median_height_error_m: Option<f64>,
    pub max_height_error_m: Option<f64>,
    /// Fraction of plants with exactly the true node count.
    pub nodes_exact_frac: Option<f64>,
    /// Mean `|nodes - truth|` over the plants with a node count (how far off the misses are).
    #[serde(default)]
    pub nodes_abs_error_mean: Option<f64>,
    /// Fraction of plants whose every true node was seen (`truth.nodes_seen == truth.nodes`):
    /// the bound on `nodes_exact_frac` set by what the viewpoints saw.
    #[serde(default)]
    pub nodes_all_seen_frac: Option<f64>,
    /// `nodes_exact_frac` over the plants whose every true node was seen (segmentation alone).
    #[serde(default)]
    pub nodes_exact_all_seen_frac: Option<f64>,
    pub leaf_count_exact_frac: Option<f64>,
    pub organ_accuracy_mean: Option<f64>,
    /// Fraction of plants with `eta_sp_final >= eta_sp_th`.
    pub eta_sp_ok_frac: Option<f64>,
    /// Fraction of plants with `eta_sp_final_all_points >= eta_sp_th` (plant height
    /// `max_z(P_global)`, neighbours' leaves included).
    #[serde(default)]
    pub eta_sp_all_points_ok_frac: Option<f64>,
}

/// Tick timing figures for the report (from the flight log's histograms).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct TimingReport {
    pub rate_hz: u32,
    pub ticks: u64,
    pub overruns: u64,
    pub skipped: u64,
    pub lateness_p50_us: f64,
    pub lateness_p99_us: f64,
    pub lateness_p999_us: f64,
    pub lateness_max_us: f64,
    pub work_p50_us: f64,
    pub work_p99_us: f64,
    pub work_p999_us: f64,
    pub work_max_us: f64,
    /// Tick work as rt-thread CPU time (no preemption), p99 / p99.9 / max; `None` if not measured.
    pub work_cpu_p99_us: Option<f64>,
    pub work_cpu_p999_us: Option<f64>,
    pub work_cpu_max_us: Option<f64>,
    /// Bare sleep loop before the mission, lateness p99.
    pub bare_sleep_p99_us: Option<f64>,
    /// Sleep canary beside the rt thread during the mission, lateness p99.
    pub canary_p99_us: Option<f64>,
    /// The costliest ticks (rt-thread CPU time, else wall), costliest first, with the mission
    /// phase they ran in (`crate::exec::SlowTicks`).
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub slowest_ticks: Vec<SlowTickReport>,
}

/// One of [`TimingReport::slowest_ticks`].
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct SlowTickReport {
    pub index: u64,
    /// When the tick ran, s on the process clock.
    pub at_s: f64,
    pub work_us: f64,
    pub work_cpu_us: Option<f64>,
    /// Mission phase before the tick and after it (the same when it did not change).
    pub phase_before: String,
    pub phase_after: String,
}

impl SlowTickReport {
    /// `stage2_move`, or `stage2_merge -> stage2_rank` for a tick that changed phase.
    pub fn phase_label(&self) -> String {
        if self.phase_before == self.phase_after {
            self.phase_before.clone()
        } else {
            format!("{} -> {}", self.phase_before, self.phase_after)
        }
    }
}

/// The whole `report.json`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct RunReport {
    pub version: String,
    pub hal: String,
    pub clock: String,
    pub seed: Option<u64>,
    pub plants: Vec<PlantReport>,
    pub accuracy: Option<AccuracySummary>,
    pub timing: Option<TimingReport>,
    /// Every counted fault of the run: the mission's counters and, named `driver.counter`, the
    /// drivers' own ([`split_driver_counters`]).
    pub faults: BTreeMap<String, u64>,
    /// How the mission ended.
    pub ended: String,
}

/// `(mission, driver)` entries of a run's `faults` map: the mission's counters are faults;
/// `driver.counter` entries are each driver's own counters, which also count activity (frames,
/// polls) and hold gauges (`*_last`, `*_max`). For listings that keep the two apart.
pub fn split_driver_counters(faults: &BTreeMap<String, u64>) -> (CounterList<'_>, CounterList<'_>) {
    faults.iter().partition(|(k, _)| !k.contains('.'))
}

/// Named counters borrowed from a run's `faults` map.
pub type CounterList<'a> = Vec<(&'a String, &'a u64)>;
