//! ArUco marker detection on a grey image (ALGORITHMS.md §3.13 "detect ArUco board(s)"; the
//! thesis used OpenCV's detector). Steps, each with its parameter in [`DetectorParams`]:
//! 1. adaptive threshold: a pixel is dark when it is `threshold_offset` below the mean of a
//!    square window around it (one pass per size in `window_px`, integral image);
//! 2. 4-connected dark components whose size fits a marker; the convex hull of each (row
//!    extremes) and the largest quadrilateral in it; a candidate when the hull is that
//!    quadrilateral (area ratio >= `min_quad_fill`) and its sides are >= `min_side_px`;
//! 3. sub-pixel corners: each side's edge is found along its normal (steepest intensity step,
//!    parabola peak), a line is fitted to it, neighbouring lines are intersected;
//! 4. the `(n + 2)^2` cells (black border included) are sampled through the quad's homography,
//!    split dark / white at the Otsu threshold of the cell means, the border must be dark
//!    (at most `max_border_error_frac` of its cells white) and the inner code must match a
//!    dictionary id within its `max_correction` bits, at one of four rotations.
//!
//! Corners come out in OpenCV's order: the marker's own top-left, top-right, bottom-right,
//! bottom-left (clockwise as seen in the image).

use super::dictionary::Dictionary;
use super::gray::GrayImage;
use nalgebra::{Matrix3, Vector2, Vector3};

/// Detector parameters.
#[derive(Clone, Debug, PartialEq)]
pub struct DetectorParams {
    /// Adaptive-threshold window sizes, px (odd; clamped to 3..=255).
    pub window_px: Vec<usize>,
    /// A pixel is dark at this many grey levels below its window mean (rounded to a whole level).
    pub threshold_offset: f64,
    /// Shortest quad side, px.
    pub min_side_px: f64,
    /// Largest marker side as a fraction of the image's larger dimension.
    pub max_side_frac: f64,
    /// Quad area / hull area at least this.
    pub min_quad_fill: f64,
    /// Cell-mean contrast (white mean - dark mean) at least this many grey levels.
    pub min_contrast: f64,
    /// Border cells read white at most this fraction.
    pub max_border_error_frac: f64,
    /// Quads closer than this to the image edge are skipped (px).
    pub edge_margin_px: f64,
}

impl Default for DetectorParams {
    fn default() -> Self {
        DetectorParams {
            window_px: vec![11, 31, 71],
            threshold_offset: 7.0,
            min_side_px: 12.0,
            max_side_frac: 0.9,
            min_quad_fill: 0.9,
            min_contrast: 25.0,
            max_border_error_frac: 0.25,
            edge_margin_px: 2.0,
        }
    }
}

/// One detected marker: id and image corners (pixel centres on integers).
#[derive(Clone, Debug, PartialEq)]
pub struct MarkerCorners {
    pub id: u32,
    pub corners_px: [Vector2<f64>; 4],
    /// Bits corrected to match.
    pub bit_errors: u32,
}

/// The detector: a dictionary and parameters.
#[derive(Clone, Debug)]
pub struct ArucoDetector {
    pub dictionary: Dictionary,
    pub params: DetectorParams,
}

impl ArucoDetector {
    pub fn new(dictionary: Dictionary, params: DetectorParams) -> ArucoDetector {
        ArucoDetector { dictionary, params }
    }

    /// Every marker of the dictionary in `img`, one per id and place (sorted by id); nothing for
    /// an image smaller than 8 x 8 or whose data is not `width * height` bytes. Makes its
    /// image-sized buffers (~11 bytes per pixel) on every call; a caller that detects on a
    /// stream keeps a [`DetectorScratch`] and calls [`Self::detect_with`].
    pub fn detect(&self, img: &GrayImage) -> Vec<MarkerCorners> {
        self.detect_with(img, &mut DetectorScratch::default())
    }

