//! The typed scenario configuration (TOML).
//!
//! A scenario holds everything about a run except the communication graph (see
//! [`crate::topology`]): the vehicles (Table 1 parameters, the uncertainty Δᵢ, initial η and
//! ν, formation offset dᵢ, thrust limits; or a `[fleet]` that generates them,
//! [`crate::fleet`]), the gains of both layers, the RBF lattice, the
//! virtual leader, the time step, the W̄ window, the outputs, the seed, the default link of
//! every edge (`[channel]`, [`crate::channel`]) and the water and sensors (`[environment]`,
//! [`crate::environment`]).
//!
//! Contract:
//! * Every table rejects unknown keys (`deny_unknown_fields`). Every field except the
//!   vehicles' own parameters has a default, and the defaults are the paper's values (with
//!   the readings of `docs/model-decisions.md`); each field's doc comment gives its unit
//!   and default.
//! * [`Scenario::from_toml`] parses, then [`Scenario::validate`] checks values (NaN-safe) and
//!   reports *every* problem it finds, each naming the key and the value, e.g.
//!   `vehicles[2].mass_kg must be > 0 (got -3)`.
//! * [`Scenario::paper`] is `scenarios/paper.toml`, compiled in: the paper's scenario with
//!   the heading of the leader read in degrees (model-decisions §5a) and the virtual-control
//!   guard of §14.

use std::fmt;
use std::path::Path;

use serde::{Deserialize, Serialize};

use crate::channel::LinkParams;

/// The paper's scenario, compiled in (`scenarios/paper.toml`).
pub const PAPER_TOML: &str = include_str!("../scenarios/paper.toml");
/// The name under which the compiled-in scenario is reported in errors and outputs.
pub const PAPER_SOURCE: &str = "<built-in paper scenario>";

/// Errors from reading, parsing or validating a scenario.
#[derive(Debug, thiserror::Error)]
pub enum ScenarioError {
    /// The file could not be read.
    #[error("{file}: cannot read scenario: {source}")]
    Read {
        /// The scenario file.
        file: String,
        /// The I/O error.
        source: std::io::Error,
    },
    /// The file is not valid TOML or does not match the schema (unknown key, wrong type,
    /// wrong array length, missing required key).
    #[error("{file}: {message}")]
    Parse {
        /// The scenario file.
        file: String,
        /// The parser's message (it quotes the offending line and key).
        message: String,
    },
    /// The file parsed but some values are not acceptable.
    #[error("{file}: invalid scenario:{}", bullet_list(problems))]
    Invalid {
        /// The scenario file.
        file: String,
        /// One line per problem, each naming the key and the value.
        problems: Vec<String>,
    },
}

pub(crate) fn bullet_list(items: &[String]) -> String {
    items.iter().map(|p| format!("\n  - {p}")).collect()
}

