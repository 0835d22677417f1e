//! `kind = "ddl"`: the decentralized deterministic learning (DDL) controller (eqs. virtual
//! control, DDL feedback, robust law) and the constant-weight law of eq. (42), in the form
//! fixed by model-decisions §9 and §14:
//!
//! ```text
//! z₁ = η − η̂_d                       η̂_d = η̂ᵢ + dᵢ*, η̂̇_d from the observer (§8)
//! α  = sat(Jᵀ(ψ)(−K₁z₁ + η̂̇_d))       sat clamps each component to ±virtual_control_limit
//! z₂ = ν − α
//! τ  = −Jᵀ(ψ)z₁ − K₂z₂ + ŴᵀS(Z)       learning (eq. ddlfeedback), Z = ν (§10)
//! τ  = −Jᵀ(ψ)z₁ − K₂z₂ + W̄ᵀS(Z)       recall (eq. 42)
//! Ŵ̇ₖ = −Γ(S(Z) z₂ₖ + σŴₖ)             learning only (eq. robustlaw)
//! ```
//! J = R(ψ) (§1). α̇ is never computed: M α̇ is part of the unknown F that the network learns.
//! The controller uses nothing of the plant: only η, ν, its own observer and its weights
//! (R(ψ) is the earth frame's, [`crate::world::frames`]).

use crate::Vec3;
use crate::model::controller::ControllerConfig;
use crate::world::frames::rotation;

/// K₁, K₂ (diagonals), Γ, σ and the virtual-control guard.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Gains {
    /// Diagonal of K₁.
    pub k1: Vec3,
    /// Diagonal of K₂.
    pub k2: Vec3,
    /// Γ.
    pub gamma: f64,
    /// σ.
    pub sigma: f64,
    /// |αₖ| ≤ this (may be +∞).
    pub alpha_limit: f64,
}

impl From<&ControllerConfig> for Gains {
    fn from(c: &ControllerConfig) -> Self {
        Self {
            k1: Vec3::from(c.k1),
            k2: Vec3::from(c.k2),
            gamma: c.gamma,
            sigma: c.sigma,
            alpha_limit: c.virtual_control_limit,
        }
    }
}

/// The backstepping errors and the virtual control at one instant.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Backstep {
    /// z₁ = η − η̂_d.
    pub z1: Vec3,
    /// α (after the guard).
    pub alpha: Vec3,
    /// z₂ = ν − α.
    pub z2: Vec3,
}

/// z₁, α and z₂ from the state, the reference η̂_d and its derivative η̂̇_d.
pub fn backstep(g: &Gains, eta: &Vec3, nu: &Vec3, eta_ref: &Vec3, eta_ref_dot: &Vec3) -> Backstep {
    let z1 = eta - eta_ref;
    let raw = rotation(eta.z).transpose() * (eta_ref_dot - z1.component_mul(&g.k1));
    let alpha = raw.map(|a| a.clamp(-g.alpha_limit, g.alpha_limit));
    Backstep {
        z1,
        alpha,
        z2: nu - alpha,
    }
}

/// τ = −Jᵀz₁ − K₂z₂ + `nn`, where `nn` is ŴᵀS(Z) (learning) or W̄ᵀS(Z) (recall).
pub fn torque(g: &Gains, psi: f64, b: &Backstep, nn: &Vec3) -> Vec3 {
    -(rotation(psi).transpose() * b.z1) - b.z2.component_mul(&g.k2) + nn
}

/// The learning law in its plain dense form, Ŵ̇ₖ = −Γ(S z₂ₖ + σŴₖ), into `out` (output-major
/// like the weights). The simulator uses the equivalent low-rank RK4 of
/// [`crate::model::integration`]; this form is the reference it is tested against.
pub fn weight_rate(g: &Gains, s: &[f64], z2: &Vec3, w: &[f64], out: &mut [f64]) {
    let n = s.len();
    for k in 0..3 {
        let (wk, ok) = (&w[k * n..(k + 1) * n], &mut out[k * n..(k + 1) * n]);
        for ((o, si), wi) in ok.iter_mut().zip(s).zip(wk) {
            *o = -g.gamma * (si * z2[k] + g.sigma * wi);
        }
    }
}

/// The DDL law has its own integrator ([`crate::model::integration::substep`]: Ŵ, 3·P³
/// numbers, in low-rank RK4 form), so it is not a [`crate::model::controller::Law`]; the
/// other kinds are.
pub const NAME: &str = "ddl";
