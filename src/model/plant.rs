//! The plant: Fossen's 3-DOF horizontal-plane AUV (eq. auvdynamics, simulation section,
//! Table 1), with the corrections of model-decisions §1–§4:
//!
//! ```text
//! η̇ = R(ψ) ν,      R(ψ) = [[cos ψ, −sin ψ, 0], [sin ψ, cos ψ, 0], [0, 0, 1]]   (§1)
//! M ν̇ + C(ν)ν + D(ν)ν + g + Δ(χ) = τ,  g = 0
//! M = [[m11, 0, 0], [0, m22, m23], [0, m23, m33]]
//! C = [[0, 0, −m22 v − m23 r], [0, 0, m11 u], [m22 v + m23 r, −m11 u, 0]]       (§2)
//! D = [[d11, 0, 0], [0, d22, d23], [0, d32, d33]]                                (§3)
//! ```
//! η = (x, y, ψ) in the earth frame, ν = (u, v, r) in the body frame, SI units and
//! radians, heading never wrapped (§4). The controller never sees anything in this module:
//! it is the "completely unknown" dynamics, used only to simulate and to evaluate F.

use serde::{Deserialize, Serialize};

use crate::check::Problems;
use crate::world::environment::Current;
use crate::world::frames::rotation;
use crate::{Mat3, Vec3};

/// The entries of M (Table 1: m11 = m − X_u̇, m22 = m − Y_v̇, m23 = m x_g − Y_ṙ,
/// m33 = I_z − N_ṙ).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MassMatrix {
    /// m11, kg.
    pub m11: f64,
    /// m22, kg.
    pub m22: f64,
    /// m23, kg·m.
    pub m23: f64,
    /// m33, kg·m².
    pub m33: f64,
}

impl MassMatrix {
    /// M from a vehicle's Table 1 parameters.
    pub fn from_config(v: &VehicleConfig) -> Self {
        Self {
            m11: v.mass_kg - v.x_udot,
            m22: v.mass_kg - v.y_vdot,
            m23: v.mass_kg * v.x_g_m - v.y_rdot,
            m33: v.iz_kg_m2 - v.n_rdot,
        }
    }

    /// The rigid-body part M_RB (m, m, m x_g, I_z).
    pub fn rigid_body(v: &VehicleConfig) -> Self {
        Self {
            m11: v.mass_kg,
            m22: v.mass_kg,
            m23: v.mass_kg * v.x_g_m,
            m33: v.iz_kg_m2,
        }
    }

    /// The added-mass part M_A (−X_u̇, −Y_v̇, −Y_ṙ, −N_ṙ); M = M_RB + M_A.
    pub fn added(v: &VehicleConfig) -> Self {
        Self {
            m11: -v.x_udot,
            m22: -v.y_vdot,
            m23: -v.y_rdot,
            m33: -v.n_rdot,
        }
    }

    /// C(ν)ν for the mass entries of `self` (model-decisions §2; C is linear in them, so
    /// C = C_RB + C_A).
    pub fn coriolis(&self, nu: &Vec3) -> Vec3 {
        let (u, v, r) = (nu.x, nu.y, nu.z);
        let a = self.m22 * v + self.m23 * r;
        Vec3::new(-a * r, self.m11 * u * r, a * u - self.m11 * u * v)
    }

    /// M as a matrix.
    pub fn matrix(&self) -> Mat3 {
        Mat3::new(
            self.m11, 0.0, 0.0, 0.0, self.m22, self.m23, 0.0, self.m23, self.m33,
        )
    }
}

/// One simulated vehicle's dynamics.
#[derive(Debug, Clone, PartialEq)]
pub struct Plant {
    mass: MassMatrix,
    rigid_body: MassMatrix,
    added: MassMatrix,
    m_inv: Mat3,
    // Damping coefficients (Fossen's hydrodynamic derivatives).
    x_u: f64,
    x_uu: f64,
    y_v: f64,
    y_vv: f64,
    y_rv: f64,
    y_r: f64,
    y_vr: f64,
    y_rr: f64,
    n_v: f64,
    n_vv: f64,
    n_rv: f64,
    n_r: f64,
    n_vr: f64,
    n_rr: f64,
    delta: DeltaKind,
    /// Δ's components scaled by these (1 unless a generated fleet perturbed them).
    delta_scale: Vec3,
}

