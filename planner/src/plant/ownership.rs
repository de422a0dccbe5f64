//! Leaf ownership against a neighbouring plant's stem (not in the thesis; extends §3.12).
//!
//! The thesis segmented one plant on a lab stand. In the greenhouse (§2: platforms 0.35 m wide
//! with plant slots on *both* sides) the plant across the platform stands a string spacing
//! behind the target (+y of `{P_i}`, the robot is on the −y side, §1), and its leaves reach into
//! the target's box ROI. Truth-wise they are leaves, but not of this plant: counted, each is one
//! node and one leaf too many.
//!
//! A leaf cluster that does not attach to the target's stem is given to the neighbour when two
//! independent cues agree:
//! 1. **nearest stem**: its member nearest the neighbour's stem line (vertical through
//!    `neighbour_xy`) is nearer than its member nearest the target's stem axis — a leaf hangs on
//!    a petiole from its own stem, so its near edge faces its owner;
//! 2. **droop**: the blade slopes down away from its own stem (petioles rise, blades droop and
//!    curl under their weight): the radial slope `dz/dr` of a least-squares plane through the
//!    cluster, `r` measured outwards from the neighbour's stem, is steeper downwards than the
//!    same slope measured outwards from the target's axis.
//!
//! Either cue alone misjudges leaves in the gap between the two plants (a target leaf pointing
//! backwards ends nearer the neighbour's stem; a neighbour leaf turned sideways droops along
//! neither direction); requiring both keeps every doubtful leaf with the target.
//!
//! A third, stronger cue needs no near edge ([`OwnershipCues::opposed_droop`]): a blade that
//! falls away from the neighbour's stem *and* rises away from the target's hangs from behind
//! (a target leaf droops away from its own stem wherever it points). It also judges clusters
//! that reach within the target's attachment distance, but none touching a petiole.

use nalgebra::Point3;

/// The two cues of the module docs for one leaf cluster against one neighbouring stem.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct OwnershipCues {
    /// Horizontal distance of the member nearest the target's stem axis, m.
    pub d_own_m: f64,
    /// Horizontal distance of the member nearest the neighbour's stem line, m.
    pub d_neighbour_m: f64,
    /// Radial slope `dz/dr` of the cluster's plane, `r` outwards from the target's axis.
    pub slope_own: f64,
    /// The same, `r` outwards from the neighbour's stem.
    pub slope_neighbour: f64,
}

impl OwnershipCues {
    /// Cue 1 and cue 2 together (an unattached leaf, module docs).
    pub fn near_edge_and_droop(&self) -> bool {
        self.d_neighbour_m < self.d_own_m && self.slope_neighbour < self.slope_own
    }

    /// Opposed droop: the blade falls away from the neighbour's stem *and* rises away from the
    /// target's axis, i.e. it hangs from behind towards the target. A target leaf droops away
    /// from its own stem wherever it points, so this holds even for a neighbour leaf that
    /// reaches past the target's stem (near edge nearer ours, within the `Organs` rule's
    /// attachment distance); only a member within `clear_m` of our axis (the stem's own
    /// shell, `r_pet_l`) keeps it ours. On the simulated rows (3 seeds, 24 plants) it held
    /// for 25 of the 40 neighbour clusters the two-cue rule left and for none of 247 own ones.
    pub fn opposed_droop(&self, clear_m: f64) -> bool {
        self.d_own_m > clear_m && self.slope_own > 0.0 && self.slope_neighbour < 0.0
    }

    /// Steeper droop: the blade falls away from the neighbour's stem more steeply than away
    /// from the target's axis, by more than `margin` in radial slope (`dz/dr`), and no member
    /// lies within `clear_m` of our axis. Cue 2 without the near-edge cue, made strict by the
    /// margin: a blade hanging over the gap from behind slopes down towards us (measured on the
    /// simulated rows, groups of seeds 1-10 past our stem towards the neighbour: at 0.2 it held
    /// for 23 of 60 neighbour nodes left by the other rules and 5 of 245 own; held-out seeds
    /// 11-20: 21 of 60 and 1 of 277). A blade in front of the target slopes alike from both.
    pub fn steeper_droop(&self, margin: f64, clear_m: f64) -> bool {
        self.d_own_m > clear_m && self.slope_neighbour < self.slope_own - margin
    }
}

