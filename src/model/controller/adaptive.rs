//! `kind = "adaptive"`: classical certainty-equivalence adaptive backstepping with Fossen's
//! 3-DOF regressor (Fossen, *Handbook of Marine Craft Hydrodynamics and Motion Control*,
//! 2011, §13.4; Krstić, Kanellakopoulos & Kokotović, *Nonlinear and Adaptive Control
//! Design*, 1995, ch. 4). It is the DDL law's backstepping with the RBF network replaced by a
//! model whose *structure* the law knows (the plant's M, C(ν) and D(ν) of
//! [`crate::model::plant`], linear in their 18 coefficients θ) but not its parameters, nor
//! Δᵢ, nor the current:
//!
//! ```text
//! z₁ = η − η̂_d,  α = Rᵀ(ψ)(η̂̇_d − K₁ sat_E(z₁)),  z₂ = ν − α
//! α̇ = r·(dRᵀ/dψ)(η̂̇_d − K₁ sat_E(z₁)) + Rᵀ(ψ)(η̂̈_d − K₁ d/dt sat_E(z₁)),  ż₁ = R(ψ)ν − η̂̇_d
//! Y(ν, α̇)θ = M α̇ + C(ν)ν + D(ν)ν                                  (the regressor, 3 × 18)
//! τ  = −Rᵀ(ψ)z₁ − K₂z₂ + Y θ̂
//! θ̂̇ = Proj(−Γ Yᵀz₂)                                            (θ̂ in the box Θ)
//! ```
//! With V = ½|z₁|² + ½z₂ᵀMz₂ + ½θ̃ᵀΓ⁻¹θ̃ this gives V̇ = −z₁ᵀK₁sat(z₁) − z₂ᵀK₂z₂ − z₂ᵀΔ:
//! the errors stay bounded by what Δ leaves, and θ̂ need not converge to θ (no persistent
//! excitation is asked for). η̂̈_d is the observer's estimate of the leader's acceleration
//! ([`super::Observation::eta_ref_ddot`]); sat_E clamps each error to ±E, the guard every
//! baseline has (d/dt sat_E(z₁) is 0 where it clamps).
//!
//! θ = (m11, m22, m23, m33, X_u, X_|u|u, Y_v, Y_|v|v, Y_|r|v, Y_r, Y_|v|r, Y_|r|r, N_v,
//! N_|v|v, N_|r|v, N_r, N_|v|r, N_|r|r), the order and the names of a vehicle's Table 1
//! keys ([`THETA_NAMES`]), so θ̂ reads against the true values. The projection keeps θ̂ in the
//! box Θ: the diagonal masses in [0, `mass_bound`], m23 and every damping coefficient within
//! ±`mass_bound` and ±`damping_bound`; the rate of a coordinate at its bound and pushing out
//! is zeroed (Krstić et al., §E), and after every RK4 substep θ̂ is clamped to Θ, so an
//! estimate never leaves it ([`super::Law::project`]).

use serde::{Deserialize, Serialize};

use super::{Law, Observation, positive3};
use crate::Vec3;
use crate::check::Problems;
use crate::world::frames::rotation;

/// How many coefficients θ has.
pub const PARAMETERS: usize = 18;

/// θ's coefficients, by their vehicle keys (m11 … m33 are M's entries, Table 1).
pub const THETA_NAMES: [&str; PARAMETERS] = [
    "m11", "m22", "m23", "m33", "x_u", "x_uu", "y_v", "y_vv", "y_rv", "y_r", "y_vr", "y_rr", "n_v",
    "n_vv", "n_rv", "n_r", "n_vr", "n_rr",
];

/// `[controller.adaptive]`. Units per axis: surge, sway (N, m, s) and yaw (N·m, rad, s).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct AdaptiveGains {
    /// K₁ (1/s), > 0. Default [960, 800, 800] (the DDL law's).
    #[serde(default = "default_k1")]
    pub k1: [f64; 3],
    /// K₂ (N·s/m, N·s/m, N·m·s/rad), > 0. Default [1440, 1200, 1200] (the DDL law's).
    #[serde(default = "default_k2")]
    pub k2: [f64; 3],
    /// Γ of the four mass coefficients, ≥ 0 (0 freezes them at their initial 0). Default
    /// 1e-4.
    #[serde(default = "default_gamma_mass")]
    pub gamma_mass: f64,
    /// Γ of the fourteen damping coefficients, ≥ 0. Default 1e-6 (their regressor entries,
    /// |u|u and the like, are the square of speeds near 80 m/s).
    #[serde(default = "default_gamma_damping")]
    pub gamma_damping: f64,
    /// The box Θ's bound on the mass coefficients, kg (kg·m, kg·m²), > 0. Default 100
    /// (the paper's vehicles have 1.25–37: a designer's bound, three times the largest).
    #[serde(default = "default_mass_bound")]
    pub mass_bound: f64,
    /// The box Θ's bound on each damping coefficient (Table 1's units), > 0. Default 100
    /// (the paper's largest is 36). A looser box lets Δᵢ, which the regressor cannot
    /// represent (agent 4's v³), drive θ̂ to estimates whose Yθ̂ the 1 ms substeps no longer
    /// integrate.
    #[serde(default = "default_damping_bound")]
    pub damping_bound: f64,
    /// E: z₁ is clamped to ±this in α (m, m, rad), > 0. Default 150/K₁ (the DDL law's
    /// guard speed, 150 m/s).
    #[serde(default = "default_error_limit")]
    pub error_limit: [f64; 3],
}

