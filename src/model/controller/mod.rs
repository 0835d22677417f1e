//! Layer 2, the control law of one vehicle: the paper's DDL controller ([`ddl`], the default)
//! or one of the baselines a comparison needs ([`pid`], [`smc`], [`adaptive`], [`mpc`]), or a
//! trained policy ([`policy`]), chosen by `[controller] kind`.
//!
//! Every law sees only what layer 2 may see under the paper's "complete uncertainty"
//! (§2, Assumption 1): the vehicle's own η and ν (as its sensors give them) and its layer-1
//! reference η̂_d = η̂ᵢ + dᵢ* with its derivative η̂̇_d ([`Observation`]); never the plant, its
//! parameters or Δᵢ. The baselines implement [`Law`]: a torque from an observation and an
//! internal state of the law's own (an integral, an estimate) that the agent integrates with
//! the vehicle, in the same RK4 substeps and so with the same bits in every backend
//! ([`crate::model::integration::law_substep`]). The DDL law keeps its own integrator, the
//! low-rank RK4 of Ŵ ([`crate::model::integration::substep`]).

use std::fmt;
use std::sync::Arc;

use serde::{Deserialize, Serialize};

use crate::check::Problems;
use crate::model::plant::VehicleConfig;
use crate::{Mat6, Vec3, Vec6};

pub mod adaptive;
pub mod ddl;
pub mod mpc;
pub mod pid;
pub mod policy;
pub mod smc;

pub use ddl::{Backstep, Gains, backstep, torque, weight_rate};

/// Which law layer 2 runs.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Mode {
    /// The DDL law: Ŵ adapts online (eqs. ddlfeedback, robustlaw).
    Learn,
    /// The constant-W̄ law of eq. (42): no adaptation.
    Recall,
}

impl Mode {
    /// `"learn"` or `"recall"`.
    pub fn as_str(self) -> &'static str {
        match self {
            Mode::Learn => "learn",
            Mode::Recall => "recall",
        }
    }
}

/// Which law layer 2 runs (`[controller] kind`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Kind {
    /// The paper's DDL law (learn) and the constant-W̄ law of eq. (42) (recall).
    #[default]
    Ddl,
    /// PID in the body frame with the reference velocity as feed-forward ([`pid`]).
    Pid,
    /// Integral sliding-mode control with a boundary layer ([`smc`]).
    Smc,
    /// Adaptive backstepping with Fossen's regressor, projection-bounded ([`adaptive`]).
    Adaptive,
    /// Linear MPC on a nominal model, a QP every `period_substeps` substeps ([`mpc`]).
    Mpc,
    /// A trained policy, instead of the DDL law or (trained as a residual) on top of it
    /// ([`policy`]).
    Policy,
}

impl Kind {
    /// Every kind, in the order reports list them.
    pub const ALL: [Kind; 6] = [
        Kind::Ddl,
        Kind::Pid,
        Kind::Smc,
        Kind::Adaptive,
        Kind::Mpc,
        Kind::Policy,
    ];

    /// `"ddl"`, `"pid"`, `"smc"`, `"adaptive"`, `"mpc"`, `"policy"`.
    pub fn as_str(self) -> &'static str {
        match self {
            Kind::Ddl => ddl::NAME,
            Kind::Pid => "pid",
            Kind::Smc => "smc",
            Kind::Adaptive => "adaptive",
            Kind::Mpc => "mpc",
            Kind::Policy => "policy",
        }
    }

    /// The kind named `s`, or an error listing the kinds.
    pub fn parse(s: &str) -> Result<Self, String> {
        Self::ALL
            .into_iter()
            .find(|k| k.as_str() == s)
            .ok_or_else(|| {
                let names: Vec<&str> = Self::ALL.iter().map(|k| k.as_str()).collect();
                format!(
                    "unknown controller kind {s:?} (one of {})",
                    names.join(", ")
                )
            })
    }

    /// Whether the law learns, so that `--mode recall` means something (only `ddl`; a policy
    /// trained as a residual on it too: [`ControllerConfig::learns`]).
    pub fn learns(self) -> bool {
        self == Kind::Ddl
    }
}

