//! `kind = "smc"`: integral sliding-mode control with a boundary layer, in the body frame on
//! the layer-1 reference (the sliding surface of Slotine & Li, *Applied Nonlinear Control*,
//! ch. 7, with an integral term, the form used for marine craft):
//!
//! ```text
//! e, ė as BodyErrors                        ξ̇ = e, except 0 while |e| > E
//! s = ė + 2Λ sat_E(e) + Λ²ξ                 (each axis: the error's poles at −λₖ, twice)
//! τ = −K_d s − K sat(s / Φ)                 sat(x) = clamp(x, −1, 1)
//! ```
//! E is the error guard every baseline has ([`super::pid`] says why); its default, 150/(2Λ),
//! lets a far-off vehicle close in at the DDL law's guard speed, 150 m/s.
//! K, the switching gain, is what bounds the unknown dynamics (the vehicle's mass, damping,
//! Δᵢ and the reference's acceleration, none of which the law knows): where |F| ≤ Kₖ the
//! surface is reached and kept within the boundary layer Φ, whose width trades the chatter of
//! a pure switch against the tracking error. The defaults are sized on the paper's scenario
//! (an 80 m circle at 80 m/s: thousands of N of damping and centripetal force) so that
//! K/Φ stays within what 1 ms RK4 substeps integrate stably; `sweeps/` holds the tuned ones.

use serde::{Deserialize, Serialize};

use super::{BodyErrors, Law, Observation, non_negative3, positive3};
use crate::Vec3;
use crate::check::Problems;

/// `[controller.smc]`. Units per axis: surge, sway (N, m, s) and yaw (N·m, rad, s).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SmcGains {
    /// Λ, the surface's bandwidth (1/s), > 0. Default [20, 20, 20].
    #[serde(default = "default_lambda")]
    pub lambda: [f64; 3],
    /// K_d, the linear gain on s (N·s/m, N·s/m, N·m·s/rad), ≥ 0. Default [1440, 1200, 1200]
    /// (the DDL law's K₂).
    #[serde(default = "default_kd")]
    pub kd: [f64; 3],
    /// K, the switching gain (N, N, N·m), ≥ 0. Default [10000, 10000, 1000].
    #[serde(default = "default_k_switch")]
    pub k_switch: [f64; 3],
    /// Φ, the boundary layer's half-width in s (m/s, m/s, rad/s), > 0. Default [2, 2, 2].
    #[serde(default = "default_boundary_layer")]
    pub boundary_layer: [f64; 3],
    /// E: the position error in s is clamped to ±this (m, m, rad), > 0. Default 150/(2Λ) =
    /// [3.75, 3.75, 3.75].
    #[serde(default = "default_error_limit")]
    pub error_limit: [f64; 3],
}

fn default_lambda() -> [f64; 3] {
    [20.0; 3]
}
fn default_kd() -> [f64; 3] {
    [1440.0, 1200.0, 1200.0]
}
fn default_k_switch() -> [f64; 3] {
    [10_000.0, 10_000.0, 1_000.0]
}
fn default_boundary_layer() -> [f64; 3] {
    [2.0; 3]
}
fn default_error_limit() -> [f64; 3] {
    [150.0 / 40.0; 3]
}

impl Default for SmcGains {
    fn default() -> Self {
        Self {
            lambda: default_lambda(),
            kd: default_kd(),
            k_switch: default_k_switch(),
            boundary_layer: default_boundary_layer(),
            error_limit: default_error_limit(),
        }
    }
}

impl SmcGains {
    /// Checks the gains under `key` (`controller.smc`) into `p`.
    pub fn check(&self, key: &str, p: &mut Problems) {
        positive3(p, &format!("{key}.lambda"), &self.lambda);
        non_negative3(p, &format!("{key}.kd"), &self.kd);
        non_negative3(p, &format!("{key}.k_switch"), &self.k_switch);
        positive3(p, &format!("{key}.boundary_layer"), &self.boundary_layer);
        positive3(p, &format!("{key}.error_limit"), &self.error_limit);
    }
}

/// The sliding-mode law; its state is the integral ξ (3 numbers).
#[derive(Debug, Clone, PartialEq)]
pub struct Smc {
    g: SmcGains,
}

impl Smc {
    /// The law with gains `g` (checked by [`SmcGains::check`]).
    pub fn new(g: SmcGains) -> Self {
        Self { g }
    }

    /// The sliding variable s of `b` and the integral `xi`.
    pub fn surface(&self, b: &BodyErrors, xi: &[f64]) -> Vec3 {
        let (l, e_limit) = (&self.g.lambda, &self.g.error_limit);
        Vec3::from_fn(|k, _| {
            let e = b.e[k].clamp(-e_limit[k], e_limit[k]);
            b.e_dot[k] + 2.0 * l[k] * e + l[k] * l[k] * xi[k]
        })
    }
}

impl Law for Smc {
    fn name(&self) -> &str {
        "smc"
    }

    fn states(&self) -> usize {
        3
    }

    fn torque(&self, obs: &Observation, xi: &[f64], xi_dot: &mut [f64]) -> Vec3 {
        let b = BodyErrors::of(obs);
        let g = &self.g;
        for (k, d) in xi_dot.iter_mut().enumerate() {
            *d = if b.e[k].abs() <= g.error_limit[k] {
                b.e[k]
            } else {
                0.0
            };
        }
        let s = self.surface(&b, xi);
        Vec3::from_fn(|k, _| {
            -g.kd[k] * s[k] - g.k_switch[k] * (s[k] / g.boundary_layer[k]).clamp(-1.0, 1.0)
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_switch_saturates_outside_the_boundary_layer_and_is_linear_inside() {
        let smc = Smc::new(SmcGains {
            lambda: [1.0; 3],
            kd: [0.0; 3],
            k_switch: [10.0; 3],
            boundary_layer: [0.5; 3],
            error_limit: [10.0; 3],
        });
        let o = |x: f64, u: f64| Observation {
            t_s: 0.0,
            eta: Vec3::new(x, 0.0, 0.0),
            nu: Vec3::new(u, 0.0, 0.0),
            ..Observation::default()
        };
        let mut d = [0.0; 3];
        // s = u + 2x: far out the switch is at its bound…
        assert_eq!(smc.torque(&o(1.0, 0.0), &[0.0; 3], &mut d).x, -10.0);
        assert_eq!(d, [1.0, 0.0, 0.0]);
        // …inside the layer it is K s / Φ.
        assert_eq!(smc.torque(&o(0.0, 0.25), &[0.0; 3], &mut d).x, -5.0);
        // the integral enters with Λ².
        assert_eq!(smc.torque(&o(0.0, 0.0), &[-0.1, 0.0, 0.0], &mut d).x, 2.0);
    }
}
