//! Analytic ray-cast primitives of the simulated scene (issue 5: capsules for stem, petioles,
//! strings and ties; triangles for leaf blades; spheres for fruit; axis-aligned boxes for the
//! platform). Single precision: scene coordinates stay within a few metres, so f32 keeps
//! ~1e-6 m resolution, far below the stereo noise.

use nalgebra::{Isometry3, Point3, Vector3};

pub type V3 = Vector3<f32>;

/// Axis-aligned bounding box.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Aabb {
    pub min: V3,
    pub max: V3,
}

impl Aabb {
    pub fn empty() -> Self {
        Aabb {
            min: V3::repeat(f32::INFINITY),
            max: V3::repeat(f32::NEG_INFINITY),
        }
    }
    pub fn grow(&mut self, p: &V3) {
        self.min = self.min.inf(p);
        self.max = self.max.sup(p);
    }
    pub fn union(&self, o: &Aabb) -> Aabb {
        Aabb {
            min: self.min.inf(&o.min),
            max: self.max.sup(&o.max),
        }
    }
    pub fn centroid(&self) -> V3 {
        (self.min + self.max) * 0.5
    }
    pub fn surface_area(&self) -> f32 {
        let d = self.max - self.min;
        if d.x < 0.0 {
            return 0.0;
        }
        2.0 * (d.x * d.y + d.y * d.z + d.z * d.x)
    }
}

/// One primitive; all coordinates in the frame the scene is built in (`{G}`).
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Shape {
    /// Triangle `v0, v0 + e1, v0 + e2`.
    Triangle {
        v0: V3,
        e1: V3,
        e2: V3,
    },
    /// Capsule: all points within `r` of segment `a`-`b`.
    Capsule {
        a: V3,
        b: V3,
        r: f32,
    },
    Sphere {
        c: V3,
        r: f32,
    },
    /// Axis-aligned box.
    Box {
        min: V3,
        max: V3,
    },
}

impl Shape {
    pub fn triangle(a: V3, b: V3, c: V3) -> Shape {
        Shape::Triangle {
            v0: a,
            e1: b - a,
            e2: c - a,
        }
    }

    pub fn aabb(&self) -> Aabb {
        let mut bb = Aabb::empty();
        match *self {
            Shape::Triangle { v0, e1, e2 } => {
                bb.grow(&v0);
                bb.grow(&(v0 + e1));
                bb.grow(&(v0 + e2));
            }
            Shape::Capsule { a, b, r } => {
                bb.grow(&(a.inf(&b) - V3::repeat(r)));
                bb.grow(&(a.sup(&b) + V3::repeat(r)));
            }
            Shape::Sphere { c, r } => {
                bb.grow(&(c - V3::repeat(r)));
                bb.grow(&(c + V3::repeat(r)));
            }
            Shape::Box { min, max } => {
                bb.grow(&min);
                bb.grow(&max);
            }
        }
        bb
    }

    /// Applies a rigid transform (boxes must stay axis-aligned: only their corners move, so use
    /// boxes only with translations).
    pub fn transformed(&self, t: &Isometry3<f32>) -> Shape {
        let p = |v: V3| t.transform_point(&Point3::from(v)).coords;
        let r = |v: V3| t.rotation * v;
        match *self {
            Shape::Triangle { v0, e1, e2 } => Shape::Triangle {
                v0: p(v0),
                e1: r(e1),
                e2: r(e2),
            },
            Shape::Capsule { a, b, r: rad } => Shape::Capsule {
                a: p(a),
                b: p(b),
                r: rad,
            },
            Shape::Sphere { c, r } => Shape::Sphere { c: p(c), r },
            Shape::Box { min, max } => {
                let (a, b) = (p(min), p(max));
                Shape::Box {
                    min: a.inf(&b),
                    max: a.sup(&b),
                }
            }
        }
    }

    /// Ray parameter of the first intersection in `(t_min, t_max)` of `o + t d` (`d` need not be
    /// unit length).
    #[inline]
    pub fn hit(&self, o: &V3, d: &V3, t_min: f32, t_max: f32) -> Option<f32> {
        match *self {
            Shape::Triangle { v0, e1, e2 } => {
                // Moller-Trumbore
                let p = d.cross(&e2);
                let det = e1.dot(&p);
                if det == 0.0 {
                    return None;
                }
                let inv = 1.0 / det;
                let s = o - v0;
                let u = s.dot(&p) * inv;
                if !(0.0..=1.0).contains(&u) {
                    return None;
                }
                let q = s.cross(&e1);
                let v = d.dot(&q) * inv;
                if v < 0.0 || u + v > 1.0 {
                    return None;
                }
                let t = e2.dot(&q) * inv;
                (t > t_min && t < t_max).then_some(t)
            }
            Shape::Capsule { a, b, r } => capsule_hit(o, d, &a, &b, r, t_min, t_max),
            Shape::Sphere { c, r } => sphere_hit(o, d, &c, r, t_min, t_max),
            Shape::Box { min, max } => {
                let inv = V3::new(1.0 / d.x, 1.0 / d.y, 1.0 / d.z);
                let (tn, tf) = slab(o, &inv, &min, &max);
                if tn <= tf && tn > t_min && tn < t_max {
                    Some(tn)
                } else {
                    None
                }
            }
        }
    }

