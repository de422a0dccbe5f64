//! k-d tree over cloud positions (ALGORITHMS.md §3.3), built on `kiddo`'s immutable tree.
//!
//! Indices returned are positions in the slice the index was built from. Radius queries are
//! *inclusive* of the boundary in squared distance (`d^2 <= r^2`), computed in `f32`.

use kiddo::{ImmutableKdTree, SquaredEuclidean};
use nalgebra::Point3;

/// Nearest-neighbour and radius search over a fixed point set.
pub struct KdIndex {
    tree: ImmutableKdTree<f32, 3>,
    len: usize,
}

impl std::fmt::Debug for KdIndex {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("KdIndex").field("len", &self.len).finish()
    }
}

impl KdIndex {
    /// Builds the index. Non-finite points must be removed by the caller first.
    pub fn build(points: &[Point3<f32>]) -> Self {
        let coords: Vec<[f32; 3]> = points.iter().map(|p| [p.x, p.y, p.z]).collect();
        KdIndex {
            tree: ImmutableKdTree::new_from_slice(&coords),
            len: points.len(),
        }
    }

    pub fn len(&self) -> usize {
        self.len
    }
    pub fn is_empty(&self) -> bool {
        self.len == 0
    }

    /// Nearest point: `(index, distance_m)`; `None` on an empty index.
    pub fn nearest(&self, q: &Point3<f32>) -> Option<(usize, f32)> {
        if self.len == 0 {
            return None;
        }
        let nn = self.tree.nearest_one::<SquaredEuclidean>(&[q.x, q.y, q.z]);
        Some((nn.item as usize, nn.distance.sqrt()))
    }

    /// Indices of all points with `||p - q|| <= radius`, appended to `out` (unsorted).
    pub fn within(&self, q: &Point3<f32>, radius: f32, out: &mut Vec<usize>) {
        if self.len == 0 {
            return;
        }
        let r2 = radius * radius;
        for nn in self
            .tree
            .within_unsorted::<SquaredEuclidean>(&[q.x, q.y, q.z], r2)
        {
            out.push(nn.item as usize);
        }
    }
}
