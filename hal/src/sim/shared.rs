//! Live state shared between the simulated devices: the true joint angles (written by `SimArm`,
//! read by the camera and the marker detector) and the UGV pose (written by `SimUgv`).
//!
//! Each value is a seqlock over `AtomicU64` words: one writer (the owning device), wait-free
//! writes, lock-free reads that retry only while a write is in flight (a few ns). No mutex, no
//! allocation, no `unsafe`.

use nalgebra::{Isometry3, Translation3, UnitQuaternion, Vector3};
use std::sync::atomic::{fence, AtomicU64, Ordering};

/// `N` f64 values published atomically as a group. Single writer.
#[derive(Debug)]
pub struct SeqCell<const N: usize> {
    seq: AtomicU64,
    vals: [AtomicU64; N],
}

impl<const N: usize> SeqCell<N> {
    pub fn new(v: [f64; N]) -> Self {
        SeqCell {
            seq: AtomicU64::new(0),
            vals: std::array::from_fn(|i| AtomicU64::new(v[i].to_bits())),
        }
    }

    /// Publishes `v` (call from one thread only).
    pub fn write(&self, v: [f64; N]) {
        let s = self.seq.load(Ordering::Relaxed);
        self.seq.store(s.wrapping_add(1), Ordering::Relaxed);
        fence(Ordering::Release);
        for (a, x) in self.vals.iter().zip(v.iter()) {
            a.store(x.to_bits(), Ordering::Relaxed);
        }
        self.seq.store(s.wrapping_add(2), Ordering::Release);
    }

    /// A consistent snapshot.
    pub fn read(&self) -> [f64; N] {
        loop {
            let s1 = self.seq.load(Ordering::Acquire);
            if s1 & 1 == 1 {
                std::hint::spin_loop();
                continue;
            }
            let v: [f64; N] =
                std::array::from_fn(|i| f64::from_bits(self.vals[i].load(Ordering::Relaxed)));
            fence(Ordering::Acquire);
            if self.seq.load(Ordering::Relaxed) == s1 {
                return v;
            }
        }
    }
}

/// State shared by the devices of one simulated rig.
#[derive(Debug)]
pub struct SimShared {
    /// True joint angles, rad.
    pub q_rad: SeqCell<6>,
    /// UGV pose in `{G}`: x, y, yaw.
    pub ugv_xy_yaw: SeqCell<3>,
}

impl SimShared {
    pub fn new(q: [f64; 6], ugv: [f64; 3]) -> Self {
        SimShared {
            q_rad: SeqCell::new(q),
            ugv_xy_yaw: SeqCell::new(ugv),
        }
    }

    /// `T_G_U` from the current UGV pose.
    pub fn t_g_u(&self) -> Isometry3<f64> {
        let [x, y, yaw] = self.ugv_xy_yaw.read();
        Isometry3::from_parts(
            Translation3::new(x, y, 0.0),
            UnitQuaternion::from_axis_angle(&Vector3::z_axis(), yaw),
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::sync::Arc;

    #[test]
    fn seqcell_snapshots_are_consistent_under_concurrent_writes() {
        let c = Arc::new(SeqCell::<4>::new([0.0; 4]));
        let w = c.clone();
        let h = std::thread::spawn(move || {
            for i in 1..20000 {
                let x = i as f64;
                w.write([x, x, x, x]);
            }
        });
        for _ in 0..20000 {
            let v = c.read();
            assert!(v.iter().all(|x| *x == v[0]), "torn read {v:?}");
        }
        h.join().unwrap();
        assert_eq!(c.read(), [19999.0; 4]);
    }
}
