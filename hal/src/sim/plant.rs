//! Procedural melon plant (issue 5 "World"; ALGORITHMS.md §2, §6.6): main stem along a vertical
//! string with sway, nodes every 4–8 cm, alternating petioles rising 20–60°, curved palmate /
//! cordate leaf blades, optional fruit near nodes 10–13. Geometry is generated in the plant frame
//! `{P}` (origin at the stem base on the foam, z up along the string, robot on the −y side) and
//! comes with exact ground truth computed from the very primitives that are rendered.

use super::config::PlantConfig;
use super::geometry::{Shape, V3};
use nalgebra::{Point3, Vector3};
use rand::Rng;
use serde::{Deserialize, Serialize};
use std::f64::consts::PI;

/// Organ class of a rendered point (label column of `sim-frame`).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize, Default)]
#[repr(u8)]
pub enum OrganClass {
    #[default]
    Other = 0,
    Stem = 1,
    Petiole = 2,
    Leaf = 3,
    Fruit = 4,
}

/// Ground truth of one node (petiole attachment).
#[derive(Clone, Debug, PartialEq)]
pub struct NodeTruth {
    /// Node position on the stem axis, `{P}`.
    pub position_p: Point3<f64>,
    pub petiole_base_p: Point3<f64>,
    pub petiole_tip_p: Point3<f64>,
    pub petiole_length_m: f64,
    pub petiole_radius_m: f64,
    pub azimuth_rad: f64,
    pub rise_rad: f64,
    /// The leaf was placed in front of the stem (towards −y, occluding it from the robot side).
    pub in_front: bool,
}

/// Ground truth of one leaf blade (index = node index).
#[derive(Clone, Debug, PartialEq)]
pub struct LeafTruth {
    pub node: usize,
    /// Blade width (2x the outline radius), m.
    pub width_m: f64,
    /// One-sided area of the rendered mesh, m^2.
    pub area_m2: f64,
    /// Area-weighted centroid of the mesh, `{P}`.
    pub centroid_p: Point3<f64>,
    /// Area-weighted mean normal (unit), `{P}`.
    pub normal_p: Vector3<f64>,
}

#[derive(Clone, Debug, PartialEq)]
pub struct FruitTruth {
    pub node: usize,
    pub center_p: Point3<f64>,
    pub radius_m: f64,
}

/// Exact phenotypes of one plant, all in `{P}`.
#[derive(Clone, Debug, PartialEq)]
pub struct PlantTruth {
    /// max z of any plant organ surface above the base (the height Stage 1 measures, Eq 6.20).
    pub height_m: f64,
    /// z of the stem apex (axis end).
    pub stem_top_m: f64,
    pub node_count: usize,
    pub leaf_count: usize,
    /// Stem axis polyline from base to apex.
    pub stem_axis_p: Vec<Point3<f64>>,
    /// Stem radius at each axis vertex.
    pub stem_radius_m: Vec<f64>,
    pub nodes: Vec<NodeTruth>,
    pub leaves: Vec<LeafTruth>,
    pub fruit: Option<FruitTruth>,
}

/// A rendered primitive of a plant with its ground-truth labels.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct OrganPrim {
    pub shape: Shape,
    pub class: OrganClass,
    /// Organ index: node index for petioles/leaves/fruit, 0 for the stem, tie/string index for others.
    pub organ: u16,
    pub color: [u8; 3],
}

/// A generated plant: primitives in `{P}` plus truth.
#[derive(Clone, Debug)]
pub struct PlantModel {
    pub prims: Vec<OrganPrim>,
    pub truth: PlantTruth,
}

fn u<R: Rng>(rng: &mut R, r: [f64; 2]) -> f64 {
    if r[1] > r[0] {
        rng.gen_range(r[0]..r[1])
    } else {
        r[0]
    }
}

fn v3(p: &Vector3<f64>) -> V3 {
    V3::new(p.x as f32, p.y as f32, p.z as f32)
}

/// HSV (H deg, S, V in 0..1) to 8-bit RGB.
pub fn hsv_to_rgb(h: f64, s: f64, v: f64) -> [u8; 3] {
    let c = v * s;
    let hp = (h.rem_euclid(360.0)) / 60.0;
    let x = c * (1.0 - (hp % 2.0 - 1.0).abs());
    let (r, g, b) = match hp as u32 {
        0 => (c, x, 0.0),
        1 => (x, c, 0.0),
        2 => (0.0, c, x),
        3 => (0.0, x, c),
        4 => (x, 0.0, c),
        _ => (c, 0.0, x),
    };
    let m = v - c;
    let q = |t: f64| ((t + m) * 255.0).round().clamp(0.0, 255.0) as u8;
    [q(r), q(g), q(b)]
}