/// [`OwnershipCues`] of the leaf cluster `members` (indices into `pts`, `{P_i}`) against the
/// neighbour whose stem is the vertical line through `neighbour_xy` (`{P_i}` x/y, metres), the
/// target's stem axis passing through `own_axis(z)` at height `z`. Non-finite members are
/// ignored; `None` (the cluster stays with the target) without a well-posed plane fit (fewer
/// than 3 points, all on one vertical line, or no horizontal spread).
pub fn ownership_cues(
    pts: &[Point3<f32>],
    members: &[usize],
    own_axis: impl Fn(f64) -> (f64, f64),
    neighbour_xy: [f64; 2],
) -> Option<OwnershipCues> {
    let [nx, ny] = neighbour_xy;
    let (mut d_own, mut d_nb) = (f64::INFINITY, f64::INFINITY);
    let mut n = 0.0;
    let mut c = [0.0f64; 3];
    for &i in members {
        let p = pts[i];
        let (x, y, z) = (p.x as f64, p.y as f64, p.z as f64);
        if !(x.is_finite() && y.is_finite() && z.is_finite()) {
            continue;
        }
        let (ox, oy) = own_axis(z);
        d_own = d_own.min((x - ox).hypot(y - oy));
        d_nb = d_nb.min((x - nx).hypot(y - ny));
        n += 1.0;
        c[0] += x;
        c[1] += y;
        c[2] += z;
    }
    if n < 3.0 {
        return None;
    }
    let c = [c[0] / n, c[1] / n, c[2] / n];
    // Least-squares plane z = c_z + bx (x - c_x) + by (y - c_y) (normal equations, centred).
    let (mut sxx, mut syy, mut sxy, mut sxz, mut syz) = (0.0, 0.0, 0.0, 0.0, 0.0);
    for &i in members {
        let p = pts[i];
        let (x, y, z) = (p.x as f64 - c[0], p.y as f64 - c[1], p.z as f64 - c[2]);
        if !(x.is_finite() && y.is_finite() && z.is_finite()) {
            continue;
        }
        sxx += x * x;
        syy += y * y;
        sxy += x * y;
        sxz += x * z;
        syz += y * z;
    }
    let det = sxx * syy - sxy * sxy;
    if det.is_nan() || det <= 1e-12 * (sxx + syy).powi(2) {
        return None;
    }
    let bx = (syy * sxz - sxy * syz) / det;
    let by = (sxx * syz - sxy * sxz) / det;
    let radial_slope = |sx: f64, sy: f64| -> Option<f64> {
        let (dx, dy) = (c[0] - sx, c[1] - sy);
        let l = dx.hypot(dy);
        (l > 1e-9).then(|| (bx * dx + by * dy) / l)
    };
    let (ox, oy) = own_axis(c[2]);
    Some(OwnershipCues {
        d_own_m: d_own,
        d_neighbour_m: d_nb,
        slope_own: radial_slope(ox, oy)?,
        slope_neighbour: radial_slope(nx, ny)?,
    })
}