/// A complete scenario. See the module docs and `scenarios/paper.toml`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Scenario {
    /// A short name for reports. Default `"unnamed"`.
    #[serde(default = "default_name")]
    pub name: String,
    /// Simulated duration, seconds. Must be a whole number of steps. Default 300.
    #[serde(default = "default_duration_s")]
    pub duration_s: f64,
    /// Communication (lockstep) step h, seconds: every node publishes its estimate once per
    /// step and neighbours' values are held over it (model-decisions §16, B11). Default 0.02.
    #[serde(default = "default_dt_s")]
    pub dt_s: f64,
    /// Classical RK4 substeps per communication step (each of length `dt_s / substeps`).
    /// Default 20 (1 ms substeps).
    #[serde(default = "default_substeps")]
    pub substeps: u32,
    /// How an agent holds its in-neighbours' estimates between messages: `"zoh"` (the value
    /// at t_k, model-decisions §16) or `"model"` (each χ̂ⱼ propagated with its own Âⱼ,
    /// χ̂ⱼ(t) ≈ e^{Âⱼ(t − t_k)} χ̂ⱼ(t_k), exact at consensus; decision B11). Default
    /// `"model"`.
    #[serde(default)]
    pub neighbour_hold: NeighbourHold,
    /// A state component (η, ν, χ̂, Â) whose magnitude exceeds this, in SI units, counts as
    /// divergence and stops the run (model-decisions §15). Default 1e6.
    #[serde(default = "default_divergence_limit")]
    pub divergence_limit: f64,
    /// The virtual leader.
    #[serde(default)]
    pub leader: LeaderConfig,
    /// Layer-1 gains.
    #[serde(default)]
    pub observer: ObserverConfig,
    /// Layer-2 gains.
    #[serde(default)]
    pub controller: ControllerConfig,
    /// The RBF lattice.
    #[serde(default)]
    pub lattice: LatticeConfig,
    /// The W̄ averaging window (eq. 34).
    #[serde(default)]
    pub learning: LearningConfig,
    /// How the run is evaluated.
    #[serde(default)]
    pub metrics: MetricsConfig,
    /// What the run writes.
    #[serde(default)]
    pub output: OutputConfig,
    /// The seed of every random draw of the run (message loss, sensor noise), which are
    /// keyed by (seed, what, agent or edge, step) ([`crate::random`]). Default 0.
    #[serde(default)]
    pub seed: u64,
    /// The default link of every edge: delay, sending period, loss ([`crate::channel`];
    /// each key may be overridden on an edge of the topology file). Default: ideal (every
    /// estimate arrives at once, every step).
    #[serde(default)]
    pub channel: LinkParams,
    /// Ocean current and measurement noise ([`crate::environment`]). Default: still water,
    /// exact measurements.
    #[serde(default)]
    pub environment: EnvironmentConfig,
    /// Generate the vehicles instead of listing them: N vehicles in a formation, Table 1's
    /// five (or the `vehicles` given, as templates) cycled, optionally perturbed, with a
    /// spread start ([`crate::fleet`]). Default: none (the vehicles are as listed).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub fleet: Option<crate::fleet::FleetConfig>,
    /// The vehicles, one per agent of the topology (ids 1..=N, any order); with `[fleet]`,
    /// the templates it cycles (default there: Table 1's five).
    #[serde(default)]
    pub vehicles: Vec<VehicleConfig>,
}

/// The water and the sensors ([`crate::environment`]).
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

/// How neighbours' estimates are held over a communication step ([`Scenario::neighbour_hold`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum NeighbourHold {
    /// Zero-order hold: the value published at t_k (§16).
    Zoh,
    /// Propagated with the neighbour's own Âⱼ (the default, B11).
    #[default]
    Model,
}

/// The virtual leader χ̇₀ = A₀χ₀ (eq. leaderdynamics), χ₀ = col(x, y, ψ, u, v, r).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LeaderConfig {
    /// A₀, row by row (6×6, SI units, 1/s). Default: the paper's
    /// [[0, diag(1,−1,1)], [diag(−1,1,−1), 0]].
    #[serde(default = "default_a0")]
    pub a0: [[f64; 6]; 6],
    /// χ₀(0) = [x m, y m, ψ rad, u m/s, v m/s, r rad/s]. Default [0, 80, 0, 80, 0, 80π/180]
    /// (the heading read in degrees, model-decisions §5a).
    #[serde(default = "default_chi0")]
    pub chi0: [f64; 6],
}

/// Layer-1 gains (eqs. DAO and adaptation law).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ObserverConfig {
    /// β₁, state-consensus gain, 1/s. Default 5.
    #[serde(default = "default_beta")]
    pub beta1: f64,
    /// β₂, matrix-consensus gain, 1/s. Default 5.
    #[serde(default = "default_beta")]
    pub beta2: f64,
}

/// Layer-2 gains (eqs. virtual control, DDL feedback, robust law; model-decisions §9, §14).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ControllerConfig {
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
}

/// The Gaussian RBF lattice (model-decisions §10, §11). Centres are `points_per_axis`
/// evenly spaced values from `lower` to `upper` inclusive on each axis of Z = ν = (u, v, r).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LatticeConfig {
    /// Points per axis (2..=64); the network has points³ neurons per output. Default 16.
    #[serde(default = "default_points")]
    pub points_per_axis: u32,
    /// Lowest centre per axis (m/s, m/s, rad/s). Default [−100, −100, −100].
    #[serde(default = "default_lower")]
    pub lower: [f64; 3],
    /// Highest centre per axis (m/s, m/s, rad/s). Default [100, 100, 100].
    #[serde(default = "default_upper")]
    pub upper: [f64; 3],
    /// Width γ in s(Z) = exp(−‖Z − μ‖²/γ²), in the units of Z. Default 60.
    #[serde(default = "default_width")]
    pub width: f64,
}