/// Stem axis with sway: offsets vanish at the base so the root sits on the string.
struct Sway {
    amp: [f64; 2],
    wl: [f64; 2],
    ph: [f64; 2],
}

impl Sway {
    fn at(&self, z: f64) -> Vector3<f64> {
        let f = |k: usize| {
            self.amp[k] * ((2.0 * PI * z / self.wl[k] + self.ph[k]).sin() - self.ph[k].sin())
        };
        Vector3::new(f(0), f(1), z)
    }
}

/// Grows one plant. Deterministic for a given rng state. `height_m` is the target stem length;
/// the plant is re-grown shorter until every organ is below `cap_m`.
pub fn grow_plant<R: Rng>(cfg: &PlantConfig, rng: &mut R, cap_m: f64) -> PlantModel {
    let mut target = cfg
        .fixed_height_m
        .unwrap_or_else(|| u(rng, cfg.height_range_m))
        .min(cap_m);
    let seed: u64 = rng.gen();
    for _ in 0..8 {
        let mut r = <rand_chacha::ChaCha8Rng as rand::SeedableRng>::seed_from_u64(seed);
        let m = grow_once(cfg, &mut r, target);
        if m.truth.height_m <= cap_m {
            return m;
        }
        target -= (m.truth.height_m - cap_m) + 0.01;
    }
    let mut r = <rand_chacha::ChaCha8Rng as rand::SeedableRng>::seed_from_u64(seed);
    grow_once(cfg, &mut r, target)
}

/// Node heights along a stem span of `span_m`: `n` internodes (base -> first node, then node to
/// node) that each lie in `internode_m` = [imin, imax] and add up to exactly `span_m`
/// (issue 5 "World": nodes every 4–8 cm, 8–25 nodes; ALGORITHMS.md §6.6: ~25 nodes at ~1.6 m).
///
/// `n` is drawn uniformly among the counts that admit such internodes,
/// `ceil(span / imax) ..= floor(span / imin)`, intersected with `nodes_range`. When the span is too
/// short (or too long) for `nodes_range`, the internode range wins and `n` is the admissible count
/// nearest to `nodes_range`. The internodes are uniform draws in [imin, imax], then moved towards
/// the bound on the side of the deficit in proportion to their headroom, which keeps each one in
/// range while the sum becomes `span_m`.
pub fn node_heights<R: Rng>(
    rng: &mut R,
    span_m: f64,
    internode_m: [f64; 2],
    nodes_range: [usize; 2],
) -> Vec<f64> {
    let [imin, imax] = internode_m;
    if span_m <= 0.0 || imin <= 0.0 || imax < imin {
        return Vec::new();
    }
    // admissible counts: n * imin <= span <= n * imax (tiny slack for float rounding)
    let n_lo = ((span_m / imax - 1e-9).ceil() as usize).max(1);
    let n_hi = ((span_m / imin + 1e-9).floor() as usize).max(n_lo);
    let lo = n_lo.max(nodes_range[0]);
    let hi = n_hi.min(nodes_range[1].max(nodes_range[0]));
    let n = if lo <= hi {
        if hi > lo {
            rng.gen_range(lo..=hi)
        } else {
            lo
        }
    } else if n_hi < nodes_range[0] {
        n_hi // too short for the minimum count: as many nodes as the internode range allows
    } else {
        n_lo // too tall for the maximum count
    };
    let mut w: Vec<f64> = (0..n)
        .map(|_| {
            if imax > imin {
                rng.gen_range(imin..imax)
            } else {
                imin
            }
        })
        .collect();
    let sum: f64 = w.iter().sum();
    let deficit = span_m - sum;
    let room: f64 = if deficit >= 0.0 {
        w.iter().map(|x| imax - x).sum()
    } else {
        w.iter().map(|x| x - imin).sum()
    };
    if room > 0.0 {
        // fraction of the available headroom to use; in [0, 1] when n is admissible
        let f = (deficit.abs() / room).min(1.0);
        for x in &mut w {
            *x += if deficit >= 0.0 {
                (imax - *x) * f
            } else {
                -(*x - imin) * f
            };
        }
    }
    let total: f64 = w.iter().sum();
    if (total - span_m).abs() > 1e-9 {
        // no admissible count (span shorter than one `imin`): keep the nodes on the stem
        let k = span_m / total;
        w.iter_mut().for_each(|x| *x *= k);
    }
    let mut z = 0.0;
    w.iter()
        .map(|x| {
            z += x;
            z
        })
        .collect()
}

