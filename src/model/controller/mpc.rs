//! `kind = "mpc"`: linear model-predictive control on a nominal model, one QP every
//! `period_substeps` RK4 substeps (default every substep), its τ held until the next (a
//! zero-order hold: [`super::Law::sample`]; decision B27 says why not per communication step).
//!
//! **The nominal model** is the scenario's vehicle as a designer would have it: Fossen's
//! 3-DOF model of [`crate::model::plant`] with every mass coefficient (m, I_z and the added
//! masses) × `mass_scale` and every damping coefficient × `damping_scale` (default +30 % and
//! −30 %: the mismatch the law must live with), and no Δᵢ, no current. It is the only law
//! that is given a model; what it is given is stated, and never the plant itself.
//!
//! **Each sample**, from the sensed x₀ = (η, ν) and the τ₀ it held since the last one:
//!
//! ```text
//! ẋ ≈ f(x₀, τ₀) + A(x − x₀) + B(τ − τ₀)        A, B: central differences of the nominal f
//! x_{j+1} = A_d x_j + B_d u_j + c_d             exact zero-order hold over h: e^{[A B c; 0]h}
//! χ_j = e^{Âᵢ jh} χ̂ᵢ,  r_j = (η_j + dᵢ*, Rᵀ(ψ_j) η̇_j)   the reference from layer 1's leader model
//! min Σ_{j=1..N} (x_j − r_j)ᵀ Q (x_j − r_j) + Σ_{j=0..N−1} (u_j − u_{j−1})ᵀ R (u_j − u_{j−1}),  u_{−1} = τ₀
//! s.t. |u_j| ≤ τ_max (each component)           the vehicle's thrusters, where it has limits
//! ```
//! Q = diag(q_position, q_velocity), R = diag(r), N = `horizon` steps of h = `period_substeps`
//! substeps. The QP in u (3N unknowns, condensed) is solved by Clarabel's interior point
//! ([Goulart & Chen 2024](https://arxiv.org/abs/2405.12762)) in unknowns scaled by the limits,
//! and u₀ is held until the next sample. A solve that Clarabel does not finish (status other
//! than solved or almost solved) keeps the held τ₀, clamped to the limits. Without thruster
//! limits (the paper's vehicles) the QP has no constraints and its minimiser is one Cholesky
//! solve (Clarabel with no constraints returned wrong answers, B27); with them that
//! minimiser is tried first, and is the answer whenever it keeps within the limits (the QP is
//! convex), so Clarabel solves only the horizons that ask for more than the thrusters give.
//! τ_max is the vehicle's `tau_limit`, or `[controller.mpc] tau_limit` for a vehicle without
//! one; so under saturation the law never asks for more than the thrusters give (tested on the
//! acoustic scenario).
//!
//! The reference over the horizon is what layer 1 knows of the leader: its estimate Âᵢ of
//! A₀ propagates its estimate χ̂ᵢ, the same model hold the observer uses (decision B11),
//! and ψ_j is the predicted reference heading. The linearisation, the discretisation and the
//! QP are arithmetic and square roots only (e^M by [`crate::model::expm`], Clarabel without
//! logarithms on these cones), so the law has the same bits in every backend and on every CPU.

use clarabel::algebra::CscMatrix;
use clarabel::solver::{
    DefaultSettings, DefaultSettingsBuilder, DefaultSolver, IPSolver, SolverStatus, SupportedConeT,
};
use nalgebra::{DMatrix, DVector, SMatrix};
use serde::{Deserialize, Serialize};

use super::{Law, Observation, non_negative3, positive3};
use crate::check::Problems;
use crate::model::expm::expm;
use crate::model::plant::{DeltaKind, Plant, VehicleConfig};
use crate::world::frames::rotation;
use crate::{Mat6, Vec3, Vec6};

