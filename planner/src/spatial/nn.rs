//! Exact nearest-neighbour tree for the ICP hot loop and 1-NN queries (ALGORITHMS.md §3.3).
//!
//! A k-d tree specialised for nearest-neighbour search (radius search stays on
//! [`super::KdIndex`]):
//! * **implicit, perfectly balanced layout**: `depth` levels of internal nodes in breadth-first
//!   order (children of node `i` at `2i`, `2i + 1`, the root at 1), no pointers. A node splits
//!   its points at the count midpoint, so all `2^depth` leaves hold `floor` or `ceil` of
//!   `n / 2^depth` points;
//! * split axis = widest extent of the node's points, split value = the midpoint's coordinate
//!   (points on the left are `<=`, on the right `>=` the split);
//! * each leaf is one block of `cap` x, then `cap` y, then `cap` z coordinates (`cap` = largest
//!   leaf size rounded up to 4, padding = NaN), its points sorted by input index, so a leaf scan
//!   is a short fixed-length loop the compiler vectorises;
//! * search: iterative depth-first descent with an explicit stack and the exact per-axis cell
//!   offset bound (Arya & Mount's incremental distance); optional hints (e.g. the previous
//!   answer) and a search radius tighten the bound from the start;
//! * the build runs its two top subtrees on two threads (the tree does not depend on that);
//! * **batch 1-NN** ([`NnTree::nearest_batch`]): queries are searched in Morton order over the
//!   tree's bounding cube (radix sort inside the call, answers returned in query order), each
//!   search warm-started from the previous answer's leaf: that leaf's best point gives a true
//!   upper bound `u` of the answer's `f32` squared distance, and the search starts at the
//!   deepest ancestor of that leaf whose cell (stored per internal node) contains the query
//!   with `f32` squared gaps to all its bounding planes *above* `u`; every point outside that
//!   cell is then farther than `u` (rounding is monotonic), so the answer, ties included, is
//!   in its subtree; a leaf whose tight point box is farther than the current best is not
//!   scanned. Chunks of the sorted queries are claimed by `threads` workers (`super::pool`,
//!   shared with ICP); answers are exact, so they do not depend on the thread count. Trees for batch queries are best
//!   built with [`BATCH_LEAF`] (larger leaves, fewer levels).
//!
//! **Exactness and ties.** Distances are the `f32` squared distance `dx*dx + dy*dy + dz*dz`
//! (in that order, as in [`super::ece::within_tolerance`]). The cell bound is the same `f32`
//! expression evaluated on the per-axis distances to the cell's splitting planes, a true lower
//! bound of every point's `f32` distance (rounding is monotonic); a cell is skipped only when
//! that bound *exceeds* the current best. The result is therefore the brute-force answer under
//! the total order *(squared distance, input index)*: among exactly equidistant points the lowest
//! input index wins, whatever the tree shape, hints or thread count. Non-finite points are left
//! out of the tree (their indices are never returned).

use super::pool::{with_pool, Abandon};
use nalgebra::Point3;

/// Target points per leaf of [`NnTree::build`] (leaves hold between `LEAF / 2` and `LEAF`
/// points).
pub const LEAF: usize = 16;

/// Leaf size for 1-NN batch queries ([`NnTree::build_with_leaf`], [`NnTree::nearest_batch`]):
/// fewer levels to descend, at the cost of longer (vectorised) leaf scans.
pub const BATCH_LEAF: usize = 32;

/// Queries per work chunk of [`NnTree::nearest_batch`] (claimed dynamically by the workers).
const BATCH_CHUNK: usize = 2048;

/// "No point" marker slot / index.
pub const NONE: u32 = u32::MAX;

#[derive(Clone, Copy, Debug, Default)]
struct Node {
    split: f32,
    axis: u32,
}

/// A candidate: `f32` squared distance and slot (see [`NnTree::id`], [`NnTree::point`]).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Cand {
    pub d2: f32,
    pub slot: u32,
}

