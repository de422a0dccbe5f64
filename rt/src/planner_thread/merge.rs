//! Scan-to-model merge of one filtered frame into `P_global` (ALGORITHMS.md §3.7, Eq 6.19):
//! point-to-point ICP of the frame onto the model (max correspondence `d_icp`, `iter_icp`
//! iterations, stop when the RMSD change < `eps`), then the aligned points are appended where
//! the model has no point in the same `merge_voxel_m` voxel (keeps the model bounded and keeps
//! the original points with their channels, e.g. simulated ground-truth labels).
//!
//! ICP is `planner::registration::icp` (budget, best-so-far `Outcome`, bit-identical for any
//! thread count); the voxel-deduplicating append is the rt side's own (it keeps every channel).

use nalgebra::{Isometry3, Point3};
use planner::registration::{icp, IcpParams, IcpTarget};
use planner::spatial::voxel::voxel_key;
use planner::{Budget, Cloud, Outcome, Status};
use std::collections::HashSet;

/// ICP / merge parameters (from `[planner.icp]`).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct MergeSettings {
    pub d_icp_m: f64,
    pub iter_icp: u32,
    pub eps_m: f64,
    pub merge_voxel_m: f64,
    /// Fewer correspondences than this: keep the frame as it is (no ICP correction).
    pub min_pairs: usize,
}

/// What one merge did.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct MergeStats {
    /// Final RMSD of the correspondences (NaN when the frame seeded the model / no ICP).
    pub rmsd_m: f64,
    /// Fraction of frame points with a correspondence within `d_icp`.
    pub overlap: f64,
    pub iterations: u32,
    pub appended: usize,
    /// Correction applied to the frame.
    pub correction: Isometry3<f64>,
}

/// Aligns `frame` onto `global` and appends its new points (see module docs).
pub fn merge_into(
    global: &mut Cloud,
    frame: &Cloud,
    s: &MergeSettings,
    budget: Budget,
) -> Outcome<MergeStats> {
    let mut corr = Isometry3::identity();
    let mut rmsd = f64::NAN;
    let mut overlap = 0.0;
    let mut iters = 0;
    let mut status = Status::Done;
    let mut quanta = 0;
    if !global.is_empty() && !frame.is_empty() {
        // §3.7 with the planner's ICP (issue 2: exact NN tree, correspondence reuse).
        let target = IcpTarget::new(global.points());
        let params = IcpParams {
            max_corr_m: s.d_icp_m,
            max_iters: s.iter_icp as usize,
            eps_rmse_m: s.eps_m,
            threads: 0,
        };
        let out = icp(
            frame.points(),
            &target,
            &Isometry3::identity(),
            &params,
            budget,
        );
        quanta = out.quanta_used;
        let r = out.result;
        overlap = r.fitness;
        iters = r.iterations as u32;
        match out.status {
            Status::Failed(_) => {}
            st if r.correspondences >= s.min_pairs => {
                corr = r.transform;
                rmsd = r.rmse_m;
                status = st;
            }
            st => status = st,
        }
    }
    // Append aligned points into empty voxels of the model.
    let leaf = s.merge_voxel_m.max(1e-4) as f32;
    let mut occupied: HashSet<(i32, i32, i32)> =
        global.points().iter().map(|p| voxel_key(p, leaf)).collect();
    let mut appended = 0;
    for i in 0..frame.len() {
        let p = frame.points()[i];
        let q = corr * Point3::new(f64::from(p.x), f64::from(p.y), f64::from(p.z));
        let qf = Point3::new(q.x as f32, q.y as f32, q.z as f32);
        if occupied.insert(voxel_key(&qf, leaf)) && global.push_from(frame, i).is_ok() {
            let n = global.len();
            global.points_mut()[n - 1] = qf;
            appended += 1;
        }
    }
    Outcome {
        result: MergeStats {
            rmsd_m: rmsd,
            overlap,
            iterations: iters,
            appended,
            correction: corr,
        },
        status,
        quanta_used: quanta,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{Translation3, UnitQuaternion};
    use planner::Channels;

    fn grid(offset: f32) -> Cloud {
        let mut c = Cloud::new(Channels::ALL);
        for i in 0..20 {
            for j in 0..20 {
                for k in 0..3 {
                    let p = Point3::new(
                        i as f32 * 0.01 + offset,
                        j as f32 * 0.01 + (i * j) as f32 * 1e-4,
                        k as f32 * 0.02 + (i as f32 * 0.3).sin() * 0.01,
                    );
                    c.push_full(p, [1, 2, 3], 3, 7).unwrap();
                }
            }
        }
        c
    }

    #[test]
    fn icp_recovers_a_small_offset_and_dedups_overlap() {
        let s = MergeSettings {
            d_icp_m: 0.02,
            iter_icp: 50,
            eps_m: 1e-7,
            merge_voxel_m: 0.004,
            min_pairs: 10,
        };
        let mut g = Cloud::new(Channels::ALL);
        let base = grid(0.0);
        let m0 = merge_into(&mut g, &base, &s, Budget::UNLIMITED);
        assert_eq!(m0.result.appended, base.len());
        let mut moved = base.clone();
        let t = Isometry3::from_parts(
            Translation3::new(0.003, -0.002, 0.001),
            UnitQuaternion::from_euler_angles(0.0, 0.0, 0.01),
        );
        moved.transform(&t);
        let m = merge_into(&mut g, &moved, &s, Budget::UNLIMITED);
        assert_eq!(m.status, Status::Done);
        let err = (m.result.correction * t).translation.vector.norm();
        assert!(err < 1e-3, "residual {err}");
        assert!(m.result.appended < base.len() / 10, "{}", m.result.appended);
        assert_eq!(g.labels().unwrap()[0], 3, "channels kept");
        let b = merge_into(&mut g, &moved, &s, Budget::quanta(2));
        assert_eq!(b.status, Status::BudgetExhausted);
        assert!(b.result.iterations <= 3);
    }
}