fn default_k1() -> [f64; 3] {
    [960.0, 800.0, 800.0]
}
fn default_k2() -> [f64; 3] {
    [1440.0, 1200.0, 1200.0]
}
fn default_gamma_mass() -> f64 {
    1e-4
}
fn default_gamma_damping() -> f64 {
    1e-6
}
fn default_mass_bound() -> f64 {
    100.0
}
fn default_damping_bound() -> f64 {
    100.0
}
fn default_error_limit() -> [f64; 3] {
    let k1 = default_k1();
    [150.0 / k1[0], 150.0 / k1[1], 150.0 / k1[2]]
}

impl Default for AdaptiveGains {
    fn default() -> Self {
        Self {
            k1: default_k1(),
            k2: default_k2(),
            gamma_mass: default_gamma_mass(),
            gamma_damping: default_gamma_damping(),
            mass_bound: default_mass_bound(),
            damping_bound: default_damping_bound(),
            error_limit: default_error_limit(),
        }
    }
}

impl AdaptiveGains {
    /// Checks the gains under `key` (`controller.adaptive`) into `p`.
    pub fn check(&self, key: &str, p: &mut Problems) {
        positive3(p, &format!("{key}.k1"), &self.k1);
        positive3(p, &format!("{key}.k2"), &self.k2);
        p.non_negative(&format!("{key}.gamma_mass"), self.gamma_mass);
        p.non_negative(&format!("{key}.gamma_damping"), self.gamma_damping);
        p.positive(&format!("{key}.mass_bound"), self.mass_bound);
        p.positive(&format!("{key}.damping_bound"), self.damping_bound);
        positive3(p, &format!("{key}.error_limit"), &self.error_limit);
    }

    /// The box Θ: (lower, upper) of each coefficient.
    pub fn bounds(&self) -> [(f64, f64); PARAMETERS] {
        let (m, d) = (self.mass_bound, self.damping_bound);
        std::array::from_fn(|i| match i {
            0 | 1 | 3 => (0.0, m),
            2 => (-m, m),
            _ => (-d, d),
        })
    }
}

/// The adaptive law; its state is θ̂ (18 numbers, 0 at the start).
#[derive(Debug, Clone, PartialEq)]
pub struct Adaptive {
    g: AdaptiveGains,
    bounds: [(f64, f64); PARAMETERS],
}

/// Y(ν, α̇), three rows of [`PARAMETERS`] (module docs).
pub fn regressor(nu: &Vec3, alpha_dot: &Vec3) -> [[f64; PARAMETERS]; 3] {
    let (u, v, r) = (nu.x, nu.y, nu.z);
    let (au, av, ar) = (u.abs(), v.abs(), r.abs());
    let a = alpha_dot;
    let damping = [-v, -av * v, -ar * v, -r, -av * r, -ar * r];
    let mut y = [[0.0; PARAMETERS]; 3];
    // M α̇ + C(ν)ν: m11, m22, m23, m33.
    y[0][..4].copy_from_slice(&[a.x, -v * r, -r * r, 0.0]);
    y[1][..4].copy_from_slice(&[u * r, a.y, a.z, 0.0]);
    y[2][..4].copy_from_slice(&[-u * v, v * u, a.y + r * u, a.z]);
    // D(ν)ν = −(X_u u + X_|u|u |u|u, …): the damping coefficients enter with a minus.
    y[0][4] = -u;
    y[0][5] = -au * u;
    y[1][6..12].copy_from_slice(&damping);
    y[2][12..18].copy_from_slice(&damping);
    y
}

impl Adaptive {
    /// The law with gains `g` (checked by [`AdaptiveGains::check`]).
    pub fn new(g: AdaptiveGains) -> Self {
        Self {
            bounds: g.bounds(),
            g,
        }
    }

    /// Rᵀ(ψ)z₁, z₂ and α̇ of `obs` (module docs).
    pub fn errors(&self, obs: &Observation) -> (Vec3, Vec3, Vec3) {
        let (k1, e) = (&self.g.k1, &self.g.error_limit);
        let r = rotation(obs.eta.z);
        let rt = r.transpose();
        let z1 = obs.eta - obs.eta_ref;
        let z1_dot = r * obs.nu - obs.eta_ref_dot;
        let sat = Vec3::from_fn(|k, _| z1[k].clamp(-e[k], e[k]));
        let sat_dot = Vec3::from_fn(|k, _| if z1[k].abs() < e[k] { z1_dot[k] } else { 0.0 });
        let w = obs.eta_ref_dot - sat.component_mul(&Vec3::from(*k1));
        let w_dot = obs.eta_ref_ddot - sat_dot.component_mul(&Vec3::from(*k1));
        let alpha = rt * w;
        // d/dψ Rᵀ(ψ) = [[−s, c, 0], [−c, −s, 0], [0, 0, 0]], s and c from R(ψ).
        let (s, c) = (r[(1, 0)], r[(0, 0)]);
        let drt_w = Vec3::new(-s * w.x + c * w.y, -c * w.x - s * w.y, 0.0);
        let alpha_dot = drt_w * obs.nu.z + rt * w_dot;
        (rt * z1, obs.nu - alpha, alpha_dot)
    }