    /// [`Self::detect`] with the image-sized buffers (integral image, threshold mask, component
    /// labels, row extents) taken from `scratch` and kept there for the next frame: no buffer
    /// is made again while the image size stays the same. Gives exactly what `detect` gives.
    pub fn detect_with(
        &self,
        img: &GrayImage,
        scratch: &mut DetectorScratch,
    ) -> Vec<MarkerCorners> {
        let mut out: Vec<MarkerCorners> = Vec::new();
        if img.width < 8 || img.height < 8 || img.data.len() != img.width * img.height {
            return out;
        }
        let windows = self.params.window_px.len().max(1);
        scratch.prepare(img, windows);
        let (integral, scratch) = (&scratch.integral, &mut scratch.scan);
        for &win in &self.params.window_px {
            integral.dark_mask(
                img,
                win.clamp(3, 255) | 1,
                self.params.threshold_offset,
                &mut scratch.dark,
            );
            for quad in self.quads(img, scratch) {
                let Some(refined) = refine_corners(img, &quad) else {
                    continue;
                };
                let Some(m) = self.read_marker(img, &refined) else {
                    continue;
                };
                let centre = |c: &[Vector2<f64>; 4]| (c[0] + c[1] + c[2] + c[3]) / 4.0;
                let side = (refined[1] - refined[0]).norm();
                let dup = out.iter().position(|o| {
                    o.id == m.id
                        && (centre(&o.corners_px) - centre(&m.corners_px)).norm() < 0.2 * side
                });
                match dup {
                    Some(k) if out[k].bit_errors <= m.bit_errors => {}
                    Some(k) => out[k] = m,
                    None => out.push(m),
                }
            }
        }
        out.sort_by(|a, b| {
            a.id.cmp(&b.id)
                .then(a.corners_px[0].x.total_cmp(&b.corners_px[0].x))
        });
        out
    }

    /// Candidate quads (corners clockwise in the image) from the dark components of
    /// `scratch.dark`.
    fn quads(&self, img: &GrayImage, sc: &mut Scratch) -> Vec<[Vector2<f64>; 4]> {
        let (w, h) = (img.width, img.height);
        let p = &self.params;
        let max_side = p.max_side_frac * w.max(h) as f64;
        let min_px = (p.min_side_px * p.min_side_px * 0.25) as usize; // a border ring at least
        let max_px = (max_side * max_side) as usize;
        // labels below `first` are earlier windows' (unvisited in this one)
        let first = sc.next_label;
        let mut out = Vec::new();
        for start in 0..w * h {
            if !sc.dark[start] || sc.label[start] >= first {
                continue;
            }
            let this = sc.next_label;
            sc.next_label += 1;
            sc.label[start] = this;
            sc.stack.push(start);
            let mut count = 0usize;
            while let Some(i) = sc.stack.pop() {
                count += 1;
                let (x, y) = (i % w, i / w);
                let e = &mut sc.row_ext[y];
                if e.0 == usize::MAX {
                    sc.touched.push(y);
                }
                e.0 = e.0.min(x);
                e.1 = e.1.max(x);
                let (dark, label, stack) = (&sc.dark, &mut sc.label, &mut sc.stack);
                let mut push = |j: usize| {
                    if dark[j] && label[j] < first {
                        label[j] = this;
                        stack.push(j);
                    }
                };
                if x > 0 {
                    push(i - 1);
                }
                if x + 1 < w {
                    push(i + 1);
                }
                if y > 0 {
                    push(i - w);
                }
                if y + 1 < h {
                    push(i + w);
                }
            }
            let keep = count >= min_px && count <= max_px;
            let mut pts: Vec<Vector2<f64>> = Vec::new();
            for &y in &sc.touched {
                let e = sc.row_ext[y];
                if keep {
                    pts.push(Vector2::new(e.0 as f64, y as f64));
                    pts.push(Vector2::new(e.1 as f64, y as f64));
                }
                sc.row_ext[y] = (usize::MAX, 0);
            }
            sc.touched.clear();
            if !keep {
                continue;
            }
            let hull = convex_hull(pts);
            if hull.len() < 4 {
                continue;
            }
            let Some(q) = largest_quad(&hull) else {
                continue;
            };
            let hull_area = polygon_area(&hull).abs();
            let quad_area = polygon_area(&q).abs();
            if hull_area <= 0.0 || quad_area / hull_area < p.min_quad_fill {
                continue;
            }
            let sides_ok = (0..4).all(|k| {
                let s = (q[(k + 1) % 4] - q[k]).norm();
                s >= p.min_side_px && s <= max_side
            });
            let m = p.edge_margin_px;
            let inside = q.iter().all(|c| {
                c.x >= m && c.y >= m && c.x <= (w - 1) as f64 - m && c.y <= (h - 1) as f64 - m
            });
            if sides_ok && inside {
                out.push(q);
            }
        }
        out
    }

