//! Simulated Intel RealSense D435 depth stream (issue 5; ALGORITHMS.md §3.1, §6.6): ray casts the
//! [`SimWorld`] through a pinhole with D435 intrinsics (fx ~ 424 px at 848x480, 90x59° FOV),
//! keeps returns between the min and max range, adds axial stereo noise
//! `sigma_z = Z^2 sigma_d / (f B)`, drops returns at grazing incidence and on the far side of
//! depth edges (plus a small random rate), and shades colours with Lambert lighting and
//! brightness jitter. Output is an unorganised cloud in the optical frame `{C}` written into the
//! caller's buffers; per-point ground truth is kept on a side channel ([`SimDepthCamera::last_truth`]).
//! All scratch memory is allocated at construction; a capture never allocates.

use super::config::CameraConfig;
use super::geometry::{Shape, V3};
use super::mount::CameraMount;
use super::plant::OrganClass;
use super::shared::SimShared;
use super::world::{Material, SimWorld, FLOOR_SLOT, NO_PLANT};

const NONE_SLOT: u32 = u32::MAX;
use crate::traits::{DepthCamera, DeviceError};
use crate::types::{FrameMeta, Intrinsics, Joints};
use nalgebra::{Isometry3, Point3};
use rand::{Rng, RngCore, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::StandardNormal;
use std::sync::Arc;
use std::time::Duration;

/// Ground truth of one output point (evaluation only).
#[derive(Clone, Copy, Debug, PartialEq, Default)]
pub struct PointTruth {
    pub class: OrganClass,
    /// Plant index or `NO_PLANT` (u16::MAX).
    pub plant: u16,
    /// Node index for petioles/leaves/fruit, 0 for the stem.
    pub organ: u16,
    /// Noise-free depth of the return, m.
    pub z_true_m: f32,
    /// Pixel index `v * width + u`.
    pub pixel: u32,
}

impl PointTruth {
    /// The `instance` column of `sim-frame`: 0 for everything that is not a plant organ,
    /// otherwise `(plant + 1) * 1000 + organ` (unique per organ together with the label).
    pub fn instance_id(&self) -> u32 {
        if self.plant == NO_PLANT || self.class == OrganClass::Other {
            0
        } else {
            (self.plant as u32 + 1) * 1000 + self.organ as u32
        }
    }
}

/// D435 intrinsics for a resolution: fx = fy = `fx_at_848` * width / 848, principal point at the
/// image centre, no distortion (the D435 publishes rectified depth).
pub fn d435_intrinsics(cfg: &CameraConfig) -> Intrinsics {
    let f = cfg.fx_at_848_px * cfg.width as f64 / 848.0;
    Intrinsics {
        width: cfg.width,
        height: cfg.height,
        fx: f,
        fy: f,
        cx: (cfg.width as f64 - 1.0) * 0.5,
        cy: (cfg.height as f64 - 1.0) * 0.5,
        distortion: [0.0; 5],
    }
}

/// The simulated depth camera.
pub struct SimDepthCamera {
    world: Arc<SimWorld>,
    shared: Arc<SimShared>,
    mount: CameraMount,
    cfg: CameraConfig,
    intr: Intrinsics,
    rng: ChaCha8Rng,
    seq: u64,
    dirs: Vec<V3>,
    dirs_g: Vec<V3>,
    depth: Vec<f32>,
    slot: Vec<u32>,
    cos_inc: Vec<f32>,
    normal_g: Vec<V3>,
    /// (depth key | slot, pixel rect) per primitive in view, per frame.
    order: Vec<(u64, (u16, u16, u16, u16))>,
    truth: Vec<PointTruth>,
    last_t_g_c: Isometry3<f64>,
    last_q: Joints,
    light_g: V3,
}

impl SimDepthCamera {
    pub fn new(
        world: Arc<SimWorld>,
        shared: Arc<SimShared>,
        mount: CameraMount,
        cfg: &CameraConfig,
        seed: u64,
    ) -> Self {
        let intr = d435_intrinsics(cfg);
        let n_slots = world.slot_count();
        let (w, h) = (cfg.width as usize, cfg.height as usize);
        let mut dirs = Vec::with_capacity(w * h);
        for v in 0..h {
            for u in 0..w {
                dirs.push(V3::new(
                    ((u as f64 - intr.cx) / intr.fx) as f32,
                    ((v as f64 - intr.cy) / intr.fy) as f32,
                    1.0,
                ));
            }
        }
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        rng.set_stream(0xCA11);
        SimDepthCamera {
            world,
            shared,
            mount,
            cfg: cfg.clone(),
            intr,
            rng,
            seq: 0,
            dirs_g: vec![V3::zeros(); w * h],
            dirs,
            depth: vec![0.0; w * h],
            slot: vec![0; w * h],
            cos_inc: vec![0.0; w * h],
            normal_g: vec![V3::zeros(); w * h],
            order: Vec::with_capacity(n_slots),
            truth: Vec::with_capacity(w * h),
            last_t_g_c: Isometry3::identity(),
            last_q: [0.0; 6],
            light_g: V3::new(0.2, -0.6, 0.75).normalize(),
        }
    }

    /// Ground truth of the points of the last capture (same order, same length).
    pub fn last_truth(&self) -> &[PointTruth] {
        &self.truth
    }
    /// True camera pose `T_G_C` of the last capture.
    pub fn last_t_g_c(&self) -> Isometry3<f64> {
        self.last_t_g_c
    }
    /// Joint angles the last capture was taken at (exact).
    pub fn last_q(&self) -> Joints {
        self.last_q
    }
    pub fn mount(&self) -> &CameraMount {
        &self.mount
    }
    pub fn world(&self) -> &Arc<SimWorld> {
        &self.world
    }
    /// Axial noise standard deviation at depth `z` (m).
    pub fn sigma_z(&self, z_m: f64) -> f64 {
        z_m * z_m * self.cfg.sigma_disparity_px / (self.intr.fx * self.cfg.baseline_m)
    }
    /// The maximum number of points a frame can have (size the caller's pool with this).
    pub fn max_points(&self) -> usize {
        self.dirs.len()
    }

    /// Renders one frame from an explicit camera pose `T_G_C` (used by `capture` and by tools).
    /// Returns the number of points written.
    pub fn render_from(
        &mut self,
        t_g_c: &Isometry3<f64>,
        points: &mut [Point3<f32>],
        colors: &mut [[u8; 3]],
    ) -> Result<usize, DeviceError> {
        if !colors.is_empty() && colors.len() != points.len() {
            return Err(DeviceError::Capture(
                "colour buffer length differs from point buffer",
            ));
        }
        self.last_t_g_c = *t_g_c;
        let tf = t_g_c.cast::<f32>();
        let rot = tf.rotation.to_rotation_matrix();
        let o = tf.translation.vector;
        let (w, h) = (self.cfg.width as usize, self.cfg.height as usize);
        let zmin = self.cfg.min_range_m as f32;
        let zmax = self.cfg.max_range_m as f32;
        let world = &*self.world;
        // pass 1: visibility. Exact ray casting, evaluated primitive-major: every primitive is
        // tested only against the pixels of its projected bounding rectangle and a depth buffer
        // keeps the closest hit (identical to a closest-hit ray cast, but coherent in memory).
        for i in 0..w * h {
            self.dirs_g[i] = rot * self.dirs[i];
            self.depth[i] = f32::INFINITY;
            self.slot[i] = NONE_SLOT;
        }
        let rt = rot.transpose();
        let (fx, fy, cx, cy) = (
            self.intr.fx as f32,
            self.intr.fy as f32,
            self.intr.cx as f32,
            self.intr.cy as f32,
        );
        self.order.clear();
        for s in 0..world.slot_count() as u32 {
            let shape = world.shape(s);
            let mut pts = [V3::zeros(); 8];
            let np = match *shape {
                Shape::Triangle { v0, e1, e2 } => {
                    pts[0] = v0;
                    pts[1] = v0 + e1;
                    pts[2] = v0 + e2;
                    3
                }
                _ => {
                    let bb = shape.aabb();
                    for (k, p) in pts.iter_mut().enumerate() {
                        *p = V3::new(
                            if k & 1 == 0 { bb.min.x } else { bb.max.x },
                            if k & 2 == 0 { bb.min.y } else { bb.max.y },
                            if k & 4 == 0 { bb.min.z } else { bb.max.z },
                        );
                    }
                    8
                }
            };
            let (mut u0, mut u1, mut v0, mut v1) = (
                f32::INFINITY,
                f32::NEG_INFINITY,
                f32::INFINITY,
                f32::NEG_INFINITY,
            );
            let mut zlo = f32::INFINITY;
            let mut behind = false;
            for p in &pts[..np] {
                let pc = rt * (p - o);
                zlo = zlo.min(pc.z);
                if pc.z <= 1e-3 {
                    behind = true;
                    continue;
                }
                let (u, v) = (fx * pc.x / pc.z + cx, fy * pc.y / pc.z + cy);
                u0 = u0.min(u);
                u1 = u1.max(u);
                v0 = v0.min(v);
                v1 = v1.max(v);
            }
            if zlo >= zmax || u0 == f32::INFINITY {
                continue;
            }
            let rect = if behind {
                // crosses the camera plane: test the whole image
                (0u16, (w - 1) as u16, 0u16, (h - 1) as u16)
            } else {
                if u1 < 0.0 || v1 < 0.0 || u0 > (w - 1) as f32 || v0 > (h - 1) as f32 {
                    continue;
                }
                (
                    u0.max(0.0).floor() as u16,
                    (u1.ceil() as usize).min(w - 1) as u16,
                    v0.max(0.0).floor() as u16,
                    (v1.ceil() as usize).min(h - 1) as u16,
                )
            };
            self.order
                .push(((zlo.max(0.0).to_bits() as u64) << 32 | s as u64, rect));
        }
        // front-to-back (ties by slot: deterministic) so the depth test culls hidden primitives
        self.order.sort_unstable_by_key(|e| e.0);
        for &(key, (ua, ub, va, vb)) in self.order.iter() {
            let s = key as u32;
            let zlo = f32::from_bits((key >> 32) as u32);
            let shape = world.shape(s);
            for v in va as usize..=vb as usize {
                let row = v * w;
                for i in row + ua as usize..=row + ub as usize {
                    let best = self.depth[i];
                    if best <= zlo {
                        continue;
                    }
                    if let Some(t) = shape.hit(&o, &self.dirs_g[i], 1e-3, best.min(zmax)) {
                        self.depth[i] = t;
                        self.slot[i] = s;
                    }
                }
            }
        }
        for i in 0..w * h {
            let d = self.dirs_g[i];
            if d.z < 0.0 {
                let t = -o.z / d.z;
                if t < self.depth[i] && t < zmax {
                    self.depth[i] = t;
                    self.slot[i] = FLOOR_SLOT;
                }
            }
            let t = self.depth[i];
            if self.slot[i] == NONE_SLOT || t < zmin {
                self.depth[i] = 0.0;
                continue;
            }
            let p = o + d * t;
            let n = world.normal(self.slot[i], &p);
            self.cos_inc[i] = n.dot(&d).abs() / d.norm();
            self.normal_g[i] = n;
        }
        // pass 2: sensor effects, colour, output
        let cfg = &self.cfg;
        let cos_max = cfg.grazing_max_deg.to_radians().cos() as f32;
        let cos_soft = cfg.grazing_soft_deg.to_radians().cos() as f32;
        let k_sigma = (cfg.sigma_disparity_px / (self.intr.fx * cfg.baseline_m)) as f32;
        let amb = cfg.ambient as f32;
        let jit = cfg.brightness_jitter as f32;
        self.truth.clear();
        let mut n_out = 0usize;
        let mut prng = SplitMix64(self.rng.next_u64());
        for v in 0..h {
            for u in 0..w {
                let i = v * w + u;
                let z = self.depth[i];
                if z <= 0.0 {
                    continue;
                }
                // all random draws for a valid pixel happen in a fixed order (determinism)
                let r_drop: f32 = prng.gen();
                let r_graze: f32 = prng.gen();
                let r_edge: f32 = prng.gen();
                let noise: f32 = prng.sample(StandardNormal);
                let r_jit: f32 = prng.gen();
                if (r_drop as f64) < cfg.random_dropout_prob {
                    continue;
                }
                let c = self.cos_inc[i];
                if c < cos_max {
                    continue;
                }
                if c < cos_soft && r_graze < (cos_soft - c) / (cos_soft - cos_max) {
                    continue;
                }
                let mut edge = false;
                let jump = cfg.edge_jump_rel as f32 * z;
                let mut check = |j: usize| {
                    let zn = self.depth[j];
                    if zn > 0.0 && z - zn > jump {
                        edge = true;
                    }
                };
                if u > 0 {
                    check(i - 1);
                }
                if u + 1 < w {
                    check(i + 1);
                }
                if v > 0 {
                    check(i - w);
                }
                if v + 1 < h {
                    check(i + w);
                }
                if edge && (r_edge as f64) < cfg.edge_dropout_prob {
                    continue;
                }
                if n_out >= points.len() {
                    continue;
                }
                let zn = z + k_sigma * z * z * noise;
                let dc = self.dirs[i];
                points[n_out] = Point3::new(dc.x * zn, dc.y * zn, zn);
                let s = self.slot[i];
                let m = world.meta(s);
                if !colors.is_empty() {
                    let dg = rot * dc;
                    let pg = o + dg * z;
                    let base = match m.material {
                        Material::Board(b) => world.board_color(b, &pg),
                        _ => m.color,
                    };
                    let mut nrm = self.normal_g[i];
                    if nrm.dot(&dg) > 0.0 {
                        nrm = -nrm;
                    }
                    let lam = nrm.dot(&self.light_g);
                    let lam = match m.material {
                        Material::TwoSided => lam.abs() * 0.85 + 0.15 * lam.max(0.0),
                        _ => lam.max(0.0),
                    };
                    let lum = (amb + (1.0 - amb) * lam) * (1.0 + jit * (2.0 * r_jit - 1.0));
                    let tint = [1.02f32, 1.0, 0.98];
                    colors[n_out] = std::array::from_fn(|k| {
                        (base[k] as f32 * lum * tint[k]).round().clamp(0.0, 255.0) as u8
                    });
                }
                self.truth.push(PointTruth {
                    class: m.class,
                    plant: m.plant,
                    organ: m.organ,
                    z_true_m: z,
                    pixel: i as u32,
                });
                n_out += 1;
            }
        }
        Ok(n_out)
    }
}

impl DepthCamera for SimDepthCamera {
    fn intrinsics(&self) -> Intrinsics {
        self.intr
    }

    fn capture(
        &mut self,
        now: Duration,
        points: &mut [Point3<f32>],
        colors: &mut [[u8; 3]],
    ) -> Result<FrameMeta, DeviceError> {
        let q = self.shared.q_rad.read();
        let t_g_c = self.mount.t_g_c_true(&self.shared.t_g_u(), &q);
        self.last_q = q;
        let n = self.render_from(&t_g_c, points, colors)?;
        self.seq += 1;
        Ok(FrameMeta {
            stamp: now,
            n_points: n,
            seq: self.seq,
        })
    }
}

/// SplitMix64 (Steele et al. 2014): the per-pixel noise generator, re-seeded every frame from the
/// camera's ChaCha stream (fast, deterministic).
struct SplitMix64(u64);

impl RngCore for SplitMix64 {
    #[inline]
    fn next_u64(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }
    #[inline]
    fn next_u32(&mut self) -> u32 {
        (self.next_u64() >> 32) as u32
    }
    fn fill_bytes(&mut self, dest: &mut [u8]) {
        for c in dest.chunks_mut(8) {
            let b = self.next_u64().to_le_bytes();
            c.copy_from_slice(&b[..c.len()]);
        }
    }
    fn try_fill_bytes(&mut self, dest: &mut [u8]) -> Result<(), rand::Error> {
        self.fill_bytes(dest);
        Ok(())
    }
}
