//! Planner thread (ARCHITECTURE.md: lower priority than the rt thread). It owns the per-plant
//! workspace (`P_global` in `{P_i}`, height series, stems, occlusion rounds, segmentation) and
//! runs one [`Job`] at a time with the budget from config, answering with a fixed-size
//! [`JobResult`] (carrying the planner `Outcome` status and quanta). The tick never waits for
//! it. IK runs here too (not in the tick).
//!
//! The worker is a deterministic function of its job sequence and the frame contents when the
//! budgets are quanta-only (virtual clock / replay: `JobBudget::to_budget(deterministic)`).
//! Large results (clouds, the full report of a plant) go to the report collector through
//! `reports` (a std channel: this thread may allocate), never through the rt thread.

pub mod merge;
pub mod record;

use crate::pool::CloudPool;
use crate::queues::*;
use hal::kinematics::IkSolver;
use hal::Joints;
use nalgebra::{Isometry3, Point3};
use planner::plant::{
    analyze, cylinder_viewpoints, head_on_viewpoints, occlusion_check, plant_filter_into,
    rank_viewpoints, AnalyzeConfig, CylinderConfig, HeadOnConfig, HeadOnViewpoint, HeightTracker,
    OptimizerConfig, PlantFilterConfig, SeaIndex, Stage1Config, Stage1Decision,
};
use planner::{Budget, Channels, Cloud, Status};
use record::{OcclusionRound, PlantRecord, ViewRecord};
use std::path::PathBuf;
use std::sync::atomic::Ordering;
use std::sync::mpsc::Sender;
use std::sync::Arc;
use std::time::{Duration, Instant};

/// Budgets per job kind (`planner::Budget`, already resolved for the clock mode).
#[derive(Clone, Copy, Debug)]
pub struct JobBudgets {
    pub filter: Budget,
    pub icp_merge: Budget,
    pub occlusion: Budget,
    pub viewpoints: Budget,
    pub segmentation: Budget,
}

/// Geometry of the optional petiole approach (`[mission.petiole_approach]`).
#[derive(Clone, Debug)]
pub struct ApproachGeometry {
    /// The lowest petiole whose centroid is at least this high in `{P_i}` is chosen.
    pub min_height_m: f64,
    /// Stand-off of the flange from the petiole centroid before the guarded move.
    pub standoff_m: f64,
    /// Final distance of the flange from the centroid (0 = touch).
    pub touch_distance_m: f64,
    /// Speed fractions of the move to the stand-off and of the guarded move (the envelope
    /// checks them like the mission does).
    pub move_speed_frac: f64,
    pub touch_speed_frac: f64,
    /// The mission's envelope: plans whose moves it would refuse are skipped here, and the
    /// mission checks again before moving.
    pub envelope: crate::safety::Envelope,
}

/// What the planner thread needs (from config).
#[derive(Clone, Debug)]
pub struct PlannerSettings {
    pub filter: PlantFilterConfig,
    pub stage1: Stage1Config,
    pub head_on: HeadOnConfig,
    /// SEA, occlusion and segmentation parameters (filter = None: frames are filtered already).
    pub analyze: AnalyzeConfig,
    pub cylinder: CylinderConfig,
    pub optimizer: OptimizerConfig,
    pub merge: merge::MergeSettings,
    pub k_vp: usize,
    /// `[stage2] overhead_views` (`[]` = off).
    pub overhead: Vec<planner::plant::OverheadView>,
    /// No-valid-stem policy of §3.15: treat `(h_stem_top, h_plant)` as one region.
    pub no_stem_one_region: bool,
    pub budgets: JobBudgets,
    /// `Some` when the petiole approach is enabled.
    pub approach: Option<ApproachGeometry>,
    pub t_f_c: Isometry3<f64>,
    /// Run folder for clouds (`None`: write nothing).
    pub out_dir: Option<PathBuf>,
    pub write_clouds: bool,
    /// Frames carry ground-truth organ labels in their label channel (simulation): score the
    /// segmentation against them.
    pub ground_truth_labels: bool,
}

