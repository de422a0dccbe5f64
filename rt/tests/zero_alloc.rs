//! Zero heap allocations on the rt thread across a whole simulated mission (issue 6): a
//! counting global allocator counts only while the rt thread's flag is set, i.e. inside the
//! fixed-rate loop (every tick, device step, mission step and virtual-clock barrier).

#![allow(unsafe_code)]

mod common;

use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;
use std::sync::atomic::{AtomicU64, Ordering};

struct Counting;

thread_local! {
    static ON: Cell<bool> = const { Cell::new(false) };
}
static ALLOCS: AtomicU64 = AtomicU64::new(0);
static FREES: AtomicU64 = AtomicU64::new(0);

fn on() -> bool {
    ON.try_with(|c| c.get()).unwrap_or(false)
}

// SAFETY: forwards every call unchanged to the system allocator; only counts on the side.
unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, l: Layout) -> *mut u8 {
        if on() {
            ALLOCS.fetch_add(1, Ordering::Relaxed);
        }
        // SAFETY: same contract as the caller's.
        unsafe { System.alloc(l) }
    }
    unsafe fn alloc_zeroed(&self, l: Layout) -> *mut u8 {
        if on() {
            ALLOCS.fetch_add(1, Ordering::Relaxed);
        }
        // SAFETY: same contract as the caller's.
        unsafe { System.alloc_zeroed(l) }
    }
    unsafe fn realloc(&self, p: *mut u8, l: Layout, n: usize) -> *mut u8 {
        if on() {
            ALLOCS.fetch_add(1, Ordering::Relaxed);
        }
        // SAFETY: same contract as the caller's.
        unsafe { System.realloc(p, l, n) }
    }
    unsafe fn dealloc(&self, p: *mut u8, l: Layout) {
        if on() {
            FREES.fetch_add(1, Ordering::Relaxed);
        }
        // SAFETY: same contract as the caller's.
        unsafe { System.dealloc(p, l) }
    }
}

#[global_allocator]
static A: Counting = Counting;

fn hook(start: bool) {
    ON.with(|c| c.set(start));
}

#[test]
fn rt_thread_makes_no_heap_allocation_during_a_whole_mission() {
    // The default config visits the overhead view: every mission state of it is covered.
    let cfg = common::test_config(2, 7);
    let dir = common::out_dir("zero-alloc");
    let res = common::run_quiet(cfg, dir, Some(hook));
    // The mission really ran: plants were visited, thousands of ticks executed.
    assert!(res.stats.ticks > 10_000, "ticks {}", res.stats.ticks);
    assert_eq!(
        res.records.len(),
        2,
        "{:?}",
        res.records.iter().map(|r| r.status).collect::<Vec<_>>()
    );
    assert!(
        res.records.iter().all(|r| r
            .views
            .iter()
            .any(|v| v.stage == rt::queues::Stage::Overhead)),
        "every plant got its overhead view"
    );
    // The counter itself works (allocations on this thread are not counted: flag off).
    let before = ALLOCS.load(Ordering::Relaxed);
    hook(true);
    let v: Vec<u8> = Vec::with_capacity(16);
    hook(false);
    drop(v);
    assert_eq!(
        ALLOCS.load(Ordering::Relaxed),
        before + 1,
        "counting allocator is live"
    );
    let rt_allocs = before;
    eprintln!(
        "rt thread: {rt_allocs} allocations, {} frees over {} ticks",
        FREES.load(Ordering::Relaxed),
        res.stats.ticks
    );
    assert_eq!(
        rt_allocs, 0,
        "allocations on the rt thread during the mission"
    );
}
