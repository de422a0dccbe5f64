//! Point-to-point ICP (ALGORITHMS.md §3.4, errata E8/E13): match each transformed source point to
//! its nearest target point, keep pairs closer than `max_corr_m` (strict `<`, §3.7), solve the
//! Kabsch fit of those pairs, accumulate `T = dT * T`, stop when the RMSD change is below
//! `eps_rmse_m` or after `max_iters` updates.
//!
//! Speed without changing the answer:
//! * the target's exact nearest-neighbour tree ([`NnTree`]) is built once ([`IcpTarget`]) and
//!   reused across calls; source points are visited in Morton (Z-curve) order for locality,
//!   and each search starts from the subtree of a target point found nearby (the point's own
//!   last search, or the previous point's), skipping leaves whose point box is too far;
//! * searches are `f32`, all sums `f64` (centred on the target centroid);
//! * **exact correspondence reuse**: each source point caches the query position `q0` of its last
//!   tree search, its [`CACHED_NN`] nearest target points and `lb`, the distance of the last of
//!   them (a lower bound for every other target point; the search radius `2 max_corr_m` when
//!   fewer were found). When the point has since moved by `delta = |q - q0|`, the best cached
//!   point at `q` (distance `b`, ties by index) is the exact nearest neighbour if
//!   `b + delta < lb` (triangle inequality), and no target point lies within `max_corr_m` if
//!   `lb - delta >= max_corr_m` and `b >= max_corr_m`; otherwise the point is searched again,
//!   the search bounded by the farthest cached point (or the previous point's result), which
//!   bounds its K-th neighbour. A small rounding margin makes the tests conservative, so the
//!   correspondences are those of a full search every iteration.
//! * work is split into fixed chunks of [`CHUNK`] source points, claimed dynamically by the
//!   workers of a pool that lives for the whole call (`spatial::pool`: a preempted helper's
//!   chunk is re-run by the caller instead of waited for); chunk partial sums are added in chunk
//!   order, so the result is bit-identical for any thread count.
//!
//! Work quanta: one per source point per correspondence pass (the final evaluation included).

use crate::outcome::{Budget, FailReason, Outcome, Status};
use crate::rigid::kabsch_from_moments;
use crate::spatial::nn::{NnTree, NONE};
use crate::spatial::pool::{with_pool, Abandon};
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

/// An ICP target: its exact nearest-neighbour tree, built once and reused for many sources.
pub struct IcpTarget {
    tree: NnTree,
    centre: Vector3<f64>,
    /// Conservative absolute rounding margin of f32 distances at this cloud's coordinates.
    margin: f32,
}

impl std::fmt::Debug for IcpTarget {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("IcpTarget")
            .field("points", &self.tree.len())
            .finish()
    }
}

impl IcpTarget {
    /// Builds the target (non-finite points are left out).
    pub fn new(points: &[Point3<f32>]) -> Self {
        let mut sum = Vector3::zeros();
        let mut max_abs = 0.0f32;
        let mut n = 0usize;
        for p in points {
            if p.x.is_finite() && p.y.is_finite() && p.z.is_finite() {
                sum += Vector3::new(p.x as f64, p.y as f64, p.z as f64);
                max_abs = max_abs.max(p.x.abs()).max(p.y.abs()).max(p.z.abs());
                n += 1;
            }
        }
        let centre = if n == 0 {
            Vector3::zeros()
        } else {
            sum / n as f64
        };
        IcpTarget {
            tree: NnTree::build_with_leaf(points, ICP_LEAF),
            centre,
            margin: 16.0 * f32::EPSILON * (1.0 + max_abs),
        }
    }

    pub fn len(&self) -> usize {
        self.tree.len()
    }
    pub fn is_empty(&self) -> bool {
        self.tree.is_empty()
    }
    /// The target's nearest-neighbour tree (indices refer to the points given to [`Self::new`]).
    pub fn index(&self) -> &NnTree {
        &self.tree
    }
}

