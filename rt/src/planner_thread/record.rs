//! The per-plant record the planner thread hands to the report collector (ALGORITHMS.md §3.16;
//! issue 6 `report.json` fields), and the PLY clouds it writes (merged, stem, organ-labelled).

use crate::mission::phase::{GROUP_NAMES, N_GROUPS};
use crate::queues::{PlantStatus, PlantSummary, Stage};
use nalgebra::Isometry3;
use planner::plant::{AnalyzeReport, StemHistogram, LABEL_LEAF, LABEL_PETIOLE, LABEL_STEM};
use planner::{Channels, Cloud};
use std::collections::BTreeMap;
use std::path::Path;

/// Pose as `[x, y, z, qx, qy, qz, qw]`.
pub fn pose(t: &Isometry3<f64>) -> [f64; 7] {
    crate::telemetry::pose7(t)
}

/// One visited viewpoint.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct ViewRecord {
    pub stage: Stage,
    pub index: u16,
    /// Stage 2: the region `[h_l, h_u]` this view was planned for.
    pub region_m: Option<[f64; 2]>,
    /// Stage 2: blocking index (§3.11).
    pub blocking_index: Option<u32>,
    /// Camera pose in `{P}`.
    pub t_p_c: [f64; 7],
    pub n_frame: u32,
    pub n_filtered: u32,
    /// `P_global` height after merging this view (Eq 6.20).
    pub height_after_m: f64,
    pub rmsd_m: f64,
}

/// One occlusion check (§3.9) of §3.15's loop.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct OcclusionRound {
    pub round: u8,
    pub accepted: bool,
    pub eta_sp: f64,
    pub stem_score: f64,
    pub d_adj_m: f64,
    pub regions_m: Vec<[f64; 2]>,
    pub relevant_m: Vec<[f64; 2]>,
    pub histogram: Option<StemHistogram>,
    pub n_global: usize,
}

/// An organ cluster (leaf / petiole).
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Organ {
    pub instance: u32,
    pub points: u64,
    pub centroid_p_m: [f64; 3],
    pub centroid_b_m: [f64; 3],
    pub extent_m: [f64; 3],
}

/// Everything reported about one plant.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct PlantRecord {
    pub plant: u16,
    pub marker_id: u32,
    pub plant_name_index: u16,
    pub status: PlantStatus,
    pub t_b_p: Option<[f64; 7]>,
    pub marker_std_m: [f64; 3],
    pub marker_samples: u16,
    pub height_m: Option<f64>,
    /// Stage-1 height series (Eq 6.20 after each head-on view) and the nominal view heights.
    pub stage1_heights_m: Vec<f64>,
    pub head_on_h_m: Vec<f64>,
    pub nodes: Option<usize>,
    pub leaf_count: Option<usize>,
    /// Leaf clusters in the cloud judged to be neighbouring plants' (not counted).
    pub neighbour_leaves: Option<usize>,
    pub leaves: Vec<Organ>,
    pub petioles: Vec<Organ>,
    /// The organ clusters of each counted node (`Organs` node rule), height in `{P_i}`.
    pub node_organs: Vec<planner::plant::segment::NodeOrgans>,
    pub eta_sp_stage1: Option<f64>,
    /// After Stage 2, against the plant's own top ([`planner::plant::pipeline::StemSummary::eta_sp_own`];
    /// `eta_sp_final_all_points` when there is no own extent or no segmentation).
    pub eta_sp_final: Option<f64>,
    /// After Stage 2, Eq 5.18 as SEA computes it: `h_plant = max_z(P)` over every point of
    /// `P_global`, neighbours' leaves included.
    pub eta_sp_final_all_points: Option<f64>,
    pub stem_score_stage1: Option<f64>,
    pub stem_score_final: Option<f64>,
    pub rounds: Vec<OcclusionRound>,
    pub views: Vec<ViewRecord>,
    pub stage1_views: u16,
    pub stage2_views: u16,
    pub phase_ms: BTreeMap<String, u64>,
    pub started_s: f64,
    pub ended_s: f64,
    pub n_global: usize,
    /// Fraction of `P_global` points whose predicted organ label equals the ground-truth label
    /// carried by the frames (simulation only).
    pub organ_accuracy: Option<f64>,
    /// True nodes of this plant that put at least one petiole or leaf point into `P_global`
    /// ([`visible_true_nodes`], simulation only): no node count from the scanned cloud can
    /// reach the true count when this is below it.
    #[serde(default)]
    pub nodes_seen: Option<u32>,
    /// Cloud files written (relative to the run folder).
    pub clouds: Vec<String>,
    /// Frames the camera delivered with no points at all (a camera fault, not the §3.14
    /// "nothing above the plant" case, which has raw points but an empty filtered cloud).
    pub empty_frames: u16,
    /// Planner jobs of this plant that stopped at their budget (kind names, in order); the
    /// mission used their best-so-far results.
    pub budget_exhausted: Vec<String>,
    /// Planner jobs of this plant that panicked (`"<kind>: <message>"`, caught on the planner
    /// thread).
    pub planner_faults: Vec<String>,
    /// The petiole approach, when enabled and attempted.
    pub approach: Option<crate::queues::ApproachSummary>,
}

