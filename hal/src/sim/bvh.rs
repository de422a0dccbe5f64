//! Bounding volume hierarchy over the scene primitives (binned SAH build, ordered stack
//! traversal), built once when the world is made; ray casts never allocate.

use super::geometry::{slab, Aabb, Shape, V3};

#[derive(Clone, Copy, Debug)]
struct Node {
    min: V3,
    /// First primitive (leaf) or left child index (inner; right = left + 1).
    first: u32,
    max: V3,
    /// Primitive count; 0 = inner node.
    count: u32,
}

/// A static BVH owning its (reordered) primitives.
#[derive(Clone, Debug)]
pub struct Bvh {
    nodes: Vec<Node>,
    shapes: Vec<Shape>,
    /// `order[i]` = index of `shapes[i]` in the input slice (to find per-primitive metadata).
    order: Vec<u32>,
}

const BINS: usize = 12;
const MAX_LEAF: usize = 4;
const STACK: usize = 64;

impl Bvh {
    pub fn build(shapes: &[Shape]) -> Bvh {
        let boxes: Vec<Aabb> = shapes.iter().map(|s| s.aabb()).collect();
        let cents: Vec<V3> = boxes.iter().map(|b| b.centroid()).collect();
        let mut idx: Vec<u32> = (0..shapes.len() as u32).collect();
        let mut nodes = Vec::with_capacity(2 * shapes.len().max(1));
        nodes.push(Node {
            min: V3::zeros(),
            first: 0,
            max: V3::zeros(),
            count: 0,
        });
        if shapes.is_empty() {
            nodes[0].min = V3::repeat(1.0);
            nodes[0].max = V3::repeat(-1.0);
        } else {
            build_rec(&mut nodes, 0, &mut idx, 0, &boxes, &cents);
        }
        let ordered = idx.iter().map(|&i| shapes[i as usize]).collect();
        Bvh {
            nodes,
            shapes: ordered,
            order: idx,
        }
    }

    pub fn len(&self) -> usize {
        self.shapes.len()
    }
    pub fn is_empty(&self) -> bool {
        self.shapes.is_empty()
    }
    pub fn node_count(&self) -> usize {
        self.nodes.len()
    }

    /// Shape by original index's position in the BVH order (`hit` returns this slot).
    pub fn shape(&self, slot: u32) -> &Shape {
        &self.shapes[slot as usize]
    }
    /// Original (input) index of a BVH slot.
    pub fn original_index(&self, slot: u32) -> u32 {
        self.order[slot as usize]
    }

    /// Closest hit in `(t_min, t_max)`: `(t, slot)`.
    #[inline]
    pub fn hit(&self, o: &V3, d: &V3, t_min: f32, t_max: f32) -> Option<(f32, u32)> {
        let inv = V3::new(1.0 / d.x, 1.0 / d.y, 1.0 / d.z);
        let mut best_t = t_max;
        let mut best = u32::MAX;
        let mut stack = [0u32; STACK];
        let mut sp = 0usize;
        let root = &self.nodes[0];
        let (tn, tf) = slab(o, &inv, &root.min, &root.max);
        if tn > tf || tf < t_min || tn > best_t {
            return None;
        }
        let mut node = 0u32;
        loop {
            let n = &self.nodes[node as usize];
            if n.count > 0 {
                let f = n.first as usize;
                for k in f..f + n.count as usize {
                    if let Some(t) = self.shapes[k].hit(o, d, t_min, best_t) {
                        best_t = t;
                        best = k as u32;
                    }
                }
            } else {
                let l = n.first;
                let (a, b) = (&self.nodes[l as usize], &self.nodes[l as usize + 1]);
                let (an, af) = slab(o, &inv, &a.min, &a.max);
                let (bn, bf) = slab(o, &inv, &b.min, &b.max);
                let ha = an <= af && af >= t_min && an < best_t;
                let hb = bn <= bf && bf >= t_min && bn < best_t;
                match (ha, hb) {
                    (true, true) => {
                        let (near, far) = if an <= bn { (l, l + 1) } else { (l + 1, l) };
                        if sp < STACK {
                            stack[sp] = far;
                            sp += 1;
                        }
                        node = near;
                        continue;
                    }
                    (true, false) => {
                        node = l;
                        continue;
                    }
                    (false, true) => {
                        node = l + 1;
                        continue;
                    }
                    (false, false) => {}
                }
            }
            // pop (re-check against the current best)
            loop {
                if sp == 0 {
                    return (best != u32::MAX).then_some((best_t, best));
                }
                sp -= 1;
                let c = stack[sp];
                let cn = &self.nodes[c as usize];
                let (tn, tf) = slab(o, &inv, &cn.min, &cn.max);
                if tn <= tf && tf >= t_min && tn < best_t {
                    node = c;
                    break;
                }
            }
        }
    }
}

