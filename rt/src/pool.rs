//! `CloudPool`: N fixed-capacity camera frames made at start-up (ARCHITECTURE.md "Every buffer
//! is made at start-up"). Frames are addressed by a [`FrameHandle`] (a small index) that travels
//! through the bounded queues; whoever holds the handle owns the frame.
//!
//! Storage: each slot is a `Mutex<Cloud>`. The mutex is only a safe way to hand `&mut Cloud`
//! across threads: by the ownership discipline only the current handle holder ever locks a
//! slot, so the lock is never contended, and the **rt thread never locks a slot at all** (it
//! only moves handles). The free list is a crossbeam `ArrayQueue` (bounded, lock-free, no
//! allocation after construction, multi-producer: the camera thread takes frames, and the
//! planner thread and the rt thread both return them). Exhaustion is counted back-pressure:
//! [`CloudPool::try_acquire`] returns `None` and bumps a counter; nothing ever allocates.

use crossbeam::queue::ArrayQueue;
use planner::{Channels, Cloud};
use std::sync::atomic::{AtomicU32, AtomicU64, Ordering};
use std::sync::{Mutex, MutexGuard};

/// Index of a pool frame. Deliberately not `Clone`: a handle is moved, never duplicated.
#[derive(Debug, PartialEq, Eq)]
pub struct FrameHandle(u16, u32);

impl FrameHandle {
    pub fn index(&self) -> usize {
        self.0 as usize
    }

    /// Names this lending of the frame (for [`CloudPool::reclaim`]).
    pub fn ticket(&self) -> FrameTicket {
        FrameTicket {
            index: self.0,
            lending: self.1,
        }
    }
}

/// One lending of a frame: its slot and the slot's lending count when it was taken. Copyable:
/// it gives no access to the frame, only the right to [`CloudPool::reclaim`] that lending.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct FrameTicket {
    index: u16,
    lending: u32,
}

/// The preallocated frame pool.
pub struct CloudPool {
    slots: Box<[Mutex<Cloud>]>,
    /// Per slot: `lending << 1 | out` — how often it was taken (wrapping) and whether a handle
    /// is out now, so a frame lost with a panicking job is given back once, and never after
    /// the job released it and someone else took it.
    lent: Box<[AtomicU32]>,
    free: ArrayQueue<u16>,
    exhausted: AtomicU64,
    capacity_points: usize,
}

impl std::fmt::Debug for CloudPool {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("CloudPool")
            .field("frames", &self.slots.len())
            .field("free", &self.free.len())
            .field("capacity_points", &self.capacity_points)
            .finish()
    }
}

impl CloudPool {
    /// `n_frames` bounded clouds of `capacity_points` points each (allocated now).
    /// `n_frames` is clamped to 1..=65535.
    pub fn new(n_frames: usize, capacity_points: usize, channels: Channels) -> Self {
        let n = n_frames.clamp(1, u16::MAX as usize);
        let slots: Vec<Mutex<Cloud>> = (0..n)
            .map(|_| Mutex::new(Cloud::bounded(capacity_points, channels)))
            .collect();
        let free = ArrayQueue::new(n);
        for i in 0..n {
            // Cannot fail: the queue has room for exactly n.
            let _ = free.push(i as u16);
        }
        CloudPool {
            slots: slots.into_boxed_slice(),
            lent: (0..n).map(|_| AtomicU32::new(0)).collect(),
            free,
            exhausted: AtomicU64::new(0),
            capacity_points,
        }
    }

    pub fn n_frames(&self) -> usize {
        self.slots.len()
    }
    pub fn capacity_points(&self) -> usize {
        self.capacity_points
    }
    pub fn free_frames(&self) -> usize {
        self.free.len()
    }
    /// How often a frame was requested while none was free.
    pub fn exhaustion_count(&self) -> u64 {
        self.exhausted.load(Ordering::Relaxed)
    }

    /// Takes a free frame (lock-free, no allocation); `None` = back-pressure (counted).
    pub fn try_acquire(&self) -> Option<FrameHandle> {
        match self.free.pop() {
            Some(i) => {
                // Only the holder of a free slot's index writes it here: no race.
                let slot = &self.lent[i as usize];
                let lending = (slot.load(Ordering::Acquire) >> 1).wrapping_add(1);
                slot.store(lending << 1 | 1, Ordering::Release);
                Some(FrameHandle(i, lending))
            }
            None => {
                self.exhausted.fetch_add(1, Ordering::Relaxed);
                None
            }
        }
    }

