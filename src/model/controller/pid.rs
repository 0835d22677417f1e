//! `kind = "pid"`: PID control in the body frame on the layer-1 reference, with the
//! reference velocity as feed-forward and a conditional-integration anti-windup:
//!
//! ```text
//! e = Rᵀ(ψ)(η − η̂_d)    ν_d = Rᵀ(ψ)η̂̇_d    ė = ν − ν_d          (BodyErrors)
//! τ = −K_p sat_E(e) − K_i sat_L(ξ) − K_d ė
//! ξ̇ₖ = eₖ, except 0 while |eₖ| > Eₖ, or |ξₖ| ≥ Lₖ and eₖ would take it further out
//! ```
//! (anti-windup by conditional integration). E, the error guard, is the one every baseline
//! has, in the role of the DDL law's virtual-control guard (model-decisions §14): without
//! one, the paper's 30–60 m initial errors times these gains ask for 10⁷ N, the vehicle
//! reaches speeds where its quadratic damping is too stiff for 1 ms substeps, and the run
//! diverges. Its default, Eₖ = 150/K₁ₖ, makes a far-off vehicle close in at the speed the DDL
//! law's guard allows (K_d ė = K_p E at ė = 150 m/s: the guard's 150 with these gains).
//!
//! The defaults are the PD that the DDL law's backstepping is without its network (with
//! α = Rᵀ(η̂̇_d − K₁z₁) and τ = −Rᵀz₁ − K₂(ν − α): K_p = K₁K₂ + 1, K_d = K₂, per axis) plus an
//! integral of time constant 10 s, so that the comparison starts from the paper's own gains;
//! `sweeps/` holds the tuned ones.

use serde::{Deserialize, Serialize};

use super::{BodyErrors, Law, Observation, non_negative3, positive3};
use crate::Vec3;
use crate::check::Problems;

/// `[controller.pid]`. Units per axis: surge, sway (N, m, s) and yaw (N·m, rad, s).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PidGains {
    /// K_p (N/m, N/m, N·m/rad), ≥ 0. Default [1382401, 960001, 960001] (K₁K₂ + 1).
    #[serde(default = "default_kp")]
    pub kp: [f64; 3],
    /// K_i (N/(m·s), N/(m·s), N·m/(rad·s)), ≥ 0. Default K_p / 10 s.
    #[serde(default = "default_ki")]
    pub ki: [f64; 3],
    /// K_d (N·s/m, N·s/m, N·m·s/rad), ≥ 0. Default K₂ = [1440, 1200, 1200].
    #[serde(default = "default_kd")]
    pub kd: [f64; 3],
    /// L: |ξₖ| is held at or under this (m·s, m·s, rad·s), ≥ 0 (0: no integral action).
    /// Default [0.1, 0.1, 0.1].
    #[serde(default = "default_integral_limit")]
    pub integral_limit: [f64; 3],
    /// E: the position error the P term acts on is clamped to ±this (m, m, rad), > 0.
    /// Default 150/K₁ = [0.15625, 0.1875, 0.1875].
    #[serde(default = "default_error_limit")]
    pub error_limit: [f64; 3],
}

fn default_kp() -> [f64; 3] {
    [1_382_401.0, 960_001.0, 960_001.0]
}
fn default_ki() -> [f64; 3] {
    default_kp().map(|k| k / 10.0)
}
fn default_kd() -> [f64; 3] {
    [1440.0, 1200.0, 1200.0]
}
fn default_integral_limit() -> [f64; 3] {
    [0.1; 3]
}
fn default_error_limit() -> [f64; 3] {
    [150.0 / 960.0, 150.0 / 800.0, 150.0 / 800.0]
}

impl Default for PidGains {
    fn default() -> Self {
        Self {
            kp: default_kp(),
            ki: default_ki(),
            kd: default_kd(),
            integral_limit: default_integral_limit(),
            error_limit: default_error_limit(),
        }
    }
}