/// `[controller.mpc]`. Units per axis: surge, sway (N, m, s) and yaw (N·m, rad, s).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct MpcGains {
    /// How often the law solves its QP and how long each of its prediction steps is, in RK4
    /// substeps, ≥ 1. Default 1 (1 ms in the paper's scenario: a communication step of 20 ms
    /// is far too long to hold τ on its vehicles, whose sway–yaw motion at 80 m/s is unstable
    /// at about 100 1/s, and 2 or 5 substeps diverge on the lightest yaw, docs/controllers.md).
    #[serde(default = "default_period_substeps")]
    pub period_substeps: u32,
    /// N, the horizon in prediction steps, ≥ 1. Default 20 (20 ms in the paper's scenario).
    #[serde(default = "default_horizon")]
    pub horizon: u32,
    /// Q's weights on the position error (x, y, ψ), ≥ 0. Default [1e6, 1e6, 1e8] (the
    /// heading's weighed more: at the paper's speeds a heading error costs metres of sway).
    #[serde(default = "default_q_position")]
    pub q_position: [f64; 3],
    /// Q's weights on the velocity error (u, v, r), ≥ 0. Default [10, 10, 10].
    #[serde(default = "default_q_velocity")]
    pub q_velocity: [f64; 3],
    /// R's weights on the change of τ from one step to the next (the first from the held
    /// τ₀), > 0 (the QP must be strictly convex). Default [1e-6, 1e-6, 1e-6].
    #[serde(default = "default_r")]
    pub r: [f64; 3],
    /// E: where the vehicle is farther than this from its reference (each of x, y, ψ; m, m,
    /// rad), the reference over the horizon is moved towards it until it is E away, the guard
    /// every baseline has. > 0. Default [0.2, 0.2, 0.2] (about the `pid` law's 150/K₁: with
    /// 3 m the first solves ask for 2·10⁶ N and the vehicles leave at 450 m/s).
    #[serde(default = "default_error_limit")]
    pub error_limit: [f64; 3],
    /// The nominal model's mass coefficients are the vehicle's × this, > 0. Default 1.3.
    #[serde(default = "default_mass_scale")]
    pub mass_scale: f64,
    /// The nominal model's damping coefficients are the vehicle's × this, > 0. Default 0.7.
    #[serde(default = "default_damping_scale")]
    pub damping_scale: f64,
    /// |τ| ≤ this (N, N, N·m), > 0, for a vehicle without `tau_limit` of its own. Default
    /// none: unconstrained.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub tau_limit: Option<[f64; 3]>,
    /// Clarabel's iteration limit, ≥ 1. Default 50.
    #[serde(default = "default_max_iterations")]
    pub max_iterations: u32,
}

fn default_period_substeps() -> u32 {
    1
}
fn default_horizon() -> u32 {
    20
}
fn default_q_position() -> [f64; 3] {
    [1e6, 1e6, 1e8]
}
fn default_q_velocity() -> [f64; 3] {
    [10.0; 3]
}
fn default_r() -> [f64; 3] {
    [1e-6; 3]
}
fn default_error_limit() -> [f64; 3] {
    [0.2; 3]
}
fn default_mass_scale() -> f64 {
    1.3
}
fn default_damping_scale() -> f64 {
    0.7
}
fn default_max_iterations() -> u32 {
    50
}

impl Default for MpcGains {
    fn default() -> Self {
        Self {
            period_substeps: default_period_substeps(),
            horizon: default_horizon(),
            q_position: default_q_position(),
            q_velocity: default_q_velocity(),
            r: default_r(),
            error_limit: default_error_limit(),
            mass_scale: default_mass_scale(),
            damping_scale: default_damping_scale(),
            tau_limit: None,
            max_iterations: default_max_iterations(),
        }
    }
}

impl MpcGains {
    /// Checks the gains under `key` (`controller.mpc`) into `p`.
    pub fn check(&self, key: &str, p: &mut Problems) {
        if self.horizon == 0 {
            p.push(format!("{key}.horizon must be >= 1 (got 0)"));
        }
        if self.period_substeps == 0 {
            p.push(format!("{key}.period_substeps must be >= 1 (got 0)"));
        }
        non_negative3(p, &format!("{key}.q_position"), &self.q_position);
        non_negative3(p, &format!("{key}.q_velocity"), &self.q_velocity);
        positive3(p, &format!("{key}.r"), &self.r);
        positive3(p, &format!("{key}.error_limit"), &self.error_limit);
        p.positive(&format!("{key}.mass_scale"), self.mass_scale);
        p.positive(&format!("{key}.damping_scale"), self.damping_scale);
        if let Some(l) = &self.tau_limit {
            positive3(p, &format!("{key}.tau_limit"), l);
        }
        if self.max_iterations == 0 {
            p.push(format!("{key}.max_iterations must be >= 1 (got 0)"));
        }
    }