    /// Samples the cells through the quad and identifies the code.
    fn read_marker(&self, img: &GrayImage, q: &[Vector2<f64>; 4]) -> Option<MarkerCorners> {
        let n = self.dictionary.bits;
        let cells = n + 2;
        let hm = homography_unit_to_quad(q, cells as f64)?;
        let mut means = vec![0.0; cells * cells];
        for r in 0..cells {
            for c in 0..cells {
                let mut acc = 0.0;
                let mut k = 0;
                for sy in [0.3, 0.5, 0.7] {
                    for sx in [0.3, 0.5, 0.7] {
                        let u = Vector3::new(c as f64 + sx, r as f64 + sy, 1.0);
                        let p = hm * u;
                        if p.z.abs() < 1e-12 {
                            return None;
                        }
                        acc += img.sample(p.x / p.z, p.y / p.z)?;
                        k += 1;
                    }
                }
                means[r * cells + c] = acc / k as f64;
            }
        }
        let t = otsu(&means);
        let (lo, hi): (Vec<f64>, Vec<f64>) = (
            means.iter().copied().filter(|m| *m <= t).collect(),
            means.iter().copied().filter(|m| *m > t).collect(),
        );
        if lo.is_empty() || hi.is_empty() {
            return None;
        }
        let mean = |v: &[f64]| v.iter().sum::<f64>() / v.len() as f64;
        if mean(&hi) - mean(&lo) < self.params.min_contrast {
            return None;
        }
        let white = |r: usize, c: usize| means[r * cells + c] > t;
        let border_white = (0..cells)
            .flat_map(|r| (0..cells).map(move |c| (r, c)))
            .filter(|&(r, c)| r == 0 || c == 0 || r == cells - 1 || c == cells - 1)
            .filter(|&(r, c)| white(r, c))
            .count();
        let border_cells = 4 * (cells - 1);
        if border_white as f64 > self.params.max_border_error_frac * border_cells as f64 {
            return None;
        }
        let mut code = 0u64;
        for r in 1..=n {
            for c in 1..=n {
                code = (code << 1) | white(r, c) as u64;
            }
        }
        let m = self.dictionary.identify(code)?;
        let k = m.rotation as usize;
        Some(MarkerCorners {
            id: m.id,
            corners_px: [q[k % 4], q[(k + 1) % 4], q[(k + 2) % 4], q[(k + 3) % 4]],
            bit_errors: m.distance,
        })
    }
}

/// Buffers of one `detect` call, reused by every threshold window.
/// Image-sized working buffers of [`ArucoDetector::detect_with`], kept between frames (the
/// ArUco thread holds one): made or resized only when the image size changes.
#[derive(Debug, Default)]
pub struct DetectorScratch {
    integral: Integral,
    scan: Scratch,
    /// Times the buffers were (re)made for a new image size.
    resizes: u64,
}

impl DetectorScratch {
    /// Times the buffers were made for a new image size (1 on a stream of one size).
    pub fn resizes(&self) -> u64 {
        self.resizes
    }

