//! Euclidean cluster extraction, PCL semantics (ALGORITHMS.md §3.3, erratum E12): connected
//! components of the graph "distance <= tol", keeping components with
//! `min_size <= size <= max_size`.
//!
//! **Output order** (stable API): clusters sorted by size (descending), ties by their smallest
//! point index (ascending); indices inside a cluster ascend. Non-finite points never cluster.
//!
//! **Tie semantics**: two points are neighbours iff [`within_tolerance`] holds, i.e. the `f32`
//! squared distance `dx*dx + dy*dy + dz*dz` (in that order, no fused multiply-add) is `<=` the
//! `f32` `tol*tol` — the boundary is *inclusive*. The fast path and the brute-force reference use
//! this one predicate, so their clusters are identical, ties included.
//!
//! **Tolerance domain** ([`effective_tolerance`]): a NaN or negative tolerance joins nothing
//! (every finite point is its own cluster); a tolerance whose `f32` square overflows (`+inf`
//! included) is taken as the largest one with a finite square.
//!
//! Fast path (instead of one radius query per point; the grid-DBSCAN idea): hash the points into
//! cubic sub-cells of edge `e = tol / sqrt(3) * (1 - 1e-3)`, so that any two points of one
//! sub-cell are within `tol` under the `f32` predicate (true distance `< sqrt(3) e`, far more
//! margin than `f32` rounding needs); each sub-cell is therefore one piece from the start, and
//! union-find runs over sub-cells, not points. A neighbour pair lies at most 2 sub-cells apart per
//! axis (`2 e > tol`), so each sub-cell is linked to its 62 "forward" neighbours within +-2: a
//! pair of sub-cells already in one component is skipped without a distance test, otherwise
//! their points are tested until the first pair within `tol` joins them. The partition is the
//! same as joining every pair within `tol`, ties included. Neighbour sub-cells are found by one
//! monotone cursor per row of the sorted keys (no search). Work quanta for the budgeted variant:
//! one per point whose sub-cell neighbourhood has been processed.

use super::grid::PackedGrid;
use super::kd::KdIndex;
use crate::cloud::Cloud;
use crate::outcome::{Budget, Outcome};
use nalgebra::Point3;

/// Parameters of [`euclidean_clusters`].
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct EceParams {
    pub tolerance_m: f32,
    pub min_size: usize,
    pub max_size: usize,
}

impl EceParams {
    pub fn new(tolerance_m: f32, min_size: usize) -> Self {
        EceParams {
            tolerance_m,
            min_size,
            max_size: usize::MAX,
        }
    }
}

/// The neighbour predicate of ECE (see module doc): inclusive, in `f32`.
#[inline]
pub fn within_tolerance(a: &Point3<f32>, b: &Point3<f32>, tol_m: f32) -> bool {
    let dx = a.x - b.x;
    let dy = a.y - b.y;
    let dz = a.z - b.z;
    dx * dx + dy * dy + dz * dz <= tol_m * tol_m
}

/// Union-find with path halving and union by index (smaller root wins: deterministic).
struct Dsu {
    parent: Vec<u32>,
}

impl Dsu {
    fn new(n: usize) -> Self {
        Dsu {
            parent: (0..n as u32).collect(),
        }
    }
    #[inline]
    fn find(&mut self, mut x: u32) -> u32 {
        while self.parent[x as usize] != x {
            let gp = self.parent[self.parent[x as usize] as usize];
            self.parent[x as usize] = gp;
            x = gp;
        }
        x
    }
    #[inline]
    fn union_roots(&mut self, a: u32, b: u32) {
        if a < b {
            self.parent[b as usize] = a;
        } else {
            self.parent[a as usize] = b;
        }
    }
}

/// Clusters of point indices (see module doc for order and tie semantics).
pub fn euclidean_clusters(cloud: &Cloud, params: &EceParams) -> Vec<Vec<usize>> {
    euclidean_clusters_budgeted(cloud, params, Budget::UNLIMITED).result
}

/// [`euclidean_clusters`] under a budget. On exhaustion the result holds the components found so
/// far (a finer partition of the true clusters: sub-cells not yet processed are not joined to
/// their neighbours).
pub fn euclidean_clusters_budgeted(
    cloud: &Cloud,
    params: &EceParams,
    budget: Budget,
) -> Outcome<Vec<Vec<usize>>> {
    let pts = cloud.points();
    let tol = effective_tolerance(params.tolerance_m);
    let mut meter = budget.start();
    let finite: Vec<u32> = (0..pts.len() as u32)
        .filter(|&i| {
            let p = pts[i as usize];
            p.x.is_finite() && p.y.is_finite() && p.z.is_finite()
        })
        .collect();
    let grid = if tol >= MIN_GRID_TOL_M && tol.is_finite() {
        PackedGrid::fit_spare(pts, subcell_edge_m(tol), 2)
    } else {
        None
    };
    // `order[k]` = original index of the k-th point; `roots[k]` its component (< order.len()).
    let (order, roots) = match grid {
        Some(g) => grid_components(pts, &finite, &g, tol, &mut meter),
        None => kd_components(pts, &finite, tol, &mut meter),
    };
    let clusters = collect(pts.len(), &order, &roots, params);
    Outcome {
        result: clusters,
        status: meter.status(),
        quanta_used: meter.used(),
    }
}

