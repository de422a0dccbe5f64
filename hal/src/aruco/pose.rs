//! Board pose `T_C_M` from detected marker corners (ALGORITHMS.md §3.13: the board frame `{M}` has
//! its origin at the board centre, x right and y up as printed, z out of the face, as the
//! simulated boards). A planar homography gives the first pose, Gauss-Newton on the reprojection
//! error of every corner of the board's detected markers refines it. Pixels are undistorted
//! first with the camera's Brown-Conrady coefficients (`k1 k2 p1 p2 k3`, OpenCV's order).

use super::detect::MarkerCorners;
use super::ArucoError;
use crate::types::Intrinsics;
use nalgebra::{
    Isometry3, Matrix3, Matrix6, Point3, Rotation3, SMatrix, Translation3, UnitQuaternion, Vector2,
    Vector3, Vector6,
};

/// A printed grid of markers (OpenCV's `GridBoard`): `markers_x` by `markers_y` markers of side
/// `marker_length_m`, `separation_m` apart, ids from `first_id` row by row from the top-left.
/// One marker alone is a 1 x 1 board.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct BoardLayout {
    pub markers_x: u32,
    pub markers_y: u32,
    pub marker_length_m: f64,
    pub separation_m: f64,
    pub first_id: u32,
}

impl BoardLayout {
    pub fn single(id: u32, marker_length_m: f64) -> BoardLayout {
        BoardLayout {
            markers_x: 1,
            markers_y: 1,
            marker_length_m,
            separation_m: 0.0,
            first_id: id,
        }
    }

    pub fn count(&self) -> u32 {
        self.markers_x.saturating_mul(self.markers_y)
    }

    pub fn contains(&self, id: u32) -> bool {
        id >= self.first_id && id - self.first_id < self.count()
    }

    /// Board width and height, m.
    pub fn size_m(&self) -> (f64, f64) {
        let span = |k: u32| {
            k as f64 * self.marker_length_m + (k.saturating_sub(1)) as f64 * self.separation_m
        };
        (span(self.markers_x), span(self.markers_y))
    }

    /// The four corners of marker `id` in `{M}` (top-left, top-right, bottom-right, bottom-left).
    pub fn corners_m(&self, id: u32) -> Option<[Point3<f64>; 4]> {
        if !self.contains(id) {
            return None;
        }
        let k = id - self.first_id;
        let (col, row) = ((k % self.markers_x) as f64, (k / self.markers_x) as f64);
        let (w, h) = self.size_m();
        let pitch = self.marker_length_m + self.separation_m;
        let (x, y) = (-0.5 * w + col * pitch, 0.5 * h - row * pitch);
        let l = self.marker_length_m;
        Some([
            Point3::new(x, y, 0.0),
            Point3::new(x + l, y, 0.0),
            Point3::new(x + l, y - l, 0.0),
            Point3::new(x, y - l, 0.0),
        ])
    }
}

/// A board pose with its fit.
#[derive(Clone, Debug, PartialEq)]
pub struct BoardPose {
    pub t_c_m: Isometry3<f64>,
    /// Markers of the board used.
    pub markers: usize,
    /// RMS reprojection error, px.
    pub rms_px: f64,
}

/// Undistorts a pixel to normalised image coordinates (fixed-point iteration of the
/// Brown-Conrady model).
pub fn undistort(intr: &Intrinsics, px: &Vector2<f64>) -> Vector2<f64> {
    let d = intr.distortion;
    let (x0, y0) = ((px.x - intr.cx) / intr.fx, (px.y - intr.cy) / intr.fy);
    let (mut x, mut y) = (x0, y0);
    for _ in 0..20 {
        let r2 = x * x + y * y;
        let radial = 1.0 + d[0] * r2 + d[1] * r2 * r2 + d[4] * r2 * r2 * r2;
        let dx = 2.0 * d[2] * x * y + d[3] * (r2 + 2.0 * x * x);
        let dy = d[2] * (r2 + 2.0 * y * y) + 2.0 * d[3] * x * y;
        x = (x0 - dx) / radial;
        y = (y0 - dy) / radial;
    }
    Vector2::new(x, y)
}

