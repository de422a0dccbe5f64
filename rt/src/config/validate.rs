//! Rule helpers used by [`super::Config::validate`]: each failed rule becomes one
//! [`Violation`] naming the dotted key, the value and the rule.

use super::error::Violation;
use std::fmt::Display;

/// Collects violations while the sections check themselves.
#[derive(Debug, Default)]
pub struct Validator {
    pub(crate) violations: Vec<Violation>,
    prefix: Vec<String>,
}

impl Validator {
    pub fn new() -> Self {
        Self::default()
    }

    /// Runs `f` with `name` appended to the key prefix (`a.b.` ...).
    pub fn section(&mut self, name: &str, f: impl FnOnce(&mut Validator)) {
        self.prefix.push(name.to_string());
        f(self);
        self.prefix.pop();
    }

    /// Full dotted key for a field of the current section.
    pub fn key(&self, field: &str) -> String {
        let mut k = self.prefix.join(".");
        if !field.is_empty() {
            if !k.is_empty() {
                k.push('.');
            }
            k.push_str(field);
        }
        k
    }

    pub fn fail(&mut self, field: &str, value: impl Display, rule: impl Into<String>) {
        let key = self.key(field);
        self.violations.push(Violation {
            key,
            value: value.to_string(),
            rule: rule.into(),
        });
    }

    /// Integer or float in the closed range `lo..=hi`.
    pub fn range<T: PartialOrd + Display + Copy>(&mut self, field: &str, v: T, lo: T, hi: T) {
        let inside = matches!(
            (v.partial_cmp(&lo), v.partial_cmp(&hi)),
            (
                Some(std::cmp::Ordering::Greater | std::cmp::Ordering::Equal),
                Some(std::cmp::Ordering::Less | std::cmp::Ordering::Equal)
            )
        );
        if !inside {
            self.fail(field, v, format!("must be in {lo}..={hi}"));
        }
    }

    /// Finite float in `lo..=hi`.
    pub fn range_f(&mut self, field: &str, v: f64, lo: f64, hi: f64) {
        if !v.is_finite() || v < lo || v > hi {
            self.fail(
                field,
                fmt_f(v),
                format!("must be a finite number in {lo}..={hi}"),
            );
        }
    }

    /// Finite float strictly greater than zero and at most `hi`.
    pub fn positive_f(&mut self, field: &str, v: f64, hi: f64) {
        if !v.is_finite() || v <= 0.0 || v > hi {
            self.fail(field, fmt_f(v), format!("must be > 0 and <= {hi}"));
        }
    }

    /// Every element finite and in range.
    pub fn range_arr(&mut self, field: &str, v: &[f64], lo: f64, hi: f64) {
        if v.iter().any(|x| !x.is_finite() || *x < lo || *x > hi) {
            self.fail(
                field,
                fmt_arr(v),
                format!("every element must be a finite number in {lo}..={hi}"),
            );
        }
    }

    /// `a < b` for a pair given as `[a, b]`.
    pub fn ordered_pair(&mut self, field: &str, v: [f64; 2]) {
        if v[0].partial_cmp(&v[1]) != Some(std::cmp::Ordering::Less) {
            self.fail(field, fmt_arr(&v), "must be [low, high] with low < high");
        }
    }

    pub fn non_empty(&mut self, field: &str, v: &str) {
        if v.trim().is_empty() {
            self.fail(field, format!("{v:?}"), "must not be empty");
        }
    }
}

pub(crate) fn fmt_f(v: f64) -> String {
    if v.is_finite() && v == v.trunc() && v.abs() < 1e15 {
        format!("{v:.1}")
    } else {
        format!("{v}")
    }
}

pub(crate) fn fmt_arr(v: &[f64]) -> String {
    let parts: Vec<String> = v.iter().map(|x| fmt_f(*x)).collect();
    format!("[{}]", parts.join(", "))
}