    /// Fits the buffers to `img` and fills its integral image; labels are cleared only when the
    /// next `windows` passes could run `next_label` past `u32::MAX` (each pass uses at most one
    /// label per pixel), so a stream reuses them for ~1000 frames of worst-case images between
    /// clears and practically forever on real ones.
    fn prepare(&mut self, img: &GrayImage, windows: usize) {
        let n = img.width * img.height;
        let sc = &mut self.scan;
        if sc.dark.len() != n || sc.row_ext.len() != img.height {
            self.resizes += 1;
            sc.dark = vec![false; n];
            sc.label = vec![0; n];
            sc.next_label = 1;
            sc.row_ext = vec![(usize::MAX, 0); img.height];
        }
        let need = (windows as u64).saturating_mul(n as u64);
        if u64::from(u32::MAX - sc.next_label) < need {
            sc.label.fill(0);
            sc.next_label = 1;
        }
        sc.touched.clear();
        sc.stack.clear();
        self.integral.fill(img);
    }
}

#[derive(Debug, Default)]
struct Scratch {
    dark: Vec<bool>,
    /// Component label per pixel; labels only grow, so a window's pass treats every label from
    /// an earlier window (or frame) as unvisited without clearing.
    label: Vec<u32>,
    next_label: u32,
    /// Per image row: (min x, max x) of the component being grown.
    row_ext: Vec<(usize, usize)>,
    touched: Vec<usize>,
    stack: Vec<usize>,
}

/// Integral image (sums of grey levels), `(w + 1) x (h + 1)`; `u32` holds 255 * 4096 * 4096.
#[derive(Debug, Default)]
struct Integral {
    w: usize,
    h: usize,
    s: Vec<u32>,
}

impl Integral {
    #[cfg(test)]
    fn of(img: &GrayImage) -> Integral {
        let mut i = Integral::default();
        i.fill(img);
        i
    }

    /// The integral image of `img`, in the buffer already held when its size fits.
    fn fill(&mut self, img: &GrayImage) {
        let (w, h) = (img.width, img.height);
        let len = (w + 1) * (h + 1);
        if self.s.len() != len {
            self.s = vec![0u32; len];
        }
        (self.w, self.h) = (w, h);
        let s = &mut self.s;
        s[..w + 1].fill(0);
        for y in 0..h {
            let mut row = 0u32;
            let src = &img.data[y * w..(y + 1) * w];
            let (above, below) = s.split_at_mut((y + 1) * (w + 1));
            let above = &above[y * (w + 1)..];
            below[0] = 0;
            for x in 0..w {
                row += src[x] as u32;
                below[x + 1] = above[x + 1] + row;
            }
        }
    }

    /// `out[i]` = pixel `i` is more than `offset` grey levels below its `win` x `win` mean
    /// (integer test: `(pixel + offset) * n < window sum`).
    fn dark_mask(&self, img: &GrayImage, win: usize, offset: f64, out: &mut [bool]) {
        let (w, h) = (self.w, self.h);
        let r = win / 2;
        let off = offset.max(0.0).round() as u64;
        for y in 0..h {
            let (y0, y1) = (y.saturating_sub(r), (y + r + 1).min(h));
            let top = &self.s[y0 * (w + 1)..(y0 + 1) * (w + 1)];
            let bot = &self.s[y1 * (w + 1)..(y1 + 1) * (w + 1)];
            let rows = (y1 - y0) as u64;
            let src = &img.data[y * w..(y + 1) * w];
            let dst = &mut out[y * w..(y + 1) * w];
            let edge = |x: usize| {
                let (x0, x1) = (x.saturating_sub(r), (x + r + 1).min(w));
                let sum = bot[x1] as u64 + top[x0] as u64 - top[x1] as u64 - bot[x0] as u64;
                let n = (x1 - x0) as u64 * rows;
                (src[x] as u64 + off) * n < sum
            };
            if w <= 2 * r + 1 {
                for (x, d) in dst.iter_mut().enumerate() {
                    *d = edge(x);
                }
                continue;
            }
            for x in (0..r).chain(w - r..w) {
                dst[x] = edge(x);
            }
            // interior: the full window, no clamping; window sums fit u32 (wrapping differences
            // of the integral are exact)
            let span = 2 * r + 1;
            let n = (span as u64 * rows) as u32;
            let off32 = off as u32;
            let inner = w - 2 * r;
            let it = bot[span..span + inner]
                .iter()
                .zip(&bot[..inner])
                .zip(top[span..span + inner].iter().zip(&top[..inner]))
                .zip(src[r..r + inner].iter().zip(dst[r..r + inner].iter_mut()));
            for (((b1, b0), (t1, t0)), (px, d)) in it {
                let sum = b1.wrapping_sub(*b0).wrapping_sub(t1.wrapping_sub(*t0));
                // (255 + offset) * 255^2 < 2^32 (windows are clamped to 255 px): no wrap
                *d = (*px as u32 + off32).wrapping_mul(n) < sum;
            }
        }
    }
}