impl fmt::Display for Kind {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.as_str())
    }
}

/// What a law sees at one instant (RK4 stage): nothing but what layer 2 may see. The
/// default is all zero (the leader at rest at the origin, a vehicle there at rest).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Observation {
    /// Simulated time of the stage, s.
    pub t_s: f64,
    /// η = (x, y, ψ) as the sensors give it (m, m, rad; earth frame).
    pub eta: Vec3,
    /// ν = (u, v, r) as the sensors give it (m/s, m/s, rad/s; body frame).
    pub nu: Vec3,
    /// The layer-1 reference η̂_d = η̂ᵢ + dᵢ* (earth frame).
    pub eta_ref: Vec3,
    /// Its derivative η̂̇_d, from the observer (earth frame).
    pub eta_ref_dot: Vec3,
    /// The leader's acceleration as layer 1 estimates it: the rate of the observer's
    /// velocity estimate, χ̂̇'s lower half (earth frame). Once layer 1 has converged it is
    /// η̈_d; the `adaptive` law's α̇ uses it for η̂̈_d.
    pub eta_ref_ddot: Vec3,
    /// The layer-1 estimate χ̂ᵢ of the leader's state (η̂, η̂̇; without the offset dᵢ*).
    pub chi_hat: Vec6,
    /// The layer-1 estimate Âᵢ of the leader's matrix A₀ (the `mpc` law predicts the
    /// reference over its horizon with e^{Âᵢt}χ̂ᵢ).
    pub a_hat: Mat6,
}

/// A control law of layer 2 other than the DDL's: τ from an [`Observation`] and an internal
/// state of `states()` numbers, whose derivative it writes; the agent integrates that state
/// with the vehicle in every RK4 substep. A law is stateless otherwise (`&self`), so an agent
/// that restarts starts it again from [`Law::initial_state`], and the same inputs give the
/// same bits wherever it runs.
pub trait Law: fmt::Debug + Send + Sync {
    /// The name reports give it (`"pid"`).
    fn name(&self) -> &str;

    /// How many numbers its internal state has. Default 0.
    fn states(&self) -> usize {
        0
    }

    /// Its internal state at t = 0 (`states()` numbers). Default all zero.
    fn initial_state(&self, state: &mut [f64]) {
        state.fill(0.0);
    }

    /// τ (N, N, N·m; body frame) at one RK4 stage, and d/dt of the internal state into
    /// `state_dot` (`states()` numbers).
    fn torque(&self, obs: &Observation, state: &[f64], state_dot: &mut [f64]) -> Vec3;

    /// How often the law samples ([`Law::sample`]), in RK4 substeps counted from t = 0;
    /// `None` (the default): never.
    fn sample_every(&self) -> Option<u32> {
        None
    }

    /// At the start of every `sample_every()`-th substep, before it, with the observation
    /// then: a law that samples (a zero-order hold, `mpc`) computes what it holds until its
    /// next sample and writes it into its state (which [`Law::torque`] then reads, its rate
    /// 0). The agent times the calls: the `mpc` law's solve time. Default: nothing.
    fn sample(&self, _obs: &Observation, _state: &mut [f64]) {}

    /// After every substep: a law whose state must stay in a set (the `adaptive` law's
    /// projection) puts it back. Default: nothing.
    fn project(&self, _state: &mut [f64]) {}
}