    /// The nominal vehicle of `v` (module docs): masses × `mass_scale`, damping ×
    /// `damping_scale`, no Δ.
    pub fn nominal(&self, v: &VehicleConfig) -> VehicleConfig {
        let mut n = v.clone();
        let (masses, damping) = n.coefficients_mut();
        for c in masses {
            *c *= self.mass_scale;
        }
        for c in damping {
            *c *= self.damping_scale;
        }
        n.delta = DeltaKind::None;
        n.delta_scale = None;
        n
    }
}

/// The MPC law of one vehicle; its state is the τ it holds (3 numbers, 0 at the start).
#[derive(Debug, Clone)]
pub struct Mpc {
    g: MpcGains,
    /// Clarabel's settings (quiet, the iteration limit), built once.
    settings: DefaultSettings<f64>,
    model: Plant,
    /// h, the prediction step and sample period (s).
    h: f64,
    tau_limit: Option<Vec3>,
}

/// The state of the prediction model: (η, ν).
type State = SMatrix<f64, 6, 1>;

impl Mpc {
    /// The law for vehicle `v` (its nominal model, its thrusters' limits) with RK4 substeps
    /// of `substep_s` and gains `g` (checked by [`MpcGains::check`]).
    pub fn new(g: MpcGains, v: &VehicleConfig, substep_s: f64) -> Self {
        Self {
            settings: DefaultSettingsBuilder::default()
                .verbose(false)
                .max_iter(g.max_iterations)
                .build()
                .expect("valid Clarabel settings"),
            model: Plant::new(&g.nominal(v)),
            h: substep_s * f64::from(g.period_substeps),
            tau_limit: v.tau_limit.or(g.tau_limit).map(Vec3::from),
            g,
        }
    }

    fn f(&self, x: &State, tau: &Vec3) -> State {
        let (eta, nu) = (x.fixed_rows::<3>(0).into(), x.fixed_rows::<3>(3).into());
        let (a, b) = self.model.derivative(&eta, &nu, tau);
        State::from_fn(|i, _| if i < 3 { a[i] } else { b[i - 3] })
    }

    /// x_{j+1} = A_d x_j + B_d u_j + c_d about (x₀, τ₀) (module docs).
    pub fn discretise(&self, x0: &State, tau0: &Vec3) -> (Mat6, SMatrix<f64, 6, 3>, State) {
        let mut m = SMatrix::<f64, 10, 10>::zeros();
        let f0 = self.f(x0, tau0);
        for j in 0..6 {
            let d = 1e-6 * x0[j].abs().max(1.0);
            let (mut up, mut down) = (*x0, *x0);
            up[j] += d;
            down[j] -= d;
            let col = (self.f(&up, tau0) - self.f(&down, tau0)) / (2.0 * d);
            m.fixed_view_mut::<6, 1>(0, j).copy_from(&col);
        }
        for j in 0..3 {
            // Linear in τ: a unit difference is exact but for rounding.
            let mut t = *tau0;
            t[j] += 1.0;
            let col = self.f(x0, &t) - f0;
            m.fixed_view_mut::<6, 1>(0, 6 + j).copy_from(&col);
        }
        let a = m.fixed_view::<6, 6>(0, 0).into_owned();
        let b = m.fixed_view::<6, 3>(0, 6).into_owned();
        let c = f0 - a * x0 - b * tau0;
        m.fixed_view_mut::<6, 1>(0, 9).copy_from(&c);
        let e = expm(&(m * self.h));
        (
            e.fixed_view::<6, 6>(0, 0).into_owned(),
            e.fixed_view::<6, 3>(0, 6).into_owned(),
            e.fixed_view::<6, 1>(0, 9).into_owned(),
        )
    }

    /// The reference r_1 … r_N from layer 1 (module docs), shifted by as much as the
    /// vehicle's error at t_k exceeds the guard E (each axis).
    pub fn references(&self, obs: &Observation) -> Vec<State> {
        let e = obs.eta - obs.eta_ref;
        let l = &self.g.error_limit;
        let shift = Vec3::from_fn(|k, _| e[k] - e[k].clamp(-l[k], l[k]));
        let offset = obs.eta_ref - obs.chi_hat.fixed_rows::<3>(0) + shift;
        let step = expm(&(obs.a_hat * self.h));
        let mut chi: Vec6 = obs.chi_hat;
        (0..self.g.horizon)
            .map(|_| {
                chi = step * chi;
                let eta: Vec3 = chi.fixed_rows::<3>(0) + offset;
                let nu = rotation(eta.z).transpose() * chi.fixed_rows::<3>(3);
                State::from_fn(|i, _| if i < 3 { eta[i] } else { nu[i - 3] })
            })
            .collect()
    }

