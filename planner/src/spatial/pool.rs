//! Deterministic chunk pool shared by ICP's correspondence passes and
//! [`super::NnTree::nearest_batch`].
//!
//! Work is a sequence of *passes* over fixed chunks of a per-item state slice. A pass with
//! parameter `p` computes `f(p, k, chunk_k)` for every chunk `k`, which may update the chunk's
//! state and returns a result; the results come back in chunk order. `f` must be a pure
//! function of `(p, k, the chunk's state at the start of the pass)`, so the outcome does not
//! depend on the thread count nor on which worker ran which chunk.
//!
//! Workers claim chunks dynamically. The helper threads live for the whole [`with_pool`] call
//! (not one spawn per pass), and the calling thread never waits for them: each worker computes
//! a chunk on a private copy of its state and commits it only if no other worker has committed
//! that chunk in this pass yet; once the calling thread runs out of unclaimed chunks it
//! re-runs any chunk still uncommitted itself (a *backup* run), and a running computation can
//! give up as soon as another worker has committed its chunk ([`Abandon::now`]). On a loaded
//! machine a helper that is preempted while it holds a chunk therefore delays neither the pass
//! nor the next one (its late result is discarded); with one thread everything runs in place.

use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Condvar, Mutex, MutexGuard};

/// Asked by a chunk computation, now and then, whether its result is no longer needed
/// (another worker has committed the chunk in this pass).
#[derive(Debug)]
pub(crate) struct Abandon<'a> {
    done: &'a AtomicU64,
    pass: u64,
}

impl Abandon<'_> {
    /// Whether the computation may stop (its result would be discarded).
    #[inline]
    pub(crate) fn now(&self) -> bool {
        self.done.load(Ordering::Relaxed) >= self.pass
    }
}

struct Slot<'a, T, R> {
    data: &'a mut [T],
    out: Option<R>,
}

struct Board<P> {
    pass: u64,
    param: Option<P>,
    quit: bool,
}

struct Shared<'a, T, R, P> {
    slots: Vec<Mutex<Slot<'a, T, R>>>,
    /// Last pass in which each chunk was committed (0: none).
    done: Vec<AtomicU64>,
    /// `(pass << 32) | next unclaimed chunk`.
    claim: AtomicU64,
    board: Mutex<Board<P>>,
    wake: Condvar,
}

fn lock<X>(m: &Mutex<X>) -> MutexGuard<'_, X> {
    m.lock().unwrap_or_else(|e| e.into_inner())
}

impl<T: Clone, R, P> Shared<'_, T, R, P> {
    fn claim(&self, pass: u64) -> Option<usize> {
        let mut v = self.claim.load(Ordering::Acquire);
        loop {
            let k = (v & 0xFFFF_FFFF) as usize;
            if v >> 32 != pass || k >= self.slots.len() {
                return None;
            }
            match self
                .claim
                .compare_exchange_weak(v, v + 1, Ordering::AcqRel, Ordering::Acquire)
            {
                Ok(_) => return Some(k),
                Err(x) => v = x,
            }
        }
    }

    /// Computes chunk `k` of pass `pass` on a private copy and commits it unless another
    /// worker did first.
    fn run_chunk<F>(&self, pass: u64, p: &P, k: usize, scratch: &mut Vec<T>, f: &F)
    where
        F: Fn(&P, usize, &mut [T], &Abandon) -> Option<R>,
    {
        let done = &self.done[k];
        if done.load(Ordering::Acquire) >= pass {
            return;
        }
        {
            let s = lock(&self.slots[k]);
            if done.load(Ordering::Acquire) >= pass {
                return;
            }
            scratch.clear();
            scratch.extend_from_slice(s.data);
        }
        let ab = Abandon { done, pass };
        let Some(r) = f(p, k, scratch, &ab) else {
            return;
        };
        let mut s = lock(&self.slots[k]);
        if done.load(Ordering::Acquire) < pass {
            s.data.clone_from_slice(scratch);
            s.out = Some(r);
            done.store(pass, Ordering::Release);
        }
    }

    /// One worker's share of pass `pass`: unclaimed chunks, then backup runs of the chunks not
    /// yet committed (`backup`), unless a newer pass has started (`stale`).
    fn work<F>(
        &self,
        pass: u64,
        p: &P,
        scratch: &mut Vec<T>,
        f: &F,
        backup: bool,
        stale: impl Fn() -> bool,
    ) where
        F: Fn(&P, usize, &mut [T], &Abandon) -> Option<R>,
    {
        while let Some(k) = self.claim(pass) {
            self.run_chunk(pass, p, k, scratch, f);
        }
        if backup {
            for k in 0..self.slots.len() {
                if stale() {
                    return;
                }
                self.run_chunk(pass, p, k, scratch, f);
            }
        }
    }
}