/// The tolerance the predicate is applied with (module doc, "Tolerance domain"): NaN and
/// negative tolerances join nothing (returned as NaN, for which [`within_tolerance`] is always
/// false); tolerances whose `f32` square overflows (up to `+inf`) become the largest tolerance
/// with a finite square (pairs whose squared distance overflows are then not neighbours).
pub fn effective_tolerance(tol_m: f32) -> f32 {
    if tol_m.is_nan() || tol_m < 0.0 {
        return f32::NAN;
    }
    let mut t = tol_m.min(f32::MAX.sqrt());
    while (t * t).is_infinite() {
        t = f32::from_bits(t.to_bits() - 1);
    }
    t
}

/// Below this tolerance the sub-cell argument could meet `f32` underflow of squared distances;
/// such tolerances take the general path.
const MIN_GRID_TOL_M: f32 = 1e-6;

/// Sub-cell edge for tolerance `tol` (module doc): two points of one sub-cell are neighbours.
fn subcell_edge_m(tol: f32) -> f64 {
    tol as f64 / 3f64.sqrt() * (1.0 - 1e-3)
}

/// Whether some point of `a` and some point of `b` are within `tol`.
#[inline]
fn any_pair_within(a: &[Point3<f32>], b: &[Point3<f32>], tol: f32) -> bool {
    a.iter()
        .any(|pa| b.iter().any(|pb| within_tolerance(pa, pb, tol)))
}

fn grid_components(
    pts: &[Point3<f32>],
    finite: &[u32],
    g: &PackedGrid,
    tol: f32,
    meter: &mut crate::outcome::BudgetMeter,
) -> (Vec<u32>, Vec<u32>) {
    let mut keyed: Vec<(u64, u32)> = finite
        .iter()
        .map(|&i| (g.key(&pts[i as usize]), i))
        .collect();
    keyed.sort_unstable();
    let order: Vec<u32> = keyed.iter().map(|k| k.1).collect();
    let sp: Vec<Point3<f32>> = order.iter().map(|&i| pts[i as usize]).collect();
    // Sub-cells: unique keys and their [start, end) ranges in cell order.
    let mut keys: Vec<u64> = Vec::new();
    let mut starts: Vec<u32> = Vec::new();
    let mut cell_of: Vec<u32> = Vec::with_capacity(keyed.len());
    for (k, &(key, _)) in keyed.iter().enumerate() {
        if keys.last() != Some(&key) {
            keys.push(key);
            starts.push(k as u32);
        }
        cell_of.push(keys.len() as u32 - 1);
    }
    starts.push(keyed.len() as u32);
    drop(keyed);
    let mut dsu = Dsu::new(keys.len());
    let range = |c: usize| starts[c] as usize..starts[c + 1] as usize;
    // Forward rows of the +-2 neighbourhood: (dx, dy) after (0, 0) in key order, each over
    // dz in -2..=2; the (0, 0) row itself is the next cells of the same column (dz = 1, 2).
    let mut rows: Vec<(i64, i64)> = Vec::new();
    for dx in 0..=2i64 {
        for dy in -2..=2i64 {
            if dx > 0 || dy > 0 {
                rows.push((dx, dy));
            }
        }
    }
    // One cursor per row: the first key of the row's window only grows with `key`.
    let mut cursor = vec![0usize; rows.len()];
    let link = |dsu: &mut Dsu, c: usize, n: usize| {
        let (ra, rb) = (dsu.find(c as u32), dsu.find(n as u32));
        if ra != rb && any_pair_within(&sp[range(c)], &sp[range(n)], tol) {
            dsu.union_roots(ra, rb);
        }
    };
    for c in 0..keys.len() {
        if !meter.charge(range(c).len() as u64) {
            break;
        }
        let key = keys[c];
        let column_end = PackedGrid::offset(key, 0, 0, 2);
        let mut n = c + 1;
        while n < keys.len() && keys[n] <= column_end {
            link(&mut dsu, c, n);
            n += 1;
        }
        for (&(dx, dy), cur) in rows.iter().zip(cursor.iter_mut()) {
            let first = PackedGrid::offset(key, dx, dy, -2);
            let last = PackedGrid::offset(key, dx, dy, 2);
            while *cur < keys.len() && keys[*cur] < first {
                *cur += 1;
            }
            let mut n = *cur;
            while n < keys.len() && keys[n] <= last {
                link(&mut dsu, c, n);
                n += 1;
            }
        }
    }
    let roots = cell_of.iter().map(|&c| dsu.find(c)).collect();
    (order, roots)
}