impl Plant {
    /// The plant of a (validated) vehicle configuration.
    pub fn new(v: &VehicleConfig) -> Self {
        let mass = MassMatrix::from_config(v);
        let m_inv = mass
            .matrix()
            .try_inverse()
            .expect("a validated mass matrix is positive definite");
        Self {
            mass,
            rigid_body: MassMatrix::rigid_body(v),
            added: MassMatrix::added(v),
            m_inv,
            x_u: v.x_u,
            x_uu: v.x_uu,
            y_v: v.y_v,
            y_vv: v.y_vv,
            y_rv: v.y_rv,
            y_r: v.y_r,
            y_vr: v.y_vr,
            y_rr: v.y_rr,
            n_v: v.n_v,
            n_vv: v.n_vv,
            n_rv: v.n_rv,
            n_r: v.n_r,
            n_vr: v.n_vr,
            n_rr: v.n_rr,
            delta: v.delta,
            delta_scale: Vec3::from(v.delta_scale.unwrap_or([1.0; 3])),
        }
    }

    /// The same vehicle with Δ = 0 (for tests of the rigid-body part).
    pub fn without_delta(mut self) -> Self {
        self.delta = DeltaKind::None;
        self
    }

    /// M.
    pub fn mass(&self) -> &MassMatrix {
        &self.mass
    }

    /// C(ν)ν (model-decisions §2).
    pub fn coriolis(&self, nu: &Vec3) -> Vec3 {
        self.mass.coriolis(nu)
    }

    /// D(ν)ν (Table 1 damping entries; |·| is the absolute value).
    pub fn damping(&self, nu: &Vec3) -> Vec3 {
        let (u, v, r) = (nu.x, nu.y, nu.z);
        let (au, av, ar) = (u.abs(), v.abs(), r.abs());
        let d11 = -(self.x_u + self.x_uu * au);
        let d22 = -(self.y_v + self.y_vv * av + self.y_rv * ar);
        let d23 = -(self.y_r + self.y_vr * av + self.y_rr * ar);
        let d32 = -(self.n_v + self.n_vv * av + self.n_rv * ar);
        let d33 = -(self.n_r + self.n_vr * av + self.n_rr * ar);
        Vec3::new(d11 * u, d22 * v + d23 * r, d32 * v + d33 * r)
    }

    /// Δᵢ(χᵢ) of the simulation section (depends on ν only for the paper's choices).
    pub fn delta(&self, nu: &Vec3) -> Vec3 {
        let (u, v, r) = (nu.x, nu.y, nu.z);
        let d = match self.delta {
            DeltaKind::None => Vec3::zeros(),
            DeltaKind::Auv2 => Vec3::new(0.2 * u * u + 0.3 * v, -0.95, 0.33 * r.abs()),
            DeltaKind::Auv3 => Vec3::new(-0.58 + libm::cos(v), 0.23 * r * r * r, 0.74 * u * u),
            DeltaKind::Auv4 => Vec3::new(-0.31, 0.0, 0.38 * u * u + v * v * v),
            DeltaKind::Auv5 => Vec3::new(libm::sin(v), libm::cos(u + r), -0.65),
        };
        // × 1 (every written vehicle) is exact: the paper's bits do not change.
        d.component_mul(&self.delta_scale)
    }

    /// C(ν)ν + D(ν)ν + g + Δ(χ): every force on the vehicle except τ and inertia.
    pub fn internal_forces(&self, nu: &Vec3) -> Vec3 {
        self.coriolis(nu) + self.damping(nu) + self.delta(nu)
    }