    /// Outward unit normal at a surface point `p`.
    pub fn normal_at(&self, p: &V3) -> V3 {
        match *self {
            Shape::Triangle { e1, e2, .. } => e1.cross(&e2).normalize(),
            Shape::Capsule { a, b, .. } => {
                let c = closest_on_segment(p, &a, &b);
                (p - c).try_normalize(1e-12).unwrap_or(V3::z())
            }
            Shape::Sphere { c, .. } => (p - c).try_normalize(1e-12).unwrap_or(V3::z()),
            Shape::Box { min, max } => {
                let mut best = (f32::INFINITY, V3::z());
                for k in 0..3 {
                    let mut n = V3::zeros();
                    let dl = (p[k] - min[k]).abs();
                    if dl < best.0 {
                        n[k] = -1.0;
                        best = (dl, n);
                    }
                    let mut n = V3::zeros();
                    let dh = (max[k] - p[k]).abs();
                    if dh < best.0 {
                        n[k] = 1.0;
                        best = (dh, n);
                    }
                }
                best.1
            }
        }
    }

    /// Unsigned distance from `p` to the primitive's surface (for tests and ground truth).
    pub fn surface_distance(&self, p: &V3) -> f32 {
        match *self {
            Shape::Triangle { v0, e1, e2 } => {
                point_triangle_distance(p, &v0, &(v0 + e1), &(v0 + e2))
            }
            Shape::Capsule { a, b, r } => ((p - closest_on_segment(p, &a, &b)).norm() - r).abs(),
            Shape::Sphere { c, r } => ((p - c).norm() - r).abs(),
            Shape::Box { min, max } => {
                let q = (p - (min + max) * 0.5).abs() - (max - min) * 0.5;
                let outside = q.sup(&V3::zeros()).norm();
                let inside = q.x.max(q.y).max(q.z).min(0.0);
                (outside + inside).abs()
            }
        }
    }
}

/// Slab test; returns (t_near, t_far).
#[inline]
pub fn slab(o: &V3, inv_d: &V3, min: &V3, max: &V3) -> (f32, f32) {
    let t1 = (min - o).component_mul(inv_d);
    let t2 = (max - o).component_mul(inv_d);
    let tn = t1.x.min(t2.x).max(t1.y.min(t2.y)).max(t1.z.min(t2.z));
    let tf = t1.x.max(t2.x).min(t1.y.max(t2.y)).min(t1.z.max(t2.z));
    (tn, tf)
}

pub fn closest_on_segment(p: &V3, a: &V3, b: &V3) -> V3 {
    let ab = b - a;
    let l2 = ab.norm_squared();
    if l2 <= 0.0 {
        return *a;
    }
    let t = ((p - a).dot(&ab) / l2).clamp(0.0, 1.0);
    a + ab * t
}

#[inline]
fn sphere_hit(o: &V3, d: &V3, c: &V3, r: f32, t_min: f32, t_max: f32) -> Option<f32> {
    let oc = o - c;
    let a = d.norm_squared();
    let b = d.dot(&oc);
    let cc = oc.norm_squared() - r * r;
    let h = b * b - a * cc;
    if h < 0.0 {
        return None;
    }
    let t = (-b - h.sqrt()) / a;
    (t > t_min && t < t_max).then_some(t)
}

/// Ray-capsule intersection (cylinder body plus the cap sphere on the side the ray meets).
#[inline]
fn capsule_hit(o: &V3, d: &V3, a: &V3, b: &V3, r: f32, t_min: f32, t_max: f32) -> Option<f32> {
    let ba = b - a;
    let oa = o - a;
    let baba = ba.dot(&ba);
    let bard = ba.dot(d);
    let baoa = ba.dot(&oa);
    let rdoa = d.dot(&oa);
    let oaoa = oa.dot(&oa);
    let dd = d.dot(d);
    let qa = baba * dd - bard * bard;
    let qb = baba * rdoa - baoa * bard;
    let qc = baba * oaoa - baoa * baoa - r * r * baba;
    let h = qb * qb - qa * qc;
    if h < 0.0 {
        return None;
    }
    if qa > 1e-12 {
        let t = (-qb - h.sqrt()) / qa;
        let y = baoa + t * bard;
        if y > 0.0 && y < baba {
            return (t > t_min && t < t_max).then_some(t);
        }
        let cap = if y <= 0.0 { *a } else { *b };
        return sphere_hit(o, d, &cap, r, t_min, t_max);
    }
    // Ray parallel to the axis: nearest cap.
    let ta = sphere_hit(o, d, a, r, t_min, t_max);
    let tb = sphere_hit(o, d, b, r, t_min, t_max);
    match (ta, tb) {
        (Some(x), Some(y)) => Some(x.min(y)),
        (x, y) => x.or(y),
    }
}