    /// The step's τ: u₀ of the QP from `obs` about the held `tau0`, and whether the QP was
    /// solved.
    pub fn solve(&self, obs: &Observation, tau0: &Vec3) -> (Vec3, bool) {
        let n = self.g.horizon as usize;
        let x0 = State::from_fn(|i, _| if i < 3 { obs.eta[i] } else { obs.nu[i - 3] });
        let (ad, bd, cd) = self.discretise(&x0, tau0);
        let q = Vec6::from_fn(|i, _| {
            if i < 3 {
                self.g.q_position[i]
            } else {
                self.g.q_velocity[i - 3]
            }
        });
        // x_j = free_j + G_j u: G_j = A_d G_{j−1} + [… B_d at block j−1 …].
        let ad_dyn = DMatrix::from_column_slice(6, 6, ad.as_slice());
        let mut g = DMatrix::<f64>::zeros(6, 3 * n);
        let mut free = x0;
        let mut hess = DMatrix::<f64>::zeros(3 * n, 3 * n);
        let mut lin = DVector::<f64>::zeros(3 * n);
        for (j, r) in self.references(obs).iter().enumerate() {
            g = &ad_dyn * &g;
            g.view_mut((0, 3 * j), (6, 3)).copy_from(&bd);
            free = ad * free + cd;
            let mut qg = g.clone();
            for (mut row, w) in qg.row_iter_mut().zip(q.iter()) {
                row *= *w;
            }
            hess += g.transpose() * &qg;
            lin += qg.transpose() * DVector::from_column_slice((free - r).as_slice());
        }
        // Σ (u_j − u_{j−1})ᵀ R (u_j − u_{j−1}), u_{−1} = τ₀: R on the diagonal, twice but for
        // the last block, −R beside it; and −R τ₀ in the first block of the linear term.
        for i in 0..3 * n {
            let r = self.g.r[i % 3];
            hess[(i, i)] += if i + 3 < 3 * n { 2.0 * r } else { r };
            if i + 3 < 3 * n {
                hess[(i, i + 3)] -= r;
                hess[(i + 3, i)] -= r;
            }
        }
        for i in 0..3 {
            lin[i] -= self.g.r[i] * tau0[i];
        }
        let held = self.clamp(*tau0);
        // The unconstrained minimiser solves H u = −f. H is positive definite, so the QP is
        // convex: when that minimiser keeps within the limits it is the constrained one too,
        // and only a horizon that asks for more than the thrusters give goes to Clarabel.
        let u = match self.tau_limit {
            None => hess.cholesky().map(|c| c.solve(&(-&lin))),
            Some(l) => match hess.clone().cholesky().map(|c| c.solve(&(-&lin))) {
                Some(u) if within(&u, &l) => Some(u),
                _ => self.constrained(&hess, &lin, &l),
            },
        };
        match u {
            Some(u) if u.iter().take(3).all(|v| v.is_finite()) => {
                (self.clamp(Vec3::new(u[0], u[1], u[2])), true)
            }
            _ => (held, false),
        }
    }

    /// The minimiser of ½uᵀHu + fᵀu subject to |u| ≤ l (each component) by Clarabel, in
    /// the scaled unknowns ũ = u / l (|ũ| ≤ 1), or `None` if it does not solve it.
    fn constrained(
        &self,
        hess: &DMatrix<f64>,
        lin: &DVector<f64>,
        l: &Vec3,
    ) -> Option<DVector<f64>> {
        let m = hess.nrows();
        let scale = |i: usize| l[i % 3];
        let (mut colptr, mut rowval, mut nzval) = (vec![0], Vec::new(), Vec::new());
        for c in 0..m {
            for r in 0..=c {
                rowval.push(r);
                nzval.push(hess[(r, c)] * scale(r) * scale(c));
            }
            colptr.push(rowval.len());
        }
        let p = CscMatrix::new(m, m, colptr, rowval, nzval);
        let q: Vec<f64> = (0..m).map(|i| lin[i] * scale(i)).collect();
        // ũ ≤ 1 and −ũ ≤ 1: A = [I; −I], b = 1.
        let colptr = (0..=m).map(|c| 2 * c).collect();
        let rowval = (0..m).flat_map(|c| [c, m + c]).collect();
        let nzval = (0..m).flat_map(|_| [1.0, -1.0]).collect();
        let a = CscMatrix::new(2 * m, m, colptr, rowval, nzval);
        let b = vec![1.0; 2 * m];
        let cones = [SupportedConeT::NonnegativeConeT(2 * m)];
        let mut solver = DefaultSolver::new(&p, &q, &a, &b, &cones, self.settings.clone()).ok()?;
        solver.solve();
        let x = &solver.solution.x;
        matches!(
            solver.solution.status,
            SolverStatus::Solved | SolverStatus::AlmostSolved
        )
        .then(|| DVector::from_fn(m, |i, _| x[i] * scale(i)))
    }

