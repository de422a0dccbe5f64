//! Fruit detection by sphere voting, not in the thesis (§3.12 only knows stem, petiole and leaf;
//! a melon fruit there ends up as "leaf" or "petiole"). Every point fits a sphere to its
//! neighbourhood (algebraic least squares); fits with a fruit-sized radius and a small residual
//! vote for their centre. A fruit is a round blob, so its votes pile up at one centre, while a
//! curved blade gives few such fits and scattered centres. Centre clusters with enough votes
//! become fruits; every point within `shell` of a fruit's sphere is labelled fruit.

use crate::cloud::Cloud;
use crate::spatial::pool::{with_pool, Abandon};
use crate::spatial::{euclidean_clusters, EceParams, KdIndex};
use nalgebra::{Matrix4, Point3, Vector3, Vector4};

/// Fruit detection parameters (all lengths in metres; `max_radius_m = 0` disables detection).
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(default)]
pub struct FruitConfig {
    /// Smallest fruit radius (0.03 m).
    pub min_radius_m: f64,
    /// Largest fitted fruit radius (0.062 m; the fit of voxel centroids underestimates a sphere slightly, and curved blades fit radii from ~0.065 m up). 0 = no detection.
    pub max_radius_m: f64,
    /// Neighbourhood radius of each point's sphere fit (0.025 m).
    pub fit_radius_m: f64,
    /// Maximum RMS distance of the neighbourhood from its fitted sphere (0.0008 m: the fruit is a smooth sphere, blades are lobed and saddle-shaped).
    pub max_residual_m: f64,
    /// Centres within this distance vote together (0.007 m).
    pub vote_tolerance_m: f64,
    /// Minimum votes (points) for a fruit (30).
    pub min_votes: usize,
    /// Points within this distance of a fruit's sphere surface are fruit (0.008 m).
    pub shell_m: f64,
}

impl Default for FruitConfig {
    fn default() -> Self {
        FruitConfig {
            min_radius_m: 0.03,
            max_radius_m: 0.062,
            fit_radius_m: 0.025,
            max_residual_m: 0.0008,
            vote_tolerance_m: 0.007,
            min_votes: 30,
            shell_m: 0.008,
        }
    }
}

impl FruitConfig {
    /// Multiplies every length by `k`.
    pub fn scaled(&self, k: f64) -> FruitConfig {
        FruitConfig {
            min_radius_m: self.min_radius_m * k,
            max_radius_m: self.max_radius_m * k,
            fit_radius_m: self.fit_radius_m * k,
            max_residual_m: self.max_residual_m * k,
            vote_tolerance_m: self.vote_tolerance_m * k,
            shell_m: self.shell_m * k,
            ..*self
        }
    }
}

/// A detected fruit.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize)]
pub struct Fruit {
    pub center_m: [f64; 3],
    pub radius_m: f64,
    pub votes: usize,
    /// Length of the mean unit vector from the centre to the members (1 = a single point
    /// direction, ~0.5 = a hemisphere seen, 0 = the whole sphere).
    pub direction_bias: f64,
}

/// Algebraic sphere fit `|p|^2 = 2 c.p + d` (coordinates relative to `origin`); returns centre,
/// radius and RMS radial residual. `None` when degenerate.
pub fn fit_sphere(pts: &[Vector3<f64>]) -> Option<(Vector3<f64>, f64, f64)> {
    fit_sphere_in(pts, f64::NEG_INFINITY, f64::INFINITY)
}

/// [`fit_sphere`], `None` also when the radius is outside `[r_min, r_max]` (the residual is
/// then not computed; otherwise the same values).
fn fit_sphere_in(pts: &[Vector3<f64>], r_min: f64, r_max: f64) -> Option<(Vector3<f64>, f64, f64)> {
    if pts.len() < 6 {
        return None;
    }
    let mut a = Matrix4::<f64>::zeros();
    let mut b = Vector4::<f64>::zeros();
    for p in pts {
        let row = Vector4::new(2.0 * p.x, 2.0 * p.y, 2.0 * p.z, 1.0);
        a += row * row.transpose();
        b += row * p.norm_squared();
    }
    let x = a.cholesky()?.solve(&b);
    let c = Vector3::new(x[0], x[1], x[2]);
    let r2 = x[3] + c.norm_squared();
    if r2.is_nan() || r2 <= 0.0 {
        return None;
    }
    let r = r2.sqrt();
    if !(r >= r_min && r <= r_max) {
        return None;
    }
    let res = (pts
        .iter()
        .map(|p| ((p - c).norm() - r).powi(2))
        .sum::<f64>()
        / pts.len() as f64)
        .sqrt();
    Some((c, r, res))
}

