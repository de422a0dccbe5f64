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
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Mutex, MutexGuard};

/// Index of a pool frame. Deliberately not `Clone`: a handle is moved, never duplicated.
#[derive(Debug, PartialEq, Eq)]
pub struct FrameHandle(u16);

impl FrameHandle {
    pub fn index(&self) -> usize {
        self.0 as usize
    }
}

/// The preallocated frame pool.
pub struct CloudPool {
    slots: Box<[Mutex<Cloud>]>,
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
            Some(i) => Some(FrameHandle(i)),
            None => {
                self.exhausted.fetch_add(1, Ordering::Relaxed);
                None
            }
        }
    }

    /// Returns a frame to the pool. The cloud is cleared by the next owner, not here, so that
    /// the rt thread can release a handle without touching point data.
    pub fn release(&self, h: FrameHandle) {
        // Cannot fail: at most n handles exist.
        let _ = self.free.push(h.0);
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
}