/// Leaf size of the target tree: with warm-started searches and leaf-box pruning
/// ([`NnTree::nearest_k_slots_near`]) larger leaves than [`crate::spatial::nn::LEAF`] are
/// faster (`phenotool bench icp`, 300k points, 2 cores: about 10 % less time than 16).
pub const ICP_LEAF: usize = 48;

/// Target points remembered per source point (see the module doc).
pub const CACHED_NN: usize = 4;

/// Per-source-point cache of the last tree search at query `q0`: the slots of the
/// [`CACHED_NN`] nearest target points (`NONE` where fewer lie within the search radius) and
/// `lb`, a lower bound of the distance from `q0` to every other target point (the distance of
/// the last of them, or the search radius). `lb < 0`: no search yet.
#[derive(Clone, Copy, Debug)]
struct Cached {
    q0: [f32; 3],
    slots: [u32; CACHED_NN],
    lb: f32,
}

const EMPTY: Cached = Cached {
    q0: [0.0; 3],
    slots: [NONE; CACHED_NN],
    lb: -1.0,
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
    src: &[[f32; 3]],
    cache: &mut [Cached],
    target: &IcpTarget,
    r: &Matrix3<f64>,
    t: &Vector3<f64>,
    max_corr: f64,
    abandon: &Abandon,
) -> Option<Moments> {
    let mut m = Moments::zero();
    let max_corr_f = max_corr as f32;
    // Search radius: twice the correspondence distance, so that a point with no target point
    // nearby keeps a useful lower bound (`d1 = radius`) for the skip test below.
    let radius = 2.0 * max_corr_f;
    let bound2 = radius * radius;
    let margin = target.margin;
    let c = target.centre;
    let tree = &target.tree;
    // Slots found by the previous search in this chunk: K distinct points near the next query
    // (the source is in spatial order), so their farthest distance bounds its K-th neighbour.
    let mut prev = [NONE; CACHED_NN];
    for (j, (s, e)) in src.iter().zip(cache.iter_mut()).enumerate() {
        if j % 256 == 0 && abandon.now() {
            return None; // another worker committed this chunk (see `spatial::pool`)
        }
        let q = r * Vector3::new(s[0] as f64, s[1] as f64, s[2] as f64) + t;
        let qf = [q.x as f32, q.y as f32, q.z as f32];
        let mut nn = NONE;
        let mut bound = bound2;
        if e.lb >= 0.0 {
            let delta = dist_f32(&qf, &e.q0);
            // Best remembered point at q (ties by input index) and the farthest of them.
            // Branch-free minimum (which cached point is nearest is unpredictable); an exact
            // tie with the minimum so far (or an infinite distance) is settled below.
            let mut bd = f32::INFINITY;
            let mut worst = 0.0f32;
            let mut all = true;
            let mut tie = false;
            for &c in &e.slots {
                if c == NONE {
                    all = false;
                    continue;
                }
                let d = tree.dist2(c, &qf);
                tie |= d == bd;
                let lt = d < bd;
                bd = if lt { d } else { bd };
                nn = if lt { c } else { nn };
                worst = worst.max(d);
            }
            if tie {
                // Rare: equidistant remembered points; the lowest input index wins.
                bd = f32::INFINITY;
                nn = NONE;
                for &c in e.slots.iter().filter(|&&c| c != NONE) {
                    let d = tree.dist2(c, &qf);
                    if d < bd || (d == bd && (nn == NONE || tree.id(c) < tree.id(nn))) {
                        bd = d;
                        nn = c;
                    }
                }
            }
            let bdist = bd.sqrt();
            if nn != NONE && bdist + delta + margin < e.lb {
                // Every other target point is farther than lb - delta > bdist: exact reuse.
            } else if e.lb - delta - margin >= max_corr_f
                && (nn == NONE || bdist - margin >= max_corr_f)
            {
                continue; // provably no target point within max_corr
            } else {
                if all {
                    bound = bound.min(worst);
                }
                nn = NONE;
            }
        }
        if nn == NONE {
            if bound == bound2 && prev[0] != NONE && prev[CACHED_NN - 1] != NONE {
                let w = prev.iter().fold(0.0f32, |w, &c| w.max(tree.dist2(c, &qf)));
                bound = bound.min(w);
            }
            // Warm start from a point found near here (this point's last search, or the
            // previous search in this chunk); exact whatever the hint.
            let hint = if e.slots[0] != NONE {
                e.slots[0]
            } else {
                prev[0]
            };
            let res = tree.nearest_k_slots_near::<CACHED_NN>(&qf, bound, hint);
            prev = res.map(|c| c.slot);
            m.searches += 1;
            *e = Cached {
                q0: qf,
                slots: res.map(|c| c.slot),
                // A missing entry carries the search bound: still a valid lower bound.
                lb: res[CACHED_NN - 1].d2.sqrt(),
            };
            nn = res[0].slot;
            if nn == NONE || res[0].d2.sqrt() - margin >= max_corr_f {
                continue;
            }
        }
        let tp = tree.point(nn);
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
    Some(m)
}

fn threads_for(requested: usize) -> usize {
    if requested > 0 {
        requested
    } else {
        std::thread::available_parallelism().map_or(1, |n| n.get())
    }
}

/// The finite source points in a locality-preserving (Morton / Z-curve) order, so that
/// consecutive searches touch the same part of the tree. Deterministic.
fn spatial_order(source: &[Point3<f32>]) -> Vec<[f32; 3]> {
    let finite: Vec<[f32; 3]> = source
        .iter()
        .filter(|p| p.x.is_finite() && p.y.is_finite() && p.z.is_finite())
        .map(|p| [p.x, p.y, p.z])
        .collect();
    let mut lo = [f32::INFINITY; 3];
    let mut hi = [f32::NEG_INFINITY; 3];
    for p in &finite {
        for a in 0..3 {
            lo[a] = lo[a].min(p[a]);
            hi[a] = hi[a].max(p[a]);
        }
    }
    let ext = (0..3).map(|a| hi[a] - lo[a]).fold(0.0f32, f32::max);
    if !(ext > 0.0 && ext.is_finite()) {
        return finite;
    }
    let scale = 1023.0 / ext;
    let spread = |v: f32| -> u32 {
        // 10 bits -> every third bit of 30.
        let mut x = (v.clamp(0.0, 1023.0)) as u32;
        x = (x | (x << 16)) & 0x0300_00FF;
        x = (x | (x << 8)) & 0x0300_F00F;
        x = (x | (x << 4)) & 0x030C_30C3;
        (x | (x << 2)) & 0x0924_9249
    };
    let mut keyed: Vec<(u32, u32)> = finite
        .iter()
        .enumerate()
        .map(|(i, p)| {
            let k = (spread((p[0] - lo[0]) * scale) << 2)
                | (spread((p[1] - lo[1]) * scale) << 1)
                | spread((p[2] - lo[2]) * scale);
            (k, i as u32)
        })
        .collect();
    keyed.sort_unstable();
    keyed.iter().map(|&(_, i)| finite[i as usize]).collect()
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
    let src = spatial_order(source);
    let mut cache = vec![EMPTY; src.len()];
    let max_corr = params.max_corr_m;
    // One chunk of one correspondence pass at transform (r, t): a pure function of the chunk's
    // cache at the start of the pass, as `with_pool` requires.
    let chunk_pass =
        |rt: &(Matrix3<f64>, Vector3<f64>), k: usize, cache: &mut [Cached], abandon: &Abandon| {
            let s = &src[k * CHUNK..k * CHUNK + cache.len()];
            pass_chunk(s, cache, target, &rt.0, &rt.1, max_corr, abandon)
        };
    with_pool(&mut cache, CHUNK, threads, chunk_pass, |run| {
        // One pass over all source points; chunk partial sums in chunk order.
        let mut pass = |tf: &Isometry3<f64>| {
            let r = *tf.rotation.to_rotation_matrix().matrix();
            let mut total = Moments::zero();
            for m in run((r, tf.translation.vector)) {
                total.add(&m);
            }
            total
        };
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
            let m = pass(&t);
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
    })
}
