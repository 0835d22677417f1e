//! Validation that every configuration table shares: a list of problems, each naming its
//! key and value ([`Problems`]), non-fatal remarks ([`Warning`]), and spans of simulated
//! time as whole steps of h ([`whole_steps`], [`window_steps`]). Each table checks itself
//! with these (the scenario's tables in the modules they configure, the topology, the
//! channel), so every error reads the same: `vehicles[2].mass_kg must be > 0 and finite
//! (got -3)`.

use std::fmt;

/// `items` as an indented bullet list, one line each (for error messages).
pub fn bullet_list(items: &[String]) -> String {
    items.iter().map(|p| format!("\n  - {p}")).collect()
}

/// A non-fatal observation about a valid configuration (printed, never an error).
#[derive(Debug, Clone, PartialEq)]
pub struct Warning(pub String);

impl fmt::Display for Warning {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(&self.0)
    }
}

/// Collects validation problems, each naming its key and value. The checks are NaN-safe:
/// written so that NaN fails them.
#[derive(Debug, Default)]
pub struct Problems(pub Vec<String>);

impl Problems {
    /// Any problem, already worded.
    pub fn push(&mut self, msg: impl Into<String>) {
        self.0.push(msg.into());
    }
    /// `key` must be finite and > 0 (NaN fails).
    pub fn positive(&mut self, key: &str, v: f64) {
        if !(v > 0.0 && v.is_finite()) {
            self.push(format!("{key} must be > 0 and finite (got {v})"));
        }
    }
    /// `key` must be finite and ≥ 0 (NaN fails).
    pub fn non_negative(&mut self, key: &str, v: f64) {
        if !(v >= 0.0 && v.is_finite()) {
            self.push(format!("{key} must be >= 0 and finite (got {v})"));
        }
    }
    /// `key` must be finite (NaN and ±inf fail).
    pub fn finite(&mut self, key: &str, v: f64) {
        if !v.is_finite() {
            self.push(format!("{key} must be finite (got {v})"));
        }
    }
    /// Every element of `key` must be finite (`key[i]` names the one that is not).
    pub fn finite_all(&mut self, key: &str, vs: &[f64]) {
        for (i, v) in vs.iter().enumerate() {
            self.finite(&format!("{key}[{i}]"), *v);
        }
    }
    /// Whether no problem was found.
    pub fn is_empty(&self) -> bool {
        self.0.is_empty()
    }
}

/// The number of whole steps of length `dt` in `span`, if `span` is (to 1e-9 relative) a
/// positive whole multiple of `dt`.
pub fn whole_steps(span: f64, dt: f64) -> Option<u64> {
    if !(span > 0.0 && dt > 0.0 && span.is_finite() && dt.is_finite()) {
        return None;
    }
    let n = (span / dt).round();
    if !(1.0..=1e15).contains(&n) || ((n * dt - span).abs() > 1e-9 * span.max(dt)) {
        return None;
    }
    Some(n as u64)
}

/// The steps k whose boundary t_k = k·dt lies in [a, b] (to 1e-9 of a step), as
/// `(first, last)`.
pub fn window_steps(window_s: [f64; 2], dt: f64) -> (u64, u64) {
    let first = (window_s[0] / dt - 1e-9).ceil().max(0.0) as u64;
    let last = (window_s[1] / dt + 1e-9).floor() as u64;
    (first, last)
}
