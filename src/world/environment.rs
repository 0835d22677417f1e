//! The water and the sensors: an ocean current, measurement noise and thruster limits
//! (the scenario's `[environment]` and each vehicle's `tau_limit`; decision B14 in
//! `docs/model-decisions.md`). All off by default, and then nothing here is evaluated, so
//! the default run keeps its bits.
//!
//! * **Current**: an earth-frame velocity V_c(t) = V + A sin(2πt/T + φ) (north, east),
//!   irrotational. It enters the plant through the relative velocity ν_r = ν − ν_c,
//!   ν_c = R(ψ)ᵀV_c, as in Fossen's equations of relative motion:
//!   M_RB ν̇ + C_RB(ν)ν + M_A ν̇_r + C_A(ν_r)ν_r + D(ν_r)ν_r + Δ(ν_r) = τ, η̇ = R(ψ)ν.
//!   The rigid-body terms see the absolute velocity, the hydrodynamic ones (added mass,
//!   its Coriolis, damping, and the unmodelled Δ, taken as hydrodynamic) the relative one;
//!   kinematics use the absolute velocity ([`crate::model::plant::Plant::derivative_in`]).
//! * **Noise**: the controller sees η + n_η and ν + n_ν, with n drawn once per step k from
//!   N(0, diag(σ²)) keyed (seed, noise, agent, k) ([`crate::world::random`]) and held over the step
//!   (a sensor sampled at the communication rate). The network's input Z is the measured ν.
//!   The observer uses no own-vehicle measurement (layer 1 estimates the leader only).
//! * **Thrust limits**: the plant gets τ clamped per component to ±`tau_limit`; the
//!   controller's law is unchanged (it never reads τ back): under saturation z₂ grows, the
//!   learning law Ŵ̇ = −Γ(S z₂ + σŴ) keeps adapting on it (no anti-windup in the paper), and
//!   only σ bounds Ŵ.

use serde::{Deserialize, Serialize};

use crate::check::Problems;
use crate::world::random::{self, Purpose};
use crate::{Mat3, Vec3};

/// An earth-frame current V_c(t) = V + A sin(ωt + φ), m/s (z component 0).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Current {
    /// V, (north, east), m/s.
    pub mean: [f64; 2],
    /// A, m/s.
    pub amplitude: [f64; 2],
    /// ω = 2π / T, rad/s.
    pub omega: f64,
    /// φ, rad.
    pub phase: f64,
}

impl Current {
    /// (V_c(t), V̇_c(t)) in the earth frame.
    pub fn at(&self, t: f64) -> (Vec3, Vec3) {
        let (s, c) = libm::sincos(self.omega * t + self.phase);
        let v = Vec3::new(
            self.mean[0] + self.amplitude[0] * s,
            self.mean[1] + self.amplitude[1] * s,
            0.0,
        );
        let dv = Vec3::new(
            self.amplitude[0] * self.omega * c,
            self.amplitude[1] * self.omega * c,
            0.0,
        );
        (v, dv)
    }

    /// (ν_c, ν̇_c) in the body frame of a vehicle at heading ψ turning at r:
    /// ν_c = R(ψ)ᵀV_c, ν̇_c = −S(r)ν_c + R(ψ)ᵀV̇_c.
    pub fn body(&self, t: f64, psi: f64, r: f64) -> (Vec3, Vec3) {
        let (v, dv) = self.at(t);
        let rt: Mat3 = crate::world::frames::rotation(psi).transpose();
        let nu_c = rt * v;
        let nu_c_dot = Vec3::new(r * nu_c.y, -r * nu_c.x, 0.0) + rt * dv;
        (nu_c, nu_c_dot)
    }
}

/// One step's measurement noise: what the controller sees is (η + `eta`, ν + `nu`).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Noise {
    /// n_η, (m, m, rad).
    pub eta: Vec3,
    /// n_ν, (m/s, m/s, rad/s).
    pub nu: Vec3,
}

/// The standard deviations of the measurement noise.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct NoiseStd {
    /// σ of η, (m, m, rad).
    pub eta: [f64; 3],
    /// σ of ν, (m/s, m/s, rad/s).
    pub nu: [f64; 3],
}

impl NoiseStd {
    /// The noise of agent `agent` at step k: six standard normals of the key (seed, noise,
    /// agent, k), in the order x, y, ψ, u, v, r, times their σ.
    pub fn draw(&self, seed: u64, agent: u32, k: u64) -> Noise {
        let mut d = random::draws(seed, Purpose::Noise, u64::from(agent), k);
        let mut z = [0.0; 6];
        for v in &mut z {
            *v = d.normal();
        }
        Noise {
            eta: Vec3::new(self.eta[0] * z[0], self.eta[1] * z[1], self.eta[2] * z[2]),
            nu: Vec3::new(self.nu[0] * z[3], self.nu[1] * z[4], self.nu[2] * z[5]),
        }
    }
}

/// What one vehicle meets: the current, its sensors' noise, its thrusters' limits.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Environment {
    /// The current (`None`: still water).
    pub current: Option<Current>,
    /// The noise (`None`: exact measurements).
    pub noise: Option<NoiseStd>,
    /// |τₖ| ≤ this per component (`None`: no limit).
    pub tau_limit: Option<Vec3>,
    /// The scenario seed (for the noise).
    pub seed: u64,
}