/// Borrowed view of a finished workspace.
pub struct WorkspaceView<'a> {
    pub marker_id: u32,
    pub t_b_p: &'a Isometry3<f64>,
    pub global: &'a Cloud,
    pub heights: &'a [f64],
    pub head_on_h: Vec<f64>,
    pub views: &'a [ViewRecord],
    pub rounds: &'a [OcclusionRound],
    pub seg: Option<&'a AnalyzeReport>,
    pub empty_frames: u16,
    pub budget_exhausted: &'a [String],
}

fn organ(o: &planner::plant::pipeline::OrganSummary, t_b_p: &Isometry3<f64>) -> Organ {
    let c = o.centroid_m;
    let b = t_b_p * nalgebra::Point3::new(c[0], c[1], c[2]);
    Organ {
        instance: o.instance,
        points: o.points,
        centroid_p_m: c,
        centroid_b_m: [b.x, b.y, b.z],
        extent_m: o.extent_m,
    }
}

/// Ground-truth class (sim label channel) mapped to the planner's label set (fruit -> other).
fn gt_class(l: u8) -> u8 {
    match l {
        LABEL_STEM | LABEL_PETIOLE | LABEL_LEAF => l,
        _ => 0,
    }
}

/// The plant a cloud carrying simulation truth (`label` and `instance` columns, instance ids
/// `(plant + 1) * 1000 + organ` as `hal::sim::PointTruth::instance_id`) is of: `plant + 1` of
/// the owner of most true stem points (the lowest on a tie); `None` without stem truth.
pub fn own_plant(labels: &[u8], instances: &[u32]) -> Option<u32> {
    let mut stem_owner: BTreeMap<u32, u64> = BTreeMap::new();
    for (l, t) in labels.iter().zip(instances) {
        if *l == LABEL_STEM && *t != 0 {
            *stem_owner.entry(t / 1000).or_default() += 1;
        }
    }
    stem_owner
        .iter()
        .max_by_key(|e| (*e.1, std::cmp::Reverse(*e.0)))
        .map(|e| *e.0)
}

/// Ground-truth nodes visible in a cloud carrying simulation truth ([`own_plant`]): a node of
/// the plant is visible when its petiole or its leaf has at least one point. `None` without
/// stem truth.
pub fn visible_true_nodes(labels: &[u8], instances: &[u32]) -> Option<u32> {
    let own = own_plant(labels, instances)?;
    let nodes: std::collections::BTreeSet<u32> = labels
        .iter()
        .zip(instances)
        .filter(|(l, t)| matches!(**l, LABEL_PETIOLE | LABEL_LEAF) && **t / 1000 == own)
        .map(|(_, t)| t % 1000)
        .collect();
    Some(nodes.len() as u32)
}

