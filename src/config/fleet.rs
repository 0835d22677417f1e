//! Generated fleets: N vehicles in a formation, from a scenario's `[fleet]` table.
//!
//! Without `[fleet]` a scenario lists its vehicles and nothing here runs (the paper's scenario
//! is exactly as written). With it, [`expand`] makes the vehicles of agents 1..=N (N: the
//! table's `agents`, default the topology's) before the run is planned
//! ([`crate::config::plan::Plan::new`]); `resolved.toml` then lists them like a written scenario (and
//! the table they came from under `fleet`).
//!
//! * **Vehicles**: the templates cycled in order, agent i gets template (i − 1) mod T. The
//!   templates are the scenario's `[[vehicles]]` if it lists any, else Table 1's five AUVs
//!   (with their Δᵢ).
//! * **Uncertainty** u: every mass, inertia, added-mass and damping coefficient of agent i
//!   (`mass_kg`, `iz_kg_m2`, `x_udot` … `n_rr`) and each component of its Δᵢ (`delta_scale`)
//!   is multiplied by its own factor 1 + u(2U − 1), U uniform on [0, 1): a factor in
//!   [1 − u, 1 + u). u = 0 leaves the templates exactly as they are.
//! * **Formation** (the offsets dᵢ* from the leader, earth frame, heading offset 0), with s the
//!   `spacing_m` and slot k = i − 1:
//!   - `circle`: N slots on a circle around the leader, neighbours s apart: radius
//!     s / (2 sin(π/N)), slot k at angle 2πk/N from north;
//!   - `line`: abreast, along the east axis, centred: (0, (k − (N − 1)/2)·s);
//!   - `wedge`: agent 1 on the leader, then pairs behind it on two arms at ±45° from south,
//!     s apart along each arm (k odd: the east arm, k even: the west arm, at ⌈k/2⌉·s);
//!   - `grid`: ⌈√N⌉ columns, rows s apart to the south, columns s apart to the east, centred.
//! * **Start**: agent i starts on its slot, η(0) = η₀(0) + dᵢ*, moved by a point uniform in a
//!   disc of radius `position_spread_m` and turned by a heading uniform in
//!   ±`heading_spread_rad`; ν(0) = 0.
//! * **Thrusters**: `tau_limit` for every vehicle whose template has none.
//!
//! Every draw is keyed (fleet `seed`, default the scenario's `seed`; [`Purpose::Fleet`]; agent
//! id; step 0 for the coefficients, 1 for the start) ([`crate::world::random`]), so agent i's vehicle
//! does not depend on N, and the coefficients not on the spreads.

use serde::{Deserialize, Serialize};

use crate::check::Problems;
use crate::model::plant::VehicleConfig;
use crate::world::random::{Purpose, draws};

/// The shape of a generated formation (module docs).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Formation {
    /// On a circle around the leader (the default).
    #[default]
    Circle,
    /// Abreast along the east axis.
    Line,
    /// A V behind agent 1.
    Wedge,
    /// Rows and columns.
    Grid,
}

/// A scenario's `[fleet]` table (module docs).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FleetConfig {
    /// N, the number of vehicles. Default: the topology's number of agents (it must match).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub agents: Option<u32>,
    /// `"circle"`, `"line"`, `"wedge"` or `"grid"`. Default `"circle"`.
    #[serde(default)]
    pub formation: Formation,
    /// Distance between neighbouring slots, m. Default 10.
    #[serde(default = "default_spacing")]
    pub spacing_m: f64,
    /// Relative perturbation u of every coefficient: each scaled by a factor in [1 − u, 1 + u),
    /// 0 ≤ u < 1. Default 0.
    #[serde(default)]
    pub uncertainty: f64,
    /// Radius of the disc the start is spread over around the slot, m. Default 0.
    #[serde(default)]
    pub position_spread_m: f64,
    /// The initial heading is the leader's ± up to this, rad. Default 0.
    #[serde(default)]
    pub heading_spread_rad: f64,
    /// The seed of the fleet's draws. Default: the scenario's `seed`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub seed: Option<u64>,
    /// Every generated vehicle's thrust limits (N, N, N·m), where its template has none.
    /// Default: the templates' (Table 1's have none).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub tau_limit: Option<[f64; 3]>,
}

