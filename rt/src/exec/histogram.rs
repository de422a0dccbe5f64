//! Fixed-bucket latency histogram (no allocation after construction; ARCHITECTURE.md
//! "every buffer is made at start-up").
//!
//! Buckets (nanoseconds): 1 us wide up to 200 us, 10 us wide up to 2 ms, 1 ms wide up to 100 ms,
//! then one overflow bucket. Percentiles report the *upper edge* of the bucket that holds the
//! requested rank (a conservative estimate: the true value is at most that), capped by the exact
//! maximum seen.

use std::time::Duration;

const FINE_N: usize = 200; // 0..200 us, 1 us
const MID_N: usize = 180; // 200 us..2 ms, 10 us
const COARSE_N: usize = 98; // 2 ms..100 ms, 1 ms
/// Number of buckets including the overflow bucket.
pub const N_BUCKETS: usize = FINE_N + MID_N + COARSE_N + 1;

/// A fixed-size histogram of durations.
#[derive(Clone)]
pub struct Histogram {
    counts: Box<[u64; N_BUCKETS]>,
    n: u64,
    sum_ns: u128,
    max_ns: u64,
}

impl std::fmt::Debug for Histogram {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Histogram")
            .field("n", &self.n)
            .field("p50_ns", &self.percentile_ns(0.5))
            .field("p99_ns", &self.percentile_ns(0.99))
            .field("max_ns", &self.max_ns)
            .finish()
    }
}

impl Default for Histogram {
    fn default() -> Self {
        Self::new()
    }
}

/// Bucket index of a duration in nanoseconds.
pub fn bucket_of(ns: u64) -> usize {
    let us = ns / 1_000;
    if us < 200 {
        us as usize
    } else if us < 2_000 {
        FINE_N + ((us - 200) / 10) as usize
    } else if us < 100_000 {
        FINE_N + MID_N + ((us - 2_000) / 1_000) as usize
    } else {
        N_BUCKETS - 1
    }
}

/// Upper edge (exclusive) of bucket `i` in nanoseconds (`u64::MAX` for the overflow bucket).
pub fn bucket_upper_ns(i: usize) -> u64 {
    if i < FINE_N {
        (i as u64 + 1) * 1_000
    } else if i < FINE_N + MID_N {
        (200 + (i - FINE_N) as u64 * 10 + 10) * 1_000
    } else if i < N_BUCKETS - 1 {
        (2_000 + (i - FINE_N - MID_N) as u64 * 1_000 + 1_000) * 1_000
    } else {
        u64::MAX
    }
}

impl Histogram {
    pub fn new() -> Self {
        Histogram {
            counts: Box::new([0; N_BUCKETS]),
            n: 0,
            sum_ns: 0,
            max_ns: 0,
        }
    }

    /// Records one sample (no allocation).
    #[inline]
    pub fn record(&mut self, d: Duration) {
        let ns = d.as_nanos().min(u64::MAX as u128) as u64;
        self.counts[bucket_of(ns)] += 1;
        self.n += 1;
        self.sum_ns += ns as u128;
        self.max_ns = self.max_ns.max(ns);
    }

    pub fn count(&self) -> u64 {
        self.n
    }
    pub fn max_ns(&self) -> u64 {
        self.max_ns
    }
    pub fn mean_ns(&self) -> f64 {
        if self.n == 0 {
            0.0
        } else {
            self.sum_ns as f64 / self.n as f64
        }
    }
    /// Per-bucket counts.
    pub fn counts(&self) -> &[u64] {
        &self.counts[..]
    }

    /// Conservative `p`-quantile (0..=1) in ns: upper edge of the bucket holding the rank,
    /// never above the exact maximum. 0 when empty.
    pub fn percentile_ns(&self, p: f64) -> u64 {
        if self.n == 0 {
            return 0;
        }
        let rank = ((p.clamp(0.0, 1.0) * self.n as f64).ceil() as u64).max(1);
        let mut cum = 0;
        for (i, c) in self.counts.iter().enumerate() {
            cum += c;
            if cum >= rank {
                return bucket_upper_ns(i).min(self.max_ns);
            }
        }
        self.max_ns
    }

    /// Adds another histogram's samples.
    pub fn merge(&mut self, other: &Histogram) {
        for (a, b) in self.counts.iter_mut().zip(other.counts.iter()) {
            *a += b;
        }
        self.n += other.n;
        self.sum_ns += other.sum_ns;
        self.max_ns = self.max_ns.max(other.max_ns);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn buckets_are_monotone_and_cover_their_edges() {
        for i in 0..N_BUCKETS - 1 {
            let up = bucket_upper_ns(i);
            assert_eq!(bucket_of(up - 1), i, "bucket {i}");
            assert_eq!(bucket_of(up), i + 1, "bucket {i} edge");
        }
        assert_eq!(bucket_of(u64::MAX), N_BUCKETS - 1);
    }

    #[test]
    fn percentiles_are_conservative_and_bounded_by_max() {
        let mut h = Histogram::new();
        for us in 1..=1000u64 {
            h.record(Duration::from_micros(us));
        }
        let p50 = h.percentile_ns(0.5);
        assert!((500_000..=510_000).contains(&p50), "{p50}");
        assert_eq!(h.percentile_ns(1.0), 1_000_000);
        assert_eq!(h.count(), 1000);
        assert!((h.mean_ns() - 500_500.0).abs() < 1.0);
    }
}