/// Builds the record and writes the clouds.
pub fn build(
    s: PlantSummary,
    ws: Option<WorkspaceView>,
    out_dir: Option<&Path>,
    write_clouds: bool,
    ground_truth_labels: bool,
) -> PlantRecord {
    let mut phase_ms = BTreeMap::new();
    for (i, name) in GROUP_NAMES.iter().enumerate().take(N_GROUPS) {
        phase_ms.insert(name.to_string(), s.phase_ms[i]);
    }
    let mut rec = PlantRecord {
        plant: s.plant,
        marker_id: s.marker_id,
        plant_name_index: s.plant_name_index,
        status: s.status,
        t_b_p: s.t_b_p.as_ref().map(pose),
        marker_std_m: s.marker_std_m,
        marker_samples: s.marker_samples,
        height_m: None,
        stage1_heights_m: Vec::new(),
        head_on_h_m: Vec::new(),
        nodes: None,
        leaf_count: None,
        neighbour_leaves: None,
        leaves: Vec::new(),
        petioles: Vec::new(),
        node_organs: Vec::new(),
        eta_sp_stage1: None,
        eta_sp_final: None,
        eta_sp_final_all_points: None,
        stem_score_stage1: None,
        stem_score_final: None,
        rounds: Vec::new(),
        views: Vec::new(),
        stage1_views: s.stage1_views,
        stage2_views: s.stage2_views,
        phase_ms,
        started_s: s.started.as_secs_f64(),
        ended_s: s.ended.as_secs_f64(),
        n_global: 0,
        organ_accuracy: None,
        nodes_seen: None,
        clouds: Vec::new(),
        empty_frames: 0,
        budget_exhausted: Vec::new(),
        planner_faults: Vec::new(),
        approach: s.approach,
    };
    let Some(w) = ws else { return rec };
    rec.marker_id = w.marker_id;
    rec.stage1_heights_m = w.heights.to_vec();
    rec.head_on_h_m = w.head_on_h.clone();
    rec.height_m = planner::plant::plant_height_above_root_m(w.global);
    rec.rounds = w.rounds.to_vec();
    rec.views = w.views.to_vec();
    rec.n_global = w.global.len();
    rec.empty_frames = w.empty_frames;
    rec.budget_exhausted = w.budget_exhausted.to_vec();
    if let Some(first) = w.rounds.first() {
        rec.eta_sp_stage1 = Some(first.eta_sp);
        rec.stem_score_stage1 = Some(first.stem_score);
    }
    if let Some(seg) = w.seg {
        rec.eta_sp_final = Some(seg.stem.eta_sp_own.unwrap_or(seg.stem.eta_sp));
        rec.eta_sp_final_all_points = Some(seg.stem.eta_sp);
        rec.stem_score_final = Some(seg.stem.score);
        if seg.height_own_m.is_some() {
            rec.height_m = seg.height_own_m;
        }
        rec.nodes = Some(seg.nodes);
        rec.leaf_count = Some(seg.leaves.len());
        rec.neighbour_leaves = Some(seg.neighbour_leaves.len());
        rec.leaves = seg.leaves.iter().map(|o| organ(o, w.t_b_p)).collect();
        rec.petioles = seg.petioles.iter().map(|o| organ(o, w.t_b_p)).collect();
        rec.node_organs = seg.node_organs.clone();
        if ground_truth_labels {
            if let Some(gt) = w.global.labels() {
                if !gt.is_empty() && gt.len() == seg.labels.len() {
                    let ok = gt
                        .iter()
                        .zip(seg.labels.iter())
                        .filter(|(g, p)| gt_class(**g) == **p)
                        .count();
                    rec.organ_accuracy = Some(ok as f64 / gt.len() as f64);
                }
                rec.nodes_seen = w
                    .global
                    .instances()
                    .and_then(|ti| visible_true_nodes(gt, ti));
            }
        }
    } else if let Some(last) = w.rounds.last() {
        rec.eta_sp_final = Some(last.eta_sp);
        rec.eta_sp_final_all_points = Some(last.eta_sp);
        rec.stem_score_final = Some(last.stem_score);
    }
    if write_clouds {
        if let Some(dir) = out_dir {
            write_plant_clouds(&mut rec, &w, dir, ground_truth_labels);
        }
    }
    rec
}

