//! Lock-free hand-over cells between an I/O thread and the control thread (ARCHITECTURE.md
//! "Threads and data flow": latest-value snapshots in, bounded mailboxes out).
//!
//! [`LatestWriter`] / [`LatestReader`]: the I/O thread overwrites (`force_push` into a
//! one-slot `crossbeam::queue::ArrayQueue`, lock-free); the reader takes a new value when there
//! is one and otherwise keeps returning the last one it saw (cached in a `Cell`, so the reader
//! is `Send` but owned by one thread). No locks, no allocation after construction, no unsafe.

use crossbeam::queue::ArrayQueue;
use std::cell::Cell;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;

/// Owned by an I/O thread: its drop — however the thread ends, an unwinding panic included —
/// clears the flag the driver's `io_alive()` reads (the UGV link, the ArUco thread).
pub(crate) struct AliveGuard(pub(crate) Arc<AtomicBool>);

impl Drop for AliveGuard {
    fn drop(&mut self) {
        self.0.store(false, Ordering::Release);
    }
}

/// Writing half (I/O thread).
#[derive(Debug)]
pub struct LatestWriter<T> {
    slot: Arc<ArrayQueue<T>>,
}

/// Reading half (control thread).
#[derive(Debug)]
pub struct LatestReader<T: Copy> {
    slot: Arc<ArrayQueue<T>>,
    cache: Cell<Option<T>>,
}

/// A new latest-value cell.
pub fn latest<T: Copy>() -> (LatestWriter<T>, LatestReader<T>) {
    let slot = Arc::new(ArrayQueue::new(1));
    (
        LatestWriter { slot: slot.clone() },
        LatestReader {
            slot,
            cache: Cell::new(None),
        },
    )
}

impl<T> LatestWriter<T> {
    /// Publishes `v`, replacing an unread older value. Never blocks.
    pub fn publish(&self, v: T) {
        let _ = self.slot.force_push(v);
    }
}

impl<T: Copy> LatestReader<T> {
    /// The newest value published so far (`None` before the first). Never blocks.
    pub fn get(&self) -> Option<T> {
        if let Some(v) = self.slot.pop() {
            self.cache.set(Some(v));
        }
        self.cache.get()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn keeps_latest_and_repeats_it() {
        let (w, r) = latest::<u32>();
        assert_eq!(r.get(), None);
        w.publish(1);
        w.publish(2);
        assert_eq!(r.get(), Some(2));
        assert_eq!(r.get(), Some(2));
        w.publish(3);
        assert_eq!(r.get(), Some(3));
    }

    #[test]
    fn concurrent_writer_reader_monotonic() {
        let (w, r) = latest::<(u64, u64)>();
        let t = std::thread::spawn(move || {
            for i in 0..100_000u64 {
                w.publish((i, i * 3));
            }
        });
        let mut last = 0;
        while !t.is_finished() {
            if let Some((a, b)) = r.get() {
                assert_eq!(b, a * 3, "torn value");
                assert!(a >= last);
                last = a;
            }
        }
        t.join().unwrap();
        assert_eq!(r.get(), Some((99_999, 299_997)));
    }
}