/// Exact nearest-neighbour index over a fixed point set (see the module doc).
pub struct NnTree {
    /// Breadth-first internal nodes, `nodes[1]` is the root (`nodes[0]` unused).
    nodes: Vec<Node>,
    depth: u32,
    /// Slots per leaf (multiple of 4).
    cap: usize,
    /// Leaf blocks `[x; cap][y; cap][z; cap]`, NaN-padded.
    coords: Vec<f32>,
    /// Input index per slot (`NONE` for padding).
    ids: Vec<u32>,
    /// Cell of each internal node, `[lo x, lo y, lo z, hi x, hi y, hi z]` (infinite at the
    /// root): the half-spaces of its ancestors' splits.
    cells: Vec<[f32; 6]>,
    /// Tight bounding box of each leaf's points, `[lo x, lo y, lo z, -, hi x, hi y, hi z, -]`.
    leaf_boxes: Vec<[f32; 8]>,
    len: usize,
    /// Bounding box minimum and `1023 / largest extent` (Morton keys of batch queries).
    lo: [f32; 3],
    morton_scale: f32,
}

impl std::fmt::Debug for NnTree {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("NnTree")
            .field("len", &self.len)
            .field("depth", &self.depth)
            .field("cap", &self.cap)
            .finish()
    }
}

#[derive(Clone, Copy, Debug)]
struct Item {
    p: [f32; 3],
    id: u32,
}

/// Partitions `items` for the subtree of breadth-first node `i` with `d` levels below it;
/// `nodes` receives the split of node `i` and of its descendants (written through `out`).
fn build_rec(items: &mut [Item], d: u32, i: usize, par: u32, out: &mut Vec<(usize, Node)>) {
    if d == 0 {
        return;
    }
    let mut lo = [f32::INFINITY; 3];
    let mut hi = [f32::NEG_INFINITY; 3];
    for it in items.iter() {
        for a in 0..3 {
            lo[a] = lo[a].min(it.p[a]);
            hi[a] = hi[a].max(it.p[a]);
        }
    }
    let ext = [hi[0] - lo[0], hi[1] - lo[1], hi[2] - lo[2]];
    let axis = if ext[0] >= ext[1] && ext[0] >= ext[2] {
        0
    } else if ext[1] >= ext[2] {
        1
    } else {
        2
    };
    let mid = items.len() / 2;
    if !items.is_empty() {
        items.select_nth_unstable_by(mid, |a, b| a.p[axis].total_cmp(&b.p[axis]));
    }
    let split = items.get(mid).map_or(0.0, |it| it.p[axis]);
    out.push((
        i,
        Node {
            split,
            axis: axis as u32,
        },
    ));
    let big = items.len() >= 32_768;
    let (il, ir) = items.split_at_mut(mid);
    if par > 0 && big {
        let mut right = Vec::new();
        std::thread::scope(|s| {
            s.spawn(|| build_rec(ir, d - 1, 2 * i + 1, par - 1, &mut right));
            build_rec(il, d - 1, 2 * i, par - 1, out);
        });
        out.extend(right);
    } else {
        build_rec(il, d - 1, 2 * i, 0, out);
        build_rec(ir, d - 1, 2 * i + 1, 0, out);
    }
}

/// Point ranges of the `2^d` leaves under a node holding `n` points starting at `lo`.
fn leaf_ranges(lo: usize, n: usize, d: u32, out: &mut Vec<(usize, usize)>) {
    if d == 0 {
        out.push((lo, lo + n));
        return;
    }
    let mid = n / 2;
    leaf_ranges(lo, mid, d - 1, out);
    leaf_ranges(lo + mid, n - mid, d - 1, out);
}

#[inline(always)]
fn d2_of(x: f32, y: f32, z: f32, q: &[f32; 3]) -> f32 {
    let dx = x - q[0];
    let dy = y - q[1];
    let dz = z - q[2];
    dx * dx + dy * dy + dz * dz
}

/// Lower bound of the `f32` squared distance to any point of a cell whose per-axis squared
/// offsets from the query are `off` (same operation order as [`d2_of`], so it is exact).
#[inline(always)]
fn box_d2(off: &[f32; 3]) -> f32 {
    off[0] + off[1] + off[2]
}