/// `[controller]`: which law layer 2 runs, the DDL law's gains (eqs. virtual control, DDL
/// feedback, robust law; model-decisions §9, §14) at the top level of the table, and every
/// other kind's in a table of its own (`[controller.pid]`, `[controller.smc]`). A kind's
/// table may be given whatever `kind` says (a sweep over `controller.kind` sets them all);
/// only the chosen kind's is used.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ControllerConfig {
    /// The law: `"ddl"` (the paper's, learn and recall), `"pid"` ([`pid`]) or `"smc"`
    /// ([`smc`]). Default `"ddl"`.
    #[serde(default)]
    pub kind: Kind,
    /// Diagonal of K₁ (1/s). Default 800·[1.2, 1, 1].
    #[serde(default = "default_k1")]
    pub k1: [f64; 3],
    /// Diagonal of K₂ (N·s/m, N·s/m, N·m·s/rad). Default 1200·[1.2, 1, 1].
    #[serde(default = "default_k2")]
    pub k2: [f64; 3],
    /// Γ, adaptation gain (scalar, the same for the three outputs). Default 10.
    #[serde(default = "default_gamma")]
    pub gamma: f64,
    /// σ, σ-modification leakage (≥ 0). Default 1e-4.
    #[serde(default = "default_sigma")]
    pub sigma: f64,
    /// Each component of the virtual control α is clamped to ±this, in the units of ν
    /// (m/s, m/s, rad/s): shoal's one guard (model-decisions §14). `inf` removes it (the
    /// paper as printed, which diverges: §13). Default 150.
    #[serde(default = "default_virtual_control_limit")]
    pub virtual_control_limit: f64,
    /// `kind = "pid"`'s gains ([`pid::PidGains`]). Default: its documented defaults.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub pid: Option<pid::PidGains>,
    /// `kind = "smc"`'s gains ([`smc::SmcGains`]). Default: its documented defaults.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub smc: Option<smc::SmcGains>,
    /// `kind = "adaptive"`'s gains ([`adaptive::AdaptiveGains`]). Default: its documented
    /// defaults.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub adaptive: Option<adaptive::AdaptiveGains>,
    /// `kind = "mpc"`'s horizon, weights and model mismatch ([`mpc::MpcGains`]). Default: its
    /// documented defaults.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub mpc: Option<mpc::MpcGains>,
    /// `kind = "policy"`'s network, or the file holding it ([`policy::PolicyConfig`]).
    /// Default: none (`kind = "policy"` then is refused).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub policy: Option<policy::PolicyConfig>,
}

fn default_k1() -> [f64; 3] {
    [960.0, 800.0, 800.0]
}
fn default_k2() -> [f64; 3] {
    [1440.0, 1200.0, 1200.0]
}
fn default_gamma() -> f64 {
    10.0
}
fn default_sigma() -> f64 {
    1e-4
}
fn default_virtual_control_limit() -> f64 {
    150.0
}

impl Default for ControllerConfig {
    fn default() -> Self {
        Self {
            kind: Kind::default(),
            k1: default_k1(),
            k2: default_k2(),
            gamma: default_gamma(),
            sigma: default_sigma(),
            virtual_control_limit: default_virtual_control_limit(),
            pid: None,
            smc: None,
            adaptive: None,
            mpc: None,
            policy: None,
        }
    }
}

impl ControllerConfig {
    /// Checks the gains under `key` (`controller`) into `p`.
    pub fn check(&self, key: &str, p: &mut Problems) {
        for i in 0..3 {
            p.positive(&format!("{key}.k1[{i}]"), self.k1[i]);
            p.positive(&format!("{key}.k2[{i}]"), self.k2[i]);
        }
        p.positive(&format!("{key}.gamma"), self.gamma);
        p.non_negative(&format!("{key}.sigma"), self.sigma);
        if !(self.virtual_control_limit > 0.0) {
            p.push(format!(
                "{key}.virtual_control_limit must be > 0 (or inf for no guard) (got {})",
                self.virtual_control_limit
            ));
        }
        if let Some(g) = &self.pid {
            g.check(&format!("{key}.pid"), p);
        }
        if let Some(g) = &self.smc {
            g.check(&format!("{key}.smc"), p);
        }
        if let Some(g) = &self.adaptive {
            g.check(&format!("{key}.adaptive"), p);
        }
        if let Some(g) = &self.mpc {
            g.check(&format!("{key}.mpc"), p);
        }
        if let Some(g) = &self.policy {
            g.check(&format!("{key}.policy"), p);
        }
        if self.kind == Kind::Policy
            && self
                .policy
                .as_ref()
                .is_none_or(|g| g.file.is_none() && g.network.is_none())
        {
            p.push(format!(
                "{key}.kind = \"policy\" needs {key}.policy.file (a policy file) or {key}.policy.network"
            ));
        }
    }

