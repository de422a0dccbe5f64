//! Stem-based organ segmentation (ALGORITHMS.md §3.12, Sec 5.7; errata [E18], [E26]).
//!
//! Every non-stem point is classified by its distance `d` to the nearest stem point:
//! `d < r_pet_l` stem (surface missed by SEA), `r_pet_l <= d <= r_pet_u` petiole, `d > r_pet_u`
//! leaf. The petiole and leaf sets are then split into instances by ECE (`tol_org`, `min_org`).
//! The petiole-cluster count is the node count.
//!
//! The stem must index the cloud being segmented ([E18]). The pipeline segments `P_d1` (the
//! cloud SEA indexed) with per-voxel weights, then copies labels to the full-resolution points;
//! `min_org` counts full-resolution points through the weights.

use super::cluster::weighted_clusters;
use super::{LABEL_LEAF, LABEL_OTHER, LABEL_PETIOLE, LABEL_STEM};
use crate::cloud::Cloud;
use crate::spatial::KdIndex;

/// Segmentation parameters (§4).
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(default)]
pub struct SegmentConfig {
    /// Inner shell radius `r_pet_l` (0.015 m).
    pub r_pet_l_m: f64,
    /// Outer shell radius `r_pet_u` (0.08 m).
    pub r_pet_u_m: f64,
    /// Organ clustering tolerance `tol_org` (0.01 m).
    pub tol_org_m: f64,
    /// Minimum organ size `min_org` (50 full-resolution points).
    pub min_org_points: usize,
}

impl Default for SegmentConfig {
    fn default() -> Self {
        SegmentConfig {
            r_pet_l_m: 0.015,
            r_pet_u_m: 0.08,
            tol_org_m: 0.01,
            min_org_points: 50,
        }
    }
}

impl SegmentConfig {
    /// Multiplies every length by `k` (plant-size rescaling).
    pub fn scaled(&self, k: f64) -> SegmentConfig {
        SegmentConfig {
            r_pet_l_m: self.r_pet_l_m * k,
            r_pet_u_m: self.r_pet_u_m * k,
            tol_org_m: self.tol_org_m * k,
            ..*self
        }
    }
}

/// One organ instance.
#[derive(Clone, Debug, PartialEq, serde::Serialize)]
pub struct OrganCluster {
    /// Instance id (1-based within its class; petioles and leaves sorted by centroid z).
    pub instance: u32,
    /// Indices into the segmented cloud.
    pub indices: Vec<usize>,
    /// Full-resolution point count (sum of weights).
    pub points: u64,
    /// Weighted centroid in `{P_i}`.
    pub centroid_m: [f64; 3],
    /// Axis-aligned extent (max - min) of the members.
    pub extent_m: [f64; 3],
}

/// Result of [`segment_organs`].
#[derive(Clone, Debug, PartialEq, serde::Serialize)]
pub struct Segmentation {
    /// Label per point of the segmented cloud (`LABEL_*`).
    pub labels: Vec<u8>,
    /// Instance per point: stem 1, petiole/leaf cluster id, 0 = no instance (cluster below
    /// `min_org`, or label other).
    pub instances: Vec<u32>,
    /// Stem points (full-resolution count).
    pub stem_points: u64,
    pub petioles: Vec<OrganCluster>,
    pub leaves: Vec<OrganCluster>,
}

impl Segmentation {
    /// Node count = number of petiole clusters (§3.12).
    pub fn nodes(&self) -> usize {
        self.petioles.len()
    }

    /// Copies labels/instances to the points of a finer cloud through `map` (finer point ->
    /// segmented point, `u32::MAX` = none -> label other).
    pub fn transfer(&self, map: &[u32]) -> (Vec<u8>, Vec<u32>) {
        map.iter()
            .map(|&m| {
                if m == u32::MAX {
                    (LABEL_OTHER, 0)
                } else {
                    (self.labels[m as usize], self.instances[m as usize])
                }
            })
            .unzip()
    }
}

/// Segments `cloud` given the stem `stem` (indices into `cloud`). `weights[i]` is the number of
/// full-resolution points point `i` stands for (`None` = 1 each).
pub fn segment_organs(
    cloud: &Cloud,
    stem: &[usize],
    weights: Option<&[u32]>,
    cfg: &SegmentConfig,
) -> Segmentation {
    let n = cloud.len();
    let pts = cloud.points();
    let w = |i: usize| weights.map_or(1u64, |w| w[i] as u64);
    let mut labels = vec![LABEL_OTHER; n];
    let mut instances = vec![0u32; n];
    if stem.is_empty() {
        return Segmentation {
            labels,
            instances,
            stem_points: 0,
            petioles: Vec::new(),
            leaves: Vec::new(),
        };
    }
    let stem_pts: Vec<_> = stem.iter().map(|&i| pts[i]).collect();
    let tree = KdIndex::build(&stem_pts);
    for &i in stem {
        labels[i] = LABEL_STEM;
    }
    let mut pet = Vec::new();
    let mut leaf = Vec::new();
    for i in 0..n {
        if labels[i] == LABEL_STEM {
            continue;
        }
        let p = &pts[i];
        if !(p.x.is_finite() && p.y.is_finite() && p.z.is_finite()) {
            continue;
        }
        let Some((_, d)) = tree.nearest(p) else {
            continue;
        };
        let d = d as f64;
        if d < cfg.r_pet_l_m {
            labels[i] = LABEL_STEM;
        } else if d <= cfg.r_pet_u_m {
            labels[i] = LABEL_PETIOLE;
            pet.push(i);
        } else {
            labels[i] = LABEL_LEAF;
            leaf.push(i);
        }
    }
    let mut stem_points = 0;
    for i in 0..n {
        if labels[i] == LABEL_STEM {
            instances[i] = 1;
            stem_points += w(i);
        }
    }
    let min = cfg.min_org_points as u64;
    let mut organs = |set: &[usize]| -> Vec<OrganCluster> {
        let mut cl: Vec<OrganCluster> = weighted_clusters(cloud, set, weights, cfg.tol_org_m, min)
            .into_iter()
            .map(|(indices, points)| organ(cloud, indices, points, &w))
            .collect();
        cl.sort_by(|a, b| a.centroid_m[2].total_cmp(&b.centroid_m[2]));
        for (k, c) in cl.iter_mut().enumerate() {
            c.instance = k as u32 + 1;
            for &i in &c.indices {
                instances[i] = c.instance;
            }
        }
        cl
    };
    let petioles = organs(&pet);
    let leaves = organs(&leaf);
    Segmentation {
        labels,
        instances,
        stem_points,
        petioles,
        leaves,
    }
}

fn organ(
    cloud: &Cloud,
    indices: Vec<usize>,
    points: u64,
    w: &dyn Fn(usize) -> u64,
) -> OrganCluster {
    let pts = cloud.points();
    let mut sum = [0.0f64; 3];
    let mut lo = [f64::INFINITY; 3];
    let mut hi = [f64::NEG_INFINITY; 3];
    let mut tw = 0.0;
    for &i in &indices {
        let p = [pts[i].x as f64, pts[i].y as f64, pts[i].z as f64];
        let wi = w(i) as f64;
        for k in 0..3 {
            sum[k] += p[k] * wi;
            lo[k] = lo[k].min(p[k]);
            hi[k] = hi[k].max(p[k]);
        }
        tw += wi;
    }
    OrganCluster {
        instance: 0,
        indices,
        points,
        centroid_m: sum.map(|s| s / tw.max(1e-300)),
        extent_m: [hi[0] - lo[0], hi[1] - lo[1], hi[2] - lo[2]],
    }
}