/// The `K` best candidates so far, sorted by (d2, id); empty entries have `slot == NONE`,
/// `id == NONE` and the search bound as `d2`.
#[derive(Clone, Copy, Debug)]
struct Best<const K: usize> {
    d2: [f32; K],
    slot: [u32; K],
    id: [u32; K],
}

impl<const K: usize> Best<K> {
    #[inline(always)]
    fn offer(&mut self, d2: f32, slot: u32, id: u32) {
        // Caller checked d2 <= self.d2[K - 1].
        if d2 == self.d2[K - 1] && id >= self.id[K - 1] {
            return;
        }
        let mut j = K - 1;
        while j > 0 && (d2 < self.d2[j - 1] || (d2 == self.d2[j - 1] && id < self.id[j - 1])) {
            self.d2[j] = self.d2[j - 1];
            self.slot[j] = self.slot[j - 1];
            self.id[j] = self.id[j - 1];
            j -= 1;
        }
        self.d2[j] = d2;
        self.slot[j] = slot;
        self.id[j] = id;
    }
}

/// Stack entry of the search: breadth-first node and its cell offsets and bound.
#[derive(Clone, Copy, Debug, Default)]
struct Entry {
    node: u32,
    off: [f32; 3],
    bound: f32,
}

impl NnTree {
    /// Builds the tree over the finite points of `points` (2 threads for large inputs).
    pub fn build(points: &[Point3<f32>]) -> Self {
        Self::build_with_leaf(points, LEAF)
    }

    /// Builds the tree with leaves of at most `leaf` points (at least 1; see [`LEAF`],
    /// [`BATCH_LEAF`]). Answers do not depend on the leaf size.
    pub fn build_with_leaf(points: &[Point3<f32>], leaf: usize) -> Self {
        let items: Vec<Item> = points
            .iter()
            .enumerate()
            .filter(|(_, p)| p.x.is_finite() && p.y.is_finite() && p.z.is_finite())
            .map(|(i, p)| Item {
                p: [p.x, p.y, p.z],
                id: i as u32,
            })
            .collect();
        Self::from_items(items, leaf.max(1))
    }

    fn from_items(mut items: Vec<Item>, leaf: usize) -> Self {
        let n = items.len();
        let mut depth = 0u32;
        while n.div_ceil(1usize << depth) > leaf {
            depth += 1;
        }
        let leaves = 1usize << depth;
        let cap = n.div_ceil(leaves).max(1).next_multiple_of(4);
        let mut nodes = vec![Node::default(); leaves];
        let par = u32::from(std::thread::available_parallelism().map_or(1, |p| p.get()) > 1);
        let mut written = Vec::with_capacity(leaves);
        build_rec(&mut items, depth, 1, par, &mut written);
        for (i, nd) in written {
            nodes[i] = nd;
        }
        let mut cells = vec![[0.0f32; 6]; leaves.max(2)];
        cells[1] = [
            f32::NEG_INFINITY,
            f32::NEG_INFINITY,
            f32::NEG_INFINITY,
            f32::INFINITY,
            f32::INFINITY,
            f32::INFINITY,
        ];
        for i in 1..leaves / 2 {
            let Node { split, axis } = nodes[i];
            let a = axis as usize;
            let mut l = cells[i];
            let mut r = l;
            l[a + 3] = split;
            r[a] = split;
            cells[2 * i] = l;
            cells[2 * i + 1] = r;
        }
        let mut lo = [f32::INFINITY; 3];
        let mut hi = [f32::NEG_INFINITY; 3];
        for it in &items {
            for a in 0..3 {
                lo[a] = lo[a].min(it.p[a]);
                hi[a] = hi[a].max(it.p[a]);
            }
        }
        let ext = (0..3).map(|a| hi[a] - lo[a]).fold(0.0f32, f32::max);
        let morton_scale = if ext > 0.0 && ext.is_finite() {
            1023.0 / ext
        } else {
            0.0
        };
        let mut ranges = Vec::with_capacity(leaves);
        leaf_ranges(0, n, depth, &mut ranges);
        let mut coords = vec![f32::NAN; leaves * 3 * cap];
        let mut ids = vec![NONE; leaves * cap];
        let mut leaf_boxes = vec![[0.0f32; 8]; leaves];
        for (k, &(lo, hi)) in ranges.iter().enumerate() {
            let leaf = &mut items[lo..hi];
            leaf.sort_unstable_by_key(|it| it.id);
            let bx = &mut leaf_boxes[k];
            for a in 0..3 {
                bx[a] = leaf.iter().fold(f32::INFINITY, |m, it| m.min(it.p[a]));
                bx[a + 4] = leaf.iter().fold(f32::NEG_INFINITY, |m, it| m.max(it.p[a]));
            }
            let block = &mut coords[k * 3 * cap..(k + 1) * 3 * cap];
            for (j, it) in leaf.iter().enumerate() {
                block[j] = it.p[0];
                block[cap + j] = it.p[1];
                block[2 * cap + j] = it.p[2];
                ids[k * cap + j] = it.id;
            }
        }
        NnTree {
            nodes,
            depth,
            cap,
            coords,
            ids,
            cells,
            leaf_boxes,
            len: n,
            lo,
            morton_scale,
        }
    }

