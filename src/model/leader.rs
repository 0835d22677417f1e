//! The virtual leader, node 0: χ̇₀ = A₀χ₀ (eq. leaderdynamics), χ₀ = col(η₀, ν₀).
//!
//! Its "estimate" published to the agents with aᵢ₀ > 0 is the exact pair (χ₀(t_k), A₀)
//! (model-decisions §7). [`LeaderTrajectory`] advances χ₀ from step to step with the exact
//! propagator e^{A₀h}, so the trajectory has no truncation error, only rounding; with the
//! paper's A₀ and χ₀(0) = [0, a, 0, a, 0, b] the solution is η₀ = [a sin t, a cos t, b sin t],
//! ν₀ = [a cos t, a sin t, b cos t] (model-decisions §5).

use serde::{Deserialize, Serialize};

use crate::check::Problems;
use crate::model::expm::expm;
use crate::{Mat6, Vec6};

/// A₀ from its rows.
pub fn a0_matrix(rows: &[[f64; 6]; 6]) -> Mat6 {
    Mat6::from_fn(|r, c| rows[r][c])
}

/// If A₀ has eigenvalues off the imaginary axis (Assumption 1 fails), a description of
/// them. Assumption 1 is needed for learning (periodic, persistently exciting orbits), not
/// for tracking, so this is a warning, never an error (model-decisions §6).
pub fn assumption1_violation(a0: &Mat6) -> Option<String> {
    let scale = 1.0 + a0.norm();
    let off: Vec<String> = a0
        .complex_eigenvalues()
        .iter()
        .filter(|l| l.re.abs() > 1e-9 * scale)
        .map(|l| format!("{:.4}{:+.4}i", l.re, l.im))
        .collect();
    (!off.is_empty()).then(|| {
        format!(
            "eigenvalue(s) {} lie off the imaginary axis (Assumption 1): the leader's orbit is not periodic, so learning is not guaranteed",
            off.join(", ")
        )
    })
}

/// The exact solution χ₀(t) = e^{A₀t} χ₀(0).
pub fn exact_state(a0: &Mat6, chi0: &Vec6, t: f64) -> Vec6 {
    expm(&(a0 * t)) * chi0
}

/// The leader's state at the step boundaries t_k = k h.
#[derive(Debug, Clone, PartialEq)]
pub struct LeaderTrajectory {
    a0: Mat6,
    propagator: Mat6,
    state: Vec6,
    step: u64,
}

impl LeaderTrajectory {
    /// Starts at χ₀(0) = `chi0`, with step `h` seconds.
    pub fn new(a0: Mat6, chi0: Vec6, h: f64) -> Self {
        Self {
            a0,
            propagator: expm(&(a0 * h)),
            state: chi0,
            step: 0,
        }
    }

    /// The leader of `config` at t = 0, stepping by `dt_s`.
    pub fn of(config: &LeaderConfig, dt_s: f64) -> Self {
        Self::new(a0_matrix(&config.a0), Vec6::from(config.chi0), dt_s)
    }

    /// What node 0 publishes at the current step: (χ₀(t_k), A₀), the leader's own
    /// "estimate" (model-decisions §7).
    pub fn estimate(&self) -> crate::model::observer::Estimate {
        crate::model::observer::Estimate {
            chi: self.state,
            a: self.a0,
        }
    }

    /// A₀.
    pub fn a0(&self) -> &Mat6 {
        &self.a0
    }

    /// χ₀(t_k) at the current step k.
    pub fn state(&self) -> &Vec6 {
        &self.state
    }

    /// The current step k.
    pub fn step(&self) -> u64 {
        self.step
    }

    /// Moves to step k + 1: χ₀(t_{k+1}) = e^{A₀h} χ₀(t_k).
    pub fn advance(&mut self) {
        self.state = self.propagator * self.state;
        self.step += 1;
    }
}

/// The virtual leader χ̇₀ = A₀χ₀ (eq. leaderdynamics), χ₀ = col(x, y, ψ, u, v, r).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LeaderConfig {
    /// A₀, row by row (6×6, SI units, 1/s). Default: the paper's
    /// [[0, diag(1,−1,1)], [diag(−1,1,−1), 0]].
    #[serde(default = "default_a0")]
    pub a0: [[f64; 6]; 6],
    /// χ₀(0) = [x m, y m, ψ rad, u m/s, v m/s, r rad/s]. Default [0, 80, 0, 80, 0, 80π/180]
    /// (the heading read in degrees, model-decisions §5a).
    #[serde(default = "default_chi0")]
    pub chi0: [f64; 6],
}

fn default_a0() -> [[f64; 6]; 6] {
    let mut a = [[0.0; 6]; 6];
    a[0][3] = 1.0;
    a[1][4] = -1.0;
    a[2][5] = 1.0;
    a[3][0] = -1.0;
    a[4][1] = 1.0;
    a[5][2] = -1.0;
    a
}
fn default_chi0() -> [f64; 6] {
    [0.0, 80.0, 0.0, 80.0, 0.0, 80.0f64.to_radians()]
}

impl Default for LeaderConfig {
    fn default() -> Self {
        Self {
            a0: default_a0(),
            chi0: default_chi0(),
        }
    }
}

impl LeaderConfig {
    /// Checks the values under `key` (`leader`) into `p`; returns a remark (not a problem)
    /// when A₀ violates Assumption 1 ([`assumption1_violation`]).
    pub fn check(&self, key: &str, p: &mut Problems) -> Option<String> {
        for (r, row) in self.a0.iter().enumerate() {
            p.finite_all(&format!("{key}.a0[{r}]"), row);
        }
        p.finite_all(&format!("{key}.chi0"), &self.chi0);
        if !self.a0.iter().flatten().all(|v| v.is_finite()) {
            return None;
        }
        assumption1_violation(&a0_matrix(&self.a0)).map(|msg| format!("{key}.a0: {msg}"))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::scenario::Scenario;

    #[test]
    fn matches_the_closed_form_over_a_long_run() {
        let s = Scenario::paper();
        let a0 = a0_matrix(&s.leader.a0);
        let chi0 = Vec6::from_column_slice(&s.leader.chi0);
        let (a, b) = (80.0, 80f64.to_radians());
        let h = 1e-3;
        let mut l = LeaderTrajectory::new(a0, chi0, h);
        let mut worst: f64 = 0.0;
        for k in 1..=300_000u64 {
            l.advance();
            if k % 997 == 0 || k == 300_000 {
                let t = k as f64 * h;
                let (s, c) = libm::sincos(t);
                let want = Vec6::new(a * s, a * c, b * s, a * c, a * s, b * c);
                worst = worst.max((l.state() - want).amax());
            }
        }
        assert_eq!(l.step(), 300_000);
        // 300 000 exact propagations of an 80-amplitude orbit: rounding only.
        assert!(worst < 1e-8, "worst deviation {worst}");
        // The matrix exponential agrees with the closed form too.
        let t = 123.4;
        let (si, co) = libm::sincos(t);
        let want = Vec6::new(a * si, a * co, b * si, a * co, a * si, b * co);
        assert!((exact_state(&a0, &chi0, t) - want).amax() < 1e-9);
    }

    #[test]
    fn assumption1_is_checked() {
        let s = Scenario::paper();
        assert_eq!(assumption1_violation(&a0_matrix(&s.leader.a0)), None);
        let mut rows = s.leader.a0;
        rows[0][0] = -0.5;
        let msg = assumption1_violation(&a0_matrix(&rows)).expect("a damped leader violates it");
        assert!(msg.contains("Assumption 1"), "{msg}");
    }
}