/// Per-plant state.
struct Workspace {
    plant: PlantIdx,
    marker_id: u32,
    t_b_p: Isometry3<f64>,
    t_p_b: Isometry3<f64>,
    global: Cloud,
    heights: HeightTracker,
    head_on: Vec<HeadOnViewpoint>,
    views: Vec<ViewRecord>,
    rounds: Vec<OcclusionRound>,
    /// Stem points (in `{P}`) of the latest occlusion check, for the optimizer.
    stem: Vec<Point3<f32>>,
    /// Relevant regions of the latest check.
    regions: Vec<(f64, f64)>,
    /// Planned stage-2 viewpoints of the current round (region, BI, T_P_vp) by target index.
    planned: Vec<ViewRecord>,
    /// Final analysis (§3.12 / §3.16).
    seg: Option<planner::plant::AnalyzeReport>,
    /// Frames that arrived with no points (camera fault).
    empty_frames: u16,
    /// Jobs that stopped at their budget.
    budget_exhausted: Vec<String>,
}

/// The job runner (also used directly by replay and tests).
pub struct PlannerWorker {
    s: PlannerSettings,
    ik: IkSolver,
    ws: Option<Workspace>,
    filtered: Cloud,
    reports: Option<Sender<PlantRecord>>,
    /// Writes each finished plant's report into the flight log (see [`PlannerWorker::with_plant_log`]).
    plant_log: Option<(crate::flightlog::LogHandle, crate::report::ReportContext)>,
    /// Picks IK solutions the arm can move to (see [`PlannerWorker::with_envelope`]).
    reach: Option<Reach>,
    /// Panics caught in the current plant's jobs (`"<kind>: <message>"`), for its record.
    plant_faults: Vec<String>,
    /// Test hook ([`PlannerWorker::with_injected_panic`]).
    inject_panic: Option<(JobKind, PlantIdx)>,
}

/// The mission's safety envelope with the moves it tries ([`crate::mission`] `route`: straight,
/// or through the search pose `q_init`), for choosing among IK solutions.
struct Reach {
    env: crate::safety::Envelope,
    q_init: Joints,
    speed_frac: f64,
}

impl Reach {
    /// Whether the mission can move from `from` to `q` inside the envelope: straight, or
    /// through `q_init`.
    fn clear(&self, from: &Joints, q: &Joints) -> bool {
        let ok = |a: &Joints, b: &Joints| self.env.check_arm_move(a, b, self.speed_frac).is_ok();
        ok(from, q) || (ok(from, &self.q_init) && ok(&self.q_init, q))
    }
}

fn status_of(s: &Status) -> JobStatus {
    JobStatus::from(s)
}

impl PlannerWorker {
    pub fn new(s: PlannerSettings, ik: IkSolver, reports: Option<Sender<PlantRecord>>) -> Self {
        PlannerWorker {
            s,
            ik,
            ws: None,
            filtered: Cloud::new(Channels::ALL),
            reports,
            plant_log: None,
            reach: None,
            plant_faults: Vec::new(),
            inject_panic: None,
        }
    }

    /// Fault injection for tests (HIL scenario 16): the job of `kind` for plant `plant` panics
    /// before it runs, as a bug met by that plant's data would.
    pub fn with_injected_panic(mut self, kind: JobKind, plant: PlantIdx) -> Self {
        self.inject_panic = Some((kind, plant));
        self
    }

    /// Of the IK solutions of a view, prefer the nearest one the mission can move to from the
    /// arm's joints before it (the job's seed, or the previous target) inside `env` — straight or
    /// through `q_init` at `speed_frac` — over a nearer one whose path the envelope refuses
    /// (then the mission would skip the view: `EnvelopeSkip`). Not in the thesis (MoveIt planned
    /// around obstacles). Without it (or when no solution clears) the nearest solution is used.
    pub fn with_envelope(
        mut self,
        env: crate::safety::Envelope,
        q_init: Joints,
        speed_frac: f64,
    ) -> Self {
        self.reach = Some(Reach {
            env,
            q_init,
            speed_frac,
        });
        self
    }