fn default_spacing() -> f64 {
    10.0
}

impl Default for FleetConfig {
    fn default() -> Self {
        Self {
            agents: None,
            formation: Formation::Circle,
            spacing_m: default_spacing(),
            uncertainty: 0.0,
            position_spread_m: 0.0,
            heading_spread_rad: 0.0,
            seed: None,
            tau_limit: None,
        }
    }
}

impl FleetConfig {
    /// Checks the table's values (keys named `fleet.…`).
    pub(crate) fn check(&self, p: &mut Problems) {
        if let Some(n) = self.agents
            && !(1..=10_000).contains(&n)
        {
            p.push(format!("fleet.agents must be in 1..=10000 (got {n})"));
        }
        p.positive("fleet.spacing_m", self.spacing_m);
        if !(self.uncertainty >= 0.0 && self.uncertainty < 1.0) {
            p.push(format!(
                "fleet.uncertainty must be in [0, 1) (got {})",
                self.uncertainty
            ));
        }
        p.non_negative("fleet.position_spread_m", self.position_spread_m);
        p.non_negative("fleet.heading_spread_rad", self.heading_spread_rad);
        if let Some(l) = self.tau_limit {
            for (i, x) in l.iter().enumerate() {
                if !(*x > 0.0) {
                    p.push(format!(
                        "fleet.tau_limit[{i}] must be > 0 (or inf for no limit) (got {x})"
                    ));
                }
            }
        }
    }
}

/// The offset dᵢ* (x, y) of slot `k` of `n` in `formation` with spacing `s` (module docs).
pub fn slot(formation: Formation, k: u32, n: u32, s: f64) -> [f64; 2] {
    let (k, nf) = (f64::from(k), f64::from(n));
    match formation {
        Formation::Circle if n < 2 => [0.0, 0.0],
        Formation::Circle => {
            let radius = s / (2.0 * libm::sin(std::f64::consts::PI / nf));
            let a = std::f64::consts::TAU * k / nf;
            [radius * libm::cos(a), radius * libm::sin(a)]
        }
        Formation::Line => [0.0, (k - (nf - 1.0) / 2.0) * s],
        Formation::Wedge => {
            let arm = (k / 2.0).ceil() * s * std::f64::consts::FRAC_1_SQRT_2;
            let side = if k as u32 % 2 == 1 { 1.0 } else { -1.0 };
            [-arm, side * arm]
        }
        Formation::Grid => {
            let cols = nf.sqrt().ceil();
            let rows = (nf / cols).ceil();
            let (row, col) = ((k / cols).floor(), k % cols);
            [
                -(row - (rows - 1.0) / 2.0) * s,
                (col - (cols - 1.0) / 2.0) * s,
            ]
        }
    }
}

/// The vehicles of agents 1..=`n` that the fleet `f` describes (module docs): `templates`
/// cycled (not empty), placed around the leader's χ₀(0) `chi0`, drawn with the fleet's seed
/// or else `scenario_seed` ([`crate::config::scenario::Scenario::expand_fleet`] picks the
/// templates).
pub fn expand(
    f: &FleetConfig,
    templates: &[VehicleConfig],
    chi0: [f64; 6],
    scenario_seed: u64,
    n: u32,
) -> Vec<VehicleConfig> {
    assert!(!templates.is_empty(), "a fleet needs a template vehicle");
    let seed = f.seed.unwrap_or(scenario_seed);
    (1..=n)
        .map(|id| {
            let mut v = templates[(id as usize - 1) % templates.len()].clone();
            v.id = id;
            perturb(&mut v, f.uncertainty, seed);
            let [dx, dy] = slot(f.formation, id - 1, n, f.spacing_m);
            v.offset = [dx, dy, 0.0];
            let mut d = draws(seed, Purpose::Fleet, u64::from(id), 1);
            let (r, a) = (f.position_spread_m * d.uniform().sqrt(), d.uniform());
            let a = std::f64::consts::TAU * a;
            let turn = f.heading_spread_rad * (2.0 * d.uniform() - 1.0);
            v.eta0 = [
                chi0[0] + dx + r * libm::cos(a),
                chi0[1] + dy + r * libm::sin(a),
                chi0[2] + turn,
            ];
            v.nu0 = [0.0; 3];
            v.tau_limit = v.tau_limit.or(f.tau_limit);
            v
        })
        .collect()
}