    /// Number of (finite) points in the tree.
    pub fn len(&self) -> usize {
        self.len
    }
    pub fn is_empty(&self) -> bool {
        self.len == 0
    }

    /// Bytes of heap memory held.
    pub fn heap_bytes(&self) -> usize {
        self.nodes.len() * std::mem::size_of::<Node>()
            + self.coords.len() * 4
            + self.ids.len() * 4
            + self.cells.len() * 24
            + self.leaf_boxes.len() * 32
    }

    #[inline]
    fn id_index(&self, slot: u32) -> usize {
        let s = slot as usize;
        let b = 3 * self.cap;
        (s / b) * self.cap + s % b
    }

    /// Input index of a slot returned by a search.
    #[inline]
    pub fn id(&self, slot: u32) -> u32 {
        self.ids[self.id_index(slot)]
    }

    /// Coordinates of a slot returned by a search.
    #[inline]
    pub fn point(&self, slot: u32) -> [f32; 3] {
        let s = slot as usize;
        [
            self.coords[s],
            self.coords[s + self.cap],
            self.coords[s + 2 * self.cap],
        ]
    }

    /// `f32` squared distance of a slot to `q` (the expression the searches use).
    #[inline]
    pub fn dist2(&self, slot: u32, q: &[f32; 3]) -> f32 {
        let p = self.point(slot);
        d2_of(p[0], p[1], p[2], q)
    }

    /// Whether `slot` denotes a point of this tree.
    pub fn is_slot(&self, slot: u32) -> bool {
        let s = slot as usize;
        slot != NONE
            && s < self.coords.len()
            && s % (3 * self.cap) < self.cap
            && self.ids[self.id_index(slot)] != NONE
    }

    /// Nearest point: `(input index, distance_m)`; `None` on an empty tree.
    pub fn nearest(&self, q: &Point3<f32>) -> Option<(usize, f32)> {
        self.nearest_sq(&[q.x, q.y, q.z])
            .map(|(i, d2)| (i as usize, d2.sqrt()))
    }

    /// Nearest point `(input index, f32 squared distance)`; `None` on an empty tree.
    pub fn nearest_sq(&self, q: &[f32; 3]) -> Option<(u32, f32)> {
        let c = self.nearest_slot(q, f32::INFINITY, NONE)?;
        Some((self.id(c.slot), c.d2))
    }