    fn clamp(&self, tau: Vec3) -> Vec3 {
        match self.tau_limit {
            None => tau,
            Some(l) => Vec3::from_fn(|k, _| tau[k].clamp(-l[k], l[k])),
        }
    }
}

/// Whether every u_j of `u` is within the limits `l` (NaN is not).
fn within(u: &DVector<f64>, l: &Vec3) -> bool {
    u.iter().enumerate().all(|(i, v)| v.abs() <= l[i % 3])
}

impl Law for Mpc {
    fn name(&self) -> &str {
        "mpc"
    }

    fn states(&self) -> usize {
        3
    }

    fn torque(&self, _obs: &Observation, tau: &[f64], rate: &mut [f64]) -> Vec3 {
        rate.fill(0.0);
        Vec3::new(tau[0], tau[1], tau[2])
    }

    fn sample_every(&self) -> Option<u32> {
        Some(self.g.period_substeps)
    }

    fn sample(&self, obs: &Observation, tau: &mut [f64]) {
        let (t, _) = self.solve(obs, &Vec3::new(tau[0], tau[1], tau[2]));
        tau.copy_from_slice(t.as_slice());
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::scenario::Scenario;

    fn obs(eta: Vec3, nu: Vec3) -> Observation {
        // The leader at rest at the origin, A₀ = 0: the reference is the origin.
        Observation {
            eta,
            nu,
            ..Observation::default()
        }
    }

    #[test]
    fn the_zero_order_hold_of_the_linearisation_predicts_the_nominal_model() {
        let v = Scenario::paper().vehicles[0].clone();
        let mpc = Mpc::new(MpcGains::default(), &v, 0.001);
        let x0 = State::from_column_slice(&[1.0, 2.0, 0.3, 2.0, 0.1, 0.2]);
        let tau = Vec3::new(50.0, -10.0, 2.0);
        let (ad, bd, cd) = mpc.discretise(&x0, &tau);
        let linear = ad * x0 + bd * tau + cd;
        // The nominal model itself, by small Euler steps.
        let mut x = x0;
        for _ in 0..20_000 {
            x += mpc.f(&x, &tau) * (mpc.h / 20_000.0);
        }
        assert!((linear - x).norm() < 1e-4, "{linear} vs {x}");
    }

    #[test]
    fn the_qp_pushes_towards_the_reference_and_respects_the_limits() {
        let mut v = Scenario::paper().vehicles[0].clone();
        v.tau_limit = Some([150.0, 100.0, 40.0]);
        let mpc = Mpc::new(MpcGains::default(), &v, 0.001);
        let (tau, solved) = mpc.solve(
            &obs(Vec3::new(5.0, -3.0, 0.5), Vec3::zeros()),
            &Vec3::zeros(),
        );
        assert!(solved);
        // 5 m ahead, 3 m to port, turned to starboard: back, to starboard, turn back; all
        // at the limit, which the QP may touch but not pass.
        assert!(tau.x < 0.0 && tau.y > 0.0 && tau.z < 0.0, "{tau}");
        for k in 0..3 {
            assert!(tau[k].abs() <= [150.0, 100.0, 40.0][k], "{tau}");
        }
        // Without limits it asks for more.
        v.tau_limit = None;
        let free = Mpc::new(MpcGains::default(), &v, 0.001);
        let (big, solved) = free.solve(
            &obs(Vec3::new(5.0, -3.0, 0.5), Vec3::zeros()),
            &Vec3::zeros(),
        );
        assert!(solved && big.x < -150.0, "{big}");
    }
}