    /// Whether layer 2 learns: the DDL law, alone or under a residual policy (after the
    /// plan read its file).
    pub fn learns(&self) -> bool {
        self.kind.learns() || self.trained_policy().is_some_and(|n| n.residual)
    }

    /// The policy of `kind = "policy"` (after the plan read its file), or `None`.
    pub fn trained_policy(&self) -> Option<&policy::Mlp> {
        match self.kind {
            Kind::Policy => self.policy.as_ref().and_then(|g| g.network.as_ref()),
            _ => None,
        }
    }

    /// The chosen law for `vehicle` (the `mpc` law's nominal model and thruster limits) with
    /// RK4 substeps of `substep_s`, or `None` for `ddl` (whose integrator is its own) and
    /// `policy` (which drives the vehicle as a caller's τ does, [`policy`]).
    pub fn law(&self, vehicle: &VehicleConfig, substep_s: f64) -> Option<Arc<dyn Law>> {
        match self.kind {
            Kind::Ddl | Kind::Policy => None,
            Kind::Pid => Some(Arc::new(pid::Pid::new(self.pid.unwrap_or_default()))),
            Kind::Smc => Some(Arc::new(smc::Smc::new(self.smc.unwrap_or_default()))),
            Kind::Adaptive => Some(Arc::new(adaptive::Adaptive::new(
                self.adaptive.unwrap_or_default(),
            ))),
            Kind::Mpc => Some(Arc::new(mpc::Mpc::new(
                self.mpc.unwrap_or_default(),
                vehicle,
                substep_s,
            ))),
        }
    }
}

/// The tracking errors the baselines act on, in the body frame (J = R(ψ), §1): the
/// position error e = Rᵀ(ψ)(η − η̂_d), the reference velocity ν_d = Rᵀ(ψ)η̂̇_d (the
/// feed-forward) and the velocity error ė = ν − ν_d. (ė is the body-frame velocity error, not
/// d/dt of e: the two differ by the rotation's rate r·Sᵀe, which a law that knows nothing of the
/// vehicle leaves to its gains.) The heading error is not wrapped: the reference heading is
/// continuous and starts near the vehicle's, as in the DDL law's z₁.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BodyErrors {
    /// e = Rᵀ(ψ)(η − η̂_d).
    pub e: Vec3,
    /// ν_d = Rᵀ(ψ)η̂̇_d.
    pub nu_ref: Vec3,
    /// ė = ν − ν_d.
    pub e_dot: Vec3,
}

impl BodyErrors {
    /// The errors of `obs`.
    pub fn of(obs: &Observation) -> Self {
        let rt = crate::world::frames::rotation(obs.eta.z).transpose();
        let e = rt * (obs.eta - obs.eta_ref);
        let nu_ref = rt * obs.eta_ref_dot;
        Self {
            e,
            nu_ref,
            e_dot: obs.nu - nu_ref,
        }
    }
}

/// Checks that each of `v` is ≥ 0, naming `key[i]`.
fn non_negative3(p: &mut Problems, key: &str, v: &[f64; 3]) {
    for (i, x) in v.iter().enumerate() {
        p.non_negative(&format!("{key}[{i}]"), *x);
    }
}

/// Checks that each of `v` is > 0, naming `key[i]`.
fn positive3(p: &mut Problems, key: &str, v: &[f64; 3]) {
    for (i, x) in v.iter().enumerate() {
        p.positive(&format!("{key}[{i}]"), *x);
    }
}