/// Otsu's threshold of a set of values.
fn otsu(v: &[f64]) -> f64 {
    let mut s: Vec<f64> = v.to_vec();
    s.sort_by(|a, b| a.total_cmp(b));
    let total: f64 = s.iter().sum();
    let n = s.len() as f64;
    let (mut best, mut t) = (-1.0, s[0]);
    let mut acc = 0.0;
    for k in 0..s.len() - 1 {
        acc += s[k];
        let (w0, w1) = ((k + 1) as f64, n - (k + 1) as f64);
        let (m0, m1) = (acc / w0, (total - acc) / w1);
        let between = w0 * w1 * (m0 - m1) * (m0 - m1);
        if between > best {
            best = between;
            t = 0.5 * (s[k] + s[k + 1]);
        }
    }
    t
}

/// Convex hull (Andrew's monotone chain), counter-clockwise in x-right / y-down pixel axes'
/// arithmetic sense; collinear points dropped.
fn convex_hull(mut p: Vec<Vector2<f64>>) -> Vec<Vector2<f64>> {
    p.sort_by(|a, b| a.x.total_cmp(&b.x).then(a.y.total_cmp(&b.y)));
    p.dedup();
    if p.len() < 3 {
        return p;
    }
    let cross = |o: &Vector2<f64>, a: &Vector2<f64>, b: &Vector2<f64>| {
        (a.x - o.x) * (b.y - o.y) - (a.y - o.y) * (b.x - o.x)
    };
    let mut hull: Vec<Vector2<f64>> = Vec::with_capacity(2 * p.len());
    for pass in 0..2 {
        let start = hull.len();
        let iter: Box<dyn Iterator<Item = &Vector2<f64>>> = if pass == 0 {
            Box::new(p.iter())
        } else {
            Box::new(p.iter().rev())
        };
        for q in iter {
            while hull.len() >= start + 2
                && cross(&hull[hull.len() - 2], &hull[hull.len() - 1], q) <= 0.0
            {
                hull.pop();
            }
            hull.push(*q);
        }
        hull.pop();
    }
    hull
}

/// Signed area (shoelace).
fn polygon_area(p: &[Vector2<f64>]) -> f64 {
    let n = p.len();
    (0..n)
        .map(|i| p[i].x * p[(i + 1) % n].y - p[(i + 1) % n].x * p[i].y)
        .sum::<f64>()
        * 0.5
}