    /// IK of the flange pose `flange` nearest `seed`, preferring one the arm can reach from
    /// `seed` ([`Self::with_envelope`]).
    fn solve_reachable(
        ik: &IkSolver,
        reach: Option<&Reach>,
        flange: &Isometry3<f64>,
        seed: &Joints,
    ) -> Result<hal::kinematics::IkSolution, hal::kinematics::IkError> {
        match reach {
            Some(r) => ik.solve_preferring(flange, seed, |q| r.clear(seed, q)),
            None => ik.solve(flange, seed),
        }
    }

    /// Also log every finished plant as a [`crate::flightlog::Record::Plant`]. It is placed in
    /// the log just after the tick that closed the plant (`summary.ended` + 1 ns): on the
    /// virtual clock this thread answers before that tick's successor runs, so the position is
    /// deterministic; a kill after it leaves the plant's complete report in the log.
    pub fn with_plant_log(
        mut self,
        log: crate::flightlog::LogHandle,
        ctx: crate::report::ReportContext,
    ) -> Self {
        self.plant_log = Some((log, ctx));
        self
    }

    fn ik_camera(&self, t_b_c: &Isometry3<f64>, seed: &Joints) -> Option<Joints> {
        let flange = t_b_c * self.s.t_f_c.inverse();
        Self::solve_reachable(&self.ik, self.reach.as_ref(), &flange, seed)
            .ok()
            .map(|s| s.q_rad)
    }

