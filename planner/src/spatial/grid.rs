//! Packed voxel keys on the absolute grid `floor(p / cell)` (ALGORITHMS.md §3.3), shared by the
//! voxel filter and Euclidean clustering, plus a cheap deterministic hasher for them.

use nalgebra::Point3;
use std::hash::{BuildHasherDefault, Hasher};

/// Bits per axis of a packed key (3 x 21 = 63 bits).
pub const AXIS_BITS: u32 = 21;
const AXIS_MASK: u64 = (1 << AXIS_BITS) - 1;

/// `x.floor() as i64`, bit for bit (saturating; NaN -> 0), without the `floor` library call
/// that baseline x86-64 (no SSE4.1) would make for every coordinate.
#[inline(always)]
pub fn floor_i64(x: f64) -> i64 {
    let t = x as i64; // truncates towards zero (saturating)
    if (t as f64) > x {
        t.saturating_sub(1)
    } else {
        t
    }
}

/// Integer voxel coordinates of finite points and their packing into `u64` keys whose order is
/// the lexicographic order of `(x, y, z)` cell indices.
#[derive(Clone, Debug)]
pub struct PackedGrid {
    pub cell_m: f64,
    pub min: [i64; 3],
}

impl PackedGrid {
    /// Cell of `p` (f64 division, so the key does not depend on f32 rounding of the quotient).
    #[inline]
    pub fn cell(p: &Point3<f32>, cell_m: f64) -> [i64; 3] {
        [
            floor_i64(p.x as f64 / cell_m),
            floor_i64(p.y as f64 / cell_m),
            floor_i64(p.z as f64 / cell_m),
        ]
    }

    /// Whether cell `c` is too far out for exact integer indices: [`floor_i64`] saturates near
    /// 2^63, where distinct cells would share an index (the guard, 2^62, is far above any real
    /// cloud).
    #[inline]
    pub fn is_saturated(c: &[i64; 3]) -> bool {
        c.iter().any(|k| k.unsigned_abs() >= 1 << 62)
    }

    /// A grid for the finite points of `points`, or `None` when their cell range does not fit
    /// 21 bits per axis (then callers use a slower general path) or there is no finite point.
    /// One spare cell on each side: [`Self::offset`] by -1..=1 stays in range.
    pub fn fit(points: &[Point3<f32>], cell_m: f64) -> Option<PackedGrid> {
        Self::fit_spare(points, cell_m, 1)
    }

    /// [`Self::fit`] with `spare` (1..=4) spare cells on each side: [`Self::offset`] by
    /// `-spare..=spare` stays in range.
    pub fn fit_spare(points: &[Point3<f32>], cell_m: f64, spare: i64) -> Option<PackedGrid> {
        let spare = spare.clamp(1, 4);
        if !(cell_m > 0.0 && cell_m.is_finite()) {
            return None;
        }
        let mut lo = [i64::MAX; 3];
        let mut hi = [i64::MIN; 3];
        let mut any = false;
        for p in points {
            if !(p.x.is_finite() && p.y.is_finite() && p.z.is_finite()) {
                continue;
            }
            let c = Self::cell(p, cell_m);
            if Self::is_saturated(&c) {
                return None;
            }
            any = true;
            for a in 0..3 {
                lo[a] = lo[a].min(c[a]);
                hi[a] = hi[a].max(c[a]);
            }
        }
        if !any {
            return None;
        }
        // Keep spare cells on each side so that neighbour offsets never under/overflow.
        for a in 0..3 {
            if hi[a].checked_sub(lo[a])? >= (AXIS_MASK as i64) - 2 * spare {
                return None;
            }
            lo[a] = lo[a].checked_sub(spare)?;
        }
        Some(PackedGrid { cell_m, min: lo })
    }

    /// Packed key of integer cell `c` (must be inside the fitted range, +-1).
    #[inline]
    pub fn pack(&self, c: [i64; 3]) -> u64 {
        let x = (c[0] - self.min[0]) as u64;
        let y = (c[1] - self.min[1]) as u64;
        let z = (c[2] - self.min[2]) as u64;
        (x << (2 * AXIS_BITS)) | (y << AXIS_BITS) | z
    }

    /// Packed key of a finite point.
    #[inline]
    pub fn key(&self, p: &Point3<f32>) -> u64 {
        self.pack(Self::cell(p, self.cell_m))
    }

    /// Key of the cell offset by `(dx, dy, dz)` from `key` (offsets within the grid's spare
    /// cells, see [`Self::fit_spare`]).
    #[inline]
    pub fn offset(key: u64, dx: i64, dy: i64, dz: i64) -> u64 {
        let x = ((key >> (2 * AXIS_BITS)) & AXIS_MASK) as i64 + dx;
        let y = ((key >> AXIS_BITS) & AXIS_MASK) as i64 + dy;
        let z = (key & AXIS_MASK) as i64 + dz;
        ((x as u64) << (2 * AXIS_BITS)) | ((y as u64) << AXIS_BITS) | z as u64
    }
}

/// Multiplicative (Fx-style) hasher for `u64` keys: fast and deterministic (no random state).
#[derive(Clone, Copy, Debug, Default)]
pub struct KeyHasher(u64);

impl Hasher for KeyHasher {
    #[inline]
    fn write(&mut self, bytes: &[u8]) {
        for &b in bytes {
            self.0 = (self.0.rotate_left(5) ^ b as u64).wrapping_mul(0x51_7c_c1_b7_27_22_0a_95);
        }
    }
    #[inline]
    fn write_u64(&mut self, k: u64) {
        self.0 = (self.0.rotate_left(5) ^ k).wrapping_mul(0x51_7c_c1_b7_27_22_0a_95);
    }
    #[inline]
    fn finish(&self) -> u64 {
        // Fold the high bits down: hashbrown uses the top 7 bits and the low bits.
        self.0 ^ (self.0 >> 29)
    }
}

/// `HashMap` state for [`KeyHasher`].
pub type KeyHash = BuildHasherDefault<KeyHasher>;

#[cfg(test)]
mod tests {
    use super::floor_i64;

    #[test]
    fn floor_matches_std() {
        let specials = [
            0.0,
            -0.0,
            0.5,
            -0.5,
            1.0,
            -1.0,
            -1.5,
            2.999_999_999,
            -2.000_000_001,
            9.007_199_254_740_993e15,
            -9.007_199_254_740_993e15,
            9.3e18,
            -9.3e18,
            -9.223_372_036_854_776e18, // -2^63
            f64::INFINITY,
            f64::NEG_INFINITY,
            f64::NAN,
            f64::MIN_POSITIVE,
            -f64::MIN_POSITIVE,
        ];
        for x in specials {
            assert_eq!(floor_i64(x), x.floor() as i64, "{x}");
        }
        let mut s = 0x9e37_79b9_7f4a_7c15u64;
        for _ in 0..100_000 {
            s ^= s << 13;
            s ^= s >> 7;
            s ^= s << 17;
            let x = f64::from_bits(s);
            assert_eq!(floor_i64(x), x.floor() as i64, "{x}");
            let y = (s as i64 as f64) * 1e-12;
            assert_eq!(floor_i64(y), y.floor() as i64, "{y}");
        }
    }
}