impl PidGains {
    /// Checks the gains under `key` (`controller.pid`) into `p`.
    pub fn check(&self, key: &str, p: &mut Problems) {
        non_negative3(p, &format!("{key}.kp"), &self.kp);
        non_negative3(p, &format!("{key}.ki"), &self.ki);
        non_negative3(p, &format!("{key}.kd"), &self.kd);
        non_negative3(p, &format!("{key}.integral_limit"), &self.integral_limit);
        positive3(p, &format!("{key}.error_limit"), &self.error_limit);
    }
}

/// The PID law; its state is the integral ξ (3 numbers).
#[derive(Debug, Clone, PartialEq)]
pub struct Pid {
    g: PidGains,
}

impl Pid {
    /// The law with gains `g` (checked by [`PidGains::check`]).
    pub fn new(g: PidGains) -> Self {
        Self { g }
    }
}

impl Law for Pid {
    fn name(&self) -> &str {
        "pid"
    }

    fn states(&self) -> usize {
        3
    }

    fn torque(&self, obs: &Observation, xi: &[f64], xi_dot: &mut [f64]) -> Vec3 {
        let b = BodyErrors::of(obs);
        let g = &self.g;
        Vec3::from_fn(|k, _| {
            let (e, e_limit, limit) = (b.e[k], g.error_limit[k], g.integral_limit[k]);
            let out = (xi[k] >= limit && e > 0.0) || (xi[k] <= -limit && e < 0.0);
            xi_dot[k] = if out || !(e.abs() <= e_limit) { 0.0 } else { e };
            -g.kp[k] * e.clamp(-e_limit, e_limit)
                - g.ki[k] * xi[k].clamp(-limit, limit)
                - g.kd[k] * b.e_dot[k]
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn obs(eta: [f64; 3], nu: [f64; 3]) -> Observation {
        Observation {
            t_s: 0.0,
            eta: Vec3::from(eta),
            nu: Vec3::from(nu),
            ..Observation::default()
        }
    }

    #[test]
    fn pushes_back_against_the_error_and_the_integral_stops_at_its_limit() {
        let pid = Pid::new(PidGains {
            kp: [2.0; 3],
            ki: [1.0; 3],
            kd: [3.0; 3],
            integral_limit: [0.5; 3],
            error_limit: [10.0; 3],
        });
        let mut d = [0.0; 3];
        let tau = pid.torque(&obs([1.0, 0.0, 0.0], [0.0, 1.0, 0.0]), &[0.0; 3], &mut d);
        assert_eq!(tau, Vec3::new(-2.0, -3.0, 0.0));
        assert_eq!(d, [1.0, 0.0, 0.0]);
        // At the limit the integral grows no further outwards, and its action is capped.
        let tau = pid.torque(&obs([1.0, -1.0, 0.0], [0.0; 3]), &[0.7, -0.5, 0.0], &mut d);
        assert_eq!(d, [0.0, 0.0, 0.0]);
        assert_eq!(tau, Vec3::new(-2.0 - 0.5, 2.0 + 0.5, 0.0));
        // …but it comes back in at once.
        pid.torque(&obs([-1.0, 0.0, 0.0], [0.0; 3]), &[0.7, 0.0, 0.0], &mut d);
        assert_eq!(d[0], -1.0);
        // Past the error guard the P term is capped and the integral waits.
        let tau = pid.torque(&obs([100.0, -100.0, 0.0], [0.0; 3]), &[0.0; 3], &mut d);
        assert_eq!(tau, Vec3::new(-20.0, 20.0, 0.0));
        assert_eq!(d, [0.0, 0.0, 0.0]);
    }

    #[test]
    fn bad_gains_are_named() {
        let mut p = Problems::default();
        PidGains {
            kd: [1.0, -1.0, f64::NAN],
            ..PidGains::default()
        }
        .check("controller.pid", &mut p);
        assert_eq!(p.0.len(), 2, "{:?}", p.0);
        assert!(p.0[0].contains("controller.pid.kd[1]") && p.0[0].contains("-1"));
        assert!(p.0[1].contains("controller.pid.kd[2]") && p.0[1].contains("NaN"));
    }
}
