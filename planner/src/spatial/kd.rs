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

    /// The two nearest points `[(index, squared distance), ...]` (f32); the second is
    /// `(u32::MAX, f32::INFINITY)` when the index holds one point. `None` on an empty index.
    /// Used by ICP's exact correspondence reuse (see `registration::icp`).
    pub fn nearest_two_sq(&self, q: &[f32; 3]) -> Option<[(u32, f32); 2]> {
        if self.len == 0 {
            return None;
        }
        let two = std::num::NonZero::new(2).expect("2 is non-zero");
        let nn = self.tree.nearest_n::<SquaredEuclidean>(q, two);
        let first = (nn[0].item as u32, nn[0].distance);
        let second = nn
            .get(1)
            .map_or((u32::MAX, f32::INFINITY), |b| (b.item as u32, b.distance));
        Some([first, second])
    }

    /// Nearest point `(index, squared distance)` (f32); `None` on an empty index.
    pub fn nearest_sq(&self, q: &[f32; 3]) -> Option<(u32, f32)> {
        if self.len == 0 {
            return None;
        }
        let nn = self.tree.nearest_one::<SquaredEuclidean>(q);
        Some((nn.item as u32, nn.distance))
    }

    /// The `k` nearest points as `(index, distance_m)`, nearest first, appended to `out`
    /// (fewer when the index holds fewer points). Among points at exactly equal distance,
    /// which ones are returned is unspecified; the distances are exact (f32).
    pub fn knn(&self, q: &Point3<f32>, k: usize, out: &mut Vec<(usize, f32)>) {
        let Some(k) = std::num::NonZero::new(k) else {
            return;
        };
        if self.len == 0 {
            return;
        }
        for nn in self.tree.nearest_n::<SquaredEuclidean>(&[q.x, q.y, q.z], k) {
            out.push((nn.item as usize, nn.distance.sqrt()));
        }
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
