//! Voxel-grid downsampling (ALGORITHMS.md §3.3): one centroid (and mean colour) per occupied voxel
//! on the absolute grid `floor(p / leaf)`, output sorted by voxel key (x, then y, then z) so the
//! result is deterministic and independent of input order up to floating-point summation order.

use crate::cloud::{Channels, Cloud};
use nalgebra::Point3;
use std::collections::HashMap;

/// Per-voxel sums: position, colour, count, key.
type VoxelAcc = ([f64; 3], [u32; 3], u32, (i32, i32, i32));

/// Voxel key of a point on the absolute grid.
#[inline]
pub fn voxel_key(p: &Point3<f32>, leaf_m: f32) -> (i32, i32, i32) {
    (
        (p.x / leaf_m).floor() as i32,
        (p.y / leaf_m).floor() as i32,
        (p.z / leaf_m).floor() as i32,
    )
}

/// Downsamples `cloud` to voxel centroids of size `leaf_m`. Non-finite points are skipped.
/// Labels/instances are not carried (a centroid has no single organ).
/// Also returns, for each input point, the output voxel it fell into (`u32::MAX` for skipped).
pub fn voxel_downsample_with_map(cloud: &Cloud, leaf_m: f32) -> (Cloud, Vec<u32>) {
    assert!(leaf_m > 0.0, "voxel leaf must be positive");
    let pts = cloud.points();
    let cols = cloud.colors();
    let mut acc: HashMap<(i32, i32, i32), usize> = HashMap::with_capacity(pts.len() / 4 + 1);
    let mut sums: Vec<VoxelAcc> = Vec::new();
    let mut slot_of = vec![u32::MAX; pts.len()];
    for (i, p) in pts.iter().enumerate() {
        if !(p.x.is_finite() && p.y.is_finite() && p.z.is_finite()) {
            continue;
        }
        let k = voxel_key(p, leaf_m);
        let slot = *acc.entry(k).or_insert_with(|| {
            sums.push(([0.0; 3], [0; 3], 0, k));
            sums.len() - 1
        });
        let s = &mut sums[slot];
        s.0[0] += p.x as f64;
        s.0[1] += p.y as f64;
        s.0[2] += p.z as f64;
        if let Some(c) = cols {
            for (acc, &v) in s.1.iter_mut().zip(&c[i]) {
                *acc += v as u32;
            }
        }
        s.2 += 1;
        slot_of[i] = slot as u32;
    }
    let mut order: Vec<usize> = (0..sums.len()).collect();
    order.sort_unstable_by_key(|&s| sums[s].3);
    let mut rank = vec![0u32; sums.len()];
    for (r, &s) in order.iter().enumerate() {
        rank[s] = r as u32;
    }
    let mut out = Cloud::new(Channels {
        color: cols.is_some(),
        label: false,
        instance: false,
    });
    for &s in &order {
        let (sum, csum, n, _) = sums[s];
        let nf = n as f64;
        let p = Point3::new(
            (sum[0] / nf) as f32,
            (sum[1] / nf) as f32,
            (sum[2] / nf) as f32,
        );
        let rgb = [
            (csum[0] as f64 / nf).round() as u8,
            (csum[1] as f64 / nf).round() as u8,
            (csum[2] as f64 / nf).round() as u8,
        ];
        let _ = out.push_rgb(p, rgb);
    }
    for m in slot_of.iter_mut() {
        if *m != u32::MAX {
            *m = rank[*m as usize];
        }
    }
    (out, slot_of)
}

/// Downsamples `cloud` to voxel centroids of size `leaf_m` (see [`voxel_downsample_with_map`]).
pub fn voxel_downsample(cloud: &Cloud, leaf_m: f32) -> Cloud {
    voxel_downsample_with_map(cloud, leaf_m).0
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn centroids_on_absolute_grid() {
        let c = Cloud::from_points(vec![
            Point3::new(0.1, 0.1, 0.1),
            Point3::new(0.3, 0.3, 0.3),
            Point3::new(-0.1, 0.0, 0.0),
            Point3::new(f32::NAN, 0.0, 0.0),
        ]);
        let (d, map) = voxel_downsample_with_map(&c, 1.0);
        assert_eq!(d.len(), 2);
        // Sorted by key: voxel (-1,0,0) first.
        assert_eq!(d.points()[0], Point3::new(-0.1, 0.0, 0.0));
        assert!((d.points()[1] - Point3::new(0.2, 0.2, 0.2)).norm() < 1e-6);
        assert_eq!(map, vec![1, 1, 0, u32::MAX]);
    }
}