fn grow_once<R: Rng>(cfg: &PlantConfig, rng: &mut R, stem_len: f64) -> PlantModel {
    let mut prims = Vec::new();
    let sway = Sway {
        amp: [u(rng, cfg.sway_amplitude_m), u(rng, cfg.sway_amplitude_m)],
        wl: [rng.gen_range(0.35..0.9), rng.gen_range(0.35..0.9)],
        ph: [rng.gen_range(0.0..2.0 * PI), rng.gen_range(0.0..2.0 * PI)],
    };
    let r_base = u(
        rng,
        [
            cfg.stem_radius_range_m[0].max(cfg.stem_radius_range_m[1] - 0.001),
            cfg.stem_radius_range_m[1],
        ],
    );
    let r_top = cfg.stem_radius_range_m[0];
    let radius_at = |z: f64| r_base + (r_top - r_base) * (z / stem_len).clamp(0.0, 1.0);
    let stem_color = hsv_to_rgb(rng.gen_range(74.0..84.0), 0.6, 0.62);

    // --- stem: capsule chain ---
    let n_seg = ((stem_len / 0.03).ceil() as usize).max(2);
    let mut axis = Vec::with_capacity(n_seg + 1);
    let mut radii = Vec::with_capacity(n_seg + 1);
    for i in 0..=n_seg {
        let z = stem_len * i as f64 / n_seg as f64;
        axis.push(Point3::from(sway.at(z)));
        radii.push(radius_at(z));
    }
    for i in 0..n_seg {
        prims.push(OrganPrim {
            shape: Shape::Capsule {
                a: v3(&axis[i].coords),
                b: v3(&axis[i + 1].coords),
                r: ((radii[i] + radii[i + 1]) * 0.5) as f32,
            },
            class: OrganClass::Stem,
            organ: 0,
            color: stem_color,
        });
    }

    // --- nodes ---
    // Every internode (base -> node 1, node k -> node k+1) lies in `internode_range_m`
    // (issue 5 "World": nodes every 4–8 cm) and the nodes span [0, stem_len - apex].
    let apex = 0.02f64.min(stem_len * 0.1);
    let z_nodes = node_heights(rng, stem_len - apex, cfg.internode_range_m, cfg.nodes_range);
    let n_nodes = z_nodes.len();

    let mut nodes = Vec::with_capacity(n_nodes);
    let mut leaves = Vec::with_capacity(n_nodes);
    let az0 = rng.gen_range(0.0..2.0 * PI);
    let [na, nr] = [cfg.leaf_segments[0].max(6), cfg.leaf_segments[1].max(1)];
    for (k, &zn) in z_nodes.iter().enumerate() {
        let in_front = rng.gen_bool(cfg.front_leaf_prob.clamp(0.0, 1.0));
        let az = if in_front {
            1.5 * PI + rng.gen_range(-0.25..0.25)
        } else {
            az0 + k as f64 * PI + rng.gen_range(-0.5..0.5)
        };
        let from_top = n_nodes - 1 - k;
        let young = match from_top {
            0 => 0.45,
            1 => 0.6,
            2 => 0.8,
            _ => 1.0,
        };
        let rise = u(rng, cfg.petiole_rise_range_deg).to_radians();
        // young top petioles are drawn from the short end of the range, never below it
        let pl = cfg.petiole_length_range_m;
        let plen = pl[0] + (u(rng, pl) - pl[0]) * (0.5 + 0.5 * young);
        let prad = u(rng, cfg.petiole_radius_range_m);
        let hdir = Vector3::new(az.cos(), az.sin(), 0.0);
        let node_c = sway.at(zn);
        let base = node_c + hdir * radius_at(zn) * 0.5;
        let d1 = hdir * rise.cos() + Vector3::z() * rise.sin();
        let bend = rise - rng.gen_range(0.1..0.35);
        let d2 = hdir * bend.cos() + Vector3::z() * bend.sin();
        let mid = base + d1 * plen * 0.55;
        let tip = mid + d2 * plen * 0.45;
        let pet_color = hsv_to_rgb(rng.gen_range(72.0..86.0), 0.58, 0.6);
        for (a, b) in [(base, mid), (mid, tip)] {
            prims.push(OrganPrim {
                shape: Shape::Capsule {
                    a: v3(&a),
                    b: v3(&b),
                    r: prad as f32,
                },
                class: OrganClass::Petiole,
                organ: k as u16,
                color: pet_color,
            });
        }
        nodes.push(NodeTruth {
            position_p: Point3::from(node_c),
            petiole_base_p: Point3::from(base),
            petiole_tip_p: Point3::from(tip),
            petiole_length_m: plen,
            petiole_radius_m: prad,
            azimuth_rad: az,
            rise_rad: rise,
            in_front,
        });

        // --- leaf blade ---
        let wr = cfg.leaf_width_range_m;
        let width = if young < 1.0 {
            wr[0] + (wr[1] - wr[0]) * 0.25 * young * rng.gen_range(0.5..1.0)
        } else {
            rng.gen_range(wr[0] + 0.35 * (wr[1] - wr[0])..wr[1])
        };
        let rad = width * 0.5;
        let droop: f64 = rng.gen_range(0.15..0.6);
        let ua = Vector3::new(az.cos() * droop.cos(), az.sin() * droop.cos(), -droop.sin());
        let va0 = Vector3::z().cross(&ua).normalize();
        let na0 = ua.cross(&va0);
        let roll: f64 = rng.gen_range(-0.35..0.35);
        let va = va0 * roll.cos() + na0 * roll.sin();
        let nv = na0 * roll.cos() - va0 * roll.sin();
        let kappa = rng.gen_range(1.0..3.0);
        let gamma = rng.gen_range(0.5..2.0);
        let lobe_amp = rng.gen_range(0.06..0.14);
        let centre = tip + ua * rad * 0.4;
        let outline = |phi: f64| {
            let lobe = 1.0 - lobe_amp + lobe_amp * (5.0 * phi).cos();
            let sinus = 1.0 - 0.6 * (-((phi.abs() - PI) / 0.35).powi(2)).exp();
            rad * lobe * sinus
        };
        let vert = |s: f64, phi: f64| -> Vector3<f64> {
            let rr = s * outline(phi);
            let (x, y) = (rr * phi.cos(), rr * phi.sin());
            let w = -kappa * rr * rr - gamma * x.max(0.0).powi(2);
            centre + ua * x + va * y + nv * w
        };
        let leaf_hsv = (
            rng.gen_range(62.0..84.0),
            rng.gen_range(0.5..0.75),
            rng.gen_range(0.5..0.7),
        );
        let leaf_color = hsv_to_rgb(leaf_hsv.0, leaf_hsv.1, leaf_hsv.2);
        let mut area = 0.0;
        let mut cacc = Vector3::zeros();
        let mut nacc = Vector3::zeros();
        let mut push_tri =
            |a: Vector3<f64>, b: Vector3<f64>, c: Vector3<f64>, prims: &mut Vec<OrganPrim>| {
                let cr = (b - a).cross(&(c - a));
                let ar = 0.5 * cr.norm();
                area += ar;
                cacc += (a + b + c) / 3.0 * ar;
                nacc += cr * 0.5;
                prims.push(OrganPrim {
                    shape: Shape::triangle(v3(&a), v3(&b), v3(&c)),
                    class: OrganClass::Leaf,
                    organ: k as u16,
                    color: leaf_color,
                });
            };
        let phi_of = |j: usize| -PI + 2.0 * PI * (j as f64 + 0.5) / na as f64;
        for j in 0..na {
            let (p0, p1) = (phi_of(j), phi_of((j + 1) % na));
            let c0 = vert(0.0, 0.0);
            push_tri(
                c0,
                vert(1.0 / nr as f64, p0),
                vert(1.0 / nr as f64, p1),
                &mut prims,
            );
            for i in 1..nr {
                let (s0, s1) = (i as f64 / nr as f64, (i + 1) as f64 / nr as f64);
                let (a, b, c, d) = (vert(s0, p0), vert(s1, p0), vert(s1, p1), vert(s0, p1));
                push_tri(a, b, c, &mut prims);
                push_tri(a, c, d, &mut prims);
            }
        }
        let mut nmean = nacc.try_normalize(1e-12).unwrap_or(Vector3::z());
        if nmean.dot(&nv) < 0.0 {
            nmean = -nmean;
        }
        leaves.push(LeafTruth {
            node: k,
            width_m: width,
            area_m2: area,
            centroid_p: Point3::from(cacc / area.max(1e-12)),
            normal_p: nmean,
        });
    }

    // --- fruit ---
    let mut fruit = None;
    if n_nodes >= 10 && rng.gen_bool(cfg.fruit_prob.clamp(0.0, 1.0)) {
        let k = rng.gen_range(9..n_nodes.min(13));
        let r = u(rng, cfg.fruit_radius_range_m);
        let az = rng.gen_range(0.0..2.0 * PI);
        let hdir = Vector3::new(az.cos(), az.sin(), 0.0);
        let node_c = sway.at(z_nodes[k]);
        let attach = node_c + hdir * 0.01;
        let centre = node_c + hdir * (r + 0.015) - Vector3::z() * (r + 0.02);
        let top = centre + Vector3::z() * r * 0.9;
        prims.push(OrganPrim {
            shape: Shape::Capsule {
                a: v3(&attach),
                b: v3(&top),
                r: 0.0025,
            },
            class: OrganClass::Fruit,
            organ: k as u16,
            color: hsv_to_rgb(70.0, 0.45, 0.55),
        });
        prims.push(OrganPrim {
            shape: Shape::Sphere {
                c: v3(&centre),
                r: r as f32,
            },
            class: OrganClass::Fruit,
            organ: k as u16,
            color: hsv_to_rgb(rng.gen_range(55.0..68.0), 0.38, 0.7),
        });
        fruit = Some(FruitTruth {
            node: k,
            center_p: Point3::from(centre),
            radius_m: r,
        });
    }

    // --- height = max z over every organ primitive ---
    let mut height = 0.0f64;
    for p in &prims {
        height = height.max(p.shape.aabb().max.z as f64);
    }
    // capsule/sphere AABBs are exact in z; triangle AABBs are the vertices: exact.
    PlantModel {
        truth: PlantTruth {
            height_m: height,
            stem_top_m: stem_len,
            node_count: n_nodes,
            leaf_count: leaves.len(),
            stem_axis_p: axis,
            stem_radius_m: radii,
            nodes,
            leaves,
            fruit,
        },
        prims,
    }
}

