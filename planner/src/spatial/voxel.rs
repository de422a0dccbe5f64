//! Voxel-grid downsampling (ALGORITHMS.md §3.3): one centroid (and mean colour) per occupied voxel
//! on the absolute grid `floor(p / leaf)`, output sorted by voxel key (x, then y, then z) so the
//! result is deterministic and independent of input order up to floating-point summation order
//! (points are summed in input order, in `f64`).
//!
//! Fast path: packed 63-bit voxel keys in a hash map with a cheap deterministic hasher, then a
//! sort of the occupied voxels only. Clouds spanning more than 2^21 voxels per axis take a
//! general path with exact (ordered `f64` floor) keys (same output).

use super::grid::{KeyHash, PackedGrid, AXIS_BITS};
use crate::cloud::{Channels, Cloud};
use nalgebra::Point3;
use std::collections::HashMap;

/// Voxel key of a point on the absolute grid (f32 division; kept for callers' bookkeeping).
#[inline]
pub fn voxel_key(p: &Point3<f32>, leaf_m: f32) -> (i32, i32, i32) {
    (
        (p.x / leaf_m).floor() as i32,
        (p.y / leaf_m).floor() as i32,
        (p.z / leaf_m).floor() as i32,
    )
}

/// Per-voxel running sums.
#[derive(Clone, Copy, Debug)]
struct Acc {
    sum: [f64; 3],
    csum: [u32; 3],
    n: u32,
}

/// Downsamples `cloud` to voxel centroids of size `leaf_m` (voxel index computed in f64 as
/// `floor(p / leaf)`). Non-finite points are skipped. Labels/instances are not carried (a
/// centroid has no single organ). Also returns, for each input point, the output voxel it fell
/// into (`u32::MAX` for skipped points). Panics if `leaf_m` is not positive (programming error).
pub fn voxel_downsample_with_map(cloud: &Cloud, leaf_m: f32) -> (Cloud, Vec<u32>) {
    let (d, map, _) = downsample(cloud, leaf_m, true);
    (d, map)
}

/// [`voxel_downsample_with_map`] (the same cloud and map) plus the number of input points in
/// every output voxel.
pub fn voxel_downsample_counted(cloud: &Cloud, leaf_m: f32) -> (Cloud, Vec<u32>, Vec<u32>) {
    downsample(cloud, leaf_m, true)
}

/// All entry points; `with_map == false` leaves the map empty (and skips its cost). Also
/// returns the points per output voxel.
fn downsample(cloud: &Cloud, leaf_m: f32, with_map: bool) -> (Cloud, Vec<u32>, Vec<u32>) {
    assert!(leaf_m > 0.0, "voxel leaf must be positive");
    let leaf = leaf_m as f64;
    let pts = cloud.points();
    // Fast path in one pass: keys packed relative to the first finite point's cell (biased by
    // 2^20 per axis). Same order as absolute cells, so the same output; a cloud spanning more
    // than +-2^20 voxels from that point falls back to the general path.
    let first = pts
        .iter()
        .find(|p| p.x.is_finite() && p.y.is_finite() && p.z.is_finite());
    // A saturated (far-out) reference cell would alias its neighbours; then the general path.
    // Any other point with a saturated cell is > 2^61 cells from an unsaturated reference, so
    // it fails the 21-bit range test below.
    let reference = first
        .map(|f| PackedGrid::cell(f, leaf))
        .filter(|r| !PackedGrid::is_saturated(r));
    if let Some(r) = reference {
        const BIAS: i64 = 1 << (AXIS_BITS - 1);
        let fast = downsample_by(cloud, with_map, |p| {
            let c = PackedGrid::cell(p, leaf);
            let x = c[0].wrapping_sub(r[0]).wrapping_add(BIAS) as u64;
            let y = c[1].wrapping_sub(r[1]).wrapping_add(BIAS) as u64;
            let z = c[2].wrapping_sub(r[2]).wrapping_add(BIAS) as u64;
            ((x | y | z) >> AXIS_BITS == 0).then_some((x << (2 * AXIS_BITS)) | (y << AXIS_BITS) | z)
        });
        if let Some(out) = fast {
            return out;
        }
    }
    downsample_by(cloud, with_map, |p| {
        let c = |v: f32| ordered_floor(v as f64 / leaf);
        Some((c(p.x), c(p.y), c(p.z)))
    })
    .expect("general keys never fail")
}