    /// Returns a frame to the pool. The cloud is cleared by the next owner, not here, so that
    /// the rt thread can release a handle without touching point data.
    pub fn release(&self, h: FrameHandle) {
        self.lent[h.index()].store(h.1 << 1, Ordering::Release);
        // Cannot fail: at most n handles exist.
        let _ = self.free.push(h.0);
    }

    /// Gives back the frame of `ticket` when that lending is still out — its handle went down
    /// with a job that panicked (the planner thread catches job panics and carries on).
    /// Returns whether it was given back; a frame the job released already (and that may be
    /// lent to someone else by now) is left alone. Only for a handle known to be gone.
    pub fn reclaim(&self, ticket: FrameTicket) -> bool {
        let out = ticket.lending << 1 | 1;
        let back = self
            .lent
            .get(usize::from(ticket.index))
            .is_some_and(|slot| {
                slot.compare_exchange(
                    out,
                    ticket.lending << 1,
                    Ordering::AcqRel,
                    Ordering::Acquire,
                )
                .is_ok()
            });
        if back {
            let _ = self.free.push(ticket.index);
        }
        back
    }

    /// Access to the frame of a handle you hold (camera / planner threads only).
    pub fn frame(&self, h: &FrameHandle) -> MutexGuard<'_, Cloud> {
        // A poisoned slot only means a panic on another thread while holding it; the cloud
        // is plain data, so continue with it.
        self.slots[h.index()]
            .lock()
            .unwrap_or_else(|e| e.into_inner())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::Point3;

    #[test]
    fn exhaustion_is_counted_back_pressure_and_release_recycles() {
        let pool = CloudPool::new(2, 10, Channels::XYZ_RGB);
        let a = pool.try_acquire().unwrap();
        let b = pool.try_acquire().unwrap();
        assert_ne!(a, b);
        assert!(pool.try_acquire().is_none());
        assert!(pool.try_acquire().is_none());
        assert_eq!(pool.exhaustion_count(), 2);
        {
            let mut f = pool.frame(&a);
            f.push(Point3::new(1.0, 2.0, 3.0)).unwrap();
            assert_eq!(f.limit(), Some(10));
        }
        pool.release(a);
        assert_eq!(pool.free_frames(), 1);
        let c = pool.try_acquire().unwrap();
        assert_eq!(pool.frame(&c).len(), 1, "next owner clears");
        pool.release(b);
        pool.release(c);
        assert_eq!(pool.free_frames(), 2);
    }

    #[test]
    fn a_frame_lost_with_a_panicking_job_is_reclaimed_once() {
        let pool = CloudPool::new(2, 10, Channels::XYZ_RGB);
        let h = pool.try_acquire().unwrap();
        let t = h.ticket();
        let r = std::panic::catch_unwind(std::panic::AssertUnwindSafe(move || {
            pool_frame_user(h);
        }));
        assert!(r.is_err());
        assert_eq!(pool.free_frames(), 1, "the handle went down with the job");
        assert!(pool.reclaim(t), "still out: reclaimed");
        assert_eq!(pool.free_frames(), 2);
        assert!(!pool.reclaim(t), "free already: not pushed twice");
        assert_eq!(pool.free_frames(), 2);
        // Released by the job, then lent again to another holder: that lending is not touched.
        let pool = CloudPool::new(1, 10, Channels::XYZ_RGB);
        let h = pool.try_acquire().unwrap();
        let t = h.ticket();
        pool.release(h);
        let other = pool.try_acquire().unwrap();
        assert_eq!(other.index(), t.index as usize, "same slot, lent again");
        assert!(!pool.reclaim(t), "an old lending is not the current one");
        assert_eq!(pool.free_frames(), 0, "the new holder keeps it");
        let t2 = other.ticket();
        pool.release(other);
        assert!(!pool.reclaim(t2));
        assert_eq!(pool.free_frames(), 1);
    }

    fn pool_frame_user(_h: FrameHandle) {
        panic!("job bug");
    }
}