    /// Runs one job with the pool the frames live in.
    ///
    /// A job that panics does not take the planner thread down: the panic is caught here, the
    /// job answers [`JobStatus::Panicked`] (the mission closes the plant as
    /// [`PlantStatus::PlannerFault`] and goes on with the row) and the message goes into the
    /// plant's record. A frame the job held goes back to the pool ([`CloudPool::reclaim`]).
    /// When the plant's record job itself panicked, a record is written from the summary alone.
    pub fn run(&mut self, msg: JobMsg, pool: &CloudPool) -> JobResult {
        let t0 = Instant::now();
        let kind = msg.job.kind();
        let plant = msg.job.plant().or(self.ws.as_ref().map(|w| w.plant));
        let finishing = match &msg.job {
            Job::FinishPlant { summary } => Some(*summary),
            _ => None,
        };
        let frame = match &msg.job {
            Job::FilterAndMerge { frame, .. } => Some(frame.ticket()),
            _ => None,
        };
        if kind == JobKind::BeginPlant {
            self.plant_faults.clear();
        }
        let inject = self
            .inject_panic
            .is_some_and(|(k, p)| k == kind && plant == Some(p));
        let caught = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| {
            if inject {
                panic!("injected planner panic ({kind:?}, plant {plant:?})");
            }
            self.dispatch(msg.job, pool)
        }));
        let (status, quanta, payload) = match caught {
            Ok(r) => r,
            Err(e) => {
                let what = panic_text(&*e);
                self.plant_faults.push(format!("{kind:?}: {what}"));
                if let Some(t) = frame {
                    // The job's handle went down with it (unless released before the panic).
                    pool.reclaim(t);
                }
                if let Some(mut summary) = finishing {
                    // Its record never went out: one from the summary alone.
                    if self.ws.as_ref().is_some_and(|w| w.plant == summary.plant) {
                        self.ws = None;
                    }
                    summary.status = PlantStatus::PlannerFault;
                    self.finish(summary);
                }
                (JobStatus::Panicked, 0, Payload::None)
            }
        };
        if status == JobStatus::BudgetExhausted {
            if let Some(ws) = &mut self.ws {
                ws.budget_exhausted.push(format!("{kind:?}"));
            }
        }
        JobResult {
            seq: msg.seq,
            kind,
            status,
            quanta,
            wall_ns: t0.elapsed().as_nanos() as u64,
            payload,
        }
    }

    fn dispatch(&mut self, job: Job, pool: &CloudPool) -> (JobStatus, u64, Payload) {
        match job {
            Job::BeginPlant {
                plant,
                marker_id,
                t_b_p,
            } => {
                self.ws = Some(Workspace {
                    plant,
                    marker_id,
                    t_b_p,
                    t_p_b: t_b_p.inverse(),
                    global: Cloud::new(Channels::ALL),
                    heights: HeightTracker::new(self.s.stage1),
                    head_on: head_on_viewpoints(&self.s.head_on),
                    views: Vec::new(),
                    rounds: Vec::new(),
                    stem: Vec::new(),
                    regions: Vec::new(),
                    planned: Vec::new(),
                    seg: None,
                    empty_frames: 0,
                    budget_exhausted: Vec::new(),
                });
                (JobStatus::Done, 1, Payload::None)
            }
            Job::IkCamera { t_b_c, seed } => {
                let q = self.ik_camera(&t_b_c, &seed);
                (JobStatus::Done, 1, Payload::Ik { q })
            }
            Job::HeadOnView { index, seed, .. } => {
                let Some(ws) = &self.ws else {
                    return (JobStatus::Failed, 0, Payload::None);
                };
                match ws.head_on.get(index as usize) {
                    None => (
                        JobStatus::Done,
                        1,
                        Payload::HeadOn {
                            exhausted: true,
                            height_m: 0.0,
                            q: None,
                        },
                    ),
                    Some(v) => {
                        let t_b_hv = ws.t_b_p * v.t_p_hv; // Eq 6.15
                        let h = v.h_m;
                        let q = self.ik_camera(&t_b_hv, &seed);
                        (
                            JobStatus::Done,
                            1,
                            Payload::HeadOn {
                                exhausted: false,
                                height_m: h,
                                q,
                            },
                        )
                    }
                }
            }
            Job::FilterAndMerge {
                frame,
                t_b_c,
                stage,
                view,
                ..
            } => self.filter_and_merge(pool, frame, t_b_c, stage, view),
            Job::OcclusionCheck { round, .. } => self.occlusion(round),
            Job::RankViewpoints { round, seed, .. } => self.rank(round, seed),
            Job::OverheadViews { seed, .. } => self.overhead(seed),
            Job::Segment { .. } => self.segment(),
            Job::PlanApproach { seed, .. } => self.plan_approach(seed),
            Job::FinishPlant { summary } => {
                self.finish(summary);
                (JobStatus::Done, 1, Payload::None)
            }
        }
    }

    fn filter_and_merge(
        &mut self,
        pool: &CloudPool,
        frame: crate::pool::FrameHandle,
        t_b_c: Isometry3<f64>,
        stage: Stage,
        view: u16,
    ) -> (JobStatus, u64, Payload) {
        let Some(ws) = &mut self.ws else {
            pool.release(frame);
            return (JobStatus::Failed, 0, Payload::None);
        };
        // §3.6 with T_P_C = T_P_B * T_B_C(q) (Eq 5.2).
        let t_p_c = ws.t_p_b * t_b_c;
        let (n_frame, stats) = {
            let f = pool.frame(&frame);
            (
                f.len(),
                plant_filter_into(&f, &t_p_c, &self.s.filter, &mut self.filtered),
            )
        };
        pool.release(frame);
        if n_frame == 0 {
            ws.empty_frames = ws.empty_frames.saturating_add(1);
        }
        let n_filtered = stats.output;
        let mut quanta = n_frame as u64 / 1000 + 1;
        let decision = ws.heights.check_frame(n_filtered);
        if let Stage1Decision::StopEmptyFrame { .. } = decision {
            let h = planner::plant::plant_height_above_root_m(&ws.global).unwrap_or(0.0);
            return (
                JobStatus::Done,
                quanta,
                Payload::Merged {
                    n_frame: n_frame as u32,
                    n_filtered: n_filtered as u32,
                    n_global: ws.global.len() as u32,
                    height_m: h,
                    rmsd_m: f64::NAN,
                    stage1_stop: (stage == Stage::Stage1).then_some(Stage1Stop::EmptyCloud),
                },
            );
        }
        // §3.7 merge.
        let m = merge::merge_into(
            &mut ws.global,
            &self.filtered,
            &self.s.merge,
            self.s.budgets.icp_merge,
        );
        quanta += m.quanta_used;
        let status = status_of(&m.status);
        let h = planner::plant::plant_height_above_root_m(&ws.global).unwrap_or(0.0); // Eq 6.20 from the root
        let mut stage1_stop = None;
        if stage == Stage::Stage1 {
            if let Stage1Decision::StopHeightConverged { .. } = ws.heights.push_height(h) {
                stage1_stop = Some(Stage1Stop::HeightRate);
            }
        }
        let planned = if matches!(stage, Stage::Stage2 | Stage::Overhead) {
            ws.planned.get(view as usize).cloned()
        } else {
            None
        };
        ws.views.push(ViewRecord {
            stage,
            index: view,
            region_m: planned.as_ref().and_then(|p| p.region_m),
            blocking_index: planned.as_ref().and_then(|p| p.blocking_index),
            t_p_c: record::pose(&t_p_c),
            n_frame: n_frame as u32,
            n_filtered: n_filtered as u32,
            height_after_m: h,
            rmsd_m: m.result.rmsd_m,
        });
        (
            status,
            quanta,
            Payload::Merged {
                n_frame: n_frame as u32,
                n_filtered: n_filtered as u32,
                n_global: ws.global.len() as u32,
                height_m: h,
                rmsd_m: m.result.rmsd_m,
                stage1_stop,
            },
        )
    }

    fn occlusion(&mut self, round: u8) -> (JobStatus, u64, Payload) {
        let Some(ws) = &mut self.ws else {
            return (JobStatus::Failed, 0, Payload::None);
        };
        let (sea_cfg, occ_cfg, _) = self.s.analyze.effective();
        let index = match SeaIndex::build(&ws.global, &sea_cfg) {
            Ok(i) => i,
            Err(_) => return (JobStatus::Failed, 1, Payload::None),
        };
        let out = occlusion_check(&index, &sea_cfg, &occ_cfg, self.s.budgets.occlusion);
        let rep = &out.result;
        let d1 = index.d1.points();
        ws.stem = rep.sea.stem_indices().iter().map(|&i| d1[i]).collect();
        let mut regions: Vec<(f64, f64)> = rep.relevant.iter().map(|r| (r.lo_m, r.hi_m)).collect();
        if !rep.accepted && self.s.no_stem_one_region && regions.is_empty() {
            // §3.15 (not in the thesis): one region from the top of the best stem to the plant top.
            let top = ws
                .stem
                .iter()
                .map(|p| p.z as f64)
                .fold(f64::NEG_INFINITY, f64::max);
            let h_plant = index.z_base_m + index.h_plant_m;
            if top.is_finite() && h_plant - top > occ_cfg.relevance.l_min_m {
                regions.push((top, h_plant));
            }
        }
        let same = ws.rounds.last().is_some_and(|r| {
            r.relevant_m == regions.iter().map(|r| [r.0, r.1]).collect::<Vec<_>>()
        });
        ws.rounds.push(OcclusionRound {
            round,
            accepted: rep.accepted,
            eta_sp: rep.eta_sp(),
            stem_score: rep.score(),
            d_adj_m: rep.d_adj_m(),
            regions_m: rep.regions.iter().map(|r| [r.lo_m, r.hi_m]).collect(),
            relevant_m: regions.iter().map(|r| [r.0, r.1]).collect(),
            histogram: rep.histogram.clone(),
            n_global: ws.global.len(),
        });
        ws.regions = regions;
        let mut hv: heapless::Vec<(f32, f32), MAX_REGIONS> = heapless::Vec::new();
        for r in &ws.regions {
            let _ = hv.push((r.0 as f32, r.1 as f32));
        }
        let eta_th = occ_cfg.eta_sp_th;
        (
            status_of(&out.status),
            out.quanta_used.max(1),
            Payload::Occlusion {
                valid_stem: rep.sea.best.is_some(),
                meets_target: rep.accepted && rep.eta_sp() >= eta_th,
                eta_sp: rep.eta_sp(),
                stem_score: rep.score(),
                d_adj_m: rep.d_adj_m(),
                regions: hv,
                same_as_previous: same,
            },
        )
    }

    fn rank(&mut self, _round: u8, seed: Joints) -> (JobStatus, u64, Payload) {
        let Some(ws) = &mut self.ws else {
            return (JobStatus::Failed, 0, Payload::None);
        };
        let mut targets: heapless::Vec<(Joints, f32), MAX_TARGETS> = heapless::Vec::new();
        let mut n_candidates = 0u16;
        let mut quanta = 0u64;
        let mut status = JobStatus::Done;
        let mut seed_q = seed;
        ws.planned.clear();
        for &(lo, hi) in &ws.regions {
            let cands = cylinder_viewpoints(lo, hi, &self.s.cylinder); // §3.10
            let poses: Vec<Isometry3<f64>> = cands.iter().map(|c| c.t_p_vp).collect();
            n_candidates += poses.len() as u16;
            let ranked = rank_viewpoints(
                &ws.global,
                &ws.stem,
                lo,
                hi,
                &poses,
                &self.s.optimizer,
                self.s.budgets.viewpoints,
            ); // §3.11
            quanta += ranked.quanta_used;
            if ranked.status == Status::BudgetExhausted {
                status = JobStatus::BudgetExhausted;
            }
            let mut visited = 0;
            for r in &ranked.result {
                if visited >= self.s.k_vp || targets.is_full() {
                    break;
                }
                let t_p_vp = poses[r.candidate];
                let t_b_vp = ws.t_b_p * t_p_vp; // Eq 6.24
                let flange = t_b_vp * self.s.t_f_c.inverse();
                quanta += 1;
                let reach = self.reach.as_ref();
                if let Ok(sol) = Self::solve_reachable(&self.ik, reach, &flange, &seed_q) {
                    seed_q = sol.q_rad;
                    let _ = targets.push((sol.q_rad, r.blocking_index as f32));
                    ws.planned.push(ViewRecord {
                        stage: Stage::Stage2,
                        index: ws.planned.len() as u16,
                        region_m: Some([lo, hi]),
                        blocking_index: Some(r.blocking_index as u32),
                        t_p_c: record::pose(&t_p_vp),
                        n_frame: 0,
                        n_filtered: 0,
                        height_after_m: 0.0,
                        rmsd_m: f64::NAN,
                    });
                    visited += 1;
                }
            }
        }
        (
            status,
            quanta.max(1),
            Payload::Ranked {
                n_candidates,
                targets,
            },
        )
    }

    /// The overhead views (`planner::plant::overhead`) above the plant height measured so far
    /// (Eq 6.20 on `P_global`), each with the first roll the arm reaches; the mission visits
    /// them like Stage-2 targets (envelope-checked before each move).
    fn overhead(&mut self, seed: Joints) -> (JobStatus, u64, Payload) {
        let Some(ws) = &self.ws else {
            return (JobStatus::Failed, 0, Payload::None);
        };
        let t_b_p = ws.t_b_p;
        let views = planner::plant::plant_height_above_root_m(&ws.global)
            .map(|h| planner::plant::overhead_viewpoints(h, &self.s.overhead))
            .unwrap_or_default();
        let mut targets: heapless::Vec<(Joints, f32), MAX_TARGETS> = heapless::Vec::new();
        let mut planned = Vec::new();
        let mut quanta = 1u64;
        let mut seed_q = seed;
        for (i, rolls) in &views {
            if self.s.overhead.get(*i).is_some_and(|v| v.fallback) && !targets.is_empty() {
                continue; // an earlier view is reached
            }
            for t_p_c in rolls {
                quanta += 1;
                let Some(q) = self.ik_camera(&(t_b_p * t_p_c), &seed_q) else {
                    continue;
                };
                if targets.push((q, f32::NAN)).is_ok() {
                    seed_q = q;
                    planned.push(ViewRecord {
                        stage: Stage::Overhead,
                        index: planned.len() as u16,
                        region_m: None,
                        blocking_index: None,
                        t_p_c: record::pose(t_p_c),
                        n_frame: 0,
                        n_filtered: 0,
                        height_after_m: 0.0,
                        rmsd_m: f64::NAN,
                    });
                }
                break;
            }
        }
        if let Some(ws) = &mut self.ws {
            ws.planned = planned;
        }
        (
            JobStatus::Done,
            quanta,
            Payload::Ranked {
                n_candidates: (views.len() * planner::plant::overhead::ROLLS) as u16,
                targets,
            },
        )
    }

    fn segment(&mut self) -> (JobStatus, u64, Payload) {
        let Some(ws) = &mut self.ws else {
            return (JobStatus::Failed, 0, Payload::None);
        };
        let mut cfg = self.s.analyze.clone();
        cfg.filter = None;
        if let Some(q) = self.s.budgets.segmentation.max_quanta {
            cfg.sea_max_chains = Some(q);
        }
        let rep = analyze(&ws.global, &cfg); // §3.12 on the final cloud + final stem (§3.16)
        let nodes = rep.nodes as u16;
        let leaves = rep.leaves.len() as u16;
        let quanta = rep.points_d1 as u64 / 100 + 1;
        let status = if rep.status.starts_with("Done") {
            JobStatus::Done
        } else if rep.status.contains("Budget") {
            JobStatus::BudgetExhausted
        } else {
            JobStatus::Failed
        };
        ws.seg = Some(rep);
        (status, quanta, Payload::Segmented { nodes, leaves })
    }

    /// Petiole approach plan: the lowest segmented petiole above `min_height_m`, approached
    /// horizontally along the line from the arm base (the flange z axis points at the centroid,
    /// x axis down), first at the stand-off, then at the touch distance. TCP = flange (a cutter
    /// would add its tool offset here).
    fn plan_approach(&mut self, seed: Joints) -> (JobStatus, u64, Payload) {
        let (Some(ws), Some(g)) = (&self.ws, &self.s.approach) else {
            return (JobStatus::Failed, 0, Payload::None);
        };
        let none = Payload::Approach {
            petiole: None,
            target_b_m: [f64::NAN; 3],
            pre: None,
            touch: None,
        };
        let Some(seg) = &ws.seg else {
            return (JobStatus::Done, 1, none);
        };
        // Petioles lowest first; for each, every closed-form IK branch of the stand-off (nearest
        // the current joints first) with the touch pose solved from it; the first plan whose two
        // moves pass the envelope wins. Without one, the first IK-feasible plan is returned (the
        // mission's envelope check then records the refusal) or the first petiole (no IK).
        let mut order: Vec<usize> = (0..seg.petioles.len())
            .filter(|&i| seg.petioles[i].centroid_m[2] >= g.min_height_m)
            .collect();
        order.sort_by(|a, b| {
            seg.petioles[*a].centroid_m[2].total_cmp(&seg.petioles[*b].centroid_m[2])
        });
        let mut fallback: Option<Payload> = None;
        let mut quanta = 1u64;
        for i in order {
            let c = seg.petioles[i].centroid_m;
            let c_b = ws.t_b_p * Point3::new(c[0], c[1], c[2]);
            let horiz = nalgebra::Vector3::new(c_b.x, c_b.y, 0.0);
            let Some(d) = horiz.try_normalize(1e-6) else {
                continue;
            };
            let x = nalgebra::Vector3::new(0.0, 0.0, -1.0);
            let y = d.cross(&x);
            let rot =
                nalgebra::UnitQuaternion::from_matrix(&nalgebra::Matrix3::from_columns(&[x, y, d]));
            let at = |dist: f64| {
                Isometry3::from_parts(nalgebra::Translation3::from(c_b.coords - d * dist), rot)
            };
            let target_b_m = [c_b.x, c_b.y, c_b.z];
            let mut branches = [[0.0; 6]; hal::kinematics::analytic::MAX_ANALYTIC];
            let n = self
                .ik
                .closed_form_solutions(&at(g.standoff_m), &seed, &mut branches);
            quanta += 1 + n as u64;
            let mut first_ik: Option<(Joints, Joints)> = None;
            for pre in branches.iter().take(n) {
                let Ok(t) = self.ik.solve(&at(g.touch_distance_m), pre) else {
                    continue;
                };
                let touch = t.q_rad;
                first_ik.get_or_insert((*pre, touch));
                let ok = g
                    .envelope
                    .check_arm_move(&seed, pre, g.move_speed_frac)
                    .and_then(|_| g.envelope.check_arm_move(pre, &touch, g.touch_speed_frac))
                    .is_ok();
                if ok {
                    return (
                        JobStatus::Done,
                        quanta,
                        Payload::Approach {
                            petiole: Some(i as u16),
                            target_b_m,
                            pre: Some(*pre),
                            touch: Some(touch),
                        },
                    );
                }
            }
            let cand = Payload::Approach {
                petiole: Some(i as u16),
                target_b_m,
                pre: first_ik.map(|p| p.0),
                touch: first_ik.map(|p| p.1),
            };
            let better = first_ik.is_some()
                && !matches!(fallback, Some(Payload::Approach { pre: Some(_), .. }));
            if fallback.is_none() || better {
                fallback = Some(cand);
            }
        }
        (JobStatus::Done, quanta, fallback.unwrap_or(none))
    }

    fn finish(&mut self, summary: PlantSummary) {
        let ws = match &self.ws {
            Some(w) if w.plant == summary.plant => self.ws.take(),
            _ => None,
        };
        let view = ws.as_ref().map(|w| record::WorkspaceView {
            marker_id: w.marker_id,
            t_b_p: &w.t_b_p,
            global: &w.global,
            heights: w.heights.heights_m(),
            head_on_h: w.head_on.iter().map(|v| v.h_m).collect(),
            views: &w.views,
            rounds: &w.rounds,
            seg: w.seg.as_ref(),
            empty_frames: w.empty_frames,
            budget_exhausted: &w.budget_exhausted,
        });
        let mut rec = record::build(
            summary,
            view,
            self.s.out_dir.as_deref(),
            self.s.write_clouds,
            self.s.ground_truth_labels,
        );
        rec.planner_faults = std::mem::take(&mut self.plant_faults);
        if let Some((log, ctx)) = &self.plant_log {
            let at = summary.ended + Duration::from_nanos(1);
            log.log_at(
                at,
                crate::flightlog::Record::Plant(Box::new(ctx.plant_report(&rec))),
            );
        }
        if let Some(tx) = &self.reports {
            let _ = tx.send(rec);
        }
    }
}

