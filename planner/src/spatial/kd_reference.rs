//! The textbook k-d tree of ALGORITHMS.md §3.3 (thesis Algorithm 3.1, erratum E9), kept as a
//! small, readable reference: split axis `depth mod K`, split at the median of the points
//! sorted along that axis (upper median for even counts), smaller to the left, larger to the
//! right; nearest-neighbour search visits the far child only if `|q[axis] - split| < best`.
//! The product uses [`super::KdIndex`] (kiddo); this one exists to check the thesis example
//! (points (1,3),(2,7),(5,9),(8,2),(9,5) -> root (5,9)) and to cross-check queries in tests.

/// A node: the point stored at it, its split axis and children (indices into `nodes`).
#[derive(Clone, Debug, PartialEq)]
pub struct RefNode<const K: usize> {
    pub point: [f64; K],
    /// Index of the point in the build input.
    pub index: usize,
    pub axis: usize,
    pub left: Option<usize>,
    pub right: Option<usize>,
}

/// Median-split k-d tree over `K`-dimensional points.
#[derive(Clone, Debug, PartialEq)]
pub struct KdTreeReference<const K: usize> {
    pub nodes: Vec<RefNode<K>>,
    pub root: Option<usize>,
}

impl<const K: usize> KdTreeReference<K> {
    pub fn build(points: &[[f64; K]]) -> Self {
        let mut idx: Vec<usize> = (0..points.len()).collect();
        let mut t = KdTreeReference {
            nodes: Vec::with_capacity(points.len()),
            root: None,
        };
        t.root = t.build_rec(points, &mut idx, 0);
        t
    }

    fn build_rec(&mut self, pts: &[[f64; K]], idx: &mut [usize], depth: usize) -> Option<usize> {
        if idx.is_empty() || K == 0 {
            return None;
        }
        let axis = depth % K;
        idx.sort_by(|&a, &b| pts[a][axis].total_cmp(&pts[b][axis]).then(a.cmp(&b)));
        let m = idx.len() / 2;
        let me = self.nodes.len();
        self.nodes.push(RefNode {
            point: pts[idx[m]],
            index: idx[m],
            axis,
            left: None,
            right: None,
        });
        let (lo, rest) = idx.split_at_mut(m);
        let hi = &mut rest[1..];
        let l = self.build_rec(pts, lo, depth + 1);
        let r = self.build_rec(pts, hi, depth + 1);
        self.nodes[me].left = l;
        self.nodes[me].right = r;
        Some(me)
    }

    /// The root point, if any.
    pub fn root_point(&self) -> Option<[f64; K]> {
        self.root.map(|r| self.nodes[r].point)
    }

    /// Nearest point `(input index, distance)` by the pruning rule of §3.3.
    pub fn nearest(&self, q: &[f64; K]) -> Option<(usize, f64)> {
        let mut best = (usize::MAX, f64::INFINITY);
        self.search(self.root, q, &mut best);
        (best.0 != usize::MAX).then(|| (best.0, best.1.sqrt()))
    }

    fn search(&self, node: Option<usize>, q: &[f64; K], best: &mut (usize, f64)) {
        let Some(n) = node else {
            return;
        };
        let nd = &self.nodes[n];
        let d2: f64 = (0..K).map(|a| (nd.point[a] - q[a]).powi(2)).sum();
        if d2 < best.1 || (d2 == best.1 && nd.index < best.0) {
            *best = (nd.index, d2);
        }
        let diff = q[nd.axis] - nd.point[nd.axis];
        let (near, far) = if diff < 0.0 {
            (nd.left, nd.right)
        } else {
            (nd.right, nd.left)
        };
        self.search(near, q, best);
        // `<=` so that equal-distance ties on the far side are seen too.
        if diff * diff <= best.1 {
            self.search(far, q, best);
        }
    }
}