/// `floor(q)` as a `u64` whose order is the numeric order (sign-magnitude flip of the `f64`
/// bits, `-0` as `+0`): the general path's voxel index, exact where an `i64` index would
/// saturate (|q| >= 2^63, far-away points would share a voxel).
#[inline]
fn ordered_floor(q: f64) -> u64 {
    let b = (q.floor() + 0.0).to_bits();
    if b >> 63 == 1 {
        !b
    } else {
        b | (1 << 63)
    }
}

/// Downsampling with keys from `key`; `None` as soon as `key` fails for a point. The map is
/// left empty unless `with_map`.
fn downsample_by<K, F>(cloud: &Cloud, with_map: bool, key: F) -> Option<(Cloud, Vec<u32>, Vec<u32>)>
where
    K: Copy + Ord + std::hash::Hash + Eq,
    F: Fn(&Point3<f32>) -> Option<K>,
{
    let pts = cloud.points();
    let cols = cloud.colors();
    let mut slot_by_key: HashMap<K, u32, KeyHash> =
        HashMap::with_capacity_and_hasher(pts.len() / 8 + 16, KeyHash::default());
    let mut accs: Vec<Acc> = Vec::new();
    let mut keys: Vec<K> = Vec::new();
    let mut slot_of = if with_map {
        vec![u32::MAX; pts.len()]
    } else {
        Vec::new()
    };
    for (i, p) in pts.iter().enumerate() {
        if !(p.x.is_finite() && p.y.is_finite() && p.z.is_finite()) {
            continue;
        }
        let k = key(p)?;
        let slot = *slot_by_key.entry(k).or_insert_with(|| {
            accs.push(Acc {
                sum: [0.0; 3],
                csum: [0; 3],
                n: 0,
            });
            keys.push(k);
            (accs.len() - 1) as u32
        });
        let a = &mut accs[slot as usize];
        a.sum[0] += p.x as f64;
        a.sum[1] += p.y as f64;
        a.sum[2] += p.z as f64;
        if let Some(c) = cols {
            for (s, &v) in a.csum.iter_mut().zip(&c[i]) {
                *s += v as u32;
            }
        }
        a.n += 1;
        if with_map {
            slot_of[i] = slot;
        }
    }
    drop(slot_by_key);
    let mut order: Vec<u32> = (0..accs.len() as u32).collect();
    order.sort_unstable_by_key(|&s| keys[s as usize]);
    let mut rank = vec![0u32; if with_map { accs.len() } else { 0 }];
    if with_map {
        for (r, &s) in order.iter().enumerate() {
            rank[s as usize] = r as u32;
        }
    }
    let mut out = Cloud::new(Channels {
        color: cols.is_some(),
        label: false,
        instance: false,
    });
    out.reserve(accs.len());
    let counts: Vec<u32> = order.iter().map(|&s| accs[s as usize].n).collect();
    for &s in &order {
        let a = accs[s as usize];
        let nf = a.n as f64;
        let p = Point3::new(
            (a.sum[0] / nf) as f32,
            (a.sum[1] / nf) as f32,
            (a.sum[2] / nf) as f32,
        );
        let rgb = a.csum.map(|c| (c as f64 / nf).round() as u8);
        // Growable: cannot be full.
        let _ = out.push_rgb(p, rgb);
    }
    for m in slot_of.iter_mut() {
        if *m != u32::MAX {
            *m = rank[*m as usize];
        }
    }
    Some((out, slot_of, counts))
}

/// Downsamples `cloud` to voxel centroids of size `leaf_m` (see [`voxel_downsample_with_map`]).
/// The per-point map is not built.
pub fn voxel_downsample(cloud: &Cloud, leaf_m: f32) -> Cloud {
    downsample(cloud, leaf_m, false).0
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
        assert_eq!(voxel_downsample(&c, 1.0), d);
        assert_eq!(voxel_downsample_counted(&c, 1.0), (d, map, vec![1, 2]));
    }
}