fn build_rec(
    nodes: &mut Vec<Node>,
    ni: usize,
    idx: &mut [u32],
    offset: usize,
    boxes: &[Aabb],
    cents: &[V3],
) {
    let mut bb = Aabb::empty();
    let mut cb = Aabb::empty();
    for &i in idx.iter() {
        bb = bb.union(&boxes[i as usize]);
        cb.grow(&cents[i as usize]);
    }
    nodes[ni].min = bb.min;
    nodes[ni].max = bb.max;
    let n = idx.len();
    let make_leaf = |nodes: &mut Vec<Node>| {
        nodes[ni].first = offset as u32;
        nodes[ni].count = n as u32;
    };
    if n <= MAX_LEAF {
        make_leaf(nodes);
        return;
    }
    // binned SAH over the longest centroid axis
    let ext = cb.max - cb.min;
    let axis = if ext.x >= ext.y && ext.x >= ext.z {
        0
    } else if ext.y >= ext.z {
        1
    } else {
        2
    };
    let split_pos;
    if ext[axis] <= 1e-9 {
        // all centroids coincide: split in the middle of the list
        split_pos = None;
    } else {
        let mut bin_box = [Aabb::empty(); BINS];
        let mut bin_n = [0usize; BINS];
        let scale = BINS as f32 / ext[axis];
        let bin_of = |c: &V3| (((c[axis] - cb.min[axis]) * scale) as usize).min(BINS - 1);
        for &i in idx.iter() {
            let b = bin_of(&cents[i as usize]);
            bin_n[b] += 1;
            bin_box[b] = bin_box[b].union(&boxes[i as usize]);
        }
        let mut best = (f32::INFINITY, 0usize);
        for s in 1..BINS {
            let (mut lb, mut rb) = (Aabb::empty(), Aabb::empty());
            let (mut ln, mut rn) = (0, 0);
            for k in 0..s {
                lb = lb.union(&bin_box[k]);
                ln += bin_n[k];
            }
            for k in s..BINS {
                rb = rb.union(&bin_box[k]);
                rn += bin_n[k];
            }
            if ln == 0 || rn == 0 {
                continue;
            }
            let cost = lb.surface_area() * ln as f32 + rb.surface_area() * rn as f32;
            if cost < best.0 {
                best = (cost, s);
            }
        }
        let leaf_cost = bb.surface_area() * n as f32;
        if best.0 >= leaf_cost && n <= 2 * MAX_LEAF {
            make_leaf(nodes);
            return;
        }
        split_pos = if best.0.is_finite() {
            Some(cb.min[axis] + best.1 as f32 / scale)
        } else {
            None
        };
    }
    let mid = match split_pos {
        Some(p) => {
            let mut l = 0;
            for k in 0..n {
                if cents[idx[k] as usize][axis] < p {
                    idx.swap(k, l);
                    l += 1;
                }
            }
            if l == 0 || l == n {
                n / 2
            } else {
                l
            }
        }
        None => n / 2,
    };
    let left = nodes.len();
    let blank = Node {
        min: V3::zeros(),
        first: 0,
        max: V3::zeros(),
        count: 0,
    };
    nodes.push(blank);
    nodes.push(blank);
    nodes[ni].first = left as u32;
    nodes[ni].count = 0;
    let (li, ri) = idx.split_at_mut(mid);
    build_rec(nodes, left, li, offset, boxes, cents);
    build_rec(nodes, left + 1, ri, offset + mid, boxes, cents);
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};

    #[test]
    fn bvh_matches_brute_force() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(3);
        let mut shapes = Vec::new();
        for _ in 0..400 {
            let c = V3::new(
                rng.gen_range(-1.0..1.0),
                rng.gen_range(-1.0..1.0),
                rng.gen_range(1.0..3.0),
            );
            match rng.gen_range(0..3) {
                0 => shapes.push(Shape::Sphere {
                    c,
                    r: rng.gen_range(0.01..0.1),
                }),
                1 => shapes.push(Shape::Capsule {
                    a: c,
                    b: c + V3::new(rng.gen_range(-0.2..0.2), 0.1, 0.05),
                    r: 0.02,
                }),
                _ => shapes.push(Shape::triangle(
                    c,
                    c + V3::new(0.1, 0.0, 0.0),
                    c + V3::new(0.0, 0.1, 0.02),
                )),
            }
        }
        let bvh = Bvh::build(&shapes);
        let o = V3::zeros();
        for _ in 0..2000 {
            let d = V3::new(rng.gen_range(-0.6..0.6), rng.gen_range(-0.6..0.6), 1.0);
            let brute = shapes
                .iter()
                .enumerate()
                .filter_map(|(i, s)| s.hit(&o, &d, 0.0, 10.0).map(|t| (t, i)))
                .min_by(|a, b| a.0.partial_cmp(&b.0).unwrap());
            let got = bvh.hit(&o, &d, 0.0, 10.0);
            match (brute, got) {
                (None, None) => {}
                (Some((tb, _)), Some((tg, slot))) => {
                    assert!((tb - tg).abs() < 1e-6, "{tb} vs {tg}");
                    let oi = bvh.original_index(slot) as usize;
                    assert!((shapes[oi].hit(&o, &d, 0.0, 10.0).unwrap() - tg).abs() < 1e-6);
                }
                other => panic!("mismatch {other:?}"),
            }
        }
    }
}