    /// Nearest points of many queries, `(input index, f32 squared distance)` each (`None` on an
    /// empty tree), written to `out` in query order, on `threads` workers (0 = all cores).
    /// Exactly the answers of [`Self::nearest_sq`] per query, for any thread count.
    ///
    /// Faster than one [`Self::nearest_sq`] per query on spatially coherent query sets (e.g. a
    /// moved copy of a cloud): the queries are searched in Morton (Z-curve) order over the
    /// tree's bounding box (a radix sort, part of the call; results are put back in query
    /// order), and each search is warm-started from the previous answer's leaf: that leaf's
    /// best point bounds the answer's distance from above, and the search starts at the
    /// deepest ancestor of that leaf whose cell provably holds every point within that bound.
    pub fn nearest_batch(
        &self,
        queries: &[Point3<f32>],
        out: &mut Vec<Option<(u32, f32)>>,
        threads: usize,
    ) {
        out.clear();
        out.resize(queries.len(), None);
        if self.len == 0 || queries.is_empty() {
            return;
        }
        let order = self.morton_order(queries);
        // Gathered once (independent loads), not inside the dependent search loop.
        let sorted_q: Vec<[f32; 3]> = order
            .iter()
            .map(|&i| {
                let p = queries[i as usize];
                [p.x, p.y, p.z]
            })
            .collect();
        let threads = if threads == 0 {
            std::thread::available_parallelism().map_or(1, |n| n.get())
        } else {
            threads
        };
        let mut sorted = vec![None; queries.len()];
        let chunk_run = |_: &(), k: usize, res: &mut [Option<(u32, f32)>], ab: &Abandon| {
            let qs = &sorted_q[k * BATCH_CHUNK..k * BATCH_CHUNK + res.len()];
            self.batch_run(qs, res, ab).then_some(())
        };
        with_pool(&mut sorted, BATCH_CHUNK, threads, chunk_run, |run| run(()));
        for (&i, r) in order.iter().zip(&sorted) {
            out[i as usize] = *r;
        }
    }

    /// Answers the queries `qs` (in Morton order) into `res`, each search warm-started from
    /// the previous answer's leaf (see [`Self::nearest_batch`]).
    /// Returns false if abandoned (another worker answered this chunk, see `super::pool`).
    fn batch_run(&self, qs: &[[f32; 3]], res: &mut [Option<(u32, f32)>], ab: &Abandon) -> bool {
        let first_leaf = 1usize << self.depth;
        let mut hint_leaf = None;
        let mut stack = [Entry::default(); 32];
        for (j, (q, r)) in qs.iter().zip(res.iter_mut()).enumerate() {
            if j % 256 == 0 && ab.now() {
                return false;
            }
            let mut best = (
                Cand {
                    d2: f32::INFINITY,
                    slot: NONE,
                },
                NONE,
            );
            let mut start = 1;
            if let Some(k) = hint_leaf {
                self.scan_leaf(k, q, &mut best);
                start = self.start_node(first_leaf + k, q, best.0.d2);
            }
            let (c, id) = self.nearest_from::<true>(q, best, start, hint_leaf, &mut stack);
            if c.slot == NONE {
                *r = None;
            } else {
                *r = Some((id, c.d2));
                hint_leaf = Some(self.leaf_of(c.slot));
            }
        }
        true
    }

    /// The leaf (0-based) whose block holds `slot`.
    #[inline]
    fn leaf_of(&self, slot: u32) -> usize {
        slot as usize / (3 * self.cap)
    }

    /// Deepest ancestor of breadth-first node `node` (a leaf: `2^depth + k`) whose cell
    /// contains `q` with `f32` squared gaps to all its bounding planes above `u`: every point
    /// outside that cell is farther than `u` (rounding is monotonic), so all points within `u`
    /// (ties included) lie in its subtree. The root when there is none (e.g. `u` infinite).
    #[inline]
    fn start_node(&self, node: usize, q: &[f32; 3], u: f32) -> usize {
        let mut node = node >> 1;
        while node > 1 {
            let c = &self.cells[node];
            let ok = |a: usize| {
                let dl = q[a] - c[a];
                let dh = c[a + 3] - q[a];
                (dl > 0.0) & (dh > 0.0) & (dl * dl > u) & (dh * dh > u)
            };
            let inside = ok(0) & ok(1) & ok(2);
            if inside {
                break;
            }
            node >>= 1;
        }
        node.max(1)
    }