/// The W̄ window (eq. 34).
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LearningConfig {
    /// [t_a, t_b] in seconds: W̄ is the mean of Ŵ(t_k) over the step boundaries in it.
    /// Default: the last 20 % of the run.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub window_s: Option<[f64; 2]>,
}

/// How the run is evaluated ([`crate::metrics`]).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct MetricsConfig {
    /// [a, b] in seconds over which the summary's RMS and max errors are taken.
    /// Default: the last 20 % of the run.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub window_s: Option<[f64; 2]>,
    /// Sampling interval of the approximation error W̄ᵀS(Z) − F(Z), seconds (a whole number
    /// of steps). Default 0.02.
    #[serde(default = "default_approx_interval")]
    pub approx_sample_interval_s: f64,
    /// After a restart, an agent has recovered once its planar distance to the true
    /// reference η₀ + dᵢ* is back under this, m (docs/model-decisions.md B10). Default 0.05,
    /// ten times the ≤ 4 mm the ring keeps with the model hold (with the zero-order hold,
    /// whose lag leaves ≈0.4 m, `scenarios/paper-zoh.toml` uses 0.5).
    #[serde(default = "default_recovery_threshold")]
    pub recovery_threshold_m: f64,
    /// An agent has converged from the first step boundary after which its planar distance to
    /// the true reference stays under this, m (`convergence_s` in summary.json). Default 0.05.
    #[serde(default = "default_convergence_threshold")]
    pub convergence_threshold_m: f64,
}

/// What the run writes.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct OutputConfig {
    /// Interval between rows of `telemetry.csv`, seconds (a whole number of steps).
    /// Default 0.02.
    #[serde(default = "default_telemetry_interval")]
    pub telemetry_interval_s: f64,
    /// Interval between rows of `weights_sample.csv` (eight weights per output and agent),
    /// seconds (a whole number of steps). Default 0.1.
    #[serde(default = "default_weights_sample_interval")]
    pub weights_sample_interval_s: f64,
    /// Interval between the steps `run.mcap` and the live view record (poses, transforms,
    /// the scene, a telemetry message per agent; [`crate::viewer`]), seconds: a whole
    /// number of telemetry intervals (the run's last telemetry row is always logged too).
    /// Default 0.1 (10 Hz: the viewers interpolate the transforms in between; the file stays
    /// under a quarter of telemetry.csv, docs/model-decisions.md B16).
    #[serde(default = "default_log_interval")]
    pub log_interval_s: f64,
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
    /// [`crate::fleet`]). Default [1, 1, 1].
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
    /// ([`crate::environment`]). Default: none.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub tau_limit: Option<[f64; 3]>,
}