/// Scales every coefficient of `v` and its Δ by its own factor in [1 − u, 1 + u).
fn perturb(v: &mut VehicleConfig, u: f64, seed: u64) {
    let mut d = draws(seed, Purpose::Fleet, u64::from(v.id), 0);
    let mut factor = || 1.0 + u * (2.0 * d.uniform() - 1.0);
    let (masses, damping) = v.coefficients_mut();
    for c in masses.into_iter().chain(damping) {
        *c *= factor();
    }
    let base = v.delta_scale.unwrap_or([1.0; 3]);
    let scale = [base[0] * factor(), base[1] * factor(), base[2] * factor()];
    if u > 0.0 {
        v.delta_scale = Some(scale);
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::scenario::Scenario;

    fn expand(s: &Scenario, n: u32) -> Vec<VehicleConfig> {
        s.expand_fleet(n)
    }

    fn fleet(f: FleetConfig) -> Scenario {
        let mut s = Scenario::paper();
        s.vehicles.clear();
        s.fleet = Some(f);
        s
    }

    #[test]
    fn a_circle_of_fifty_has_its_slots_on_the_circle_spacing_apart() {
        let s = fleet(FleetConfig {
            spacing_m: 4.0,
            ..Default::default()
        });
        let v = expand(&s, 50);
        assert_eq!(v.len(), 50);
        let radius = 4.0 / (2.0 * libm::sin(std::f64::consts::PI / 50.0));
        for (k, a) in v.iter().enumerate() {
            assert_eq!(a.id, k as u32 + 1);
            let r = libm::hypot(a.offset[0], a.offset[1]);
            assert!((r - radius).abs() < 1e-9, "agent {}: r = {r}", a.id);
            let b = &v[(k + 1) % 50];
            let gap = libm::hypot(a.offset[0] - b.offset[0], a.offset[1] - b.offset[1]);
            assert!((gap - 4.0).abs() < 1e-9, "gap {gap}");
            // Starts on its slot, still, heading as the leader's.
            assert_eq!(a.eta0, [a.offset[0], 80.0 + a.offset[1], 0.0]);
            assert_eq!(a.nu0, [0.0; 3]);
        }
        // Table 1 cycled, unperturbed.
        let paper = Scenario::paper().vehicles;
        assert_eq!(v[7].mass_kg, paper[2].mass_kg);
        assert_eq!(v[7].delta, paper[2].delta);
        assert_eq!(v[7].delta_scale, None);
    }

    #[test]
    fn line_wedge_and_grid_slots() {
        let at = |f, k, n| slot(f, k, n, 2.0);
        assert_eq!(at(Formation::Line, 0, 3), [0.0, -2.0]);
        assert_eq!(at(Formation::Line, 2, 3), [0.0, 2.0]);
        assert_eq!(at(Formation::Wedge, 0, 5), [-0.0, -0.0]);
        let h = std::f64::consts::SQRT_2;
        assert_eq!(at(Formation::Wedge, 1, 5), [-h, h]);
        assert_eq!(at(Formation::Wedge, 2, 5), [-h, -h]);
        assert_eq!(at(Formation::Wedge, 3, 5), [-2.0 * h, 2.0 * h]);
        // 5 on a grid: 3 columns, 2 rows, centred.
        assert_eq!(at(Formation::Grid, 0, 5), [1.0, -2.0]);
        assert_eq!(at(Formation::Grid, 4, 5), [-1.0, 0.0]);
        assert_eq!(at(Formation::Circle, 0, 1), [0.0, 0.0]);
    }

    #[test]
    fn the_fleets_thrusters_go_to_every_vehicle_whose_template_has_none() {
        let f = FleetConfig {
            tau_limit: Some([3.0, 2.0, 1.0]),
            ..Default::default()
        };
        let mut s = fleet(f.clone());
        assert!(
            expand(&s, 7)
                .iter()
                .all(|v| v.tau_limit == Some([3.0, 2.0, 1.0]))
        );
        s.vehicles = Scenario::paper().vehicles;
        s.vehicles[1].tau_limit = Some([9.0, 9.0, 9.0]);
        let v = expand(&s, 7);
        assert_eq!(v[1].tau_limit, Some([9.0, 9.0, 9.0]));
        assert_eq!(
            v[6].tau_limit,
            Some([9.0, 9.0, 9.0]),
            "agent 7 is template 2 again"
        );
        assert_eq!(v[0].tau_limit, Some([3.0, 2.0, 1.0]));
        let mut p = Problems::default();
        FleetConfig {
            tau_limit: Some([1.0, 0.0, f64::NAN]),
            ..Default::default()
        }
        .check(&mut p);
        let text = format!("{p:?}");
        assert!(text.contains("fleet.tau_limit[1] must be > 0"), "{text}");
        assert!(text.contains("fleet.tau_limit[2] must be > 0"), "{text}");
    }

    #[test]
    fn uncertainty_scales_each_coefficient_within_its_band_by_the_seed() {
        let f = FleetConfig {
            uncertainty: 0.2,
            ..Default::default()
        };
        let s = fleet(f.clone());
        let v = expand(&s, 10);
        let paper = Scenario::paper().vehicles;
        let mut factors = Vec::new();
        for a in &v {
            let t = &paper[(a.id as usize - 1) % 5];
            for (x, y) in [
                (a.mass_kg, t.mass_kg),
                (a.iz_kg_m2, t.iz_kg_m2),
                (a.x_udot, t.x_udot),
                (a.y_vv, t.y_vv),
                (a.n_v, t.n_v),
            ] {
                let r = x / y;
                assert!((0.8..1.2).contains(&r), "factor {r}");
                factors.push(r);
            }
            for d in a.delta_scale.unwrap() {
                assert!((0.8..1.2).contains(&d));
            }
        }
        factors.dedup();
        assert!(factors.len() > 40, "factors must differ");
        // The same seed again: the same fleet; another seed: another.
        assert_eq!(expand(&s, 10), v);
        let mut other = s.clone();
        other.seed = 1;
        assert_ne!(expand(&other, 10)[0].mass_kg, v[0].mass_kg);
        // Agent i's vehicle does not depend on N.
        assert_eq!(expand(&s, 3)[2].mass_kg, v[2].mass_kg);
    }

    #[test]
    fn the_start_is_spread_within_its_disc_and_heading_band() {
        let s = fleet(FleetConfig {
            formation: Formation::Grid,
            position_spread_m: 3.0,
            heading_spread_rad: 0.5,
            ..Default::default()
        });
        let v = expand(&s, 20);
        let mut moved = 0.0f64;
        for a in &v {
            let (dx, dy) = (a.eta0[0] - a.offset[0], a.eta0[1] - 80.0 - a.offset[1]);
            assert!(libm::hypot(dx, dy) <= 3.0);
            moved = moved.max(libm::hypot(dx, dy));
            assert!(a.eta0[2].abs() <= 0.5);
        }
        assert!(moved > 1.0);
    }
}