    /// Query indices in Morton order of their cells (10 bits per axis over the tree's bounding
    /// cube; stable LSD radix sort, so deterministic).
    fn morton_order(&self, queries: &[Point3<f32>]) -> Vec<u32> {
        let lo = self.lo;
        let scale = self.morton_scale;
        let spread = |v: f32| -> u32 {
            // 10 bits -> every third bit of 30 (NaN -> 0).
            let mut x = v.clamp(0.0, 1023.0) as u32;
            x = (x | (x << 16)) & 0x0300_00FF;
            x = (x | (x << 8)) & 0x0300_F00F;
            x = (x | (x << 4)) & 0x030C_30C3;
            (x | (x << 2)) & 0x0924_9249
        };
        let keys: Vec<u32> = queries
            .iter()
            .map(|p| {
                (spread((p.x - lo[0]) * scale) << 2)
                    | (spread((p.y - lo[1]) * scale) << 1)
                    | spread((p.z - lo[2]) * scale)
            })
            .collect();
        let mut idx: Vec<u32> = (0..queries.len() as u32).collect();
        let mut tmp = vec![0u32; idx.len()];
        for pass in 0..3 {
            let shift = 10 * pass;
            let mut count = [0u32; 1025];
            for &k in &keys {
                count[((k >> shift) & 1023) as usize + 1] += 1;
            }
            for b in 0..1024 {
                count[b + 1] += count[b];
            }
            for &i in &idx {
                let b = ((keys[i as usize] >> shift) & 1023) as usize;
                tmp[count[b] as usize] = i;
                count[b] += 1;
            }
            std::mem::swap(&mut idx, &mut tmp);
        }
        idx
    }

    /// Nearest point within `bound2` (inclusive, f32 squared distance), as a slot. A valid
    /// `hint` slot (any point, e.g. the previous answer) only speeds the search up.
    pub fn nearest_slot(&self, q: &[f32; 3], bound2: f32, hint: u32) -> Option<Cand> {
        if self.len == 0 {
            return None;
        }
        let mut best = (
            Cand {
                d2: bound2,
                slot: NONE,
            },
            NONE,
        );
        if self.is_slot(hint) {
            let d2 = self.dist2(hint, q);
            if d2 <= bound2 {
                best = (Cand { d2, slot: hint }, self.id(hint));
            }
        }
        let (c, _) = self.nearest_from::<false>(q, best, 1, None, &mut [Entry::default(); 32]);
        (c.slot != NONE).then_some(c)
    }

    /// Scans leaf `k` for a point better than `best` (`(candidate, input index)`, ties by input
    /// index).
    #[inline(always)]
    fn scan_leaf(&self, k: usize, q: &[f32; 3], best: &mut (Cand, u32)) {
        let cap = self.cap;
        let base = k * 3 * cap;
        let block = &self.coords[base..base + 3 * cap];
        let (m, first) = leaf_min_at(block, cap, q);
        if m <= best.0.d2 {
            // This leaf improves (or ties) the best: its first minimum has the lowest input
            // index within the leaf (leaves are sorted by index). `first` is that position
            // unless no distance is below infinity (then found by a scan, if there is one).
            let j = if m < f32::INFINITY {
                first
            } else {
                let (xs, rest) = block.split_at(cap);
                let (ys, zs) = rest.split_at(cap);
                match (0..cap).find(|&j| d2_of(xs[j], ys[j], zs[j], q) == m) {
                    Some(j) => j,
                    None => return,
                }
            };
            let id = self.ids[k * cap + j];
            if m < best.0.d2 || id < best.1 {
                *best = (
                    Cand {
                        d2: m,
                        slot: (base + j) as u32,
                    },
                    id,
                );
            }
        }
    }

    /// Exact nearest point under node `start` (whose subtree must hold the answer) given a
    /// starting candidate `best` (a real point and its input index, or `NONE` and the search
    /// bound); leaf `done`, if any, is already accounted for in `best`.
    #[inline(always)]
    fn nearest_from<const BOXES: bool>(
        &self,
        q: &[f32; 3],
        mut best: (Cand, u32),
        start: usize,
        done: Option<usize>,
        stack: &mut [Entry; 32],
    ) -> (Cand, u32) {
        let q4 = [q[0], q[1], q[2], 0.0];
        self.search(q, best.0.d2, start, stack, |k, r2: &mut f32| {
            if Some(k) != done && (!BOXES || leaf_box_lb(&self.leaf_boxes[k], &q4) <= *r2) {
                self.scan_leaf(k, q, &mut best);
                *r2 = best.0.d2;
            }
        });
        best
    }