/// The largest-area quadrilateral with vertices on the hull: the hull's diameter as one
/// diagonal, the farthest hull point on each side of it as the other two corners, then each
/// corner moved along the hull while the area grows. Corners in the hull's order, made
/// clockwise as seen in the image (positive shoelace area with y down).
fn largest_quad(h: &[Vector2<f64>]) -> Option<[Vector2<f64>; 4]> {
    let n = h.len();
    let (mut ia, mut ic, mut dmax) = (0, 0, -1.0);
    for i in 0..n {
        for j in i + 1..n {
            let d = (h[i] - h[j]).norm_squared();
            if d > dmax {
                (ia, ic, dmax) = (i, j, d);
            }
        }
    }
    let tri = |a: &Vector2<f64>, b: &Vector2<f64>, c: &Vector2<f64>| {
        ((b.x - a.x) * (c.y - a.y) - (b.y - a.y) * (c.x - a.x)).abs() * 0.5
    };
    let far = |from: usize, to: usize| -> Option<usize> {
        let mut best = None;
        let mut bd = 0.0;
        let mut k = (from + 1) % n;
        while k != to {
            let d = tri(&h[ia], &h[ic], &h[k]);
            if d > bd {
                bd = d;
                best = Some(k);
            }
            k = (k + 1) % n;
        }
        best
    };
    let ib = far(ia, ic)?;
    let id = far(ic, ia)?;
    let mut idx = [ia, ib, ic, id];
    let area = |ix: &[usize; 4]| polygon_area(&[h[ix[0]], h[ix[1]], h[ix[2]], h[ix[3]]]).abs();
    // local improvement: move any corner to a hull neighbour while the area grows
    let mut best = area(&idx);
    for _ in 0..4 * n {
        let mut improved = false;
        for c in 0..4 {
            for step in [1, n - 1] {
                let mut t = idx;
                t[c] = (idx[c] + step) % n;
                if t.iter()
                    .enumerate()
                    .any(|(i, v)| t.iter().skip(i + 1).any(|u| u == v))
                {
                    continue;
                }
                let a = area(&t);
                if a > best + 1e-9 {
                    best = a;
                    idx = t;
                    improved = true;
                }
            }
        }
        if !improved {
            break;
        }
    }
    let mut q = [h[idx[0]], h[idx[1]], h[idx[2]], h[idx[3]]];
    if polygon_area(&q) < 0.0 {
        q.swap(1, 3);
    }
    Some(q)
}