/// Runs passes of `f` over `state` split into chunks of `chunk` items, on up to `threads`
/// workers (the caller included); `body` receives a runner whose `run(p)` executes one pass
/// and returns the chunk results in chunk order. See the module doc for the contract on `f`.
pub(crate) fn with_pool<T, R, P, F, X>(
    state: &mut [T],
    chunk: usize,
    threads: usize,
    f: F,
    body: impl FnOnce(&mut dyn FnMut(P) -> Vec<R>) -> X,
) -> X
where
    T: Clone + Send,
    R: Send,
    P: Clone + Send,
    F: Fn(&P, usize, &mut [T], &Abandon) -> Option<R> + Sync,
{
    let chunk = chunk.max(1);
    let n_chunks = state.len().div_ceil(chunk);
    let threads = threads.min(n_chunks).max(1);
    if threads == 1 {
        let never = AtomicU64::new(0);
        let ab = Abandon {
            done: &never,
            pass: u64::MAX,
        };
        let mut run = |p: P| -> Vec<R> {
            state
                .chunks_mut(chunk)
                .enumerate()
                .map(|(k, c)| f(&p, k, c, &ab).expect("a computation that is never abandoned"))
                .collect()
        };
        return body(&mut run);
    }
    let shared = Shared {
        slots: state
            .chunks_mut(chunk)
            .map(|data| Mutex::new(Slot { data, out: None }))
            .collect(),
        done: (0..n_chunks).map(|_| AtomicU64::new(0)).collect(),
        claim: AtomicU64::new(0),
        board: Mutex::new(Board {
            pass: 0,
            param: None,
            quit: false,
        }),
        wake: Condvar::new(),
    };
    let (shared, f) = (&shared, &f);
    std::thread::scope(|s| {
        for _ in 1..threads {
            s.spawn(move || {
                let mut scratch = Vec::with_capacity(chunk);
                let mut seen = 0u64;
                loop {
                    let (pass, p) = {
                        let mut b = lock(&shared.board);
                        while b.pass == seen && !b.quit {
                            b = shared.wake.wait(b).unwrap_or_else(|e| e.into_inner());
                        }
                        if b.quit {
                            return;
                        }
                        let Some(p) = b.param.clone() else {
                            return;
                        };
                        (b.pass, p)
                    };
                    seen = pass;
                    let stale = || shared.claim.load(Ordering::Acquire) >> 32 != pass;
                    shared.work(pass, &p, &mut scratch, f, true, stale);
                }
            });
        }
        let mut scratch = Vec::with_capacity(chunk);
        let mut pass = 0u64;
        let mut run = |p: P| -> Vec<R> {
            pass += 1;
            shared.claim.store(pass << 32, Ordering::Release);
            {
                let mut b = lock(&shared.board);
                b.pass = pass;
                b.param = Some(p.clone());
            }
            shared.wake.notify_all();
            // The caller's backup runs leave every chunk committed in this pass.
            shared.work(pass, &p, &mut scratch, f, true, || false);
            shared
                .slots
                .iter()
                .map(|s| lock(s).out.take().expect("every chunk committed"))
                .collect()
        };
        // Helpers are told to quit however `body` ends (a panic included: they would
        // otherwise wait for a next pass forever, and the scope for them).
        let _quit = QuitOnDrop(&shared.board, &shared.wake);
        body(&mut run)
    })
}

struct QuitOnDrop<'a, P>(&'a Mutex<Board<P>>, &'a Condvar);

impl<P> Drop for QuitOnDrop<'_, P> {
    fn drop(&mut self) {
        lock(self.0).quit = true;
        self.1.notify_all();
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::time::{Duration, Instant};

    /// Each pass adds `p` to every item and returns the chunk's sum: a pure function of the
    /// chunk's state, so any thread count gives the same results and final state.
    fn passes(threads: usize, slow_helper: bool) -> (Vec<Vec<u64>>, Vec<u64>) {
        passes_flag(threads, slow_helper, &AtomicU64::new(0))
    }

    fn passes_flag(
        threads: usize,
        slow_helper: bool,
        helper_ran: &AtomicU64,
    ) -> (Vec<Vec<u64>>, Vec<u64>) {
        let mut state: Vec<u64> = (0..1000).collect();
        let main = std::thread::current().id();
        let f = |p: &u64, _k: usize, c: &mut [u64], ab: &Abandon| {
            if slow_helper {
                if std::thread::current().id() == main {
                    // Give the helper time to wake up and claim a chunk.
                    std::thread::sleep(Duration::from_millis(2));
                } else {
                    // A helper preempted while it holds a chunk.
                    helper_ran.fetch_add(1, Ordering::Relaxed);
                    std::thread::sleep(Duration::from_millis(300));
                }
            }
            let mut s = 0;
            for (j, x) in c.iter_mut().enumerate() {
                if j % 16 == 0 && ab.now() {
                    return None;
                }
                *x += p;
                s += *x;
            }
            Some(s)
        };
        let out = with_pool(&mut state, 64, threads, f, |run| {
            (1..=3).map(run).collect::<Vec<_>>()
        });
        (out, state)
    }

    #[test]
    fn results_and_state_do_not_depend_on_threads() {
        let one = passes(1, false);
        assert_eq!(one.1, (0..1000).map(|i| i + 6).collect::<Vec<u64>>());
        assert_eq!(one.0.len(), 3);
        assert_eq!(one.0[0].len(), 1000usize.div_ceil(64));
        for threads in [2, 3, 8] {
            assert_eq!(passes(threads, false), one, "{threads} threads");
        }
    }

    #[test]
    fn a_stalled_helper_is_not_waited_for_and_applies_nothing_twice() {
        let one = passes(1, false);
        let ran = AtomicU64::new(0);
        let t0 = Instant::now();
        // With 2 threads the helper stalls 300 ms in every chunk it takes; the caller re-runs
        // those chunks and moves on (the helper's late results are discarded).
        let two = passes_flag(2, true, &ran);
        let took = t0.elapsed();
        assert_eq!(two, one);
        assert!(ran.load(Ordering::Relaxed) >= 1, "the helper took no chunk");
        // One stall is waited for (the scope joins the helper at the end), not one per pass
        // (3 passes, 16 chunks each, 2 ms per chunk on the caller).
        assert!(took < Duration::from_millis(700), "{took:?}");
    }
}