fn default_name() -> String {
    "unnamed".into()
}
fn default_duration_s() -> f64 {
    300.0
}
fn default_dt_s() -> f64 {
    0.02
}
fn default_substeps() -> u32 {
    20
}
fn default_divergence_limit() -> f64 {
    1e6
}
fn default_a0() -> [[f64; 6]; 6] {
    let mut a = [[0.0; 6]; 6];
    a[0][3] = 1.0;
    a[1][4] = -1.0;
    a[2][5] = 1.0;
    a[3][0] = -1.0;
    a[4][1] = 1.0;
    a[5][2] = -1.0;
    a
}
fn default_chi0() -> [f64; 6] {
    [0.0, 80.0, 0.0, 80.0, 0.0, 80.0f64.to_radians()]
}
fn default_beta() -> f64 {
    5.0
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
fn default_points() -> u32 {
    16
}
fn default_lower() -> [f64; 3] {
    [-100.0; 3]
}
fn default_upper() -> [f64; 3] {
    [100.0; 3]
}
fn default_width() -> f64 {
    60.0
}
fn default_approx_interval() -> f64 {
    0.02
}
fn default_recovery_threshold() -> f64 {
    0.05
}
fn default_convergence_threshold() -> f64 {
    0.05
}
fn default_telemetry_interval() -> f64 {
    0.02
}
fn default_log_interval() -> f64 {
    0.1
}
fn default_weights_sample_interval() -> f64 {
    0.1
}
fn default_xg() -> f64 {
    0.05
}
fn default_delta() -> DeltaKind {
    DeltaKind::None
}

impl Default for LeaderConfig {
    fn default() -> Self {
        Self {
            a0: default_a0(),
            chi0: default_chi0(),
        }
    }
}
impl Default for ObserverConfig {
    fn default() -> Self {
        Self {
            beta1: default_beta(),
            beta2: default_beta(),
        }
    }
}
impl Default for ControllerConfig {
    fn default() -> Self {
        Self {
            k1: default_k1(),
            k2: default_k2(),
            gamma: default_gamma(),
            sigma: default_sigma(),
            virtual_control_limit: default_virtual_control_limit(),
        }
    }
}
impl Default for LatticeConfig {
    fn default() -> Self {
        Self {
            points_per_axis: default_points(),
            lower: default_lower(),
            upper: default_upper(),
            width: default_width(),
        }
    }
}
impl Default for MetricsConfig {
    fn default() -> Self {
        Self {
            window_s: None,
            approx_sample_interval_s: default_approx_interval(),
            recovery_threshold_m: default_recovery_threshold(),
            convergence_threshold_m: default_convergence_threshold(),
        }
    }
}
impl Default for OutputConfig {
    fn default() -> Self {
        Self {
            telemetry_interval_s: default_telemetry_interval(),
            weights_sample_interval_s: default_weights_sample_interval(),
            log_interval_s: default_log_interval(),
        }
    }
}

/// A non-fatal observation about a valid scenario (printed, never an error).
#[derive(Debug, Clone, PartialEq)]
pub struct Warning(pub String);

impl fmt::Display for Warning {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(&self.0)
    }
}

/// Collects validation problems, each naming its key and value.
#[derive(Default)]
pub(crate) struct Problems(pub Vec<String>);

impl Problems {
    pub fn push(&mut self, msg: impl Into<String>) {
        self.0.push(msg.into());
    }
    /// `key` must be finite and > 0 (NaN fails).
    pub fn positive(&mut self, key: &str, v: f64) {
        if !(v > 0.0 && v.is_finite()) {
            self.push(format!("{key} must be > 0 and finite (got {v})"));
        }
    }
    /// `key` must be finite and ≥ 0 (NaN fails).
    pub fn non_negative(&mut self, key: &str, v: f64) {
        if !(v >= 0.0 && v.is_finite()) {
            self.push(format!("{key} must be >= 0 and finite (got {v})"));
        }
    }
    /// `key` must be finite (NaN and ±inf fail).
    pub fn finite(&mut self, key: &str, v: f64) {
        if !v.is_finite() {
            self.push(format!("{key} must be finite (got {v})"));
        }
    }
    pub fn finite_all(&mut self, key: &str, vs: &[f64]) {
        for (i, v) in vs.iter().enumerate() {
            self.finite(&format!("{key}[{i}]"), *v);
        }
    }
}

/// The number of whole steps of length `dt` in `span`, if `span` is (to 1e-9 relative) a
/// positive whole multiple of `dt`.
pub fn whole_steps(span: f64, dt: f64) -> Option<u64> {
    if !(span > 0.0 && dt > 0.0 && span.is_finite() && dt.is_finite()) {
        return None;
    }
    let n = (span / dt).round();
    if !(1.0..=1e15).contains(&n) || ((n * dt - span).abs() > 1e-9 * span.max(dt)) {
        return None;
    }
    Some(n as u64)
}

/// The steps k whose boundary t_k = k·dt lies in [a, b] (to 1e-9 of a step), as
/// `(first, last)`.
pub fn window_steps(window_s: [f64; 2], dt: f64) -> (u64, u64) {
    let first = (window_s[0] / dt - 1e-9).ceil().max(0.0) as u64;
    let last = (window_s[1] / dt + 1e-9).floor() as u64;
    (first, last)
}