/// Sub-pixel corners: per side, edge points found along the side's normal, a total-least-squares
/// line through them, neighbouring lines intersected. `None` when a side has too few edge points.
fn refine_corners(img: &GrayImage, q: &[Vector2<f64>; 4]) -> Option<[Vector2<f64>; 4]> {
    let mut lines = [(Vector2::zeros(), Vector2::zeros()); 4]; // (point, unit direction)
    let centre = (q[0] + q[1] + q[2] + q[3]) / 4.0;
    for k in 0..4 {
        let (a, b) = (q[k], q[(k + 1) % 4]);
        let len = (b - a).norm();
        let dir = (b - a) / len;
        let mut nrm = Vector2::new(-dir.y, dir.x);
        if nrm.dot(&(centre - a)) > 0.0 {
            nrm = -nrm; // outward
        }
        let samples = ((len / 2.0) as usize).clamp(6, 60);
        let reach = (len * 0.06).clamp(2.0, 6.0);
        let mut pts: Vec<Vector2<f64>> = Vec::with_capacity(samples);
        for s in 0..samples {
            let t = 0.15 + 0.7 * (s as f64 + 0.5) / samples as f64;
            let base = a + (b - a) * t;
            // intensity profile from inside (dark border) to outside (light margin)
            let step = 0.25;
            let m = (2.0 * reach / step) as usize;
            let prof: Option<Vec<f64>> = (0..=m)
                .map(|i| {
                    let o = -reach + i as f64 * step;
                    let p = base + nrm * o;
                    img.sample(p.x, p.y)
                })
                .collect();
            let Some(prof) = prof else { continue };
            // the edge is where the profile crosses half-way between the dark inside and the
            // light outside (a bilinear profile's gradient is flat over whole pixels, its
            // half-level crossing is not), taken nearest the steepest step
            let (mut best, mut bi) = (0.0, 0usize);
            for i in 1..m {
                let g = prof[i + 1] - prof[i - 1];
                if g > best {
                    best = g;
                    bi = i;
                }
            }
            if best <= 0.0 {
                continue;
            }
            let q = (m / 4).max(1);
            let lo = prof[..q].iter().sum::<f64>() / q as f64;
            let hi = prof[m + 1 - q..].iter().sum::<f64>() / q as f64;
            if hi - lo < 10.0 {
                continue;
            }
            let mid = 0.5 * (lo + hi);
            let crossing = (0..m)
                .filter(|&i| prof[i] <= mid && prof[i + 1] > mid)
                .min_by_key(|&i| i.abs_diff(bi));
            let Some(i) = crossing else { continue };
            let frac = (mid - prof[i]) / (prof[i + 1] - prof[i]);
            let o = -reach + (i as f64 + frac) * step;
            pts.push(base + nrm * o);
        }
        if pts.len() < 4 {
            return None;
        }
        let mean = pts.iter().sum::<Vector2<f64>>() / pts.len() as f64;
        let (mut sxx, mut sxy, mut syy) = (0.0, 0.0, 0.0);
        for p in &pts {
            let d = p - mean;
            sxx += d.x * d.x;
            sxy += d.x * d.y;
            syy += d.y * d.y;
        }
        // principal direction of the scatter
        let theta = 0.5 * (2.0 * sxy).atan2(sxx - syy);
        let mut ld = Vector2::new(theta.cos(), theta.sin());
        if ld.dot(&dir) < 0.0 {
            ld = -ld;
        }
        lines[k] = (mean, ld);
    }
    let mut out = [Vector2::zeros(); 4];
    for k in 0..4 {
        // corner k is where side k-1 meets side k
        let (p1, d1) = lines[(k + 3) % 4];
        let (p2, d2) = lines[k];
        let den = d1.x * d2.y - d1.y * d2.x;
        if den.abs() < 1e-6 {
            return None;
        }
        let t = ((p2.x - p1.x) * d2.y - (p2.y - p1.y) * d2.x) / den;
        let c = p1 + d1 * t;
        if (c - q[k]).norm() > 3.0_f64.max(0.1 * (q[(k + 1) % 4] - q[k]).norm()) {
            return None;
        }
        out[k] = c;
    }
    Some(out)
}

