//! Simulated ArUco board detector (issue 5; ALGORITHMS.md §3.13, §6.2). A registered board is
//! reported with its pose `T_C_M` when its four corners project into the image, it is closer than
//! `max_distance_m`, it faces the camera (normal within `max_view_angle_deg` of the direction to
//! the camera), it looks at least `min_size_px` large and its centre plus at least three corners
//! are not occluded (ray cast through the world). Pose noise per axis has std
//! `sigma(d) = sigma_ref * (d / d_ref)^2` (2 mm at 1.1 m, 0.41 mm at 0.5 m: Table 7.7), plus a fixed
//! per-board bias of the same scaling, plus a small rotation noise; false negatives are optional.

use super::config::MarkerConfig;
use super::geometry::V3;
use super::mount::CameraMount;
use super::shared::SimShared;
use super::world::{Material, SimWorld};
use crate::traits::{DeviceError, MarkerDetector};
use crate::types::{Intrinsics, MarkerDetection};
use nalgebra::{Isometry3, Point3, Translation3, UnitQuaternion, Vector3};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::StandardNormal;
use std::sync::Arc;
use std::time::Duration;

pub struct SimMarkerDetector {
    world: Arc<SimWorld>,
    shared: Arc<SimShared>,
    mount: CameraMount,
    cfg: MarkerConfig,
    intr: Intrinsics,
    min_range_m: f64,
    rng: ChaCha8Rng,
    bias_dir: Vec<Vector3<f64>>,
}

impl SimMarkerDetector {
    pub fn new(
        world: Arc<SimWorld>,
        shared: Arc<SimShared>,
        mount: CameraMount,
        cfg: &MarkerConfig,
        intr: Intrinsics,
        min_range_m: f64,
        seed: u64,
    ) -> Self {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        rng.set_stream(0xA2C0);
        let bias_dir = world
            .markers()
            .iter()
            .map(|_| {
                let v = Vector3::new(
                    rng.sample::<f64, _>(StandardNormal),
                    rng.sample::<f64, _>(StandardNormal),
                    rng.sample::<f64, _>(StandardNormal),
                );
                v.try_normalize(1e-9).unwrap_or(Vector3::x())
            })
            .collect();
        SimMarkerDetector {
            world,
            shared,
            mount,
            cfg: cfg.clone(),
            intr,
            min_range_m,
            rng,
            bias_dir,
        }
    }

    /// Configured per-axis position noise std at distance `d_m`.
    pub fn sigma_pos_m(&self, d_m: f64) -> f64 {
        self.cfg.sigma_pos_ref_m * (d_m / self.cfg.ref_distance_m).powi(2)
    }

    /// Systematic bias (in `{C}`, m) applied to board `index` at distance `d_m`.
    pub fn bias_m(&self, index: usize, d_m: f64) -> Vector3<f64> {
        self.bias_dir[index] * self.cfg.bias_ref_m * (d_m / self.cfg.ref_distance_m).powi(2)
    }

    /// Detections from an explicit true camera pose `T_G_C`.
    pub fn detect_from(
        &mut self,
        t_g_c: &Isometry3<f64>,
        now: Duration,
        out: &mut heapless::Vec<MarkerDetection, 8>,
    ) {
        out.clear();
        let t_c_g = t_g_c.inverse();
        let o = t_g_c.translation.vector;
        for (bi, m) in self.world.markers().iter().enumerate() {
            let t_c_m = t_c_g * m.t_g_m;
            let p = t_c_m.translation.vector;
            let d = p.norm();
            if p.z < self.min_range_m || d > self.cfg.max_distance_m {
                continue;
            }
            let n_c = t_c_m.rotation * Vector3::z();
            if n_c.dot(&(-p / d)) < self.cfg.max_view_angle_deg.to_radians().cos() {
                continue;
            }
            let h = m.size_m * 0.5;
            let corners = [(-h, -h), (h, -h), (h, h), (-h, h)].map(|(x, y)| Point3::new(x, y, 0.0));
            let mut px = [(0.0f64, 0.0f64); 4];
            let mut inside = true;
            for (k, c) in corners.iter().enumerate() {
                let q = t_c_m * c;
                if q.z <= 0.0 {
                    inside = false;
                    break;
                }
                let u = self.intr.fx * q.x / q.z + self.intr.cx;
                let v = self.intr.fy * q.y / q.z + self.intr.cy;
                if u < 0.0
                    || v < 0.0
                    || u > self.intr.width as f64 - 1.0
                    || v > self.intr.height as f64 - 1.0
                {
                    inside = false;
                    break;
                }
                px[k] = (u, v);
            }
            if !inside {
                continue;
            }
            let size = (0..4)
                .map(|k| {
                    let (a, b) = (px[k], px[(k + 1) % 4]);
                    ((a.0 - b.0).powi(2) + (a.1 - b.1).powi(2)).sqrt()
                })
                .fold(0.0, f64::max);
            if size < self.cfg.min_size_px {
                continue;
            }
            // line of sight to the centre and the corners (points 2 mm above the face)
            let visible = |pm: Point3<f64>| {
                let pg = m.t_g_m * Point3::new(pm.x * 0.9, pm.y * 0.9, 0.002);
                let dir = pg.coords - o;
                let (of, df) = (
                    V3::new(o.x as f32, o.y as f32, o.z as f32),
                    V3::new(dir.x as f32, dir.y as f32, dir.z as f32),
                );
                match self.world.cast(&of, &df, 1e-4, 0.999) {
                    None => true,
                    Some((_, s)) => self.world.meta(s).material == Material::Board(bi as u16),
                }
            };
            let centre_ok = visible(Point3::origin());
            let corners_ok = corners.iter().filter(|c| visible(**c)).count();
            // random draws in a fixed order for every candidate board
            let r_fn: f64 = self.rng.gen();
            let np: [f64; 3] = std::array::from_fn(|_| self.rng.sample(StandardNormal));
            let nr: [f64; 3] = std::array::from_fn(|_| self.rng.sample(StandardNormal));
            if !centre_ok || corners_ok < 3 || r_fn < self.cfg.false_negative_prob {
                continue;
            }
            let s = (d / self.cfg.ref_distance_m).powi(2);
            let sp = self.cfg.sigma_pos_ref_m * s;
            let sr = self.cfg.sigma_rot_ref_rad * s;
            let t = p + self.bias_m(bi, d) + Vector3::new(np[0], np[1], np[2]) * sp;
            let r = UnitQuaternion::from_scaled_axis(Vector3::new(nr[0], nr[1], nr[2]) * sr)
                * t_c_m.rotation;
            let _ = out.push(MarkerDetection {
                id: m.id,
                t_c_m: Isometry3::from_parts(Translation3::from(t), r),
                stamp: now,
            });
        }
    }
}

impl MarkerDetector for SimMarkerDetector {
    fn detect(
        &mut self,
        now: Duration,
        out: &mut heapless::Vec<MarkerDetection, 8>,
    ) -> Result<(), DeviceError> {
        let q = self.shared.q_rad.read();
        let t_g_c = self.mount.t_g_c_true(&self.shared.t_g_u(), &q);
        self.detect_from(&t_g_c, now, out);
        Ok(())
    }
}
