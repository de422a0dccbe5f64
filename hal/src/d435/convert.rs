//! Raw D435 frames to what the planner takes: a Z16 depth image (16-bit depth units per pixel)
//! becomes points in the colour optical frame `{C}` (§1.4: the cloud is published in the colour
//! frame; `T_Ccolor_Cdepth` from the camera's factory extrinsics), each coloured from the YUYV
//! colour image at its projection (colour intrinsics with distortion). Depth pixels with no
//! depth (0), outside `[min_depth_m, max_depth_m]` or projecting outside the colour image give
//! no point. The per-pixel depth rays are computed once (undistorted with the depth
//! intrinsics); a conversion writes into the caller's buffers and allocates nothing.

use crate::aruco::pose::{project, undistort};
use crate::types::Intrinsics;
use nalgebra::{Isometry3, Point3, Vector2, Vector3};

/// Depth -> coloured cloud.
#[derive(Clone, Debug)]
pub struct DepthToCloud {
    depth: Intrinsics,
    color: Intrinsics,
    t_c_d: Isometry3<f64>,
    depth_scale_m: f64,
    min_depth_m: f64,
    max_depth_m: f64,
    /// Depth-frame ray of every depth pixel at z = 1.
    rays: Vec<Vector3<f32>>,
}

impl DepthToCloud {
    pub fn new(
        depth: Intrinsics,
        color: Intrinsics,
        t_ccolor_cdepth: Isometry3<f64>,
        depth_scale_m: f64,
        depth_range_m: [f64; 2],
    ) -> DepthToCloud {
        let mut rays = Vec::with_capacity((depth.width * depth.height) as usize);
        for v in 0..depth.height {
            for u in 0..depth.width {
                let n = undistort(&depth, &Vector2::new(u as f64, v as f64));
                rays.push(Vector3::new(n.x as f32, n.y as f32, 1.0));
            }
        }
        DepthToCloud {
            depth,
            color,
            t_c_d: t_ccolor_cdepth,
            depth_scale_m,
            min_depth_m: depth_range_m[0],
            max_depth_m: depth_range_m[1],
            rays,
        }
    }

    pub fn depth_intrinsics(&self) -> Intrinsics {
        self.depth
    }

    pub fn color_intrinsics(&self) -> Intrinsics {
        self.color
    }

    pub fn depth_pixels(&self) -> usize {
        self.rays.len()
    }

    /// Bytes of one Z16 depth frame and of one YUYV colour frame.
    pub fn frame_bytes(&self) -> (usize, usize) {
        (
            2 * self.rays.len(),
            2 * (self.color.width * self.color.height) as usize,
        )
    }

    /// Converts one depth frame (`z16`, little endian, row-major) with the colour frame `yuyv`;
    /// writes at most `points.len()` points (and as many colours when `colors` is not empty).
    /// Returns the number written, or `None` when a buffer has the wrong size.
    pub fn convert(
        &self,
        z16: &[u8],
        yuyv: &[u8],
        points: &mut [Point3<f32>],
        colors: &mut [[u8; 3]],
    ) -> Option<usize> {
        let (zb, cb) = self.frame_bytes();
        if z16.len() < zb || yuyv.len() < cb {
            return None;
        }
        let with_color = !colors.is_empty();
        let cap = if with_color {
            points.len().min(colors.len())
        } else {
            points.len()
        };
        let (cw, ch) = (self.color.width as usize, self.color.height as usize);
        let mut n = 0;
        for (i, ray) in self.rays.iter().enumerate() {
            if n == cap {
                break;
            }
            let raw = u16::from_le_bytes([z16[2 * i], z16[2 * i + 1]]);
            if raw == 0 {
                continue;
            }
            let z = raw as f64 * self.depth_scale_m;
            if z < self.min_depth_m || z > self.max_depth_m {
                continue;
            }
            let p_d = Point3::new(ray.x as f64 * z, ray.y as f64 * z, z);
            let p_c = self.t_c_d * p_d;
            let Some(px) = project(&self.color, &p_c) else {
                continue;
            };
            let (uc, vc) = (px.x.round(), px.y.round());
            if uc < 0.0 || vc < 0.0 || uc >= cw as f64 || vc >= ch as f64 {
                continue;
            }
            points[n] = Point3::new(p_c.x as f32, p_c.y as f32, p_c.z as f32);
            if with_color {
                colors[n] = yuyv_rgb(yuyv, cw, uc as usize, vc as usize);
            }
            n += 1;
        }
        Some(n)
    }
}

/// RGB (ITU-R BT.601, full range) of pixel `(x, y)` of a YUYV image `width` wide.
pub fn yuyv_rgb(yuyv: &[u8], width: usize, x: usize, y: usize) -> [u8; 3] {
    let row = y * width * 2;
    let pair = row + (x / 2) * 4;
    let yy = yuyv[row + 2 * x] as f32;
    let u = yuyv[pair + 1] as f32 - 128.0;
    let v = yuyv[pair + 3] as f32 - 128.0;
    let c = |f: f32| f.round().clamp(0.0, 255.0) as u8;
    [
        c(yy + 1.402 * v),
        c(yy - 0.344_136 * u - 0.714_136 * v),
        c(yy + 1.772 * u),
    ]
}

/// The luma plane of a YUYV image (the grey image ArUco detection runs on).
pub fn yuyv_luma(yuyv: &[u8], out: &mut [u8]) {
    for (o, px) in out.iter_mut().zip(yuyv.chunks_exact(2)) {
        *o = px[0];
    }
}

/// YUYV bytes of an RGB image (BT.601; the two pixels of a pair share their mean chroma). For
/// tests and for feeding recorded RGB images through the same path.
pub fn rgb_to_yuyv(rgb: &[[u8; 3]], out: &mut [u8]) {
    let yuv = |p: [u8; 3]| {
        let (r, g, b) = (p[0] as f32, p[1] as f32, p[2] as f32);
        let y = 0.299 * r + 0.587 * g + 0.114 * b;
        (y, (b - y) / 1.772 + 128.0, (r - y) / 1.402 + 128.0)
    };
    let c = |f: f32| f.round().clamp(0.0, 255.0) as u8;
    for (pair, o) in rgb.chunks_exact(2).zip(out.chunks_exact_mut(4)) {
        let (y0, u0, v0) = yuv(pair[0]);
        let (y1, u1, v1) = yuv(pair[1]);
        o[0] = c(y0);
        o[1] = c(0.5 * (u0 + u1));
        o[2] = c(y1);
        o[3] = c(0.5 * (v0 + v1));
    }
}
