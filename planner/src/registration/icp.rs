//! Point-to-point ICP (ALGORITHMS.md §3.4, errata E8/E13): match each transformed source point to
//! its nearest target point, keep pairs closer than `max_corr_m` (strict `<`, §3.7), solve the
//! Kabsch fit of those pairs, accumulate `T = dT * T`, stop when the RMSD change is below
//! `eps_rmse_m` or after `max_iters` updates.
//!
//! Speed without changing the answer:
//! * the target's k-d tree is built once ([`IcpTarget`]) and reused across calls;
//! * searches are `f32`, all sums `f64` (centred on the target centroid);
//! * **exact correspondence reuse**: each source point caches the query position `q0` of its last
//!   tree search and the distances `d1 <= d2` of its two nearest target points. When the point
//!   has since moved by `delta = |q - q0|`, the cached nearest point is still the nearest if
//!   `d1 + 2 delta < d2` (triangle inequality), and no target point lies within `max_corr_m` if
//!   `d1 - delta >= max_corr_m`; only the other points are searched again (a small rounding margin
//!   makes both tests conservative). Near convergence almost no point needs a search.
//! * work is split into fixed chunks of [`CHUNK`] source points whose partial sums are added in
//!   chunk order, so the result is bit-identical for any thread count.
//!
//! Work quanta: one per source point per correspondence pass (the final evaluation included).

use crate::outcome::{Budget, FailReason, Outcome, Status};
use crate::rigid::kabsch_from_moments;
use crate::spatial::KdIndex;
use nalgebra::{Isometry3, Matrix3, Point3, Vector3};

/// Source points per work chunk (fixed: determinism does not depend on the thread count).
pub const CHUNK: usize = 4096;

/// ICP parameters (ALGORITHMS.md §4: `d_icp`, `iter_icp`, `eps`).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct IcpParams {
    /// Maximum correspondence distance (pairs with `d < max_corr_m` count).
    pub max_corr_m: f64,
    /// Maximum number of transform updates.
    pub max_iters: usize,
    /// Stop when `|rmse_prev - rmse| < eps_rmse_m`.
    pub eps_rmse_m: f64,
    /// Worker threads (0 = all available cores). Does not change the result.
    pub threads: usize,
}

impl Default for IcpParams {
    /// ALGORITHMS.md §4 defaults: 0.01 m, 50 iterations, 1e-6 m.
    fn default() -> Self {
        IcpParams {
            max_corr_m: 0.01,
            max_iters: 50,
            eps_rmse_m: 1e-6,
            threads: 0,
        }
    }
}

/// Result of [`icp`]. `rmse_m`, `fitness` and `correspondences` are measured at `transform`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct IcpResult {
    /// `T_target_source`: maps source points onto the target.
    pub transform: Isometry3<f64>,
    /// RMS distance of the correspondences.
    pub rmse_m: f64,
    /// Overlap: correspondences / source points (finite ones and not).
    pub fitness: f64,
    /// Transform updates applied.
    pub iterations: usize,
    /// Source points with a target point closer than `max_corr_m`.
    pub correspondences: usize,
    /// Tree searches actually run (the rest were reused exactly); diagnostic.
    pub searches: u64,
}

/// An ICP target: its points and k-d tree, built once and reused for many sources.
pub struct IcpTarget {
    points: Vec<[f32; 3]>,
    tree: KdIndex,
    centre: Vector3<f64>,
    /// Conservative absolute rounding margin of f32 distances at this cloud's coordinates.
    margin: f32,
}

impl std::fmt::Debug for IcpTarget {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("IcpTarget")
            .field("points", &self.points.len())
            .finish()
    }
}

impl IcpTarget {
    /// Builds the target (non-finite points are left out).
    pub fn new(points: &[Point3<f32>]) -> Self {
        let finite: Vec<Point3<f32>> = points
            .iter()
            .filter(|p| p.x.is_finite() && p.y.is_finite() && p.z.is_finite())
            .copied()
            .collect();
        let mut sum = Vector3::zeros();
        let mut max_abs = 0.0f32;
        for p in &finite {
            sum += Vector3::new(p.x as f64, p.y as f64, p.z as f64);
            max_abs = max_abs.max(p.x.abs()).max(p.y.abs()).max(p.z.abs());
        }
        let centre = if finite.is_empty() {
            Vector3::zeros()
        } else {
            sum / finite.len() as f64
        };
        IcpTarget {
            tree: KdIndex::build(&finite),
            points: finite.iter().map(|p| [p.x, p.y, p.z]).collect(),
            centre,
            margin: 16.0 * f32::EPSILON * (1.0 + max_abs),
        }
    }