/// Homography from the square `[0, s]^2` (corners (0,0), (s,0), (s,s), (0,s)) to the quad.
pub(crate) fn homography_unit_to_quad(q: &[Vector2<f64>; 4], s: f64) -> Option<Matrix3<f64>> {
    let src = [
        Vector2::new(0.0, 0.0),
        Vector2::new(s, 0.0),
        Vector2::new(s, s),
        Vector2::new(0.0, s),
    ];
    super::pose::homography(&src, q)
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};

    fn board_views() -> Vec<GrayImage> {
        use crate::aruco::pose::BoardLayout;
        use crate::aruco::render::{render_board, Scene};
        use nalgebra::{Isometry3, Translation3, UnitQuaternion};
        let dict = Dictionary::predefined("DICT_4X4_50").unwrap();
        let layout = BoardLayout {
            markers_x: 3,
            markers_y: 2,
            marker_length_m: 0.03,
            separation_m: 0.006,
            first_id: 0,
        };
        let mut views = Vec::new();
        for (k, (w, h)) in [(640u32, 360u32), (640, 360), (320, 240), (640, 360)]
            .into_iter()
            .enumerate()
        {
            let intr = crate::types::Intrinsics {
                width: w,
                height: h,
                fx: 307.0,
                fy: 307.0,
                cx: w as f64 / 2.0,
                cy: h as f64 / 2.0,
                distortion: [0.0; 5],
            };
            let face = UnitQuaternion::from_euler_angles(std::f64::consts::PI, 0.0, 0.0);
            let t = Isometry3::from_parts(
                Translation3::new(0.01 * k as f64, -0.005, 0.3 + 0.05 * k as f64),
                UnitQuaternion::from_euler_angles(0.2 * k as f64, -0.15, 0.3) * face,
            );
            let scene = Scene {
                seed: k as u64 + 1,
                ..Scene::default()
            };
            views.push(render_board(&dict, &layout, &intr, &t, &scene));
        }
        views
    }

    fn same(a: &[MarkerCorners], b: &[MarkerCorners]) -> bool {
        a.len() == b.len()
            && a.iter().zip(b).all(|(x, y)| {
                x.id == y.id && x.bit_errors == y.bit_errors && x.corners_px == y.corners_px
            })
    }

    /// One scratch carried across frames of changing size gives exactly what a fresh `detect`
    /// gives, and makes its buffers only when the size changes.
    #[test]
    fn a_reused_scratch_detects_what_a_fresh_one_does() {
        let det = ArucoDetector::new(
            Dictionary::predefined("DICT_4X4_50").unwrap(),
            DetectorParams::default(),
        );
        let mut scratch = DetectorScratch::default();
        for (k, img) in board_views().iter().enumerate() {
            let fresh = det.detect(img);
            assert_eq!(fresh.len(), 6, "view {k}: every marker of the board");
            let reused = det.detect_with(img, &mut scratch);
            assert!(same(&fresh, &reused), "view {k}: {fresh:?} vs {reused:?}");
            // twice on the same frame: the second pass sees the first one's labels
            let again = det.detect_with(img, &mut scratch);
            assert!(same(&fresh, &again), "view {k} again");
        }
        // sizes 640x360, 640x360, 320x240, 640x360: made three times
        assert_eq!(scratch.resizes(), 3);
    }

    /// Near the end of the label range the labels are cleared before the frame, not wrapped
    /// (a wrapped label would read as "visited" and hide components).
    #[test]
    fn labels_are_cleared_before_they_could_wrap() {
        let det = ArucoDetector::new(
            Dictionary::predefined("DICT_4X4_50").unwrap(),
            DetectorParams::default(),
        );
        let views = board_views();
        let fresh = det.detect(&views[0]);
        let mut scratch = DetectorScratch::default();
        det.detect_with(&views[0], &mut scratch);
        let n = (views[0].width * views[0].height) as u32;
        scratch.scan.next_label = u32::MAX - n; // fewer than 3 windows x n labels left
        let got = det.detect_with(&views[0], &mut scratch);
        assert!(same(&fresh, &got), "{fresh:?} vs {got:?}");
        assert!(scratch.scan.next_label < n * 3, "labels restarted from 1");
    }

    /// The integer / interior fast path of the adaptive threshold equals the plain definition
    /// (pixel < mean of its clamped window - offset) on random images, windows wider than the
    /// image included.
    #[test]
    fn dark_mask_matches_the_plain_definition() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(5);
        for (w, h) in [(37, 23), (8, 9), (64, 48)] {
            let mut img = GrayImage::new(w, h, 0);
            for v in img.data.iter_mut() {
                *v = rng.gen();
            }
            let integral = Integral::of(&img);
            for win in [3usize, 11, 71] {
                let mut fast = vec![false; w * h];
                integral.dark_mask(&img, win, 7.0, &mut fast);
                let r = win / 2;
                for y in 0..h {
                    for x in 0..w {
                        let (x0, x1) = (x.saturating_sub(r), (x + r + 1).min(w));
                        let (y0, y1) = (y.saturating_sub(r), (y + r + 1).min(h));
                        let mut sum = 0u64;
                        for yy in y0..y1 {
                            for xx in x0..x1 {
                                sum += img.at(xx, yy) as u64;
                            }
                        }
                        let mean = sum as f64 / ((x1 - x0) * (y1 - y0)) as f64;
                        let plain = (img.at(x, y) as f64) < mean - 7.0;
                        assert_eq!(fast[y * w + x], plain, "{w}x{h} win {win} at ({x}, {y})");
                    }
                }
            }
        }
    }
}