/// Projects a camera-frame point to pixels (with distortion).
pub fn project(intr: &Intrinsics, p: &Point3<f64>) -> Option<Vector2<f64>> {
    if p.z <= 1e-9 {
        return None;
    }
    let d = intr.distortion;
    let (x, y) = (p.x / p.z, p.y / p.z);
    let r2 = x * x + y * y;
    let radial = 1.0 + d[0] * r2 + d[1] * r2 * r2 + d[4] * r2 * r2 * r2;
    let xd = x * radial + 2.0 * d[2] * x * y + d[3] * (r2 + 2.0 * x * x);
    let yd = y * radial + d[2] * (r2 + 2.0 * y * y) + 2.0 * d[3] * x * y;
    Some(Vector2::new(intr.fx * xd + intr.cx, intr.fy * yd + intr.cy))
}

/// Normalised-DLT homography mapping `src[i]` to `dst[i]` (>= 4 points).
pub fn homography(src: &[Vector2<f64>], dst: &[Vector2<f64>]) -> Option<Matrix3<f64>> {
    if src.len() < 4 || src.len() != dst.len() {
        return None;
    }
    let norm = |p: &[Vector2<f64>]| {
        let c = p.iter().sum::<Vector2<f64>>() / p.len() as f64;
        let s = p.iter().map(|q| (q - c).norm()).sum::<f64>() / p.len() as f64;
        let k = if s > 1e-12 {
            std::f64::consts::SQRT_2 / s
        } else {
            1.0
        };
        Matrix3::new(k, 0.0, -k * c.x, 0.0, k, -k * c.y, 0.0, 0.0, 1.0)
    };
    let (ts, td) = (norm(src), norm(dst));
    let mut a = nalgebra::DMatrix::<f64>::zeros(2 * src.len(), 9);
    for (i, (s, d)) in src.iter().zip(dst).enumerate() {
        let s = ts * Vector3::new(s.x, s.y, 1.0);
        let d = td * Vector3::new(d.x, d.y, 1.0);
        let (x, y, u, v) = (s.x, s.y, d.x, d.y);
        let r0 = [-x, -y, -1.0, 0.0, 0.0, 0.0, u * x, u * y, u];
        let r1 = [0.0, 0.0, 0.0, -x, -y, -1.0, v * x, v * y, v];
        for j in 0..9 {
            a[(2 * i, j)] = r0[j];
            a[(2 * i + 1, j)] = r1[j];
        }
    }
    // null vector of A: eigenvector of A^T A with the smallest eigenvalue
    let ata = a.transpose() * &a;
    let eig = nalgebra::SymmetricEigen::new(ata);
    let (k, _) = eig
        .eigenvalues
        .iter()
        .enumerate()
        .min_by(|x, y| x.1.total_cmp(y.1))?;
    let h = eig.eigenvectors.column(k);
    let hn = Matrix3::new(h[0], h[1], h[2], h[3], h[4], h[5], h[6], h[7], h[8]);
    let hm = td.try_inverse()? * hn * ts;
    if !hm.iter().all(|v| v.is_finite()) || hm[(2, 2)].abs() < 1e-15 {
        return None;
    }
    Some(hm / hm[(2, 2)])
}