/// Serves jobs until `links.shutdown` (the queue is drained first).
pub fn run_planner(mut worker: PlannerWorker, links: Arc<Links>, pool: Arc<CloudPool>) {
    loop {
        let Some(msg) = links.jobs.pop() else {
            if links.shutdown.load(Ordering::Acquire) {
                return;
            }
            std::thread::sleep(Duration::from_micros(100));
            continue;
        };
        let r = worker.run(msg, &pool);
        if r.status == JobStatus::Panicked {
            links.planner_panics.fetch_add(1, Ordering::Relaxed);
        }
        let mut r = Some(r);
        while let Some(x) = r.take() {
            if let Err(x) = links.results.push(x) {
                // The rt side drains every tick; wait for room (this thread may wait).
                if links.shutdown.load(Ordering::Acquire) {
                    return;
                }
                std::thread::sleep(Duration::from_micros(100));
                r = Some(x);
            }
        }
        // Answered: the virtual-clock barrier may advance (`Links::wait_all_answered`).
        links.planner_in_flight.fetch_sub(1, Ordering::AcqRel);
    }
}

/// Spawns [`run_planner`] on a named thread and lowers its priority (`nice`).
pub fn spawn_planner(
    worker: PlannerWorker,
    links: Arc<Links>,
    pool: Arc<CloudPool>,
    nice: i32,
) -> std::io::Result<std::thread::JoinHandle<()>> {
    std::thread::Builder::new()
        .name("planner".into())
        .spawn(move || {
            let _guard = crate::queues::ShutdownOnPanic(links.clone());
            set_nice(nice);
            run_planner(worker, links, pool)
        })
}

/// Lowers the calling thread's priority (Linux: per-thread nice). Failure is harmless.
#[allow(unsafe_code)]
fn set_nice(nice: i32) {
    if nice == 0 {
        return;
    }
    // SAFETY: plain syscall on the calling thread (who = 0), no pointers.
    unsafe {
        let _ = libc::setpriority(libc::PRIO_PROCESS, 0, nice);
    }
}