    pub fn len(&self) -> usize {
        self.points.len()
    }
    pub fn is_empty(&self) -> bool {
        self.points.is_empty()
    }
    pub fn index(&self) -> &KdIndex {
        &self.tree
    }
}

/// Per-source-point cache of the last tree search.
#[derive(Clone, Copy, Debug)]
struct Cached {
    q0: [f32; 3],
    nn: u32,
    d1: f32,
    d2: f32,
    valid: bool,
}

const EMPTY: Cached = Cached {
    q0: [0.0; 3],
    nn: 0,
    d1: 0.0,
    d2: 0.0,
    valid: false,
};

/// Partial sums of one pass over a chunk (coordinates centred on the target centroid).
#[derive(Clone, Copy, Debug)]
struct Moments {
    n: u64,
    s: Vector3<f64>,
    t: Vector3<f64>,
    st: Matrix3<f64>,
    d2: f64,
    searches: u64,
}

impl Moments {
    fn zero() -> Self {
        Moments {
            n: 0,
            s: Vector3::zeros(),
            t: Vector3::zeros(),
            st: Matrix3::zeros(),
            d2: 0.0,
            searches: 0,
        }
    }
    fn add(&mut self, o: &Moments) {
        self.n += o.n;
        self.s += o.s;
        self.t += o.t;
        self.st += o.st;
        self.d2 += o.d2;
        self.searches += o.searches;
    }
    fn rmse(&self) -> f64 {
        if self.n == 0 {
            0.0
        } else {
            (self.d2 / self.n as f64).sqrt()
        }
    }
}

#[inline]
fn dist_f32(a: &[f32; 3], b: &[f32; 3]) -> f32 {
    let dx = a[0] - b[0];
    let dy = a[1] - b[1];
    let dz = a[2] - b[2];
    (dx * dx + dy * dy + dz * dz).sqrt()
}

/// One correspondence pass over a chunk at transform `(r, t)` (world frame).
fn pass_chunk(
    src: &[Point3<f32>],
    cache: &mut [Cached],
    target: &IcpTarget,
    r: &Matrix3<f64>,
    t: &Vector3<f64>,
    max_corr: f64,
) -> Moments {
    let mut m = Moments::zero();
    let max_corr_f = max_corr as f32;
    let margin = target.margin;
    let c = target.centre;
    for (s, e) in src.iter().zip(cache.iter_mut()) {
        if !(s.x.is_finite() && s.y.is_finite() && s.z.is_finite()) {
            continue;
        }
        let q = r * Vector3::new(s.x as f64, s.y as f64, s.z as f64) + t;
        let qf = [q.x as f32, q.y as f32, q.z as f32];
        let mut reuse = false;
        if e.valid {
            let delta = dist_f32(&qf, &e.q0);
            if e.d1 - delta - margin >= max_corr_f {
                continue; // provably no target point within max_corr
            }
            reuse = e.d1 + 2.0 * delta + margin < e.d2;
        }
        if !reuse {
            let Some([a, b]) = target.tree.nearest_two_sq(&qf) else {
                continue;
            };
            m.searches += 1;
            *e = Cached {
                q0: qf,
                nn: a.0,
                d1: a.1.sqrt(),
                d2: b.1.sqrt(),
                valid: true,
            };
            if e.d1 - margin >= max_corr_f {
                continue;
            }
        }
        let tp = target.points[e.nn as usize];
        let tv = Vector3::new(tp[0] as f64, tp[1] as f64, tp[2] as f64);
        let d2 = (q - tv).norm_squared();
        if d2 < max_corr * max_corr {
            let sc = q - c;
            let tc = tv - c;
            m.n += 1;
            m.s += sc;
            m.t += tc;
            m.st += sc * tc.transpose();
            m.d2 += d2;
        }
    }
    m
}

fn threads_for(requested: usize) -> usize {
    if requested > 0 {
        requested
    } else {
        std::thread::available_parallelism().map_or(1, |n| n.get())
    }
}

/// One chunk's work: its output slot, source points and cache entries.
type Job<'a> = (&'a mut Moments, &'a [Point3<f32>], &'a mut [Cached]);

