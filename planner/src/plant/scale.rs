//! Plant-size rescaling of the thesis lengths and vertical-axis estimation, for clouds from
//! other plants, labs and sensors (issue 3, `phenotool analyze`).
//!
//! The §4 lengths (d1 = 5 mm, d_adj = 2..10 cm, r_pet = 1.5/8 cm, ...) are tuned for a ~0.6 m
//! melon at Stage 1. For a plant of height `h`, every length is multiplied by
//! `k = clamp(h / H_REF, k_min, k_max)` with `H_REF = 0.6 m` (the thesis plant, §6.3), but never
//! below the factor that keeps `d1 >= spacing_factor * median point spacing` (a search voxel finer
//! than the sampling would disconnect the stem).

use crate::cloud::Cloud;
use crate::spatial::KdIndex;
use nalgebra::{Matrix3, Point3, Rotation3, Vector3};

/// Reference plant height of the thesis defaults (§6.3: 0.615 m).
pub const H_REF_M: f64 = 0.6;

/// Rescaling parameters.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(default)]
pub struct ScaleConfig {
    pub h_ref_m: f64,
    pub k_min: f64,
    pub k_max: f64,
    /// `d1` must be at least this many median nearest-neighbour spacings.
    pub spacing_factor: f64,
    /// Thesis `d1` (the spacing rule is expressed through it).
    pub d1_ref_m: f64,
}

impl Default for ScaleConfig {
    fn default() -> Self {
        ScaleConfig {
            h_ref_m: H_REF_M,
            k_min: 0.02,
            k_max: 3.0,
            spacing_factor: 2.0,
            d1_ref_m: 0.005,
        }
    }
}

/// Median nearest-neighbour distance of up to `sample` evenly strided points.
pub fn median_spacing_m(cloud: &Cloud, sample: usize) -> Option<f64> {
    let pts: Vec<Point3<f32>> = cloud
        .points()
        .iter()
        .filter(|p| p.x.is_finite() && p.y.is_finite() && p.z.is_finite())
        .copied()
        .collect();
    if pts.len() < 2 {
        return None;
    }
    let kd = KdIndex::build(&pts);
    let stride = (pts.len() / sample.max(1)).max(1);
    let mut d = Vec::new();
    let mut nb = Vec::new();
    for p in pts.iter().step_by(stride) {
        // Nearest other point: smallest positive distance among a small neighbourhood.
        let mut r = 1e-4f32;
        loop {
            nb.clear();
            kd.within(p, r, &mut nb);
            if nb.len() >= 2 || r > 10.0 {
                break;
            }
            r *= 2.0;
        }
        let m = nb
            .iter()
            .map(|&j| (pts[j] - p).norm())
            .filter(|&x| x > 0.0)
            .fold(f32::INFINITY, f32::min);
        if m.is_finite() {
            d.push(m as f64);
        }
    }
    if d.is_empty() {
        return None;
    }
    d.sort_by(f64::total_cmp);
    Some(d[d.len() / 2])
}

/// Length scale for a z-up cloud (see module doc). Returns `(k, height_m, spacing_m)`.
pub fn auto_length_scale(cloud: &Cloud, cfg: &ScaleConfig) -> (f64, f64, Option<f64>) {
    let h = cloud.bounds().map_or(0.0, |(lo, hi)| (hi.z - lo.z) as f64);
    let spacing = median_spacing_m(cloud, 2000);
    let k_h = (h / cfg.h_ref_m).clamp(cfg.k_min, cfg.k_max);
    let k_s = spacing.map_or(0.0, |s| cfg.spacing_factor * s / cfg.d1_ref_m);
    (k_h.max(k_s), h, spacing)
}

/// Rotation taking the signed axis `axis` (0 = x, 1 = y, 2 = z; `negative` flips) to +z.
pub fn up_rotation(axis: usize, negative: bool) -> Rotation3<f64> {
    let mut a = Vector3::zeros();
    a[axis] = if negative { -1.0 } else { 1.0 };
    Rotation3::rotation_between(&a, &Vector3::z()).unwrap_or_else(|| {
        // a = -z: half turn about x.
        Rotation3::from_axis_angle(&Vector3::x_axis(), std::f64::consts::PI)
    })
}

/// Per-axis evidence of [`estimate_up_axis`].
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize)]
pub struct UpAxisScore {
    pub axis: usize,
    pub negative: bool,
    pub score: f64,
}

/// Estimates the plant's up axis among `±x, ±y, ±z`. Heuristic: a plant stands on a narrow base
/// (stem/root) that lies near the middle of its horizontal footprint, and is wide at the top
/// (leaves). For each signed axis, take the bottom and top slabs (`slab_frac` of the extent);
/// `score = spread(bottom) / spread(top) + offset(bottom centroid from footprint centre)`, both
/// normalised by the footprint RMS radius; the smallest score wins. Returns all six scores,
/// best first.
pub fn estimate_up_axis(cloud: &Cloud, slab_frac: f64) -> Vec<UpAxisScore> {
    let pts: Vec<Vector3<f64>> = cloud
        .points()
        .iter()
        .filter(|p| p.x.is_finite() && p.y.is_finite() && p.z.is_finite())
        .map(|p| Vector3::new(p.x as f64, p.y as f64, p.z as f64))
        .collect();
    let mut out = Vec::new();
    if pts.len() < 10 {
        return vec![UpAxisScore {
            axis: 2,
            negative: false,
            score: 0.0,
        }];
    }
    for axis in 0..3 {
        for negative in [false, true] {
            let r: Matrix3<f64> = up_rotation(axis, negative).into_inner();
            let q: Vec<Vector3<f64>> = pts.iter().map(|p| r * p).collect();
            let (zmin, zmax) = q
                .iter()
                .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), p| {
                    (a.min(p.z), b.max(p.z))
                });
            let ext = (zmax - zmin).max(1e-12);
            let centre: Vector3<f64> = q.iter().sum::<Vector3<f64>>() / q.len() as f64;
            let rms_all = (q
                .iter()
                .map(|p| (p.x - centre.x).powi(2) + (p.y - centre.y).powi(2))
                .sum::<f64>()
                / q.len() as f64)
                .sqrt()
                .max(1e-12);
            let slab = |lo: f64, hi: f64| -> Option<(f64, Vector3<f64>)> {
                let s: Vec<&Vector3<f64>> = q.iter().filter(|p| p.z >= lo && p.z <= hi).collect();
                if s.is_empty() {
                    return None;
                }
                let c: Vector3<f64> = s.iter().copied().sum::<Vector3<f64>>() / s.len() as f64;
                let rms = (s
                    .iter()
                    .map(|p| (p.x - c.x).powi(2) + (p.y - c.y).powi(2))
                    .sum::<f64>()
                    / s.len() as f64)
                    .sqrt();
                Some((rms, c))
            };
            let bottom = slab(zmin, zmin + slab_frac * ext);
            let top = slab(zmax - slab_frac * ext, zmax);
            let score = match (bottom, top) {
                (Some((sb, cb)), Some((st, _))) => {
                    let off = ((cb.x - centre.x).powi(2) + (cb.y - centre.y).powi(2)).sqrt();
                    sb / st.max(1e-3 * rms_all) + off / rms_all
                }
                _ => f64::INFINITY,
            };
            out.push(UpAxisScore {
                axis,
                negative,
                score,
            });
        }
    }
    out.sort_by(|a, b| a.score.total_cmp(&b.score));
    out
}
