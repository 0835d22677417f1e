//! A spread start: a scenario's `[start]` table draws every vehicle's initial pose and
//! velocity around the ones the scenario gives, so that a seed gives a distribution of runs
//! even over the ideal channel (issue 34: the benchmark's mean and confidence interval over
//! seeds). Off by default: without the table the vehicles start exactly as written.
//!
//! Agent i's start η(0) = (x, y, ψ), ν(0) = (u, v, r), as listed (or as `[fleet]` made it,
//! [`crate::config::fleet`]: this spread comes on top of the fleet's), is moved to
//!
//! * (x + ρ cos θ, y + ρ sin θ) with ρ = `position_spread_m`·√U₁ and θ = 2πU₂: a point
//!   uniform in a disc of that radius;
//! * ψ + `heading_spread_rad`·(2U₃ − 1);
//! * u + `surge_spread_m_s`·(2U₄ − 1), v + `sway_spread_m_s`·(2U₅ − 1),
//!   r + `yaw_rate_spread_rad_s`·(2U₆ − 1);
//!
//! U₁ … U₆ uniform on [0, 1), drawn in that order from the key (`seed`, default the scenario's;
//! [`Purpose::Start`]; agent id; step 0) ([`crate::world::random`]): agent i's start depends on
//! nothing but the seed and i, in every backend. The plan applies it once
//! ([`crate::config::plan::Plan::new`]); `resolved.toml` lists the drawn starts in the
//! vehicles and keeps the table under `start`, so a run of `resolved.toml` starts the same.

use serde::{Deserialize, Serialize};

use crate::check::Problems;
use crate::model::plant::VehicleConfig;
use crate::world::random::{Purpose, draws};

/// A scenario's `[start]` table (module docs). Every spread defaults to 0 (none).
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct StartSpread {
    /// Radius of the disc the start position is drawn in around the given one, m. Default 0.
    #[serde(default)]
    pub position_spread_m: f64,
    /// The initial heading is the given one ± up to this, rad. Default 0.
    #[serde(default)]
    pub heading_spread_rad: f64,
    /// The initial surge velocity u is the given one ± up to this, m/s. Default 0.
    #[serde(default)]
    pub surge_spread_m_s: f64,
    /// The initial sway velocity v is the given one ± up to this, m/s. Default 0.
    #[serde(default)]
    pub sway_spread_m_s: f64,
    /// The initial yaw rate r is the given one ± up to this, rad/s. Default 0.
    #[serde(default)]
    pub yaw_rate_spread_rad_s: f64,
    /// The seed of the draws. Default: the scenario's `seed`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub seed: Option<u64>,
}

impl StartSpread {
    /// Checks the table's values (keys named `start.…`): finite and ≥ 0.
    pub(crate) fn check(&self, p: &mut Problems) {
        p.non_negative("start.position_spread_m", self.position_spread_m);
        p.non_negative("start.heading_spread_rad", self.heading_spread_rad);
        p.non_negative("start.surge_spread_m_s", self.surge_spread_m_s);
        p.non_negative("start.sway_spread_m_s", self.sway_spread_m_s);
        p.non_negative("start.yaw_rate_spread_rad_s", self.yaw_rate_spread_rad_s);
    }

    /// Moves every vehicle's η(0) and ν(0) by its draws (module docs), with the table's seed
    /// or else `scenario_seed`.
    pub fn apply(&self, vehicles: &mut [VehicleConfig], scenario_seed: u64) {
        let seed = self.seed.unwrap_or(scenario_seed);
        for v in vehicles {
            let mut d = draws(seed, Purpose::Start, u64::from(v.id), 0);
            let rho = self.position_spread_m * d.uniform().sqrt();
            let theta = std::f64::consts::TAU * d.uniform();
            let mut sym = |spread: f64| spread * (2.0 * d.uniform() - 1.0);
            let turn = sym(self.heading_spread_rad);
            let dnu = [
                sym(self.surge_spread_m_s),
                sym(self.sway_spread_m_s),
                sym(self.yaw_rate_spread_rad_s),
            ];
            v.eta0[0] += rho * libm::cos(theta);
            v.eta0[1] += rho * libm::sin(theta);
            v.eta0[2] += turn;
            for (n, dn) in v.nu0.iter_mut().zip(dnu) {
                *n += dn;
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::scenario::Scenario;

    fn spread() -> StartSpread {
        StartSpread {
            position_spread_m: 3.0,
            heading_spread_rad: 0.2,
            surge_spread_m_s: 0.5,
            sway_spread_m_s: 0.4,
            yaw_rate_spread_rad_s: 0.1,
            seed: None,
        }
    }

    #[test]
    fn every_start_moves_within_its_spread_and_the_same_seed_draws_the_same() {
        let given = Scenario::paper().vehicles;
        let mut a = given.clone();
        spread().apply(&mut a, 7);
        let mut b = given.clone();
        spread().apply(&mut b, 7);
        assert_eq!(a, b);
        let mut c = given.clone();
        spread().apply(&mut c, 8);
        assert_ne!(a, c);
        for (g, v) in given.iter().zip(&a) {
            let moved = libm::hypot(v.eta0[0] - g.eta0[0], v.eta0[1] - g.eta0[1]);
            assert!(moved > 0.0 && moved <= 3.0, "{moved}");
            assert!((v.eta0[2] - g.eta0[2]).abs() <= 0.2);
            for (k, s) in [0.5, 0.4, 0.1].into_iter().enumerate() {
                let dn = v.nu0[k] - g.nu0[k];
                assert!(dn != 0.0 && dn.abs() <= s, "nu0[{k}] moved by {dn}");
            }
        }
    }

    #[test]
    fn a_spread_of_zero_leaves_the_start_as_given_and_an_agent_draws_alone() {
        let given = Scenario::paper().vehicles;
        let mut a = given.clone();
        StartSpread::default().apply(&mut a, 3);
        assert_eq!(a, given);
        // Agent 2's start does not depend on the other vehicles.
        let mut all = given.clone();
        spread().apply(&mut all, 3);
        let mut alone = vec![given[1].clone()];
        spread().apply(&mut alone, 3);
        assert_eq!(alone[0], all[1]);
    }

    #[test]
    fn the_disc_is_filled_uniformly() {
        // Over many seeds, half the draws land within r/sqrt(2) (a uniform disc), not r/2.
        let given = Scenario::paper().vehicles[..1].to_vec();
        let inner = (0..4000u64)
            .filter(|&s| {
                let mut v = given.clone();
                spread().apply(&mut v, s);
                let d = libm::hypot(
                    v[0].eta0[0] - given[0].eta0[0],
                    v[0].eta0[1] - given[0].eta0[1],
                );
                d <= 3.0 * std::f64::consts::FRAC_1_SQRT_2
            })
            .count();
        assert!((1850..=2150).contains(&inner), "{inner} of 4000");
    }
}