    /// In a current with body-frame velocity and rate (ν_c, ν̇_c) ([`crate::world::environment`]):
    /// every force on the vehicle except τ and M ν̇, Fossen's relative-motion form
    /// C_RB(ν)ν + C_A(ν_r)ν_r + D(ν_r)ν_r + Δ(ν_r) − M_A ν̇_c, ν_r = ν − ν_c.
    pub fn internal_forces_in(&self, nu: &Vec3, (nu_c, nu_c_dot): (Vec3, Vec3)) -> Vec3 {
        let nu_r = nu - nu_c;
        self.rigid_body.coriolis(nu)
            + self.added.coriolis(&nu_r)
            + self.damping(&nu_r)
            + self.delta(&nu_r)
            - self.added.matrix() * nu_c_dot
    }

    /// The forces of [`Plant::internal_forces`], or in the current `current` at time `t`
    /// ([`Plant::internal_forces_in`]).
    fn forces(&self, eta: &Vec3, nu: &Vec3, t: f64, current: Option<&Current>) -> Vec3 {
        match current {
            None => self.internal_forces(nu),
            Some(c) => self.internal_forces_in(nu, c.body(t, eta.z, nu.z)),
        }
    }

    /// (η̇, ν̇) for the given state and control τ, in still water.
    pub fn derivative(&self, eta: &Vec3, nu: &Vec3, tau: &Vec3) -> (Vec3, Vec3) {
        self.derivative_in(eta, nu, tau, 0.0, None)
    }

    /// (η̇, ν̇) for the given state and control τ at time `t`, in `current` if any.
    pub fn derivative_in(
        &self,
        eta: &Vec3,
        nu: &Vec3,
        tau: &Vec3,
        t: f64,
        current: Option<&Current>,
    ) -> (Vec3, Vec3) {
        let eta_dot = rotation(eta.z) * nu;
        let nu_dot = self.m_inv * (tau - self.forces(eta, nu, t, current));
        (eta_dot, nu_dot)
    }

    /// The true unknown function of eq. (nonlinearfunc), F = M α̇ + C(ν)ν + D(ν)ν + g + Δ,
    /// given α̇ (evaluation only: the controller never calls this).
    pub fn unknown_f(&self, nu: &Vec3, alpha_dot: &Vec3) -> Vec3 {
        self.mass.matrix() * alpha_dot + self.internal_forces(nu)
    }

    /// Kinetic energy ½ νᵀ M ν, J.
    pub fn kinetic_energy(&self, nu: &Vec3) -> f64 {
        0.5 * nu.dot(&(self.mass.matrix() * nu))
    }
}

/// The uncertainty Δᵢ(χᵢ) of a vehicle (simulation section of the paper).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum DeltaKind {
    /// Δ = 0 (the paper's AUV 1).
    None,
    /// Δ₂ = [0.2u² + 0.3v, −0.95, 0.33|r|].
    Auv2,
    /// Δ₃ = [−0.58 + cos v, 0.23r³, 0.74u²].
    Auv3,
    /// Δ₄ = [−0.31, 0, 0.38u² + v³].
    Auv4,
    /// Δ₅ = [sin v, cos(u + r), −0.65].
    Auv5,
}