/// Candidates per work chunk of the sphere fits in [`detect_fruits`].
const FIT_CHUNK: usize = 2048;

/// Detects fruits among `candidates` (indices into `points`, searched in `kd` built over
/// `points`). Returns the fruits and, per fruit, the member indices (subset of `candidates`).
pub fn detect_fruits(
    points: &[Point3<f32>],
    kd: &KdIndex,
    candidates: &[usize],
    cfg: &FruitConfig,
) -> Vec<(Fruit, Vec<usize>)> {
    if cfg.max_radius_m <= 0.0 || candidates.is_empty() {
        return Vec::new();
    }
    let mut ok = vec![false; points.len()];
    for &i in candidates {
        ok[i] = true;
    }
    let v = |p: &Point3<f32>| Vector3::new(p.x as f64, p.y as f64, p.z as f64);
    // One fit per candidate, independent of the others: chunks run on up to 2 threads and
    // their votes are concatenated in candidate order (as one loop over the candidates).
    let fit_chunk = |_: &(), k: usize, chunk: &mut [()], ab: &Abandon| {
        let mut nbrs = Vec::new();
        let mut local = Vec::new();
        let mut votes = Vec::new();
        let base = k * FIT_CHUNK;
        for (j, &i) in candidates[base..base + chunk.len()].iter().enumerate() {
            if j % 128 == 0 && ab.now() {
                return None;
            }
            nbrs.clear();
            kd.within(&points[i], cfg.fit_radius_m as f32, &mut nbrs);
            let o = v(&points[i]);
            local.clear();
            local.extend(nbrs.iter().filter(|&&j| ok[j]).map(|&j| v(&points[j]) - o));
            if let Some((c, r, res)) = fit_sphere_in(&local, cfg.min_radius_m, cfg.max_radius_m) {
                if res <= cfg.max_residual_m {
                    let c = c + o;
                    votes.push((Point3::new(c.x as f32, c.y as f32, c.z as f32), r));
                }
            }
        }
        Some(votes)
    };
    let threads = std::thread::available_parallelism().map_or(1, |n| n.get().min(2));
    let mut unit = vec![(); candidates.len()];
    let (centres, radii): (Vec<Point3<f32>>, Vec<f64>) =
        with_pool(&mut unit, FIT_CHUNK, threads, fit_chunk, |pass| pass(()))
            .into_iter()
            .flatten()
            .unzip();
    let votes = Cloud::from_points(centres.clone());
    let clusters = euclidean_clusters(
        &votes,
        &EceParams::new(cfg.vote_tolerance_m as f32, cfg.min_votes.max(1)),
    );
    let mut out = Vec::new();
    for cl in clusters {
        let n = cl.len() as f64;
        let c = cl.iter().fold(Vector3::zeros(), |a, &k| a + v(&centres[k])) / n;
        let mut rs: Vec<f64> = cl.iter().map(|&k| radii[k]).collect();
        rs.sort_by(f64::total_cmp);
        let r = rs[rs.len() / 2];
        let members: Vec<usize> = candidates
            .iter()
            .copied()
            .filter(|&i| ((v(&points[i]) - c).norm() - r).abs() <= cfg.shell_m)
            .collect();
        let bias = members
            .iter()
            .fold(Vector3::zeros(), |a, &i| {
                a + (v(&points[i]) - c).try_normalize(1e-12).unwrap_or_default()
            })
            .norm()
            / members.len().max(1) as f64;
        out.push((
            Fruit {
                center_m: [c.x, c.y, c.z],
                radius_m: r,
                votes: cl.len(),
                direction_bias: bias,
            },
            members,
        ));
    }
    out
}