/// Pose of `layout` from the detections of its markers (others are ignored).
pub fn estimate_board_pose(
    layout: &BoardLayout,
    detections: &[MarkerCorners],
    intr: &Intrinsics,
) -> Result<BoardPose, ArucoError> {
    let mut obj: Vec<Point3<f64>> = Vec::new();
    let mut img: Vec<Vector2<f64>> = Vec::new();
    let mut px: Vec<Vector2<f64>> = Vec::new();
    let mut markers = 0;
    for d in detections {
        if let Some(c) = layout.corners_m(d.id) {
            markers += 1;
            for (o, q) in c.iter().zip(&d.corners_px) {
                obj.push(*o);
                img.push(undistort(intr, q));
                px.push(*q);
            }
        }
    }
    if markers == 0 {
        return Err(ArucoError::BoardNotSeen);
    }
    let plane: Vec<Vector2<f64>> = obj.iter().map(|p| Vector2::new(p.x, p.y)).collect();
    let h = homography(&plane, &img).ok_or(ArucoError::DegeneratePose)?;
    // H ~ [r1 r2 t]
    let (h1, h2, h3) = (
        h.column(0).into_owned(),
        h.column(1).into_owned(),
        h.column(2).into_owned(),
    );
    let mut s = 2.0 / (h1.norm() + h2.norm());
    if h3.z * s < 0.0 {
        s = -s; // the board is in front of the camera
    }
    let (r1, r2, t) = (h1 * s, h2 * s, h3 * s);
    let r3 = r1.cross(&r2);
    let m = Matrix3::from_columns(&[r1, r2, r3]);
    let svd = m.svd(true, true);
    let (u, vt) = (
        svd.u.ok_or(ArucoError::DegeneratePose)?,
        svd.v_t.ok_or(ArucoError::DegeneratePose)?,
    );
    let mut r = u * vt;
    if r.determinant() < 0.0 {
        let mut u2 = u;
        u2.column_mut(2).neg_mut();
        r = u2 * vt;
    }
    let mut rot = Rotation3::from_matrix_unchecked(r);
    let mut tr = t;
    // Gauss-Newton on normalised-coordinate residuals
    for _ in 0..20 {
        let mut jtj = Matrix6::<f64>::zeros();
        let mut jtr = Vector6::<f64>::zeros();
        for (p, m) in obj.iter().zip(&img) {
            let pc = rot * p.coords + tr;
            if pc.z <= 1e-9 {
                return Err(ArucoError::DegeneratePose);
            }
            let (x, y, z) = (pc.x, pc.y, pc.z);
            let res = Vector2::new(x / z - m.x, y / z - m.y);
            // d(proj)/d(pc)
            let dp =
                SMatrix::<f64, 2, 3>::new(1.0 / z, 0.0, -x / (z * z), 0.0, 1.0 / z, -y / (z * z));
            // pc = R p + t with R <- exp(w) R: d pc / d w = -[R p]x, d pc / d t = I
            let rp = rot * p.coords;
            let skew = Matrix3::new(0.0, -rp.z, rp.y, rp.z, 0.0, -rp.x, -rp.y, rp.x, 0.0);
            let jw = dp * (-skew);
            let jt = dp;
            let mut j = SMatrix::<f64, 2, 6>::zeros();
            j.fixed_view_mut::<2, 3>(0, 0).copy_from(&jw);
            j.fixed_view_mut::<2, 3>(0, 3).copy_from(&jt);
            jtj += j.transpose() * j;
            jtr += j.transpose() * res;
        }
        let Some(delta) = jtj.lu().solve(&(-jtr)) else {
            break;
        };
        let w = Vector3::new(delta[0], delta[1], delta[2]);
        rot = Rotation3::new(w) * rot;
        tr += Vector3::new(delta[3], delta[4], delta[5]);
        if delta.norm() < 1e-12 {
            break;
        }
    }
    let t_c_m = Isometry3::from_parts(
        Translation3::from(tr),
        UnitQuaternion::from_rotation_matrix(&rot),
    );
    let mut se = 0.0;
    for (p, q) in obj.iter().zip(&px) {
        let pr = project(intr, &(t_c_m * p)).ok_or(ArucoError::DegeneratePose)?;
        se += (pr - q).norm_squared();
    }
    Ok(BoardPose {
        t_c_m,
        markers,
        rms_px: (se / obj.len() as f64).sqrt(),
    })
}
