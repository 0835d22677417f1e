//! Layer 1: the cooperative estimator (eqs. DAO and adaptation law).
//!
//! ```text
//! χ̂̇ᵢ = Âᵢ χ̂ᵢ + β₁ Σⱼ aᵢⱼ (χ̂ⱼ − χ̂ᵢ)
//! Â̇ᵢ = β₂ Σⱼ aᵢⱼ (Âⱼ − Âᵢ)
//! ```
//! with j over nodes 0..=N, node 0's estimate being the exact (χ₀, A₀). Zero initial
//! conditions (model-decisions §7). The neighbours' values enter only through a
//! [`Coupling`], built once per communication step from the values published at t_k and held
//! over the step (model-decisions §16): Σⱼ aᵢⱼ χ̂ⱼ(t_k), Σⱼ aᵢⱼ Âⱼ(t_k) and dᵢ = Σⱼ aᵢⱼ.
//! Summation runs in ascending j, so every runner gets the same bits.
//!
//! The tracking reference of layer 2 is η̂_d,i = η̂ᵢ + dᵢ* and its derivative is the first
//! three rows of χ̂̇ᵢ, computed locally (model-decisions §8).

use serde::{Deserialize, Serialize};

use crate::check::Problems;
use crate::{Mat6, Vec6};

/// One node's observer estimate (χ̂, Â): what it publishes each step.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Estimate {
    /// χ̂, the estimate of the leader's state χ₀ = col(η₀, ν₀).
    pub chi: Vec6,
    /// Â, the estimate of the leader's matrix A₀.
    pub a: Mat6,
}

impl Estimate {
    /// The paper's initial condition: χ̂ = 0, Â = 0.
    pub fn zero() -> Self {
        Self {
            chi: Vec6::zeros(),
            a: Mat6::zeros(),
        }
    }
}

/// Layer-1 gains β₁ and β₂ (eqs. DAO and adaptation law): the scenario's `[observer]`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ObserverGains {
    /// β₁, state-consensus gain, 1/s. Default 5.
    #[serde(default = "default_beta")]
    pub beta1: f64,
    /// β₂, matrix-consensus gain, 1/s. Default 5.
    #[serde(default = "default_beta")]
    pub beta2: f64,
}

/// The neighbours' held contribution to one agent's observer over one step.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Coupling {
    /// Σⱼ aᵢⱼ χ̂ⱼ(t_k).
    pub chi_sum: Vec6,
    /// Σⱼ aᵢⱼ Âⱼ(t_k).
    pub a_sum: Mat6,
    /// dᵢ = Σⱼ aᵢⱼ.
    pub degree: f64,
}

impl Coupling {
    /// Zero-order hold of the neighbours' estimates at t_k: `(aᵢⱼ, estimate of j)` pairs in
    /// ascending j.
    pub fn zoh<'a>(neighbours: impl IntoIterator<Item = (f64, &'a Estimate)>) -> Self {
        let mut c = Coupling {
            chi_sum: Vec6::zeros(),
            a_sum: Mat6::zeros(),
            degree: 0.0,
        };
        for (w, e) in neighbours {
            c.chi_sum += e.chi * w;
            c.a_sum += e.a * w;
            c.degree += w;
        }
        c
    }
}

/// (χ̂̇, Â̇) at the estimate `own` under the held `coupling`.
pub fn derivative(gains: &ObserverGains, own: &Estimate, coupling: &Coupling) -> Estimate {
    Estimate {
        chi: own.a * own.chi + (coupling.chi_sum - own.chi * coupling.degree) * gains.beta1,
        a: (coupling.a_sum - own.a * coupling.degree) * gains.beta2,
    }
}

/// How neighbours' estimates are held over a communication step (the scenario's
/// `neighbour_hold`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum NeighbourHold {
    /// Zero-order hold: the value published at t_k (§16).
    Zoh,
    /// Propagated with the neighbour's own Âⱼ (the default, B11).
    #[default]
    Model,
}

fn default_beta() -> f64 {
    5.0
}

impl Default for ObserverGains {
    fn default() -> Self {
        Self {
            beta1: default_beta(),
            beta2: default_beta(),
        }
    }
}

impl ObserverGains {
    /// Checks the gains under `key` (`observer`) into `p`.
    pub fn check(&self, key: &str, p: &mut Problems) {
        p.positive(&format!("{key}.beta1"), self.beta1);
        p.positive(&format!("{key}.beta2"), self.beta2);
    }
}