    /// The `K` nearest points within `bound2` (inclusive, f32 squared distance), nearest first,
    /// ties by input index; missing ones have `slot == NONE` and `d2 == bound2`. A smaller
    /// `bound2` only speeds the search up as long as it is at least the `K`-th nearest squared
    /// distance (e.g. the largest distance to `K` known points).
    pub fn nearest_k_slots<const K: usize>(&self, q: &[f32; 3], bound2: f32) -> [Cand; K] {
        self.nearest_k_slots_near::<K>(q, bound2, NONE)
    }

    /// [`Self::nearest_k_slots`] warm-started from the leaf of `hint` (any slot near `q`, e.g.
    /// one found by an earlier search nearby; `NONE` or an invalid slot: from the root): the
    /// search starts at the deepest ancestor of that leaf whose cell contains `q` with `f32`
    /// squared gaps to all its planes above `bound2`, so every point within `bound2` (ties
    /// included) lies in its subtree (as in [`Self::nearest_batch`]), and a leaf whose tight
    /// point box is farther than the current `K`-th distance is not scanned. Same answer.
    pub fn nearest_k_slots_near<const K: usize>(
        &self,
        q: &[f32; 3],
        bound2: f32,
        hint: u32,
    ) -> [Cand; K] {
        let mut b = Best::<K> {
            d2: [bound2; K],
            slot: [NONE; K],
            id: [NONE; K],
        };
        if self.len > 0 && K > 0 {
            let cap = self.cap;
            let start = if self.is_slot(hint) && bound2.is_finite() {
                self.start_node((1usize << self.depth) + self.leaf_of(hint), q, bound2)
            } else {
                1
            };
            let q4 = [q[0], q[1], q[2], 0.0];
            self.search(
                q,
                bound2,
                start,
                &mut [Entry::default(); 32],
                |k, r2: &mut f32| {
                    if leaf_box_lb(&self.leaf_boxes[k], &q4) > *r2 {
                        return;
                    }
                    let base = k * 3 * cap;
                    let block = &self.coords[base..base + 3 * cap];
                    let (xs, rest) = block.split_at(cap);
                    let (ys, zs) = rest.split_at(cap);
                    let ids = &self.ids[k * cap..(k + 1) * cap];
                    for (c, ((x4, y4), z4)) in xs
                        .chunks_exact(4)
                        .zip(ys.chunks_exact(4))
                        .zip(zs.chunks_exact(4))
                        .enumerate()
                    {
                        let d: [f32; 4] = std::array::from_fn(|l| d2_of(x4[l], y4[l], z4[l], q));
                        let w = b.d2[K - 1];
                        let any = (d[0] <= w) | (d[1] <= w) | (d[2] <= w) | (d[3] <= w);
                        if any {
                            for (l, &dl) in d.iter().enumerate() {
                                if dl <= b.d2[K - 1] {
                                    let j = 4 * c + l;
                                    b.offer(dl, (base + j) as u32, ids[j]);
                                }
                            }
                        }
                    }
                    *r2 = b.d2[K - 1];
                },
            );
        }
        std::array::from_fn(|j| Cand {
            d2: b.d2[j],
            slot: b.slot[j],
        })
    }