/// General path (tolerance not positive, or coordinates spanning more than 2^21 cells): one
/// k-d radius query per point, a slightly larger radius, filtered by [`within_tolerance`].
fn kd_components(
    pts: &[Point3<f32>],
    finite: &[u32],
    tol: f32,
    meter: &mut crate::outcome::BudgetMeter,
) -> (Vec<u32>, Vec<u32>) {
    let order = finite.to_vec();
    let sp: Vec<Point3<f32>> = order.iter().map(|&i| pts[i as usize]).collect();
    let mut dsu = Dsu::new(sp.len());
    if !(tol >= 0.0 && tol.is_finite()) {
        // NaN (also for a negative tolerance, see `effective_tolerance`): nothing is a neighbour.
        return (order, (0..sp.len() as u32).collect());
    }
    let index = KdIndex::build(&sp);
    let mut nbrs = Vec::new();
    let radius = tol * (1.0 + 1e-5) + f32::MIN_POSITIVE;
    for i in 0..sp.len() {
        if !meter.charge(1) {
            break;
        }
        nbrs.clear();
        index.within(&sp[i], radius, &mut nbrs);
        for &j in &nbrs {
            if j > i && within_tolerance(&sp[i], &sp[j], tol) {
                let ri = dsu.find(i as u32);
                let rj = dsu.find(j as u32);
                if ri != rj {
                    dsu.union_roots(ri, rj);
                }
            }
        }
    }
    let roots = (0..sp.len() as u32).map(|k| dsu.find(k)).collect();
    (order, roots)
}

/// Clusters from the component `roots[k]` (< `order.len()`) of each point `order[k]`.
fn collect(n_all: usize, order: &[u32], roots: &[u32], params: &EceParams) -> Vec<Vec<usize>> {
    // Component of each original index.
    let mut root_of = vec![u32::MAX; n_all];
    for (&r, &i) in roots.iter().zip(order) {
        root_of[i as usize] = r;
    }
    // Clusters numbered by their smallest original index (ascending scan).
    let mut id_of_root = vec![u32::MAX; order.len()];
    let mut clusters: Vec<Vec<usize>> = Vec::new();
    for (i, &r) in root_of.iter().enumerate() {
        if r == u32::MAX {
            continue;
        }
        let id = &mut id_of_root[r as usize];
        if *id == u32::MAX {
            *id = clusters.len() as u32;
            clusters.push(Vec::new());
        }
        clusters[*id as usize].push(i);
    }
    clusters.retain(|c| c.len() >= params.min_size && c.len() <= params.max_size);
    // Stable: equal sizes keep the smallest-index order.
    clusters.sort_by_key(|c| std::cmp::Reverse(c.len()));
    clusters
}

/// O(n^2) reference with the same predicate and output order (tests only; small n).
pub fn euclidean_clusters_brute_force(cloud: &Cloud, params: &EceParams) -> Vec<Vec<usize>> {
    let pts = cloud.points();
    let finite: Vec<u32> = (0..pts.len() as u32)
        .filter(|&i| {
            let p = pts[i as usize];
            p.x.is_finite() && p.y.is_finite() && p.z.is_finite()
        })
        .collect();
    let n = finite.len();
    let mut dsu = Dsu::new(n);
    let tol = effective_tolerance(params.tolerance_m);
    for a in 0..n {
        for b in a + 1..n {
            if within_tolerance(&pts[finite[a] as usize], &pts[finite[b] as usize], tol) {
                let ra = dsu.find(a as u32);
                let rb = dsu.find(b as u32);
                if ra != rb {
                    dsu.union_roots(ra, rb);
                }
            }
        }
    }
    let roots: Vec<u32> = (0..n as u32).map(|k| dsu.find(k)).collect();
    collect(pts.len(), &finite, &roots, params)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn two_blobs_and_noise() {
        let mut pts = Vec::new();
        for i in 0..10 {
            pts.push(Point3::new(i as f32 * 0.005, 0.0, 0.0));
            pts.push(Point3::new(1.0 + i as f32 * 0.005, 0.0, 0.0));
        }
        pts.push(Point3::new(5.0, 5.0, 5.0));
        let c = euclidean_clusters(&Cloud::from_points(pts), &EceParams::new(0.01, 2));
        assert_eq!(c.len(), 2);
        assert_eq!(c[0].len(), 10);
        assert_eq!(c[1].len(), 10);
    }
}
