//! Euclidean cluster extraction, PCL semantics (ALGORITHMS.md §3.3, erratum E12):
//! connected components of the graph "distance <= tol", keeping components with
//! `min_size <= size <= max_size`. Clusters are sorted by size (descending), ties by their
//! smallest index; indices inside a cluster ascend.

use super::kd::KdIndex;
use crate::cloud::Cloud;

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

/// Clusters of point indices (see module doc for order). Non-finite points never cluster.
pub fn euclidean_clusters(cloud: &Cloud, params: &EceParams) -> Vec<Vec<usize>> {
    let pts = cloud.points();
    let finite: Vec<usize> = (0..pts.len())
        .filter(|&i| pts[i].x.is_finite() && pts[i].y.is_finite() && pts[i].z.is_finite())
        .collect();
    let sub: Vec<_> = finite.iter().map(|&i| pts[i]).collect();
    let index = KdIndex::build(&sub);
    let mut processed = vec![false; sub.len()];
    let mut clusters = Vec::new();
    let mut nbrs = Vec::new();
    for seed in 0..sub.len() {
        if processed[seed] {
            continue;
        }
        processed[seed] = true;
        let mut queue = vec![seed];
        let mut k = 0;
        while k < queue.len() {
            nbrs.clear();
            index.within(&sub[queue[k]], params.tolerance_m, &mut nbrs);
            for &j in &nbrs {
                if !processed[j] {
                    processed[j] = true;
                    queue.push(j);
                }
            }
            k += 1;
        }
        if queue.len() >= params.min_size && queue.len() <= params.max_size {
            let mut c: Vec<usize> = queue.into_iter().map(|j| finite[j]).collect();
            c.sort_unstable();
            clusters.push(c);
        }
    }
    clusters.sort_by(|a, b| b.len().cmp(&a.len()).then(a[0].cmp(&b[0])));
    clusters
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::Point3;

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
