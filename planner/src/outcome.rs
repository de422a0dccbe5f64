//! Time budgets and anytime results (ARCHITECTURE.md "anytime" planner; copper-rs `CuAnytimeTask`).
//!
//! A [`Budget`] limits work by *quanta* (deterministic: the same input hits the limit at the same
//! place, which the virtual-clock mission and replay rely on) and/or by a wall-clock deadline
//! (for the real-time deployment). Algorithms charge quanta through a [`BudgetMeter`] and return
//! an [`Outcome`]: the best result so far plus whether they finished.

use std::time::{Duration, Instant};

/// Why a bounded algorithm gave up.
#[derive(Clone, Debug, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub enum FailReason {
    EmptyInput,
    TooFewPoints { needed: usize, got: usize },
    Degenerate(String),
    NotFound(String),
}

impl std::fmt::Display for FailReason {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            FailReason::EmptyInput => write!(f, "empty input"),
            FailReason::TooFewPoints { needed, got } => {
                write!(f, "too few points: needed {needed}, got {got}")
            }
            FailReason::Degenerate(s) => write!(f, "degenerate input: {s}"),
            FailReason::NotFound(s) => write!(f, "not found: {s}"),
        }
    }
}

/// How a bounded algorithm ended.
#[derive(Clone, Debug, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub enum Status {
    /// Finished normally (converged or reached its natural end).
    Done,
    /// Stopped because the budget ran out; the result is the best so far.
    BudgetExhausted,
    /// Could not produce a meaningful result.
    Failed(FailReason),
}

/// Best-so-far result plus status and the work it used.
#[derive(Clone, Debug, PartialEq)]
pub struct Outcome<T> {
    pub result: T,
    pub status: Status,
    /// Work quanta charged (algorithm-specific unit, documented per algorithm).
    pub quanta_used: u64,
}

impl<T> Outcome<T> {
    pub fn done(result: T, quanta_used: u64) -> Self {
        Outcome {
            result,
            status: Status::Done,
            quanta_used,
        }
    }
    pub fn is_done(&self) -> bool {
        self.status == Status::Done
    }
    pub fn map<U>(self, f: impl FnOnce(T) -> U) -> Outcome<U> {
        Outcome {
            result: f(self.result),
            status: self.status,
            quanta_used: self.quanta_used,
        }
    }
}

/// A work limit. `Budget::UNLIMITED` never stops anything.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct Budget {
    /// Maximum work quanta (deterministic limit).
    pub max_quanta: Option<u64>,
    /// Wall-clock limit measured from [`Budget::start`].
    pub max_duration: Option<Duration>,
}

impl Budget {
    pub const UNLIMITED: Budget = Budget {
        max_quanta: None,
        max_duration: None,
    };

    pub fn quanta(n: u64) -> Self {
        Budget {
            max_quanta: Some(n),
            max_duration: None,
        }
    }
    pub fn duration(d: Duration) -> Self {
        Budget {
            max_quanta: None,
            max_duration: Some(d),
        }
    }
    /// Starts metering now.
    pub fn start(self) -> BudgetMeter {
        BudgetMeter {
            budget: self,
            started: self.max_duration.map(|_| Instant::now()),
            used: 0,
            exhausted: false,
        }
    }
}

/// Charges work against a [`Budget`]. Checking the deadline reads the clock only when a
/// duration limit is set, so quanta-only budgets are fully deterministic.
#[derive(Debug)]
pub struct BudgetMeter {
    budget: Budget,
    started: Option<Instant>,
    used: u64,
    exhausted: bool,
}

impl BudgetMeter {
    /// Charges `n` quanta; returns `false` once the budget is exhausted (and stays exhausted).
    pub fn charge(&mut self, n: u64) -> bool {
        self.used = self.used.saturating_add(n);
        if let Some(max) = self.budget.max_quanta {
            if self.used > max {
                self.exhausted = true;
            }
        }
        if let (Some(max), Some(t0)) = (self.budget.max_duration, self.started) {
            if t0.elapsed() > max {
                self.exhausted = true;
            }
        }
        !self.exhausted
    }
    pub fn exhausted(&self) -> bool {
        self.exhausted
    }
    pub fn used(&self) -> u64 {
        self.used
    }
    /// `Done` unless the budget ran out.
    pub fn status(&self) -> Status {
        if self.exhausted {
            Status::BudgetExhausted
        } else {
            Status::Done
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn quanta_budget_exhausts_deterministically() {
        let mut m = Budget::quanta(10).start();
        assert!(m.charge(10));
        assert!(!m.charge(1));
        assert!(!m.charge(0), "stays exhausted");
        assert_eq!(m.status(), Status::BudgetExhausted);
        let mut u = Budget::UNLIMITED.start();
        assert!(u.charge(u64::MAX));
        assert_eq!(u.status(), Status::Done);
    }
}
