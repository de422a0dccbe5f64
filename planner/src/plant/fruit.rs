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
///
/// A conservative pre-filter ([`vote_excluded`]) first skips the candidates whose fit provably
/// cannot vote; the others are fitted exactly as without it (same neighbour query, same
/// order, same arithmetic), so the votes, and hence the fruits, are the same.
pub fn detect_fruits(
    points: &[Point3<f32>],
    kd: &KdIndex,
    candidates: &[usize],
    cfg: &FruitConfig,
) -> Vec<(Fruit, Vec<usize>)> {
    detect_fruits_with(points, kd, candidates, cfg, true)
}

/// [`detect_fruits`]; `prefilter = false` fits every candidate (the reference the pre-filter
/// is tested against).
fn detect_fruits_with(
    points: &[Point3<f32>],
    kd: &KdIndex,
    candidates: &[usize],
    cfg: &FruitConfig,
    prefilter: bool,
) -> Vec<(Fruit, Vec<usize>)> {
    if cfg.max_radius_m <= 0.0 || candidates.is_empty() {
        return Vec::new();
    }
    let mut ok = vec![false; points.len()];
    for &i in candidates {
        ok[i] = true;
    }
    let grid = prefilter
        .then(|| CandidateGrid::build(points, candidates, cfg.fit_radius_m))
        .flatten();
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
            if grid
                .as_ref()
                .is_some_and(|g| vote_excluded(g, &points[i], cfg))
            {
                continue;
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

/// The candidates in a dense grid of cubic cells of edge slightly above the fit radius, sorted
/// by cell (z fastest), so the fit neighbourhood of any point lies in the 3 x 3 x 3 cells around
/// its own, as 9 contiguous runs (one per x/y column).
struct CandidateGrid {
    lo: [f64; 3],
    cell_m: f64,
    dims: [usize; 3],
    /// Cell `c` holds points `start[c]..start[c + 1]`.
    start: Vec<u32>,
    /// Coordinates of the sorted points.
    x: Vec<f32>,
    y: Vec<f32>,
    z: Vec<f32>,
    /// `fit_radius_m` as the query uses it (`f32`), squared, in `f64`.
    r2: f64,
}

/// Largest grid of [`CandidateGrid`] (cells); a larger extent skips the pre-filter.
const MAX_GRID_CELLS: usize = 1 << 22;

impl CandidateGrid {
    fn build(points: &[Point3<f32>], candidates: &[usize], fit_radius_m: f64) -> Option<Self> {
        let r = fit_radius_m as f32 as f64;
        if r.is_nan() || r <= 0.0 || candidates.is_empty() {
            return None;
        }
        // 1 % above the radius: a point within `r (1 + 1e-5)` of a query is at most one cell
        // away on every axis whatever the rounding of the cell computation.
        let cell_m = r * 1.01;
        let mut lo = [f64::INFINITY; 3];
        let mut hi = [f64::NEG_INFINITY; 3];
        for &i in candidates {
            let p = points[i];
            for (k, x) in [p.x as f64, p.y as f64, p.z as f64].into_iter().enumerate() {
                lo[k] = lo[k].min(x);
                hi[k] = hi[k].max(x);
            }
        }
        let mut dims = [0usize; 3];
        for k in 0..3 {
            let n = ((hi[k] - lo[k]) / cell_m).floor();
            if !(n.is_finite() && n < (1u64 << 20) as f64) {
                return None;
            }
            dims[k] = n as usize + 1;
        }
        let cells = dims[0].checked_mul(dims[1])?.checked_mul(dims[2])?;
        if cells > MAX_GRID_CELLS {
            return None;
        }
        let mut g = CandidateGrid {
            lo,
            cell_m,
            dims,
            start: vec![0; cells + 1],
            x: vec![0.0; candidates.len()],
            y: vec![0.0; candidates.len()],
            z: vec![0.0; candidates.len()],
            r2: r * r,
        };
        let ids: Vec<usize> = candidates
            .iter()
            .map(|&i| {
                let p = &points[i];
                let c: [usize; 3] =
                    std::array::from_fn(|k| g.cell_of([p.x, p.y, p.z][k] as f64, k));
                (c[0] * dims[1] + c[1]) * dims[2] + c[2]
            })
            .collect();
        for &c in &ids {
            g.start[c + 1] += 1;
        }
        for c in 0..cells {
            g.start[c + 1] += g.start[c];
        }
        let mut fill = g.start.clone();
        for (&i, &c) in candidates.iter().zip(&ids) {
            let (p, k) = (points[i], fill[c] as usize);
            (g.x[k], g.y[k], g.z[k]) = (p.x, p.y, p.z);
            fill[c] += 1;
        }
        Some(g)
    }

    /// Cell coordinate of `x` on axis `k`, clamped to the grid.
    fn cell_of(&self, x: f64, k: usize) -> usize {
        let c = ((x - self.lo[k]) / self.cell_m).floor();
        (c.max(0.0) as usize).min(self.dims[k] - 1)
    }
}

/// Whether the sphere fit of candidate `q` in [`detect_fruits`] provably produces no vote.
///
/// Let `L` be the candidates within `fit_radius` of `q` (coordinates `p_j` relative to `q`,
/// `n = |L|`), and suppose the fit votes: it returned `(c, r)` with `r <= max_radius` and RMS
/// residual `<= t` (`max_residual`). With `e_j = |p_j - c| - r`, the algebraic residual of that
/// sphere is `|p_j - c|^2 - r^2 = e_j (2 r + e_j)`, and `|e_j| <= sqrt(n) t`, so the least-squares
/// minimum of the algebraic fit, `m(L) = min_(c,d) sum_j (|p_j|^2 - 2 c.p_j - d)^2`, is at most
/// `n t^2 (2 max_radius + sqrt(n) t)^2`. `m` only grows with the point set, so a lower bound of
/// `m(S)` for any `S` within `L` above that bound (with any `n' >= n`) excludes a vote. Here `S`
/// are the candidates surely within the radius (`d^2 <= r^2 (1 - 1e-5)`), `n'` the count within
/// `r^2 (1 + 1e-5)`: the k-d query (f32, inclusive) returns all of `S` and no point beyond `n'`.
/// The lower bound is `f(x) - g^T A^-1 g` for the computed solution `x` (`f` the residual sum,
/// `A`, `b` the normal equations, `g = A x - b`), with every rounding error bounded generously
/// (Cauchy-Schwarz bounds of the absolute sums); an ill-conditioned or failed solve excludes
/// nothing. `q` itself is a candidate.
fn vote_excluded(g: &CandidateGrid, q: &Point3<f32>, cfg: &FruitConfig) -> bool {
    let o = [q.x as f64, q.y as f64, q.z as f64];
    let (lo_band, hi_band) = (g.r2 * (1.0 - 1e-5), g.r2 * (1.0 + 1e-5));
    let c: [usize; 3] = std::array::from_fn(|k| g.cell_of(o[k], k));
    let (mut n_s, mut n_up) = (0usize, 0usize);
    // Sums over S of row row^T (upper triangle), row |p|^2 and |p|^4, row = (2x, 2y, 2z, 1):
    // the normal equations of the algebraic sphere fit.
    let mut a = [0.0f64; 10];
    let mut b = [0.0f64; 4];
    let mut yy = 0.0f64;
    let range = |c: usize, n: usize| c.saturating_sub(1)..(c + 2).min(n);
    let z = range(c[2], g.dims[2]);
    // Squared distances in f32 (relative error < 1e-6, far inside the 1e-5 bands), then the
    // sums in f64 over the coordinates as the fit sees them (`p - q` of the f32 values).
    let (qx, qy, qz) = (q.x, q.y, q.z);
    let (lo32, hi32) = (
        (lo_band * (1.0 - 1e-6)) as f32,
        (hi_band * (1.0 + 1e-6)) as f32,
    );
    let mut near: Vec<u32> = Vec::with_capacity(1024);
    for cx in range(c[0], g.dims[0]) {
        for cy in range(c[1], g.dims[1]) {
            let col = (cx * g.dims[1] + cy) * g.dims[2];
            let run = g.start[col + z.start] as usize..g.start[col + z.end] as usize;
            let (xs, ys, zs) = (&g.x[run.clone()], &g.y[run.clone()], &g.z[run]);
            // Branch-free pass: the points within the outer band, compacted into `near`.
            near.clear();
            near.resize(xs.len(), 0);
            let mut m = 0;
            for k in 0..xs.len() {
                let (dx, dy, dz) = (xs[k] - qx, ys[k] - qy, zs[k] - qz);
                let d2 = dx * dx + dy * dy + dz * dz;
                near[m] = k as u32;
                m += (d2 <= hi32) as usize;
            }
            n_up += m;
            for &k in &near[..m] {
                let k = k as usize;
                let (dx, dy, dz) = (xs[k] - qx, ys[k] - qy, zs[k] - qz);
                if dx * dx + dy * dy + dz * dz > lo32 {
                    continue;
                }
                n_s += 1;
                let (x, y, z) = (
                    xs[k] as f64 - o[0],
                    ys[k] as f64 - o[1],
                    zs[k] as f64 - o[2],
                );
                let d2 = x * x + y * y + z * z;
                let (r0, r1, r2) = (2.0 * x, 2.0 * y, 2.0 * z);
                a[0] += r0 * r0;
                a[1] += r0 * r1;
                a[2] += r0 * r2;
                a[3] += r0;
                a[4] += r1 * r1;
                a[5] += r1 * r2;
                a[6] += r1;
                a[7] += r2 * r2;
                a[8] += r2;
                b[0] += r0 * d2;
                b[1] += r1 * d2;
                b[2] += r2 * d2;
                b[3] += d2;
                yy += d2 * d2;
            }
        }
    }
    if n_up < 6 {
        // The fit needs 6 points.
        return true;
    }
    a[9] = n_s as f64;
    let am = Matrix4::new(
        a[0], a[1], a[2], a[3], a[1], a[4], a[5], a[6], a[2], a[5], a[7], a[8], a[3], a[6], a[8],
        a[9],
    );
    let bv = Vector4::new(b[0], b[1], b[2], b[3]);
    let Some(ch) = am.cholesky() else {
        return false;
    };
    let x = ch.solve(&bv);
    let inv = ch.inverse();
    // Generous relative rounding bound for sums of n_s terms and the few operations after.
    let eps = 64.0 * (n_s as f64 + 16.0) * f64::EPSILON;
    let s_a: [f64; 4] = std::array::from_fn(|k| am[(k, k)].sqrt());
    let s = yy.sqrt() + (0..4).map(|k| x[k].abs() * s_a[k]).sum::<f64>();
    let inv_norm = inv.norm();
    if !(inv_norm.is_finite() && am.norm() * inv_norm * eps < 1e-3) {
        return false;
    }
    let f = yy - 2.0 * x.dot(&bv) + (am * x).dot(&x);
    let gvec = am * x - bv;
    let g2: f64 = (0..4)
        .map(|k| (gvec[k].abs() + eps * s_a[k] * s).powi(2))
        .sum();
    let lower = f - eps * s * s - 2.0 * g2 * inv_norm;
    let t = cfg.max_residual_m * (1.0 + 1e-9) + 1e-15;
    let n = n_up as f64;
    let bound = n * t * t * (2.0 * cfg.max_radius_m + n.sqrt() * t).powi(2);
    lower > bound * (1.0 + 1e-9)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Timing of the pre-filter against the exact fits it saves, every `P_d1` point of the
    /// issue-2 benchmark plant a candidate (thread CPU time, best of 8; run with
    /// `cargo test --release -p planner --lib prefilter_timing -- --ignored --nocapture`).
    #[test]
    #[ignore]
    fn prefilter_timing() {
        let params = crate::synth::SynthPlantParams::issue2_benchmark(300_000, 0.001);
        let plant = crate::synth::SynthPlant::generate(&params, 1);
        let (sea, _, _) = crate::plant::pipeline::AnalyzeConfig::default().effective();
        let idx = crate::plant::sea::SeaIndex::build(&plant.cloud, &sea).unwrap();
        let pts = idx.d1.points();
        let cand: Vec<usize> = (0..pts.len()).collect();
        let cfg = FruitConfig::default();
        let cpu_ms = || -> f64 {
            let s = std::fs::read_to_string("/proc/thread-self/schedstat").unwrap_or_default();
            s.split_whitespace()
                .next()
                .and_then(|t| t.parse().ok())
                .unwrap_or(0.0)
                / 1e6
        };
        let v = |p: &Point3<f32>| Vector3::new(p.x as f64, p.y as f64, p.z as f64);
        let (mut t_pre, mut t_fit) = (f64::INFINITY, f64::INFINITY);
        for _ in 0..8 {
            let t = cpu_ms();
            let g = CandidateGrid::build(pts, &cand, cfg.fit_radius_m).unwrap();
            let ex = cand
                .iter()
                .filter(|&&i| vote_excluded(&g, &pts[i], &cfg))
                .count();
            t_pre = t_pre.min(cpu_ms() - t);
            let t = cpu_ms();
            let (mut nb, mut local, mut fits) = (Vec::new(), Vec::new(), 0);
            for &i in &cand {
                nb.clear();
                idx.kd.within(&pts[i], cfg.fit_radius_m as f32, &mut nb);
                let o = v(&pts[i]);
                local.clear();
                local.extend(nb.iter().map(|&j| v(&pts[j]) - o));
                fits +=
                    fit_sphere_in(&local, cfg.min_radius_m, cfg.max_radius_m).is_some() as usize;
            }
            t_fit = t_fit.min(cpu_ms() - t);
            eprintln!(
                "excluded {ex} of {}, fits in radius range {fits}",
                cand.len()
            );
        }
        eprintln!("thread CPU, best of 8: pre-filter {t_pre:.2} ms, exact fits {t_fit:.2} ms");
    }

    /// A noisy sphere (fruit) of radius 45 mm lying on a wavy, noisy sheet (blade): the
    /// pre-filter changes neither the fruits nor their members, and never excludes a candidate
    /// whose fit votes.
    #[test]
    fn prefilter_keeps_every_vote() {
        use rand::{Rng, SeedableRng};
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(7);
        let mut pts = Vec::new();
        let mut noise = |s: f32| (rng.gen::<f32>() - 0.5) * 2.0 * s;
        // Sheet on a 5 mm grid, 0.3 x 0.3 m, gently curved.
        for i in 0..60 {
            for j in 0..60 {
                let (x, y) = (i as f32 * 0.005 - 0.15, j as f32 * 0.005 - 0.15);
                let z = 0.02 * (x * 12.0).sin() * (y * 9.0).cos();
                pts.push(Point3::new(
                    x + noise(0.001),
                    y + noise(0.001),
                    z + noise(0.001),
                ));
            }
        }
        // Sphere: upper part of a 45 mm ball centred above the sheet, points ~5 mm apart.
        let c = Vector3::new(0.03f32, -0.02, 0.08);
        let n = 600;
        for k in 0..n {
            let zc = 1.0 - 2.0 * (k as f32 + 0.5) / n as f32;
            let ph = k as f32 * 2.399_963;
            let rho = (1.0 - zc * zc).sqrt();
            let u = Vector3::new(rho * ph.cos(), rho * ph.sin(), zc);
            let p = c + u * (0.045 + noise(0.0003));
            pts.push(Point3::from(p));
        }
        let kd = KdIndex::build(&pts);
        let cand: Vec<usize> = (0..pts.len()).collect();
        let cfg = FruitConfig::default();
        let with = detect_fruits_with(&pts, &kd, &cand, &cfg, true);
        let without = detect_fruits_with(&pts, &kd, &cand, &cfg, false);
        assert_eq!(with.len(), 1, "{with:?}");
        assert_eq!(with, without);
        let grid = CandidateGrid::build(&pts, &cand, cfg.fit_radius_m).unwrap();
        let v = |p: &Point3<f32>| Vector3::new(p.x as f64, p.y as f64, p.z as f64);
        let (mut voting, mut excluded) = (0, 0);
        let mut nbrs = Vec::new();
        for &i in &cand {
            nbrs.clear();
            kd.within(&pts[i], cfg.fit_radius_m as f32, &mut nbrs);
            let o = v(&pts[i]);
            let local: Vec<_> = nbrs.iter().map(|&j| v(&pts[j]) - o).collect();
            let votes = fit_sphere_in(&local, cfg.min_radius_m, cfg.max_radius_m)
                .is_some_and(|(_, _, res)| res <= cfg.max_residual_m);
            let ex = vote_excluded(&grid, &pts[i], &cfg);
            assert!(!(votes && ex), "candidate {i} votes but was excluded");
            voting += votes as usize;
            excluded += ex as usize;
        }
        assert!(voting > 100, "{voting}");
        // The blade, away from the fruit, is excluded.
        assert!(excluded > 3000, "{excluded} of {}", cand.len());
    }
}