impl Environment {
    /// A vehicle's environment in the validated table `e`, with its thrusters' `tau_limit`
    /// and the scenario's `seed` (for the noise).
    pub fn of(e: &EnvironmentConfig, tau_limit: Option<[f64; 3]>, seed: u64) -> Self {
        let current =
            (e.current_m_s != [0.0; 2] || e.current_amplitude_m_s != [0.0; 2]).then(|| Current {
                mean: e.current_m_s,
                amplitude: e.current_amplitude_m_s,
                omega: std::f64::consts::TAU / e.current_period_s,
                phase: e.current_phase_rad,
            });
        let noise =
            (e.eta_noise_std != [0.0; 3] || e.nu_noise_std != [0.0; 3]).then_some(NoiseStd {
                eta: e.eta_noise_std,
                nu: e.nu_noise_std,
            });
        Self {
            current,
            noise,
            tau_limit: tau_limit.map(Vec3::from),
            seed,
        }
    }

    /// τ as the thrusters deliver it.
    pub fn saturate(&self, tau: Vec3) -> Vec3 {
        match self.tau_limit {
            None => tau,
            Some(l) => Vec3::new(
                tau.x.clamp(-l.x, l.x),
                tau.y.clamp(-l.y, l.y),
                tau.z.clamp(-l.z, l.z),
            ),
        }
    }

    /// Agent `id`'s measurement noise at step k (`None` without noise).
    pub fn noise_at(&self, id: u32, k: u64) -> Option<Noise> {
        self.noise.map(|n| n.draw(self.seed, id, k))
    }
}

/// The water and the sensors: the scenario's `[environment]` (module docs).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct EnvironmentConfig {
    /// Constant part V of the ocean current, earth frame (north, east), m/s. Default [0, 0].
    #[serde(default)]
    pub current_m_s: [f64; 2],
    /// Amplitude A of its sinusoidal part V_c(t) = V + A sin(2πt/T + φ), m/s. Default [0, 0].
    #[serde(default)]
    pub current_amplitude_m_s: [f64; 2],
    /// Period T of the sinusoidal part, s. Default 600.
    #[serde(default = "default_current_period")]
    pub current_period_s: f64,
    /// Phase φ of the sinusoidal part, rad. Default 0.
    #[serde(default)]
    pub current_phase_rad: f64,
    /// Standard deviations of the noise on the η the controller sees, (m, m, rad).
    /// Default [0, 0, 0].
    #[serde(default)]
    pub eta_noise_std: [f64; 3],
    /// Standard deviations of the noise on the ν the controller (and its network) sees,
    /// (m/s, m/s, rad/s). Default [0, 0, 0].
    #[serde(default)]
    pub nu_noise_std: [f64; 3],
}

impl Default for EnvironmentConfig {
    fn default() -> Self {
        Self {
            current_m_s: [0.0; 2],
            current_amplitude_m_s: [0.0; 2],
            current_period_s: default_current_period(),
            current_phase_rad: 0.0,
            eta_noise_std: [0.0; 3],
            nu_noise_std: [0.0; 3],
        }
    }
}

fn default_current_period() -> f64 {
    600.0
}

impl EnvironmentConfig {
    /// Checks the table under `key` (`environment`) into `p`.
    pub fn check(&self, key: &str, p: &mut Problems) {
        p.finite_all(&format!("{key}.current_m_s"), &self.current_m_s);
        p.finite_all(
            &format!("{key}.current_amplitude_m_s"),
            &self.current_amplitude_m_s,
        );
        p.positive(&format!("{key}.current_period_s"), self.current_period_s);
        p.finite(&format!("{key}.current_phase_rad"), self.current_phase_rad);
        for (name, v) in [
            ("eta_noise_std", &self.eta_noise_std),
            ("nu_noise_std", &self.nu_noise_std),
        ] {
            for (i, x) in v.iter().enumerate() {
                p.non_negative(&format!("{key}.{name}[{i}]"), *x);
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_current_and_its_rate_are_consistent() {
        let c = Current {
            mean: [0.3, -0.2],
            amplitude: [0.1, 0.05],
            omega: 0.01,
            phase: 0.4,
        };
        let h = 1e-3;
        let (a, _) = c.at(10.0 - h);
        let (b, _) = c.at(10.0 + h);
        let (_, dv) = c.at(10.0);
        assert!(((b - a) / (2.0 * h) - dv).norm() < 1e-9);
        // ν_ċ is the derivative of R(ψ(t))ᵀV_c(t) with ψ̇ = r.
        let (psi, r) = (0.7, 0.3);
        let (n0, _) = c.body(10.0 - h, psi - r * h, r);
        let (n1, _) = c.body(10.0 + h, psi + r * h, r);
        let (_, nd) = c.body(10.0, psi, r);
        assert!(((n1 - n0) / (2.0 * h) - nd).norm() < 1e-7);
    }

    #[test]
    fn noise_is_keyed_and_scaled() {
        let s = NoiseStd {
            eta: [0.1, 0.0, 0.01],
            nu: [0.0, 0.02, 0.0],
        };
        let a = s.draw(3, 2, 100);
        assert_eq!(a, s.draw(3, 2, 100));
        assert_ne!(a, s.draw(3, 2, 101));
        assert_ne!(a, s.draw(3, 1, 100));
        assert_ne!(a, s.draw(4, 2, 100));
        assert_eq!((a.eta.y, a.nu.x, a.nu.z), (0.0, 0.0, 0.0));
        assert!(a.eta.x != 0.0 && a.nu.y != 0.0);
    }

    #[test]
    fn saturation_clamps_each_component() {
        let e = Environment {
            tau_limit: Some(Vec3::new(10.0, 20.0, 5.0)),
            ..Default::default()
        };
        assert_eq!(
            e.saturate(Vec3::new(-30.0, 3.0, 9.0)),
            Vec3::new(-10.0, 3.0, 5.0)
        );
        assert_eq!(
            Environment::default().saturate(Vec3::new(1e9, 0.0, -1e9)),
            Vec3::new(1e9, 0.0, -1e9)
        );
    }
}
