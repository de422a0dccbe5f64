//! Occlusion-free viewpoint optimizer: blocking index (ALGORITHMS.md §3.11, Sec 5.6, [E25]).
//!
//! For a gap `(h_l, h_u)` on the stem, the boundary points `A` (stem centroid of the slab just
//! below `h_l`), `B` (just above `h_u`) and `C = (A + B)/2` are joined to every candidate camera
//! position `D`; the blocking index counts the unique cloud points within `d_block` of any of the
//! three sight *segments*, ignoring points within `r_excl` of the segment's gap end. Candidates
//! are ranked by ascending BI, ties by `|theta - 270°|`.
//!
//! Speed: only points inside the bounding box of all sight segments (inflated by `d_block`) can
//! count; they are gathered once, then each viewpoint tests only those inside its own segments'
//! box. Cost O(|P| + V * |P_box|).

use crate::cloud::Cloud;
use crate::outcome::{Budget, FailReason, Outcome, Status};
use nalgebra::{Isometry3, Point3, Vector3};

/// Optimizer parameters (§4).
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(default)]
pub struct OptimizerConfig {
    /// `d_block` (0.005 m).
    pub d_block_m: f64,
    /// Boundary slab thickness (0.01 m).
    pub slab_m: f64,
    /// Rim exclusion `r_excl` (0.02 m; 0 = literal thesis).
    pub r_excl_m: f64,
}

impl Default for OptimizerConfig {
    fn default() -> Self {
        OptimizerConfig {
            d_block_m: 0.005,
            slab_m: 0.01,
            r_excl_m: 0.02,
        }
    }
}

/// A ranked candidate.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize)]
pub struct RankedViewpoint {
    /// Index into the candidate slice.
    pub candidate: usize,
    pub blocking_index: usize,
    /// Azimuth of the camera position in `{P_i}` (rad, `[0, 2 pi)`).
    pub theta_rad: f64,
}

/// Gap boundary points `A`, `B`, `C` (Eq 5.32–5.36, with the [E25] fallbacks).
pub fn gap_targets(
    stem: &[Point3<f32>],
    h_l_m: f64,
    h_u_m: f64,
    slab_m: f64,
) -> Option<[Point3<f64>; 3]> {
    if stem.is_empty() {
        return None;
    }
    let p64 = |p: &Point3<f32>| Point3::new(p.x as f64, p.y as f64, p.z as f64);
    let centroid = |lo: f64, hi: f64| {
        let mut s = Vector3::zeros();
        let mut n = 0;
        for p in stem {
            let z = p.z as f64;
            if z >= lo && z <= hi {
                s += p64(p).coords;
                n += 1;
            }
        }
        (n > 0).then(|| Point3::from(s / n as f64))
    };
    let mean_xy = {
        let s: Vector3<f64> = stem.iter().map(|p| p64(p).coords).sum();
        s / stem.len() as f64
    };
    let a = centroid(h_l_m - slab_m, h_l_m)
        .or_else(|| {
            stem.iter()
                .filter(|p| (p.z as f64) < h_l_m)
                .max_by(|a, b| a.z.total_cmp(&b.z))
                .map(p64)
        })
        .unwrap_or(Point3::new(mean_xy.x, mean_xy.y, h_l_m));
    let b = centroid(h_u_m, h_u_m + slab_m)
        .or_else(|| {
            stem.iter()
                .filter(|p| (p.z as f64) > h_u_m)
                .min_by(|a, b| a.z.total_cmp(&b.z))
                .map(p64)
        })
        .unwrap_or(Point3::new(mean_xy.x, mean_xy.y, h_u_m));
    let c = Point3::from((a.coords + b.coords) * 0.5);
    Some([a, b, c])
}

#[derive(Clone, Copy)]
struct Aabb {
    lo: Vector3<f64>,
    hi: Vector3<f64>,
}