impl Scenario {
    /// Parses a scenario from TOML text; `file` names it in errors. Does not validate.
    pub fn from_toml(text: &str, file: &str) -> Result<Self, ScenarioError> {
        toml::from_str(text).map_err(|e| ScenarioError::Parse {
            file: file.to_string(),
            message: e.to_string().trim_end().to_string(),
        })
    }

    /// Reads and parses a scenario file. Does not validate.
    pub fn load(path: &Path) -> Result<Self, ScenarioError> {
        let file = path.display().to_string();
        let text = std::fs::read_to_string(path).map_err(|source| ScenarioError::Read {
            file: file.clone(),
            source,
        })?;
        Self::from_toml(&text, &file)
    }

    /// The paper's scenario (`scenarios/paper.toml`, compiled in).
    pub fn paper() -> Self {
        Self::from_toml(PAPER_TOML, PAPER_SOURCE).expect("the built-in scenario parses")
    }

    /// The paper's scenario with `n` vehicles: Table 1's five vehicles repeated in turn, agent
    /// i offset by (3(i − 1), −2(i − 1), 0) m (for scale tests and benchmarks).
    pub fn paper_fleet(n: u32) -> Self {
        let mut s = Self::paper();
        let base = s.vehicles.clone();
        s.vehicles = (0..n as usize)
            .map(|k| {
                let mut v = base[k % base.len()].clone();
                v.id = k as u32 + 1;
                v.offset = [3.0 * k as f64, -2.0 * k as f64, 0.0];
                v
            })
            .collect();
        s.name = format!("paper-fleet-{n}");
        s
    }

    /// Number of communication steps in the run.
    pub fn steps(&self) -> u64 {
        whole_steps(self.duration_s, self.dt_s).unwrap_or(0)
    }

    /// The W̄ window, seconds (default: the last 20 % of the run).
    pub fn learning_window_s(&self) -> [f64; 2] {
        self.learning
            .window_s
            .unwrap_or([0.8 * self.duration_s, self.duration_s])
    }

    /// The metrics window, seconds (default: the last 20 % of the run).
    pub fn metrics_window_s(&self) -> [f64; 2] {
        self.metrics
            .window_s
            .unwrap_or([0.8 * self.duration_s, self.duration_s])
    }

    /// The vehicle with agent id `id`.
    pub fn vehicle(&self, id: u32) -> Option<&VehicleConfig> {
        self.vehicles.iter().find(|v| v.id == id)
    }

