//! Synthetic camera images of a printed board (for tests, benchmarks and bench checks of the
//! detector): every pixel's ray, through the camera model with its distortion, meets the board
//! plane; 3 x 3 samples per pixel give anti-aliased edges; Gaussian grey-level noise is seeded.

use super::dictionary::Dictionary;
use super::gray::GrayImage;
use super::pose::{undistort, BoardLayout};
use crate::types::Intrinsics;
use nalgebra::{Isometry3, Vector2, Vector3};
use rand::SeedableRng;
use rand_distr::{Distribution, Normal};

/// What the scene around the board looks like.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Scene {
    /// White paper around the markers, m (the quiet zone a detector needs).
    pub margin_m: f64,
    pub black: u8,
    pub white: u8,
    pub background: u8,
    /// Grey-level noise std.
    pub noise_std: f64,
    pub seed: u64,
}

impl Default for Scene {
    fn default() -> Self {
        Scene {
            margin_m: 0.01,
            black: 30,
            white: 220,
            background: 110,
            noise_std: 2.0,
            seed: 1,
        }
    }
}

/// Renders `layout` (markers of `dict`) seen from a camera with board pose `t_c_m`.
pub fn render_board(
    dict: &Dictionary,
    layout: &BoardLayout,
    intr: &Intrinsics,
    t_c_m: &Isometry3<f64>,
    scene: &Scene,
) -> GrayImage {
    let (w, h) = (intr.width as usize, intr.height as usize);
    let mut img = GrayImage::new(w, h, scene.background);
    let inv = t_c_m.inverse();
    let n_cam = t_c_m.rotation * Vector3::z();
    let o_cam = t_c_m.translation.vector;
    let (bw, bh) = layout.size_m();
    let cells = dict.bits + 2;
    let pitch = layout.marker_length_m + layout.separation_m;
    let level = |u: f64, v: f64| -> f64 {
        let px = undistort(intr, &Vector2::new(u, v));
        let d = Vector3::new(px.x, px.y, 1.0);
        let den = n_cam.dot(&d);
        if den.abs() < 1e-12 {
            return scene.background as f64;
        }
        let s = n_cam.dot(&o_cam) / den;
        if s <= 0.0 {
            return scene.background as f64;
        }
        let p = inv * nalgebra::Point3::from(d * s);
        let (x, y) = (p.x + 0.5 * bw, 0.5 * bh - p.y); // from the board's top-left, y down
        let m = scene.margin_m;
        if x < -m || y < -m || x > bw + m || y > bh + m {
            return scene.background as f64;
        }
        let (col, row) = ((x / pitch).floor(), (y / pitch).floor());
        if col < 0.0
            || row < 0.0
            || col >= layout.markers_x as f64
            || row >= layout.markers_y as f64
        {
            return scene.white as f64;
        }
        let (lx, ly) = (x - col * pitch, y - row * pitch);
        if lx >= layout.marker_length_m || ly >= layout.marker_length_m {
            return scene.white as f64;
        }
        let k = row as u64 * u64::from(layout.markers_x) + col as u64;
        let id = (u64::from(layout.first_id) + k).min(u64::from(u32::MAX)) as u32;
        if id as usize >= dict.codes.len() {
            return scene.white as f64;
        }
        let cell = layout.marker_length_m / cells as f64;
        let (c, r) = ((lx / cell) as usize, (ly / cell) as usize);
        if dict.cell_white(id, r.min(cells - 1), c.min(cells - 1)) {
            scene.white as f64
        } else {
            scene.black as f64
        }
    };
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(scene.seed);
    let noise = Normal::new(0.0, scene.noise_std.max(1e-9)).expect("std > 0");
    for y in 0..h {
        for x in 0..w {
            let mut acc = 0.0;
            for sy in [-1.0 / 3.0, 0.0, 1.0 / 3.0] {
                for sx in [-1.0 / 3.0, 0.0, 1.0 / 3.0] {
                    acc += level(x as f64 + sx, y as f64 + sy);
                }
            }
            let g = acc / 9.0 + noise.sample(&mut rng);
            img.data[y * w + x] = g.round().clamp(0.0, 255.0) as u8;
        }
    }
    img
}