impl Aabb {
    fn of(points: &[Point3<f64>], pad: f64) -> Aabb {
        let mut lo = Vector3::repeat(f64::INFINITY);
        let mut hi = Vector3::repeat(f64::NEG_INFINITY);
        for p in points {
            lo = lo.inf(&p.coords);
            hi = hi.sup(&p.coords);
        }
        Aabb {
            lo: lo.add_scalar(-pad),
            hi: hi.add_scalar(pad),
        }
    }
    fn contains(&self, p: &Vector3<f64>) -> bool {
        p.x >= self.lo.x
            && p.x <= self.hi.x
            && p.y >= self.lo.y
            && p.y <= self.hi.y
            && p.z >= self.lo.z
            && p.z <= self.hi.z
    }
}

/// Blocking index of one viewpoint position `d` (Eq 5.37, [E25]) over `pts`.
fn blocking_index(
    pts: &[Vector3<f64>],
    targets: &[Point3<f64>; 3],
    d: &Point3<f64>,
    cfg: &OptimizerConfig,
) -> usize {
    let mut corners: Vec<Point3<f64>> = targets.to_vec();
    corners.push(*d);
    let bb = Aabb::of(&corners, cfg.d_block_m);
    let db2 = cfg.d_block_m * cfg.d_block_m;
    let ex2 = cfg.r_excl_m * cfg.r_excl_m;
    let segs: Vec<(Vector3<f64>, Vector3<f64>, f64)> = targets
        .iter()
        .map(|x| {
            let v = d - x;
            (x.coords, v, v.norm_squared())
        })
        .collect();
    pts.iter()
        .filter(|q| bb.contains(q))
        .filter(|q| {
            segs.iter().any(|(x, v, l2)| {
                let w = *q - x;
                if w.norm_squared() < ex2 {
                    return false;
                }
                let t = if *l2 > 0.0 {
                    (w.dot(v) / l2).clamp(0.0, 1.0)
                } else {
                    0.0
                };
                (w - v * t).norm_squared() < db2
            })
        })
        .count()
}

/// Ranks `candidates` (camera poses `T_P_vp`) for the gap `(h_l, h_u)` of `stem` against the
/// merged cloud (§3.11). One quantum per viewpoint; on exhaustion the evaluated candidates are
/// ranked and returned with `BudgetExhausted`.
pub fn rank_viewpoints(
    cloud: &Cloud,
    stem: &[Point3<f32>],
    h_l_m: f64,
    h_u_m: f64,
    candidates: &[Isometry3<f64>],
    cfg: &OptimizerConfig,
    budget: Budget,
) -> Outcome<Vec<RankedViewpoint>> {
    let Some(targets) = gap_targets(stem, h_l_m, h_u_m, cfg.slab_m) else {
        return Outcome {
            result: Vec::new(),
            status: Status::Failed(FailReason::EmptyInput),
            quanta_used: 0,
        };
    };
    let ds: Vec<Point3<f64>> = candidates
        .iter()
        .map(|t| Point3::from(t.translation.vector))
        .collect();
    let mut all = targets.to_vec();
    all.extend_from_slice(&ds);
    let bb = Aabb::of(&all, cfg.d_block_m);
    let near: Vec<Vector3<f64>> = cloud
        .points()
        .iter()
        .map(|p| Vector3::new(p.x as f64, p.y as f64, p.z as f64))
        .filter(|q| bb.contains(q))
        .collect();
    let mut meter = budget.start();
    let mut ranked = Vec::with_capacity(candidates.len());
    for (i, d) in ds.iter().enumerate() {
        if !meter.charge(1) {
            break;
        }
        let mut theta = d.y.atan2(d.x);
        if theta < 0.0 {
            theta += std::f64::consts::TAU;
        }
        ranked.push(RankedViewpoint {
            candidate: i,
            blocking_index: blocking_index(&near, &targets, d, cfg),
            theta_rad: theta,
        });
    }
    let head_on = 1.5 * std::f64::consts::PI;
    ranked.sort_by(|a, b| {
        a.blocking_index.cmp(&b.blocking_index).then(
            (a.theta_rad - head_on)
                .abs()
                .total_cmp(&(b.theta_rad - head_on).abs()),
        )
    });
    Outcome {
        result: ranked,
        status: meter.status(),
        quanta_used: meter.used(),
    }
}