/// Whether the (unattached) leaf cluster `members` belongs to the neighbour by both cues of the
/// module docs ([`OwnershipCues::near_edge_and_droop`]).
pub fn is_neighbours_leaf(
    pts: &[Point3<f32>],
    members: &[usize],
    own_axis: impl Fn(f64) -> (f64, f64),
    neighbour_xy: [f64; 2],
) -> bool {
    ownership_cues(pts, members, own_axis, neighbour_xy).is_some_and(|c| c.near_edge_and_droop())
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A drooping disc of points: centre `(cx, cy, cz)`, radius `r`, sloping down by `slope`
    /// along the horizontal unit direction `(ux, uy)`.
    fn blade(
        cx: f64,
        cy: f64,
        cz: f64,
        r: f64,
        (ux, uy): (f64, f64),
        slope: f64,
    ) -> Vec<Point3<f32>> {
        let mut v = Vec::new();
        for i in -10..=10 {
            for j in -10..=10 {
                let (a, b) = (i as f64 / 10.0 * r, j as f64 / 10.0 * r);
                if a.hypot(b) > r {
                    continue;
                }
                let (x, y) = (cx + a, cy + b);
                let t = a * ux + b * uy;
                v.push(Point3::new(x as f32, y as f32, (cz - slope * t) as f32));
            }
        }
        v
    }

    fn judge(pts: &[Point3<f32>]) -> bool {
        let m: Vec<usize> = (0..pts.len()).collect();
        is_neighbours_leaf(pts, &m, |_| (0.0, 0.0), [0.0, 0.2])
    }

    #[test]
    fn a_leaf_drooping_towards_the_target_from_behind_is_the_neighbours() {
        // Near edge 3.5 cm from the neighbour's stem, 8.5 cm from ours; droops towards -y (us).
        assert!(judge(&blade(0.0, 0.125, 0.5, 0.04, (0.0, -1.0), 0.4)));
    }

    #[test]
    fn a_target_leaf_pointing_backwards_stays_even_when_nearer_the_neighbour() {
        // Same place, but drooping towards +y, away from our stem: ours (its petiole is hidden).
        assert!(!judge(&blade(0.0, 0.125, 0.5, 0.04, (0.0, 1.0), 0.4)));
    }

    /// Own leaves (centroid x, y; droop direction) drooping away from our stem at (0, 0), in
    /// front of it and behind it towards the neighbour at (0, 0.2).
    const OWN_LEAVES: [(f64, f64, (f64, f64)); 5] = [
        (0.0, 0.06, (0.0, 1.0)),
        (0.0, 0.125, (0.0, 1.0)),
        (0.1, -0.05, (0.894, -0.447)),
        (-0.08, 0.0, (-1.0, 0.0)),
        (0.0, -0.08, (0.0, -1.0)),
    ];

    fn cues(pts: &[Point3<f32>]) -> Option<OwnershipCues> {
        let m: Vec<usize> = (0..pts.len()).collect();
        ownership_cues(pts, &m, |_| (0.0, 0.0), [0.0, 0.2])
    }

    #[test]
    fn a_leaf_nearer_the_target_fails_the_near_edge_cue() {
        assert!(!judge(&blade(0.0, 0.06, 0.5, 0.03, (0.0, -1.0), 0.4)));
        assert!(!judge(&blade(0.1, -0.05, 0.5, 0.03, (1.0, 0.0), 0.4)));
    }

    #[test]
    fn opposed_droop_takes_a_leaf_hanging_from_behind_past_our_stem() {
        // Near edge 3 cm from our stem, drooping towards -y (towards us, away from the
        // neighbour): it hangs from behind.
        let c = cues(&blade(0.0, 0.06, 0.5, 0.03, (0.0, -1.0), 0.4)).unwrap();
        assert!(c.slope_own > 0.0 && c.slope_neighbour < 0.0, "{c:?}");
        assert!(c.opposed_droop(0.015));
        // ... but not once it touches our stem's shell.
        assert!(!c.opposed_droop(0.035));
        // Our own leaves droop away from our stem wherever they point: never taken.
        for (cx, cy, u) in OWN_LEAVES {
            let c = cues(&blade(cx, cy, 0.5, 0.03, u, 0.4)).unwrap();
            assert!(!c.opposed_droop(0.015), "({cx}, {cy}) {u:?}: {c:?}");
        }
        // A neighbour leaf turned sideways droops along neither direction: kept.
        let c = cues(&blade(0.1, 0.12, 0.5, 0.03, (1.0, 0.0), 0.4)).unwrap();
        assert!(!(c.slope_own > 0.0 && c.slope_neighbour < 0.0), "{c:?}");
    }

    #[test]
    fn degenerate_clusters_stay_with_the_target() {
        assert!(!judge(&[]));
        let line: Vec<Point3<f32>> = (0..10)
            .map(|k| Point3::new(0.0, 0.15, k as f32 * 0.01))
            .collect();
        assert!(!judge(&line));
        let nan = vec![Point3::new(f32::NAN, 0.15, 0.5); 10];
        assert!(!judge(&nan));
    }

    #[test]
    fn steeper_droop_takes_a_blade_sloping_down_towards_us_more_than_away_from_us() {
        // Beside our stem towards the neighbour (centroid (0.06, 0.07)), sloping down towards
        // -y: from the neighbour's stem it falls away steeply, from ours it barely slopes
        // (it rises a little, so opposed droop would take it too).
        let c = cues(&blade(0.06, 0.07, 0.5, 0.03, (0.0, -1.0), 0.4)).unwrap();
        assert!(c.slope_neighbour < c.slope_own - 0.2, "{c:?}");
        assert!(c.steeper_droop(0.2, 0.015));
        // A steeper margin than the difference, or a member inside our stem's shell: kept.
        assert!(!c.steeper_droop(1.0, 0.015));
        assert!(!c.steeper_droop(0.2, 0.07));
        // Own leaves drooping away from our stem, in front or behind: never taken.
        for (cx, cy, u) in OWN_LEAVES {
            let c = cues(&blade(cx, cy, 0.5, 0.03, u, 0.4)).unwrap();
            assert!(!c.steeper_droop(0.2, 0.015), "({cx}, {cy}) {u:?}: {c:?}");
        }
    }
}
