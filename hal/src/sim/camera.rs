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
use super::world::{Material, PrimMeta, SimWorld, FLOOR_SLOT, NO_PLANT};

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
    /// Camera-frame ray direction of pixel (u, v): `(ray_x[u], ray_y[v], 1)`.
    ray_x: Vec<f32>,
    ray_y: Vec<f32>,
    dirs_g: Vec<V3>,
    depth: Vec<f32>,
    slot: Vec<u32>,
    /// Depth key | slot per primitive in view, per frame (sorted front to back).
    order: Vec<u64>,
    /// Scratch of the radix sort of `order`.
    order_tmp: Vec<u64>,
    /// Pixel rectangle per slot (valid for the slots in `order`).
    rects: Vec<(u16, u16, u16, u16)>,
    truth: Vec<PointTruth>,
    /// Unit normal per triangle slot (`Shape::normal_at`, which for a triangle does not depend
    /// on the point), zero for other shapes.
    tri_normal: Vec<V3>,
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
        let ray_x = (0..w)
            .map(|u| ((u as f64 - intr.cx) / intr.fx) as f32)
            .collect();
        let ray_y = (0..h)
            .map(|v| ((v as f64 - intr.cy) / intr.fy) as f32)
            .collect();
        let tri_normal = (0..n_slots as u32)
            .map(|s| match world.shape(s) {
                t @ Shape::Triangle { .. } => t.normal_at(&V3::zeros()),
                _ => V3::zeros(),
            })
            .collect();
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
            ray_x,
            ray_y,
            depth: vec![0.0; w * h],
            slot: vec![0; w * h],
            order: Vec::with_capacity(n_slots),
            order_tmp: Vec::with_capacity(n_slots),
            rects: vec![(0, 0, 0, 0); n_slots],
            truth: Vec::with_capacity(w * h),
            tri_normal,
            last_t_g_c: Isometry3::identity(),
            last_q: [0.0; 6],
            light_g: V3::new(0.2, -0.6, 0.75).normalize(),
        }
    }

    /// Ground truth of the points of the last capture (same order, same length).
    pub fn last_truth(&self) -> &[PointTruth] {
        &self.truth
    }
    /// Noise-free depth image of the last capture (row-major `v * width + u`, metres along the
    /// optical axis; 0 = no return: nothing hit, or closer than the minimum range). Evaluation
    /// and visualisation only (a real D435 has no such thing).
    pub fn last_depth(&self) -> &[f32] {
        &self.depth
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
        self.dirs_g.len()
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
        let o = self.visibility(t_g_c);
        let (w, h) = (self.cfg.width as usize, self.cfg.height as usize);
        let zmin = self.cfg.min_range_m as f32;
        let zmax = self.cfg.max_range_m as f32;
        let world = &*self.world;
        // the floor and the range limits are applied one row ahead of pass 2 (which reads the
        // rows above and below), while the rows are in cache
        macro_rules! finish {
            ($v:expr) => {{
                let r = $v * w..($v + 1) * w;
                finish_row(
                    &self.dirs_g[r.clone()],
                    &mut self.depth[r.clone()],
                    &mut self.slot[r],
                    o.z,
                    zmin,
                    zmax,
                )
            }};
        }
        finish!(0);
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
            if v + 1 < h {
                finish!(v + 1);
            }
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
                // incidence (same arithmetic as a separate normal pass, only where needed)
                let s = self.slot[i];
                let dgi = self.dirs_g[i];
                let pg = o + dgi * z;
                let nrm_g = hit_normal(world, &self.tri_normal, s, &pg);
                let c = nrm_g.dot(&dgi).abs() / dgi.norm();
                if c < cos_max {
                    continue;
                }
                if c < cos_soft && r_graze < (cos_soft - c) / (cos_soft - cos_max) {
                    continue;
                }
                // the far side of a depth edge drops with probability `edge_dropout_prob`: the
                // neighbours only matter when the draw says "drop"
                if (r_edge as f64) < cfg.edge_dropout_prob {
                    let jump = cfg.edge_jump_rel as f32 * z;
                    let depth = &self.depth;
                    let is_edge = |j: usize| {
                        let zn = depth[j];
                        zn > 0.0 && z - zn > jump
                    };
                    if (u > 0 && is_edge(i - 1))
                        || (u + 1 < w && is_edge(i + 1))
                        || (v > 0 && is_edge(i - w))
                        || (v + 1 < h && is_edge(i + w))
                    {
                        continue;
                    }
                }
                if n_out >= points.len() {
                    continue;
                }
                let zn = z + k_sigma * z * z * noise;
                let dc = V3::new(self.ray_x[u], self.ray_y[v], 1.0);
                points[n_out] = Point3::new(dc.x * zn, dc.y * zn, zn);
                let m = world.meta(s);
                if !colors.is_empty() {
                    // `dirs_g[i]` is `rot * dirs[i]`, and `pg` the hit point from it
                    let lum_jitter = 1.0 + jit * (2.0 * r_jit - 1.0);
                    colors[n_out] =
                        shade(world, &m, &pg, &dgi, nrm_g, &self.light_g, amb, lum_jitter);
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

    /// Pass 1 of a frame from `T_G_C`: per-pixel ray directions in `{G}` (`dirs_g`), closest
    /// hit depth (`depth`, infinite = none) and slot (`slot`) of the world's primitives, before
    /// the floor and the range limits ([`finish_row`]). Returns the camera origin in `{G}`.
    fn visibility(&mut self, t_g_c: &Isometry3<f64>) -> V3 {
        self.last_t_g_c = *t_g_c;
        let tf = t_g_c.cast::<f32>();
        let rot = tf.rotation.to_rotation_matrix();
        let o = tf.translation.vector;
        let (w, h) = (self.cfg.width as usize, self.cfg.height as usize);
        let zmax = self.cfg.max_range_m as f32;
        let world = &*self.world;
        // pass 1: visibility. Exact ray casting, evaluated primitive-major: every primitive is
        // tested only against the pixels of its projected bounding rectangle (clipped at the
        // camera plane; for larger rectangles only the rows' spans of the projected hull, with a
        // margin) and a depth buffer keeps the closest hit (the same as a closest-hit ray cast,
        // but coherent in memory; see `raster`).
        for (row, &y) in self.dirs_g.chunks_exact_mut(w).zip(&self.ray_y) {
            for (dg, &x) in row.iter_mut().zip(&self.ray_x) {
                *dg = rot * V3::new(x, y, 1.0);
            }
        }
        self.depth.fill(f32::INFINITY);
        self.slot.fill(NONE_SLOT);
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
            let np = corners(shape, &mut pts);
            let mut pcs = [V3::zeros(); 8];
            let (mut u0, mut u1, mut v0, mut v1) = (
                f32::INFINITY,
                f32::NEG_INFINITY,
                f32::INFINITY,
                f32::NEG_INFINITY,
            );
            let mut zlo = f32::INFINITY;
            let mut behind = false;
            for (p, pc) in pts[..np].iter().zip(pcs.iter_mut()) {
                *pc = rt * (p - o);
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
            if behind {
                // Crosses the camera plane. Hits have t > 1e-3, i.e. z_C > 1e-3 (the camera-frame
                // ray has d_z = 1): they lie in the part of the primitive's hull in front of
                // z_C = CLIP_Z < 1e-3, whose image is bounded by the projections of the hull's
                // corners in front of that plane and of the hull edges' crossings with it.
                let proj = |pc: &V3| (fx * pc.x / pc.z + cx, fy * pc.y / pc.z + cy);
                let mut grow = |(u, v): (f32, f32)| {
                    u0 = u0.min(u);
                    u1 = u1.max(u);
                    v0 = v0.min(v);
                    v1 = v1.max(v);
                };
                for pc in &pcs[..np] {
                    if pc.z > CLIP_Z {
                        grow(proj(pc));
                    }
                }
                let edges: &[(usize, usize)] = if np == 3 { &TRI_EDGES } else { &BOX_EDGES };
                for &(a, b) in edges {
                    let (pa, pb) = (pcs[a], pcs[b]);
                    if (pa.z > CLIP_Z) != (pb.z > CLIP_Z) {
                        let f = (CLIP_Z - pa.z) / (pb.z - pa.z);
                        let mut x = pa + (pb - pa) * f;
                        x.z = CLIP_Z;
                        grow(proj(&x));
                    }
                }
                // one pixel of slack for the rounding of the projections
                u0 -= 1.0;
                v0 -= 1.0;
                u1 += 1.0;
                v1 += 1.0;
                if !(u0.is_finite() && u1.is_finite() && v0.is_finite() && v1.is_finite()) {
                    (u0, v0, u1, v1) = (0.0, 0.0, (w - 1) as f32, (h - 1) as f32);
                }
            }
            if u1 < 0.0 || v1 < 0.0 || u0 > (w - 1) as f32 || v0 > (h - 1) as f32 {
                continue;
            }
            let rect = (
                u0.max(0.0).floor() as u16,
                (u1.ceil().min((w - 1) as f32) as usize).min(w - 1) as u16,
                v0.max(0.0).floor() as u16,
                (v1.ceil().min((h - 1) as f32) as usize).min(h - 1) as u16,
            );
            self.rects[s as usize] = rect;
            self.order
                .push((zlo.max(0.0).to_bits() as u64) << 32 | s as u64);
        }
        // front-to-back (ties by slot: deterministic) so the depth test culls hidden primitives
        radix_sort(&mut self.order, &mut self.order_tmp);
        let proj = Projector {
            rt,
            o,
            fx,
            fy,
            cx,
            cy,
        };
        let mut fb = FrameBuffers {
            w,
            depth: &mut self.depth,
            slot: &mut self.slot,
            dirs: &self.dirs_g,
            zmax,
        };
        for &key in self.order.iter() {
            let s = key as u32;
            let zlo = f32::from_bits((key >> 32) as u32);
            raster(
                &mut fb,
                &proj,
                world.shape(s),
                s,
                zlo,
                self.rects[s as usize],
            );
        }
        o
    }
}

impl SimDepthCamera {
    /// The colour image a camera at `T_G_C` sees (row-major `v * width + u`, `rgb.len() ==
    /// width * height`): every pixel with a surface in range gets its lit colour, without the
    /// depth sensor's dropouts, noise or brightness jitter (a colour sensor sees the whole
    /// scene); pixels without one get `background`. For camera-image consumers of the
    /// simulated world — e.g. streaming it as the D435's colour stream to a real ArUco
    /// detector. Runs only the visibility pass: no random draws, no depth output.
    pub fn render_color_from(
        &mut self,
        t_g_c: &Isometry3<f64>,
        rgb: &mut [[u8; 3]],
        background: [u8; 3],
    ) -> Result<(), DeviceError> {
        if rgb.len() != self.depth.len() {
            return Err(DeviceError::Capture(
                "colour image size differs from the camera's",
            ));
        }
        let o = self.visibility(t_g_c);
        let w = self.cfg.width as usize;
        let (zmin, zmax) = (self.cfg.min_range_m as f32, self.cfg.max_range_m as f32);
        for ((d, depth), slot) in self
            .dirs_g
            .chunks_exact(w)
            .zip(self.depth.chunks_exact_mut(w))
            .zip(self.slot.chunks_exact_mut(w))
        {
            finish_row(d, depth, slot, o.z, zmin, zmax);
        }
        let world = &*self.world;
        let amb = self.cfg.ambient as f32;
        for (i, px) in rgb.iter_mut().enumerate() {
            let z = self.depth[i];
            if z <= 0.0 {
                *px = background;
                continue;
            }
            let s = self.slot[i];
            let dg = self.dirs_g[i];
            let pg = o + dg * z;
            let nrm_g = hit_normal(world, &self.tri_normal, s, &pg);
            *px = shade(
                world,
                &world.meta(s),
                &pg,
                &dg,
                nrm_g,
                &self.light_g,
                amb,
                1.0,
            );
        }
        Ok(())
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

/// Unit normal at hit `pg` of slot `s` (`world.normal(s, &pg)` with the triangles' normals
/// cached in `tri_normal`).
#[inline]
fn hit_normal(world: &SimWorld, tri_normal: &[V3], s: u32, pg: &V3) -> V3 {
    if s == FLOOR_SLOT {
        V3::z()
    } else {
        match world.shape(s) {
            Shape::Triangle { .. } => tri_normal[s as usize],
            shape => shape.normal_at(pg),
        }
    }
}

/// Lit colour of a hit: the material's colour (a board's cell colour) under Lambert shading
/// from `light_g` with ambient `amb` (leaves lit from either side), times `lum_jitter`.
#[allow(clippy::too_many_arguments)]
#[inline]
fn shade(
    world: &SimWorld,
    m: &PrimMeta,
    pg: &V3,
    dg: &V3,
    nrm_g: V3,
    light_g: &V3,
    amb: f32,
    lum_jitter: f32,
) -> [u8; 3] {
    let base = match m.material {
        Material::Board(b) => world.board_color(b, pg),
        _ => m.color,
    };
    let mut nrm = nrm_g;
    if nrm.dot(dg) > 0.0 {
        nrm = -nrm;
    }
    let lam = nrm.dot(light_g);
    let lam = match m.material {
        Material::TwoSided => lam.abs() * 0.85 + 0.15 * lam.max(0.0),
        _ => lam.max(0.0),
    };
    let lum = (amb + (1.0 - amb) * lam) * lum_jitter;
    let tint = [1.02f32, 1.0, 0.98];
    std::array::from_fn(|k| round_u8(base[k] as f32 * lum * tint[k]))
}

/// The floor (z = 0 plane) and the range limits for one row of the visibility pass.
#[inline]
fn finish_row(dirs: &[V3], depth: &mut [f32], slot: &mut [u32], oz: f32, zmin: f32, zmax: f32) {
    for ((d, depth), slot) in dirs.iter().zip(depth.iter_mut()).zip(slot.iter_mut()) {
        if d.z < 0.0 {
            let t = -oz / d.z;
            if t < *depth && t < zmax {
                *depth = t;
                *slot = FLOOR_SLOT;
            }
        }
        if *slot == NONE_SLOT || *depth < zmin {
            *depth = 0.0;
        }
    }
}

/// Sorts `keys` ascending (LSD radix sort, bytes whose value is the same in every key skipped;
/// the keys are distinct, so the result equals `sort_unstable`). `tmp` is scratch (it does
/// not allocate when its capacity is at least `keys.len()`).
fn radix_sort(keys: &mut Vec<u64>, tmp: &mut Vec<u64>) {
    let n = keys.len();
    if n < 64 {
        keys.sort_unstable();
        return;
    }
    let mut hist = [[0u32; 256]; 8];
    for &k in keys.iter() {
        for (b, h) in hist.iter_mut().enumerate() {
            h[(k >> (8 * b)) as usize & 0xff] += 1;
        }
    }
    tmp.clear();
    tmp.resize(n, 0);
    for (b, h) in hist.iter().enumerate() {
        if h.iter().any(|&c| c as usize == n) {
            continue;
        }
        let mut pos = [0u32; 256];
        let mut acc = 0u32;
        for (p, &c) in pos.iter_mut().zip(h.iter()) {
            *p = acc;
            acc += c;
        }
        for &k in keys.iter() {
            let d = (k >> (8 * b)) as usize & 0xff;
            tmp[pos[d] as usize] = k;
            pos[d] += 1;
        }
        std::mem::swap(keys, tmp);
    }
}

/// `x.round().clamp(0.0, 255.0) as u8` without the libm call: for `x >= 0` rounding half away
/// from zero is `trunc(x) + (x - trunc(x) >= 0.5)` and `x - trunc(x)` is exact; negative values,
/// NaN and values beyond 255 give the same 0 / 255 as the original expression.
#[inline(always)]
fn round_u8(x: f32) -> u8 {
    let i = x as i32; // truncates toward zero, saturates, NaN -> 0
    let r = if x - i as f32 >= 0.5 { i + 1 } else { i };
    r.clamp(0, 255) as u8
}

/// Clip plane (camera frame z) for primitives crossing the camera plane; below the ray cast's
/// `t_min` = 1e-3 so that it is conservative.
const CLIP_Z: f32 = 0.5e-3;
const TRI_EDGES: [(usize, usize); 3] = [(0, 1), (1, 2), (2, 0)];
/// Edges of the box whose corner `k` has bit 0/1/2 = max x/y/z.
const BOX_EDGES: [(usize, usize); 12] = [
    (0, 1),
    (2, 3),
    (4, 5),
    (6, 7),
    (0, 2),
    (1, 3),
    (4, 6),
    (5, 7),
    (0, 4),
    (1, 5),
    (2, 6),
    (3, 7),
];

/// The points whose projections bound a primitive's image: a triangle's vertices, else the
/// corners of its bounding box. Returns the count.
fn corners(shape: &Shape, pts: &mut [V3; 8]) -> usize {
    match *shape {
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
    }
}

/// Camera pose and intrinsics of one frame (f32, as the projection pass uses them).
struct Projector {
    rt: nalgebra::Rotation3<f32>,
    o: V3,
    fx: f32,
    fy: f32,
    cx: f32,
    cy: f32,
}

/// The per-pixel buffers of the visibility pass.
struct FrameBuffers<'a> {
    w: usize,
    depth: &'a mut [f32],
    slot: &'a mut [u32],
    dirs: &'a [V3],
    zmax: f32,
}

/// Ray parameter bounds of `Shape::hit` in the visibility pass.
const T_MIN: f32 = 1e-3;

/// Margin (pixels) of the convex spans: far above the rounding of the projections and of the
/// hit tests (~1e-3 px; < 0.1 px even for points 1 mm in front of the camera).
const SPAN_MARGIN_PX: f64 = 0.25;

/// Rectangles of at most this many pixels are tested whole (no hull).
const SPAN_MIN_RECT_PX: usize = 24;

/// Conservative per-row pixel spans of the convex hull of up to 8 projected points: the pixels
/// whose centres lie within `SPAN_MARGIN_PX` of it. Edge `k`: `a x + b y + c >= 0` inside.
struct ConvexSpans {
    n: usize,
    a: [f64; 8],
    /// `-1 / a` (0 where `a` = 0): the edge's crossing of row `y` is at `(b y + c) * ia`. The
    /// product rounds differently from the quotient by ~1e-16 relative, far inside the margin.
    ia: [f64; 8],
    b: [f64; 8],
    c: [f64; 8],
}

#[inline]
fn cross2(o: (f64, f64), a: (f64, f64), b: (f64, f64)) -> f64 {
    (a.0 - o.0) * (b.1 - o.1) - (a.1 - o.1) * (b.0 - o.0)
}

impl ConvexSpans {
    /// Hull of the camera-frame points `pcs` (all must be in front of the camera). None when
    /// the projection is (nearly) degenerate or huge: then the whole rectangle is tested.
    fn new(pj: &Projector, pcs: &[V3]) -> Option<ConvexSpans> {
        let mut p = [(0.0f64, 0.0f64); 8];
        let n = pcs.len().min(8);
        for (q, pc) in p.iter_mut().zip(&pcs[..n]) {
            if pc.z <= 1e-3 {
                return None;
            }
            let z = pc.z as f64;
            *q = (
                pj.fx as f64 * pc.x as f64 / z + pj.cx as f64,
                pj.fy as f64 * pc.y as f64 / z + pj.cy as f64,
            );
            if !(q.0.abs() < 1e6 && q.1.abs() < 1e6) {
                return None;
            }
        }
        if n == 3 {
            return Self::triangle(p[0], p[1], p[2]);
        }
        let pts = &mut p[..n];
        pts.sort_unstable_by(|x, y| x.0.total_cmp(&y.0).then(x.1.total_cmp(&y.1)));
        // Andrew's monotone chain, counter-clockwise (y down: "counter-clockwise" in the maths
        // sense of the (x, y) coordinates, which is all the edge test needs)
        let mut hull = [(0.0f64, 0.0f64); 17];
        let mut k = 0;
        for &q in pts.iter() {
            while k >= 2 && cross2(hull[k - 2], hull[k - 1], q) <= 0.0 {
                k -= 1;
            }
            hull[k] = q;
            k += 1;
        }
        let lower = k + 1;
        for &q in pts.iter().rev().skip(1) {
            while k >= lower && cross2(hull[k - 2], hull[k - 1], q) <= 0.0 {
                k -= 1;
            }
            hull[k] = q;
            k += 1;
        }
        let m = k.saturating_sub(1); // last point repeats the first
        if !(3..=8).contains(&m) {
            return None;
        }
        let mut area = 0.0;
        for i in 0..m {
            let (a, b) = (hull[i], hull[(i + 1) % m]);
            area += a.0 * b.1 - a.1 * b.0;
        }
        if area.is_nan() || area * 0.5 < 1.0 {
            return None;
        }
        let mut sp = ConvexSpans {
            n: m,
            a: [0.0; 8],
            ia: [0.0; 8],
            b: [0.0; 8],
            c: [0.0; 8],
        };
        for i in 0..m {
            let (pa, pb) = (hull[i], hull[(i + 1) % m]);
            let (ex, ey) = (pb.0 - pa.0, pb.1 - pa.1);
            // E(x, y) = ex (y - ay) - ey (x - ax) >= 0 on the inner side
            sp.a[i] = -ey;
            sp.ia[i] = if ey != 0.0 { 1.0 / ey } else { 0.0 };
            sp.b[i] = ex;
            sp.c[i] = ey * pa.0 - ex * pa.1 + SPAN_MARGIN_PX * (ex * ex + ey * ey).sqrt();
        }
        Some(sp)
    }

    /// The hull of three projected points (a triangle) without the sort and the monotone
    /// chain: the same counter-clockwise edges (None when its area is below one pixel).
    fn triangle(p0: (f64, f64), p1: (f64, f64), p2: (f64, f64)) -> Option<ConvexSpans> {
        let cr = cross2(p0, p1, p2);
        let tri = if cr > 0.0 { [p0, p1, p2] } else { [p0, p2, p1] };
        if cr.is_nan() || cr.abs() * 0.5 < 1.0 {
            return None;
        }
        let mut sp = ConvexSpans {
            n: 3,
            a: [0.0; 8],
            ia: [0.0; 8],
            b: [0.0; 8],
            c: [0.0; 8],
        };
        for i in 0..3 {
            let (pa, pb) = (tri[i], tri[(i + 1) % 3]);
            let (ex, ey) = (pb.0 - pa.0, pb.1 - pa.1);
            sp.a[i] = -ey;
            sp.ia[i] = if ey != 0.0 { 1.0 / ey } else { 0.0 };
            sp.b[i] = ex;
            sp.c[i] = ey * pa.0 - ex * pa.1 + SPAN_MARGIN_PX * (ex * ex + ey * ey).sqrt();
        }
        Some(sp)
    }

    /// Pixel range `[lo, hi]` of row `y` within `[u0, u1]` (empty when lo > hi).
    #[inline]
    fn row(&self, y: f64, u0: usize, u1: usize) -> (usize, usize) {
        let (mut lo, mut hi) = (u0 as f64, u1 as f64);
        for k in 0..self.n {
            let bc = self.b[k] * y + self.c[k];
            let a = self.a[k];
            if a > 0.0 {
                lo = lo.max(bc * self.ia[k]);
            } else if a < 0.0 {
                hi = hi.min(bc * self.ia[k]);
            } else if bc < 0.0 {
                return (1, 0);
            }
        }
        if lo.is_nan() || hi.is_nan() || lo > hi {
            return (1, 0);
        }
        // lo >= u0 >= 0 and hi >= lo: truncation is floor, ceil by one comparison
        let l = lo as usize;
        let l = if (l as f64) < lo { l + 1 } else { l };
        (l, hi as usize)
    }
}

/// Tests one primitive against the pixels of its rectangle (a conservative subset of them for
/// triangles) and keeps the closest hit per pixel. The kernels perform exactly the
/// floating-point operations of [`Shape::hit`] in the same order, with the parts that do not
/// depend on the ray direction (the ray origin is the camera centre for every pixel) computed
/// once per primitive: results are bit-identical to `Shape::hit` (the test
/// `visibility_pass_matches_the_bvh_ray_cast` checks the depth image against `SimWorld::cast`).
#[inline(never)]
fn raster(
    fb: &mut FrameBuffers,
    pj: &Projector,
    shape: &Shape,
    s: u32,
    zlo: f32,
    (ua, ub, va, vb): (u16, u16, u16, u16),
) {
    let (ua, ub, va, vb) = (ua as usize, ub as usize, va as usize, vb as usize);
    let w = fb.w;
    let zmax = fb.zmax;
    let o = pj.o;
    // Generic row loop: `span(v)` gives the pixel range of row v, `hit(d)` the kernel.
    macro_rules! rows {
        ($span:expr, $hit:expr) => {{
            for v in va..=vb {
                let (lo, hi) = $span(v);
                if lo > hi {
                    continue;
                }
                let (a, b) = (v * w + lo, v * w + hi + 1);
                let depth = &mut fb.depth[a..b];
                let slot = &mut fb.slot[a..b];
                let dirs = &fb.dirs[a..b];
                for ((best, sl), d) in depth.iter_mut().zip(slot.iter_mut()).zip(dirs) {
                    if *best <= zlo {
                        continue;
                    }
                    if let Some(t) = $hit(d, best.min(zmax)) {
                        *best = t;
                        *sl = s;
                    }
                }
            }
        }};
    }
    let full = |_v: usize| (ua, ub);
    // building the hull costs about as much as testing a few dozen pixels
    let worth_spans = (ub - ua + 1) * (vb - va + 1) > SPAN_MIN_RECT_PX;
    match *shape {
        Shape::Triangle { v0, e1, e2 } => {
            // Moller-Trumbore with the origin terms hoisted
            let sv = o - v0;
            let q = sv.cross(&e1);
            let tq = e2.dot(&q);
            let hit = |d: &V3, t_max: f32| -> Option<f32> {
                let p = d.cross(&e2);
                let det = e1.dot(&p);
                if det == 0.0 {
                    return None;
                }
                let inv = 1.0 / det;
                let u = sv.dot(&p) * inv;
                if !(0.0..=1.0).contains(&u) {
                    return None;
                }
                let v = d.dot(&q) * inv;
                if v < 0.0 || u + v > 1.0 {
                    return None;
                }
                let t = tq * inv;
                (t > T_MIN && t < t_max).then_some(t)
            };
            let vs = [v0, v0 + e1, v0 + e2];
            let spans = worth_spans
                .then(|| ConvexSpans::new(pj, &vs.map(|p| pj.rt * (p - o))))
                .flatten();
            match spans {
                Some(sp) => rows!(|v: usize| sp.row(v as f64, ua, ub), hit),
                None => rows!(full, hit),
            }
        }
        Shape::Capsule { a, b, r } => {
            let ba = b - a;
            let oa = o - a;
            let baba = ba.dot(&ba);
            let baoa = ba.dot(&oa);
            let oaoa = oa.dot(&oa);
            let qc = baba * oaoa - baoa * baoa - r * r * baba;
            let cap_a = SphereK::new(&o, &a, r);
            let cap_b = SphereK::new(&o, &b, r);
            let hit = |d: &V3, t_max: f32| -> Option<f32> {
                let bard = ba.dot(d);
                let rdoa = d.dot(&oa);
                let dd = d.dot(d);
                let qa = baba * dd - bard * bard;
                let qb = baba * rdoa - baoa * bard;
                let h = qb * qb - qa * qc;
                if h < 0.0 {
                    return None;
                }
                if qa > 1e-12 {
                    let t = (-qb - h.sqrt()) / qa;
                    let y = baoa + t * bard;
                    if y > 0.0 && y < baba {
                        return (t > T_MIN && t < t_max).then_some(t);
                    }
                    let cap = if y <= 0.0 { &cap_a } else { &cap_b };
                    return cap.hit(d, t_max);
                }
                let ta = cap_a.hit(d, t_max);
                let tb = cap_b.hit(d, t_max);
                match (ta, tb) {
                    (Some(x), Some(y)) => Some(x.min(y)),
                    (x, y) => x.or(y),
                }
            };
            // bounding prism of the capsule: the segment extended by r, +-r across it
            let l = baba.sqrt();
            let spans = if l > 1e-9 && worth_spans {
                let ax = ba / l;
                let u = if ax.x.abs() < 0.9 { V3::x() } else { V3::y() };
                let u = ax.cross(&u).normalize() * (r * 1.001);
                let v = ax.cross(&u);
                let (p0, p1) = (a - ax * (r * 1.001), b + ax * (r * 1.001));
                let mut pcs = [V3::zeros(); 8];
                for (k, pc) in pcs.iter_mut().enumerate() {
                    let base = if k & 4 == 0 { p0 } else { p1 };
                    let su = if k & 1 == 0 { u } else { -u };
                    let sv = if k & 2 == 0 { v } else { -v };
                    *pc = pj.rt * (base + su + sv - o);
                }
                ConvexSpans::new(pj, &pcs)
            } else {
                None
            };
            match spans {
                Some(sp) => rows!(|v: usize| sp.row(v as f64, ua, ub), hit),
                None => rows!(full, hit),
            }
        }
        Shape::Sphere { c, r } => {
            let k = SphereK::new(&o, &c, r);
            rows!(full, |d: &V3, t_max: f32| k.hit(d, t_max))
        }
        Shape::Box { min, max } => {
            // `Shape::hit` / `slab` with the origin differences hoisted
            let (mo, xo) = (min - o, max - o);
            let hit = |d: &V3, t_max: f32| -> Option<f32> {
                let inv = V3::new(1.0 / d.x, 1.0 / d.y, 1.0 / d.z);
                let t1 = mo.component_mul(&inv);
                let t2 = xo.component_mul(&inv);
                let tn = t1.x.min(t2.x).max(t1.y.min(t2.y)).max(t1.z.min(t2.z));
                let tf = t1.x.max(t2.x).min(t1.y.max(t2.y)).min(t1.z.max(t2.z));
                (tn <= tf && tn > T_MIN && tn < t_max).then_some(tn)
            };
            let spans = worth_spans
                .then(|| {
                    let mut pts = [V3::zeros(); 8];
                    corners(shape, &mut pts);
                    ConvexSpans::new(pj, &pts.map(|p| pj.rt * (p - o)))
                })
                .flatten();
            match spans {
                Some(sp) => rows!(|v: usize| sp.row(v as f64, ua, ub), hit),
                None => rows!(full, hit),
            }
        }
    }
}

/// Ray-sphere test with the origin terms hoisted (the arithmetic of `Shape::hit` for spheres).
struct SphereK {
    oc: V3,
    cc: f32,
}

impl SphereK {
    #[inline]
    fn new(o: &V3, c: &V3, r: f32) -> SphereK {
        let oc = o - c;
        SphereK {
            oc,
            cc: oc.norm_squared() - r * r,
        }
    }
    #[inline(always)]
    fn hit(&self, d: &V3, t_max: f32) -> Option<f32> {
        let a = d.norm_squared();
        let b = d.dot(&self.oc);
        let h = b * b - a * self.cc;
        if h < 0.0 {
            return None;
        }
        let t = (-b - h.sqrt()) / a;
        (t > T_MIN && t < t_max).then_some(t)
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