fn write_plant_clouds(
    rec: &mut PlantRecord,
    w: &WorkspaceView,
    dir: &Path,
    ground_truth_labels: bool,
) {
    let sub = dir.join("clouds");
    if std::fs::create_dir_all(&sub).is_err() {
        return;
    }
    let name = |kind: &str| format!("clouds/plant{:02}_{kind}.ply", rec.plant);
    // Merged cloud (xyz + rgb).
    let mut merged = Cloud::new(Channels::XYZ_RGB);
    let _ = merged.extend_from(w.global);
    if planner::io::write_ply_file(dir.join(name("merged")), &merged).is_ok() {
        rec.clouds.push(name("merged"));
    }
    // Simulated runs: the merged cloud with its ground-truth organ labels (`label` column) and
    // organ instances (`instance`: node index per plant organ), for offline evaluation
    // (`phenotool eval-seg`). Only when the camera writes them: a real (or D435-frames)
    // camera leaves the label buffers of the pool frames untouched.
    if ground_truth_labels && w.global.labels().is_some_and(|l| l.len() == w.global.len()) {
        let mut truth = Cloud::new(Channels {
            label: true,
            instance: w.global.instances().is_some(),
            ..Channels::XYZ_RGB
        });
        let _ = truth.extend_from(w.global);
        if planner::io::write_ply_file(dir.join(name("truth")), &truth).is_ok() {
            rec.clouds.push(name("truth"));
        }
    }
    if let Some(seg) = w.seg {
        if seg.labels.len() == w.global.len() {
            let mut labelled = Cloud::new(Channels::ALL);
            let mut stem = Cloud::new(Channels::XYZ_RGB);
            for i in 0..w.global.len() {
                let p = w.global.points()[i];
                let rgb = w.global.colors().map_or([0; 3], |c| c[i]);
                let _ = labelled.push_full(p, rgb, seg.labels[i], seg.instances[i]);
                if seg.labels[i] == LABEL_STEM {
                    let _ = stem.push_rgb(p, rgb);
                }
            }
            if planner::io::write_ply_file(dir.join(name("organs")), &labelled).is_ok() {
                rec.clouds.push(name("organs"));
            }
            if planner::io::write_ply_file(dir.join(name("stem")), &stem).is_ok() {
                rec.clouds.push(name("stem"));
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::visible_true_nodes;
    use planner::plant::{LABEL_LEAF, LABEL_OTHER, LABEL_PETIOLE, LABEL_STEM};

    #[test]
    fn visible_true_nodes_counts_the_own_plants_organs_only() {
        // Plant 2 (ids 3000 + organ) owns most stem points; plant 4's (5000 + organ) stem and
        // leaf reach in. Own node 0 is seen through its petiole, node 4 through its leaf (both
        // its petiole and leaf: still one node), node 7 through its leaf.
        let pts = [
            (LABEL_STEM, 3000),
            (LABEL_STEM, 3000),
            (LABEL_STEM, 5000),
            (LABEL_PETIOLE, 3000),
            (LABEL_LEAF, 3004),
            (LABEL_PETIOLE, 3004),
            (LABEL_LEAF, 3007),
            (LABEL_LEAF, 5001),
            (LABEL_OTHER, 0),
        ];
        let (l, i): (Vec<u8>, Vec<u32>) = pts.iter().copied().unzip();
        assert_eq!(visible_true_nodes(&l, &i), Some(3));
        // Without stem truth there is no plant to count for.
        assert_eq!(visible_true_nodes(&l[3..], &i[3..]), None);
        assert_eq!(visible_true_nodes(&[], &[]), None);
    }
}