/// One vehicle: Table 1 parameters in Fossen's notation, its Δ and its initial state.
///
/// Units: `x_udot`, `y_vdot` kg; `y_rdot` kg·m; `n_rdot` kg·m²; `x_u`, `y_v` kg/s; `y_r`,
/// `n_v` kg·m/s; `n_r` kg·m²/s; `x_uu`, `y_vv` kg/m; `y_rv`, `y_vr`, `n_vv` kg; `y_rr`,
/// `n_rv`, `n_vr` kg·m; `n_rr` kg·m². The coefficients the paper sets to zero for every
/// AUV (`y_rdot`, `y_rv`, `y_vr`, `y_rr`, `n_rv`, `n_rr`, `n_vv`, `n_vr`, `n_r`) default
/// to 0, and `x_g_m` to the paper's 0.05.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct VehicleConfig {
    /// Agent id (1..=N), the node of the topology this vehicle is.
    pub id: u32,
    /// Rigid-body mass m, kg.
    pub mass_kg: f64,
    /// Yaw moment of inertia I_z, kg·m².
    pub iz_kg_m2: f64,
    /// Longitudinal position of the centre of gravity x_g, m. Default 0.05.
    #[serde(default = "default_xg")]
    pub x_g_m: f64,
    /// Added mass X_u̇.
    pub x_udot: f64,
    /// Added mass Y_v̇.
    pub y_vdot: f64,
    /// Added mass Y_ṙ. Default 0.
    #[serde(default)]
    pub y_rdot: f64,
    /// Added inertia N_ṙ.
    pub n_rdot: f64,
    /// Linear surge damping X_u.
    pub x_u: f64,
    /// Linear sway damping Y_v.
    pub y_v: f64,
    /// Sway-yaw damping Y_r.
    pub y_r: f64,
    /// Yaw-sway damping N_v.
    pub n_v: f64,
    /// Linear yaw damping N_r. Default 0.
    #[serde(default)]
    pub n_r: f64,
    /// Quadratic surge damping X_uu.
    pub x_uu: f64,
    /// Quadratic sway damping Y_vv.
    pub y_vv: f64,
    /// Y_rv. Default 0.
    #[serde(default)]
    pub y_rv: f64,
    /// Y_vr. Default 0.
    #[serde(default)]
    pub y_vr: f64,
    /// Y_rr. Default 0.
    #[serde(default)]
    pub y_rr: f64,
    /// N_rv. Default 0.
    #[serde(default)]
    pub n_rv: f64,
    /// N_vv. Default 0.
    #[serde(default)]
    pub n_vv: f64,
    /// N_vr. Default 0.
    #[serde(default)]
    pub n_vr: f64,
    /// N_rr. Default 0.
    #[serde(default)]
    pub n_rr: f64,
    /// The unmodelled dynamics Δᵢ. Default `"none"`.
    #[serde(default = "default_delta")]
    pub delta: DeltaKind,
    /// Each component of Δᵢ multiplied by this (a generated fleet's uncertainty,
    /// [`crate::config::fleet`]). Default [1, 1, 1].
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub delta_scale: Option<[f64; 3]>,
    /// Initial η = [x m, y m, ψ rad].
    pub eta0: [f64; 3],
    /// Initial ν = [u m/s, v m/s, r rad/s]. Default 0.
    #[serde(default)]
    pub nu0: [f64; 3],
    /// Formation offset dᵢ* = [m, m, rad] from the leader's η₀. Default 0.
    #[serde(default)]
    pub offset: [f64; 3],
    /// Thruster limits: each component of τ is clamped to ±this, (N, N, N·m)
    /// ([`crate::world::environment`]). Default: none.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub tau_limit: Option<[f64; 3]>,
}

fn default_xg() -> f64 {
    0.05
}
fn default_delta() -> DeltaKind {
    DeltaKind::None
}
impl VehicleConfig {
    /// Its mass coefficients (m, I_z and the added masses X_u̇, Y_v̇, Y_ṙ, N_ṙ) and its damping
    /// coefficients (X_u … N_|r|r), to scale in place: what a fleet's `uncertainty` perturbs
    /// ([`crate::config::fleet`], which draws a factor for each in this order) and the `mpc`
    /// law's nominal model mismatches.
    pub fn coefficients_mut(&mut self) -> ([&mut f64; 6], [&mut f64; 14]) {
        (
            [
                &mut self.mass_kg,
                &mut self.iz_kg_m2,
                &mut self.x_udot,
                &mut self.y_vdot,
                &mut self.y_rdot,
                &mut self.n_rdot,
            ],
            [
                &mut self.x_u,
                &mut self.y_v,
                &mut self.y_r,
                &mut self.n_v,
                &mut self.n_r,
                &mut self.x_uu,
                &mut self.y_vv,
                &mut self.y_rv,
                &mut self.y_vr,
                &mut self.y_rr,
                &mut self.n_rv,
                &mut self.n_vv,
                &mut self.n_vr,
                &mut self.n_rr,
            ],
        )
    }