    /// The box Θ this law keeps θ̂ in.
    pub fn bounds(&self) -> &[(f64, f64); PARAMETERS] {
        &self.bounds
    }
}

impl Law for Adaptive {
    fn name(&self) -> &str {
        "adaptive"
    }

    fn states(&self) -> usize {
        PARAMETERS
    }

    fn torque(&self, obs: &Observation, theta: &[f64], theta_dot: &mut [f64]) -> Vec3 {
        let (z1_body, z2, alpha_dot) = self.errors(obs);
        let y = regressor(&obs.nu, &alpha_dot);
        let mut yt = Vec3::zeros();
        for (k, row) in y.iter().enumerate() {
            yt[k] = row.iter().zip(theta).map(|(a, b)| a * b).sum();
        }
        for (j, d) in theta_dot.iter_mut().enumerate() {
            let gamma = if j < 4 {
                self.g.gamma_mass
            } else {
                self.g.gamma_damping
            };
            let raw = -gamma * (y[0][j] * z2.x + y[1][j] * z2.y + y[2][j] * z2.z);
            let (lo, hi) = self.bounds[j];
            *d = if (theta[j] >= hi && raw > 0.0) || (theta[j] <= lo && raw < 0.0) {
                0.0
            } else {
                raw
            };
        }
        -z1_body - z2.component_mul(&Vec3::from(self.g.k2)) + yt
    }

    fn project(&self, theta: &mut [f64]) {
        for (t, (lo, hi)) in theta.iter_mut().zip(&self.bounds) {
            *t = t.clamp(*lo, *hi);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::scenario::Scenario;
    use crate::model::plant::Plant;

    /// Y(ν, a)θ is M a + C(ν)ν + D(ν)ν of the plant whose coefficients θ lists.
    #[test]
    fn the_regressor_times_the_true_coefficients_is_the_plants_model() {
        let mut v = Scenario::paper().vehicles[1].clone();
        // Every coefficient non-zero, so each column of Y is checked.
        for (i, c) in [
            &mut v.y_rv,
            &mut v.y_vr,
            &mut v.y_rr,
            &mut v.n_vv,
            &mut v.n_rv,
            &mut v.n_r,
            &mut v.n_vr,
            &mut v.n_rr,
            &mut v.y_rdot,
        ]
        .into_iter()
        .enumerate()
        {
            *c = -0.3 - 0.1 * i as f64;
        }
        let plant = Plant::new(&v).without_delta();
        let m = plant.mass();
        let theta = [
            m.m11, m.m22, m.m23, m.m33, v.x_u, v.x_uu, v.y_v, v.y_vv, v.y_rv, v.y_r, v.y_vr,
            v.y_rr, v.n_v, v.n_vv, v.n_rv, v.n_r, v.n_vr, v.n_rr,
        ];
        let (nu, a) = (Vec3::new(1.3, -0.4, 0.7), Vec3::new(-2.0, 0.5, 3.0));
        let y = regressor(&nu, &a);
        let want = m.matrix() * a + plant.coriolis(&nu) + plant.damping(&nu);
        for k in 0..3 {
            let got: f64 = y[k].iter().zip(&theta).map(|(p, q)| p * q).sum();
            assert!(
                (got - want[k]).abs() < 1e-12,
                "row {k}: {got} vs {}",
                want[k]
            );
        }
    }

    #[test]
    fn the_projection_stops_a_rate_that_pushes_out_and_clamps() {
        let law = Adaptive::new(AdaptiveGains {
            gamma_mass: 1.0,
            gamma_damping: 1.0,
            ..AdaptiveGains::default()
        });
        let obs = Observation {
            t_s: 0.0,
            eta: Vec3::new(0.1, 0.0, 0.0),
            nu: Vec3::new(1.0, 0.0, 0.0),
            ..Observation::default()
        };
        let mut theta = [0.0; PARAMETERS];
        let mut d = [0.0; PARAMETERS];
        law.torque(&obs, &theta, &mut d);
        // z₂ₓ > 0 and Y's m11 entry α̇ₓ < 0 push m11 up; X_u's entry −u < 0 pushes X_u up.
        assert!(d[0] > 0.0 && d[4] > 0.0, "{d:?}");
        theta[4] = 100.0;
        law.torque(&obs, &theta, &mut d);
        assert_eq!(d[4], 0.0);
        theta[0] = -3.0;
        theta[5] = 1e9;
        law.project(&mut theta);
        assert_eq!((theta[0], theta[5]), (0.0, 100.0));
    }
}