/// Distance from a `{P}` point to the stem axis polyline (for scoring).
pub fn distance_to_axis(truth: &PlantTruth, p: &Point3<f64>) -> f64 {
    let mut best = f64::INFINITY;
    for w in truth.stem_axis_p.windows(2) {
        let ab = w[1] - w[0];
        let t = ((p - w[0]).dot(&ab) / ab.norm_squared()).clamp(0.0, 1.0);
        best = best.min((p - (w[0] + ab * t)).norm());
    }
    best
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;

    /// Every internode, base -> first node included, is 4–8 cm (issue 5 "World"). The node z
    /// values are measured on the axis, so stem sway does not enter.
    fn assert_internodes_in_range(t: &PlantTruth, seed: u64) {
        let mut prev = 0.0;
        for (k, n) in t.nodes.iter().enumerate() {
            let dz = n.position_p.z - prev;
            assert!(
                (0.04 - 1e-9..=0.08 + 1e-9).contains(&dz),
                "seed {seed}: internode {k} = {dz:.4} m (stem {:.3} m, {} nodes)",
                t.stem_top_m,
                t.node_count
            );
            prev = n.position_p.z;
        }
        // the last node sits just below the apex (2 cm, or 10 % of a very short stem)
        assert!(prev < t.stem_top_m && prev > t.stem_top_m - 0.02 - 1e-9);
    }

    #[test]
    fn every_internode_is_4_to_8_cm_over_many_seeds() {
        let cfg = PlantConfig::default();
        let (mut min_dz, mut max_dz) = (f64::INFINITY, 0.0f64);
        let (mut min_n, mut max_n) = (usize::MAX, 0);
        for seed in 0..400 {
            let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(1000 + seed);
            let t = grow_plant(&cfg, &mut rng, 1.56).truth;
            assert_internodes_in_range(&t, seed);
            // the default heights (0.35–1.56 m) always admit 8–25 nodes of 4–8 cm
            assert!(
                (8..=25).contains(&t.node_count),
                "seed {seed}: {} nodes",
                t.node_count
            );
            assert_eq!(t.leaf_count, t.node_count);
            let mut prev = 0.0;
            for n in &t.nodes {
                min_dz = min_dz.min(n.position_p.z - prev);
                max_dz = max_dz.max(n.position_p.z - prev);
                prev = n.position_p.z;
            }
            min_n = min_n.min(t.node_count);
            max_n = max_n.max(t.node_count);
        }
        // the draws use the range, not a narrow band of it
        assert!(min_dz < 0.045 && max_dz > 0.075, "{min_dz} {max_dz}");
        assert!(min_n <= 9 && max_n >= 23, "{min_n} {max_n}");
    }

    #[test]
    fn node_count_follows_the_height() {
        // fixed heights across the whole 0.3–1.56 m span of issue 5
        for i in 0..=63 {
            let h = 0.30 + 0.02 * i as f64;
            let cfg = PlantConfig {
                fixed_height_m: Some(h),
                ..PlantConfig::default()
            };
            for seed in 0..8 {
                let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
                let t = grow_plant(&cfg, &mut rng, 1.56).truth;
                assert_internodes_in_range(&t, seed);
                let span = t.stem_top_m - 0.02f64.min(t.stem_top_m * 0.1);
                if span >= 8.0 * 0.04 {
                    assert!((8..=25).contains(&t.node_count), "h {h}: {}", t.node_count);
                } else {
                    // 8 nodes of >= 4 cm do not fit: as many as the internode range allows
                    assert_eq!(t.node_count, (span / 0.04 + 1e-9).floor() as usize, "h {h}");
                }
                assert!(t.node_count as f64 * 0.08 >= span - 1e-9, "h {h}");
            }
        }
    }

    #[test]
    fn node_heights_split_the_span_exactly() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(7);
        for i in 0..2000 {
            let span = 0.32 + 1.68 * (i as f64 / 1999.0);
            let z = node_heights(&mut rng, span, [0.04, 0.08], [8, 25]);
            assert!((8..=25).contains(&z.len()), "span {span}: {}", z.len());
            assert!((z.last().unwrap() - span).abs() < 1e-9);
            let mut prev = 0.0;
            for &zi in &z {
                assert!(
                    (0.04 - 1e-12..=0.08 + 1e-12).contains(&(zi - prev)),
                    "{span}"
                );
                prev = zi;
            }
        }
        // too short for 8 nodes: fewer nodes, internodes still in range
        let z = node_heights(&mut rng, 0.25, [0.04, 0.08], [8, 25]);
        assert_eq!(z.len(), 6);
        // too tall for 25 nodes of <= 8 cm: more nodes, internodes still in range
        let z = node_heights(&mut rng, 2.5, [0.04, 0.08], [8, 25]);
        assert_eq!(z.len(), 32);
    }

    #[test]
    fn plants_respect_the_configured_ranges() {
        let cfg = PlantConfig::default();
        for seed in 0..30 {
            let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
            let m = grow_plant(&cfg, &mut rng, 1.56);
            let t = &m.truth;
            assert!(
                t.height_m <= 1.56 + 1e-9 && t.height_m >= 0.3,
                "{}",
                t.height_m
            );
            assert!((8..=25).contains(&t.node_count));
            assert_eq!(t.leaf_count, t.node_count);
            assert_internodes_in_range(t, seed);
            for n in &t.nodes {
                assert!(
                    n.petiole_length_m >= 0.06 - 1e-12 && n.petiole_length_m <= 0.15,
                    "petiole {}",
                    n.petiole_length_m
                );
                assert!((20f64.to_radians()..=60f64.to_radians()).contains(&n.rise_rad));
                assert!((0.002..=0.003).contains(&n.petiole_radius_m));
            }
            for l in &t.leaves {
                assert!(l.width_m >= 0.08 - 1e-9 && l.width_m <= 0.18);
                // a lobed disc of radius w/2 curved: area below the flat disc, above ~35 %
                let disc = PI * (l.width_m / 2.0).powi(2);
                assert!(
                    l.area_m2 < disc * 1.1 && l.area_m2 > disc * 0.35,
                    "{} vs {}",
                    l.area_m2,
                    disc
                );
            }
            for r in &t.stem_radius_m {
                assert!((0.004 - 1e-9..=0.006 + 1e-9).contains(r));
            }
        }
    }
}