    /// Checks the vehicle under `key` (`vehicles[i]`) into `p`: ids, finite coefficients,
    /// positive mass and inertia, a positive definite M, positive thrust limits.
    pub fn check(&self, key: &str, p: &mut Problems) {
        let v = self;
        if v.id == 0 {
            p.push(format!(
                "{key}.id must be >= 1 (node 0 is the virtual leader) (got 0)"
            ));
        }
        p.positive(&format!("{key}.mass_kg"), v.mass_kg);
        p.positive(&format!("{key}.iz_kg_m2"), v.iz_kg_m2);
        let named = [
            ("x_g_m", v.x_g_m),
            ("x_udot", v.x_udot),
            ("y_vdot", v.y_vdot),
            ("y_rdot", v.y_rdot),
            ("n_rdot", v.n_rdot),
            ("x_u", v.x_u),
            ("y_v", v.y_v),
            ("y_r", v.y_r),
            ("n_v", v.n_v),
            ("n_r", v.n_r),
            ("x_uu", v.x_uu),
            ("y_vv", v.y_vv),
            ("y_rv", v.y_rv),
            ("y_vr", v.y_vr),
            ("y_rr", v.y_rr),
            ("n_rv", v.n_rv),
            ("n_vv", v.n_vv),
            ("n_vr", v.n_vr),
            ("n_rr", v.n_rr),
        ];
        for (name, val) in named {
            p.finite(&format!("{key}.{name}"), val);
        }
        p.finite_all(&format!("{key}.eta0"), &v.eta0);
        p.finite_all(&format!("{key}.nu0"), &v.nu0);
        p.finite_all(&format!("{key}.offset"), &v.offset);
        if let Some(d) = v.delta_scale {
            p.finite_all(&format!("{key}.delta_scale"), &d);
        }
        if let Some(l) = v.tau_limit {
            for (i, x) in l.iter().enumerate() {
                if !(*x > 0.0) {
                    p.push(format!(
                        "{key}.tau_limit[{i}] must be > 0 (or inf for no limit) (got {x})"
                    ));
                }
            }
        }
        if v.mass_kg > 0.0 && v.iz_kg_m2 > 0.0 && named.iter().all(|(_, x)| x.is_finite()) {
            let m = MassMatrix::from_config(v);
            if !(m.m11 > 0.0) {
                p.push(format!(
                    "{key}: the mass matrix must be positive definite: m11 = mass_kg - x_udot must be > 0 (got {})",
                    m.m11
                ));
            }
            let det = m.m22 * m.m33 - m.m23 * m.m23;
            if !(m.m22 > 0.0 && det > 0.0) {
                p.push(format!(
                    "{key}: the mass matrix must be positive definite: m22 = {} must be > 0 and m22*m33 - m23^2 must be > 0 (got {det})",
                    m.m22
                ));
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::scenario::Scenario;

    fn rk4(p: &Plant, eta: &mut Vec3, nu: &mut Vec3, h: f64) {
        let tau = Vec3::zeros();
        let f = |e: &Vec3, n: &Vec3| p.derivative(e, n, &tau);
        let (a1, b1) = f(eta, nu);
        let (a2, b2) = f(&(*eta + a1 * (h / 2.0)), &(*nu + b1 * (h / 2.0)));
        let (a3, b3) = f(&(*eta + a2 * (h / 2.0)), &(*nu + b2 * (h / 2.0)));
        let (a4, b4) = f(&(*eta + a3 * h), &(*nu + b3 * h));
        *eta += (a1 + a2 * 2.0 + a3 * 2.0 + a4) * (h / 6.0);
        *nu += (b1 + b2 * 2.0 + b3 * 2.0 + b4) * (h / 6.0);
    }

    #[test]
    fn rotation_is_fossens_and_orthogonal() {
        let r = rotation(0.3);
        // Surge along the body x-axis moves the vehicle along (cos ψ, sin ψ).
        let v = r * Vec3::new(1.0, 0.0, 0.0);
        assert!((v.x - libm::cos(0.3)).abs() < 1e-15 && (v.y - libm::sin(0.3)).abs() < 1e-15);
        assert!((r * r.transpose() - Mat3::identity()).norm() < 1e-15);
    }

    #[test]
    fn coriolis_does_no_work() {
        let p = Plant::new(&Scenario::paper().vehicles[3]);
        for nu in [Vec3::new(1.0, -2.0, 0.5), Vec3::new(-30.0, 12.0, 3.0)] {
            assert!(nu.dot(&p.coriolis(&nu)).abs() < 1e-10 * nu.norm_squared());
        }
    }

    #[test]
    fn unforced_plant_without_delta_loses_kinetic_energy() {
        for v in &Scenario::paper().vehicles {
            let p = Plant::new(v).without_delta();
            let (mut eta, mut nu) = (Vec3::new(1.0, 2.0, 0.1), Vec3::new(3.0, -1.5, 0.4));
            let e0 = p.kinetic_energy(&nu);
            let mut max_e = e0;
            for _ in 0..20_000 {
                rk4(&p, &mut eta, &mut nu, 1e-3);
                max_e = max_e.max(p.kinetic_energy(&nu));
            }
            let e1 = p.kinetic_energy(&nu);
            assert!(
                max_e <= e0 * (1.0 + 1e-12),
                "vehicle {}: energy rose to {max_e} from {e0}",
                v.id
            );
            assert!(
                e1 < 0.5 * e0,
                "vehicle {}: only {e0} -> {e1} J in 20 s",
                v.id
            );
        }
    }

    #[test]
    fn a_current_of_zero_is_still_water_and_the_split_adds_up() {
        for v in &Scenario::paper().vehicles {
            let p = Plant::new(v);
            let nu = Vec3::new(1.3, -0.4, 0.2);
            let still = p.internal_forces(&nu);
            let zero = p.internal_forces_in(&nu, (Vec3::zeros(), Vec3::zeros()));
            assert!(
                (still - zero).norm() < 1e-12 * still.norm().max(1.0),
                "{}",
                v.id
            );
        }
    }

    #[test]
    fn a_vehicle_at_rest_in_a_current_drifts_with_the_water() {
        // Without thrust, a vehicle starting at rest is pushed by the damping towards the
        // water's velocity (Δ = 0 so only Fossen's terms act).
        let v = &Scenario::paper().vehicles[0];
        let p = Plant::new(v).without_delta();
        let c = Current {
            mean: [0.5, 0.0],
            amplitude: [0.0; 2],
            omega: 0.0,
            phase: 0.0,
        };
        let (mut eta, mut nu) = (Vec3::zeros(), Vec3::zeros());
        let h = 1e-3;
        for k in 0..200_000 {
            let t = k as f64 * h;
            let f = |e: &Vec3, n: &Vec3, t: f64| p.derivative_in(e, n, &Vec3::zeros(), t, Some(&c));
            let (a1, b1) = f(&eta, &nu, t);
            let (a2, b2) = f(&(eta + a1 * (h / 2.0)), &(nu + b1 * (h / 2.0)), t + h / 2.0);
            let (a3, b3) = f(&(eta + a2 * (h / 2.0)), &(nu + b2 * (h / 2.0)), t + h / 2.0);
            let (a4, b4) = f(&(eta + a3 * h), &(nu + b3 * h), t + h);
            eta += (a1 + a2 * 2.0 + a3 * 2.0 + a4) * (h / 6.0);
            nu += (b1 + b2 * 2.0 + b3 * 2.0 + b4) * (h / 6.0);
        }
        let earth = rotation(eta.z) * nu;
        assert!(
            (earth.x - 0.5).abs() < 1e-3 && earth.y.abs() < 1e-3,
            "{earth}"
        );
    }

    #[test]
    fn delta_matches_the_paper() {
        let mut s = Scenario::paper();
        let nu = Vec3::new(2.0, -0.5, 0.3);
        let want = [
            Vec3::zeros(),
            Vec3::new(0.2 * 4.0 - 0.15, -0.95, 0.33 * 0.3),
            Vec3::new(-0.58 + libm::cos(-0.5), 0.23 * 0.027, 0.74 * 4.0),
            Vec3::new(-0.31, 0.0, 0.38 * 4.0 - 0.125),
            Vec3::new(libm::sin(-0.5), libm::cos(2.3), -0.65),
        ];
        for (v, w) in s.vehicles.iter_mut().zip(want) {
            assert!(
                (Plant::new(v).delta(&nu) - w).norm() < 1e-15,
                "vehicle {}",
                v.id
            );
        }
    }
}