/// One pass over all source points; chunk partial sums reduced in chunk order.
fn pass(
    src: &[Point3<f32>],
    cache: &mut [Cached],
    target: &IcpTarget,
    tf: &Isometry3<f64>,
    max_corr: f64,
    threads: usize,
) -> Moments {
    let r = *tf.rotation.to_rotation_matrix().matrix();
    let t = tf.translation.vector;
    let n_chunks = src.len().div_ceil(CHUNK);
    let mut partial = vec![Moments::zero(); n_chunks];
    let threads = threads.min(n_chunks).max(1);
    if threads == 1 {
        for ((p, s), c) in partial
            .iter_mut()
            .zip(src.chunks(CHUNK))
            .zip(cache.chunks_mut(CHUNK))
        {
            *p = pass_chunk(s, c, target, &r, &t, max_corr);
        }
    } else {
        // Static interleaved assignment of chunks to workers; each writes its own slots.
        let mut jobs: Vec<Vec<Job<'_>>> = (0..threads).map(|_| Vec::new()).collect();
        for (k, ((p, s), c)) in partial
            .iter_mut()
            .zip(src.chunks(CHUNK))
            .zip(cache.chunks_mut(CHUNK))
            .enumerate()
        {
            jobs[k % threads].push((p, s, c));
        }
        std::thread::scope(|scope| {
            for job in jobs {
                scope.spawn(move || {
                    for (p, s, c) in job {
                        *p = pass_chunk(s, c, target, &r, &t, max_corr);
                    }
                });
            }
        });
    }
    let mut total = Moments::zero();
    for p in &partial {
        total.add(p);
    }
    total
}

/// Kabsch step from moments (centred frame) mapped back to the world frame.
fn solve(m: &Moments, centre: &Vector3<f64>) -> Option<Isometry3<f64>> {
    let n = m.n as f64;
    let sb = m.s / n;
    let tb = m.t / n;
    let h = m.st - n * sb * tb.transpose();
    let d = kabsch_from_moments(&h, &sb, &tb)?;
    // t_c = R s_c + t'  =>  t = R s + (c - R c + t').
    let tr = centre - d.rotation * centre + d.translation.vector;
    Some(Isometry3::from_parts(tr.into(), d.rotation))
}

/// Point-to-point ICP of `source` onto `target` from the initial guess `init`
/// (`T_target_source`). See the module doc for the algorithm and its exactness.
///
/// Status: `Done` on convergence or after `max_iters` updates; `BudgetExhausted` with the last
/// evaluated transform; `Failed` for an empty input or fewer than 3 correspondences (result:
/// the last transform, identity-initialised metrics).
pub fn icp(
    source: &[Point3<f32>],
    target: &IcpTarget,
    init: &Isometry3<f64>,
    params: &IcpParams,
    budget: Budget,
) -> Outcome<IcpResult> {
    let mut meter = budget.start();
    let n_src = source.len();
    let mut res = IcpResult {
        transform: *init,
        rmse_m: 0.0,
        fitness: 0.0,
        iterations: 0,
        correspondences: 0,
        searches: 0,
    };
    let fail = |res: IcpResult, reason: FailReason, used: u64| Outcome {
        result: res,
        status: Status::Failed(reason),
        quanta_used: used,
    };
    if n_src == 0 || target.is_empty() {
        return fail(res, FailReason::EmptyInput, 0);
    }
    let threads = threads_for(params.threads);
    let mut cache = vec![EMPTY; n_src];
    let mut prev_rmse: Option<f64> = None;
    let mut t = *init;
    loop {
        if !meter.charge(n_src as u64) {
            return Outcome {
                result: res,
                status: Status::BudgetExhausted,
                quanta_used: meter.used(),
            };
        }
        let m = pass(source, &mut cache, target, &t, params.max_corr_m, threads);
        res.searches += m.searches;
        res.transform = t;
        res.rmse_m = m.rmse();
        res.correspondences = m.n as usize;
        res.fitness = m.n as f64 / n_src as f64;
        if m.n < 3 {
            return fail(
                res,
                FailReason::TooFewPoints {
                    needed: 3,
                    got: m.n as usize,
                },
                meter.used(),
            );
        }
        let rmse = m.rmse();
        let converged = prev_rmse.is_some_and(|p| (p - rmse).abs() < params.eps_rmse_m);
        if converged || res.iterations >= params.max_iters {
            return Outcome::done(res, meter.used());
        }
        prev_rmse = Some(rmse);
        let Some(d) = solve(&m, &target.centre) else {
            return fail(
                res,
                FailReason::Degenerate("correspondences are collinear".into()),
                meter.used(),
            );
        };
        t = d * t;
        res.iterations += 1;
    }
}