/// Distance from a point to a triangle (Ericson, Real-Time Collision Detection 5.1.5).
pub fn point_triangle_distance(p: &V3, a: &V3, b: &V3, c: &V3) -> f32 {
    let ab = b - a;
    let ac = c - a;
    let ap = p - a;
    let d1 = ab.dot(&ap);
    let d2 = ac.dot(&ap);
    if d1 <= 0.0 && d2 <= 0.0 {
        return ap.norm();
    }
    let bp = p - b;
    let d3 = ab.dot(&bp);
    let d4 = ac.dot(&bp);
    if d3 >= 0.0 && d4 <= d3 {
        return bp.norm();
    }
    let vc = d1 * d4 - d3 * d2;
    if vc <= 0.0 && d1 >= 0.0 && d3 <= 0.0 {
        let v = d1 / (d1 - d3);
        return (p - (a + ab * v)).norm();
    }
    let cp = p - c;
    let d5 = ab.dot(&cp);
    let d6 = ac.dot(&cp);
    if d6 >= 0.0 && d5 <= d6 {
        return cp.norm();
    }
    let vb = d5 * d2 - d1 * d6;
    if vb <= 0.0 && d2 >= 0.0 && d6 <= 0.0 {
        let w = d2 / (d2 - d6);
        return (p - (a + ac * w)).norm();
    }
    let va = d3 * d6 - d5 * d4;
    if va <= 0.0 && (d4 - d3) >= 0.0 && (d5 - d6) >= 0.0 {
        let w = (d4 - d3) / ((d4 - d3) + (d5 - d6));
        return (p - (b + (c - b) * w)).norm();
    }
    let denom = 1.0 / (va + vb + vc);
    let v = vb * denom;
    let w = vc * denom;
    (p - (a + ab * v + ac * w)).norm()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn capsule_hit_side_and_cap() {
        let s = Shape::Capsule {
            a: V3::new(0.0, 0.0, 0.0),
            b: V3::new(0.0, 0.0, 1.0),
            r: 0.1,
        };
        let o = V3::new(-1.0, 0.0, 0.5);
        let t = s.hit(&o, &V3::new(2.0, 0.0, 0.0), 0.0, 10.0).unwrap();
        assert!((t - 0.45).abs() < 1e-5, "{t}");
        let t = s
            .hit(&V3::new(0.0, 0.0, 3.0), &V3::new(0.0, 0.0, -1.0), 0.0, 10.0)
            .unwrap();
        assert!((t - 1.9).abs() < 1e-5, "{t}");
        let t = s
            .hit(
                &V3::new(-1.0, 0.0, -0.05),
                &V3::new(1.0, 0.0, 0.0),
                0.0,
                10.0,
            )
            .unwrap();
        let p = V3::new(-1.0 + t, 0.0, -0.05);
        assert!(s.surface_distance(&p) < 1e-5);
        assert!(s
            .hit(&V3::new(-1.0, 0.5, 0.5), &V3::new(1.0, 0.0, 0.0), 0.0, 10.0)
            .is_none());
    }

    #[test]
    fn triangle_and_box_hits() {
        let tri = Shape::triangle(V3::zeros(), V3::x(), V3::y());
        let t = tri
            .hit(&V3::new(0.2, 0.2, 1.0), &V3::new(0.0, 0.0, -2.0), 0.0, 10.0)
            .unwrap();
        assert!((t - 0.5).abs() < 1e-6);
        assert!(tri
            .hit(&V3::new(0.8, 0.8, 1.0), &V3::new(0.0, 0.0, -1.0), 0.0, 10.0)
            .is_none());
        let bx = Shape::Box {
            min: V3::new(-1.0, -1.0, -1.0),
            max: V3::new(1.0, 1.0, 0.0),
        };
        let t = bx
            .hit(&V3::new(0.3, 0.1, 2.0), &V3::new(0.0, 0.0, -1.0), 0.0, 10.0)
            .unwrap();
        assert!((t - 2.0).abs() < 1e-6);
        assert_eq!(bx.normal_at(&V3::new(0.3, 0.1, 0.0)), V3::z());
    }
}