    /// Checks every value; `file` names the scenario in the error. Returns warnings for
    /// acceptable but noteworthy settings (A₀ violating Assumption 1).
    pub fn validate(&self, file: &str) -> Result<Vec<Warning>, ScenarioError> {
        let mut p = Problems::default();
        let mut warnings = Vec::new();

        p.positive("dt_s", self.dt_s);
        p.positive("duration_s", self.duration_s);
        if self.dt_s > 0.0
            && self.duration_s > 0.0
            && whole_steps(self.duration_s, self.dt_s).is_none()
        {
            p.push(format!(
                "duration_s must be a whole number of steps of dt_s = {} (got {})",
                self.dt_s, self.duration_s
            ));
        }
        if self.substeps == 0 || self.substeps > 1000 {
            p.push(format!(
                "substeps must be in 1..=1000 (got {})",
                self.substeps
            ));
        }
        p.positive("divergence_limit", self.divergence_limit);

        for (r, row) in self.leader.a0.iter().enumerate() {
            p.finite_all(&format!("leader.a0[{r}]"), row);
        }
        p.finite_all("leader.chi0", &self.leader.chi0);
        if self.leader.a0.iter().flatten().all(|v| v.is_finite()) {
            let a0 = crate::leader::a0_matrix(&self.leader.a0);
            if let Some(msg) = crate::leader::assumption1_violation(&a0) {
                warnings.push(Warning(format!("{file}: leader.a0: {msg}")));
            }
        }

        p.positive("observer.beta1", self.observer.beta1);
        p.positive("observer.beta2", self.observer.beta2);

        let c = &self.controller;
        for i in 0..3 {
            p.positive(&format!("controller.k1[{i}]"), c.k1[i]);
            p.positive(&format!("controller.k2[{i}]"), c.k2[i]);
        }
        p.positive("controller.gamma", c.gamma);
        p.non_negative("controller.sigma", c.sigma);
        if !(c.virtual_control_limit > 0.0) {
            p.push(format!(
                "controller.virtual_control_limit must be > 0 (or inf for no guard) (got {})",
                c.virtual_control_limit
            ));
        }

        let l = &self.lattice;
        if !(2..=64).contains(&l.points_per_axis) {
            p.push(format!(
                "lattice.points_per_axis must be in 2..=64 (got {})",
                l.points_per_axis
            ));
        }
        for i in 0..3 {
            p.finite(&format!("lattice.lower[{i}]"), l.lower[i]);
            p.finite(&format!("lattice.upper[{i}]"), l.upper[i]);
            if !(l.lower[i] < l.upper[i]) {
                p.push(format!(
                    "lattice.lower[{i}] must be < lattice.upper[{i}] (got {} and {})",
                    l.lower[i], l.upper[i]
                ));
            }
        }
        p.positive("lattice.width", l.width);

        for (key, w) in [
            ("learning.window_s", self.learning.window_s),
            ("metrics.window_s", self.metrics.window_s),
        ] {
            if let Some([a, b]) = w
                && !(a >= 0.0 && a < b && b <= self.duration_s)
            {
                p.push(format!(
                    "{key} must satisfy 0 <= a < b <= duration_s = {} (got [{a}, {b}])",
                    self.duration_s
                ));
            }
        }
        p.positive(
            "metrics.recovery_threshold_m",
            self.metrics.recovery_threshold_m,
        );
        p.positive(
            "metrics.convergence_threshold_m",
            self.metrics.convergence_threshold_m,
        );
        for (key, v) in [
            (
                "metrics.approx_sample_interval_s",
                self.metrics.approx_sample_interval_s,
            ),
            (
                "output.telemetry_interval_s",
                self.output.telemetry_interval_s,
            ),
            (
                "output.weights_sample_interval_s",
                self.output.weights_sample_interval_s,
            ),
        ] {
            if self.dt_s > 0.0 && whole_steps(v, self.dt_s).is_none() {
                p.push(format!(
                    "{key} must be a positive whole number of steps of dt_s = {} (got {v})",
                    self.dt_s
                ));
            }
        }
        let (log, tel) = (self.output.log_interval_s, self.output.telemetry_interval_s);
        if whole_steps(tel, self.dt_s).is_some() && whole_steps(log, tel).is_none() {
            p.push(format!(
                "output.log_interval_s must be a positive whole number of output.telemetry_interval_s = {tel} (got {log})"
            ));
        }

        self.channel.check("channel", &mut p);
        let e = &self.environment;
        p.finite_all("environment.current_m_s", &e.current_m_s);
        p.finite_all(
            "environment.current_amplitude_m_s",
            &e.current_amplitude_m_s,
        );
        p.positive("environment.current_period_s", e.current_period_s);
        p.finite("environment.current_phase_rad", e.current_phase_rad);
        for (key, v) in [
            ("environment.eta_noise_std", &e.eta_noise_std),
            ("environment.nu_noise_std", &e.nu_noise_std),
        ] {
            for (i, x) in v.iter().enumerate() {
                p.non_negative(&format!("{key}[{i}]"), *x);
            }
        }

        if let Some(f) = &self.fleet {
            f.check(&mut p);
        } else if self.vehicles.is_empty() {
            p.push("vehicles must list at least one vehicle, or [fleet] generate them (got none)");
        }
        for (i, v) in self.vehicles.iter().enumerate() {
            validate_vehicle(&mut p, &format!("vehicles[{i}]"), v);
            if let Some(j) = self.vehicles[..i].iter().position(|o| o.id == v.id) {
                p.push(format!(
                    "vehicles[{i}].id = {} is already used by vehicles[{j}]",
                    v.id
                ));
            }
        }

        if p.0.is_empty() {
            Ok(warnings)
        } else {
            Err(ScenarioError::Invalid {
                file: file.to_string(),
                problems: p.0,
            })
        }
    }
}

fn validate_vehicle(p: &mut Problems, key: &str, v: &VehicleConfig) {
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
        let m = crate::plant::MassMatrix::from_config(v);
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