    /// Depth-first traversal of the leaves under node `start` (whose cell must contain `q`)
    /// whose cells may hold a point within the pruning bound `r2` (inclusive);
    /// `leaf(k, &mut r2)` scans leaf `k` and may lower `r2`.
    #[inline(always)]
    fn search(
        &self,
        q: &[f32; 3],
        mut r2: f32,
        start: usize,
        stack: &mut [Entry; 32],
        mut leaf: impl FnMut(usize, &mut f32),
    ) {
        let first_leaf = 1usize << self.depth;
        // Internal nodes only (`nodes.len() == first_leaf`), so `nodes.get(i)` is the
        // internal-node test and the bounds check in one.
        let nodes = &self.nodes[..first_leaf.min(self.nodes.len())];
        let q4 = [q[0], q[1], q[2], 0.0];
        // At most one pending sibling per level (depth <= 28 for u32 indices), so `sp < 32`
        // and the `& 31` masks only spare the bounds checks.
        let mut sp = 0usize;
        let mut cur = Entry {
            node: start as u32,
            off: [0.0; 3],
            bound: 0.0,
        };
        loop {
            let mut i = cur.node as usize;
            let off = cur.off;
            while let Some(&n) = nodes.get(i) {
                // `axis < 3`: the masks only spare the bounds checks (`& 3` on the padded
                // query, `% 3` on the offsets; measured with fewer instructions and
                // mispredictions than `% 3` alone).
                let a = n.axis as usize & 3;
                let diff = q4[a] - n.split;
                let left = i << 1;
                let go_right = usize::from(diff >= 0.0);
                let near = left | go_right;
                let far = near ^ 1;
                let mut foff = off;
                foff[a % 3] = diff * diff;
                let b = box_d2(&foff);
                // Branch-free push: the entry is written always and kept only if it may hold
                // a point within the bound (the descent direction and this test are the
                // unpredictable branches of a k-d search).
                stack[sp & 31] = Entry {
                    node: far as u32,
                    off: foff,
                    bound: b,
                };
                // `sp < 32` (see above): no overflow check needed.
                sp = sp.wrapping_add(usize::from(b <= r2));
                i = near;
            }
            leaf(i.wrapping_sub(first_leaf), &mut r2);
            loop {
                if sp == 0 {
                    return;
                }
                sp -= 1;
                cur = stack[sp & 31];
                if cur.bound <= r2 {
                    break;
                }
            }
        }
    }
}

/// Lower bound of the `f32` squared distance from `q` to any point in the box `b`
/// (`[lo; 3], -, [hi; 3], -`): the same expression as [`d2_of`] on per-axis gaps that are at
/// most the point's (rounding is monotonic), so it never exceeds a point's distance.
#[inline(always)]
fn leaf_box_lb(b: &[f32; 8], q: &[f32; 4]) -> f32 {
    let g: [f32; 4] = std::array::from_fn(|a| {
        let g = (b[a] - q[a]).max(q[a] - b[a + 4]);
        let g = if g > 0.0 { g } else { 0.0 };
        g * g
    });
    g[0] + g[1] + g[2]
}

/// Minimum `f32` squared distance from `q` over one leaf block (NaN padding never wins) and
/// the first position attaining it (meaningful when the minimum is below infinity): each lane
/// keeps the chunk of its first minimum, branch-free, so no second pass over the leaf.
#[inline(always)]
fn leaf_min_at(block: &[f32], cap: usize, q: &[f32; 3]) -> (f32, usize) {
    let (xs, rest) = block.split_at(cap);
    let (ys, zs) = rest.split_at(cap);
    let mut m = [f32::INFINITY; 4];
    let mut at = [0u32; 4];
    for (c, ((x4, y4), z4)) in xs
        .chunks_exact(4)
        .zip(ys.chunks_exact(4))
        .zip(zs.chunks_exact(4))
        .enumerate()
    {
        for l in 0..4 {
            let d = d2_of(x4[l], y4[l], z4[l], q);
            let lt = d < m[l];
            m[l] = if lt { d } else { m[l] };
            at[l] = if lt { c as u32 } else { at[l] };
        }
    }
    let a = if m[1] < m[0] { m[1] } else { m[0] };
    let b = if m[3] < m[2] { m[3] } else { m[2] };
    let min = if b < a { b } else { a };
    // Lanes not at the minimum give all ones (bitwise, no branches).
    let j: [u32; 4] =
        std::array::from_fn(|l| (4 * at[l] + l as u32) | (u32::from(m[l] == min).wrapping_sub(1)));
    (min, j[0].min(j[1]).min(j[2].min(j[3])) as usize)
}
