//! The typed scenario configuration (TOML).
//!
//! A scenario holds everything about a run except the communication graph (see
//! [`crate::world::topology`]): the vehicles (Table 1 parameters, the uncertainty Δᵢ, initial η and
//! ν, formation offset dᵢ, thrust limits; or a `[fleet]` that generates them,
//! [`crate::config::fleet`]), the gains of both layers, the RBF lattice, the
//! virtual leader, the time step, the W̄ window, the outputs, the seed, the default link of
//! every edge (`[channel]`, [`crate::world::channel`]) and the water and sensors (`[environment]`,
//! [`crate::world::environment`]).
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

use std::path::Path;

use serde::{Deserialize, Serialize};

use crate::check::{Problems, Warning, bullet_list, whole_steps};
use crate::config::fleet::FleetConfig;
use crate::config::start::StartSpread;
use crate::model::agent::Setup;
use crate::model::controller::ControllerConfig;
use crate::model::leader::LeaderConfig;
use crate::model::observer::{NeighbourHold, ObserverGains};
use crate::model::plant::VehicleConfig;
use crate::model::rbf::LatticeSpec;
use crate::world::channel::ChannelTable;
use crate::world::environment::EnvironmentConfig;

/// The paper's scenario, compiled in (`scenarios/paper.toml`).
pub const PAPER_TOML: &str = include_str!("../../scenarios/paper.toml");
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
    pub observer: ObserverGains,
    /// Layer-2 gains.
    #[serde(default)]
    pub controller: ControllerConfig,
    /// The RBF lattice.
    #[serde(default)]
    pub lattice: LatticeSpec,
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
    /// keyed by (seed, what, agent or edge, step) ([`crate::world::random`]). Default 0.
    #[serde(default)]
    pub seed: u64,
    /// The default link of every edge: delay, sending period, loss ([`crate::world::channel`];
    /// each key may be overridden on an edge of the topology file), and the vehicles' modems
    /// and the medium they share ([`crate::world::modem`], [`crate::world::medium`]).
    /// Default: ideal (every estimate arrives at once, every step).
    #[serde(default)]
    pub channel: ChannelTable,
    /// Ocean current and measurement noise ([`crate::world::environment`]). Default: still water,
    /// exact measurements.
    #[serde(default)]
    pub environment: EnvironmentConfig,
    /// Generate the vehicles instead of listing them: N vehicles in a formation, Table 1's
    /// five (or the `vehicles` given, as templates) cycled, optionally perturbed, with a
    /// spread start ([`crate::config::fleet`]). Default: none (the vehicles are as listed).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub fleet: Option<FleetConfig>,
    /// Draw every vehicle's initial pose and velocity around the given ones, keyed by the
    /// seed ([`crate::config::start`]). Default: none (the vehicles start as given).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub start: Option<StartSpread>,
    /// The vehicles, one per agent of the topology (ids 1..=N, any order); with `[fleet]`,
    /// the templates it cycles (default there: Table 1's five).
    #[serde(default)]
    pub vehicles: Vec<VehicleConfig>,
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

/// How the run is evaluated ([`crate::output::metrics`]).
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
    /// the scene, a telemetry message per agent; [`crate::output::viewer`]), seconds: a whole
    /// number of telemetry intervals (the run's last telemetry row is always logged too).
    /// Default 0.1 (10 Hz: the viewers interpolate the transforms in between; the file stays
    /// under a quarter of telemetry.csv, docs/model-decisions.md B16).
    #[serde(default = "default_log_interval")]
    pub log_interval_s: f64,
    /// Write the run as a ROS 2 bag, `OUT/rosbag/` ([`crate::output::ros2::bag`]; as
    /// `--ros2-bag`), at `log_interval_s`. Default false.
    #[serde(default, skip_serializing_if = "std::ops::Not::not")]
    pub ros2_bag: bool,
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
            ros2_bag: false,
        }
    }
}

impl Scenario {
    /// Parses a scenario from TOML text; `file` names it in errors. Does not validate.
    pub fn from_toml(text: &str, file: &str) -> Result<Self, ScenarioError> {
        toml::from_str(text).map_err(|e| ScenarioError::Parse {
            file: file.to_string(),
            message: e.to_string().trim_end().to_string(),
        })
    }

    /// Reads and parses a scenario file. Does not validate. A relative
    /// `controller.policy.file` starts at the scenario file's directory.
    pub fn load(path: &Path) -> Result<Self, ScenarioError> {
        let file = path.display().to_string();
        let text = std::fs::read_to_string(path).map_err(|source| ScenarioError::Read {
            file: file.clone(),
            source,
        })?;
        let mut s = Self::from_toml(&text, &file)?;
        if let Some(f) = s.controller.policy.as_mut().and_then(|p| p.file.as_mut()) {
            *f = path
                .parent()
                .unwrap_or(Path::new(""))
                .join(&*f)
                .display()
                .to_string();
        }
        Ok(s)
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

    /// The vehicles of agents 1..=`n` that the scenario's `[fleet]` generates
    /// ([`crate::config::fleet::expand`]: its listed vehicles as templates, or Table 1's five
    /// of the paper's scenario); without a fleet, its own vehicles.
    pub fn expand_fleet(&self, n: u32) -> Vec<VehicleConfig> {
        let Some(f) = &self.fleet else {
            return self.vehicles.clone();
        };
        let templates = if self.vehicles.is_empty() {
            Self::paper().vehicles
        } else {
            self.vehicles.clone()
        };
        crate::config::fleet::expand(f, &templates, self.leader.chi0, self.seed, n)
    }

    /// What agent `id` is made of ([`Setup`]): its vehicle and the scenario's tables that
    /// concern one agent. `None` if the scenario has no vehicle `id`.
    pub fn agent(&self, id: u32) -> Option<Setup<'_>> {
        Some(Setup {
            vehicle: self.vehicle(id)?,
            observer: &self.observer,
            controller: &self.controller,
            lattice: self.lattice,
            environment: &self.environment,
            neighbour_hold: self.neighbour_hold,
            dt_s: self.dt_s,
            substeps: self.substeps,
            divergence_limit: self.divergence_limit,
            learning_window_s: self.learning_window_s(),
            seed: self.seed,
            law: None,
            sender: crate::world::modem::Sender::plain(),
            shared_medium: self.channel.modem.medium() == crate::world::modem::Medium::Shared,
        })
    }

    /// Checks every value; `file` names the scenario in the error. Returns warnings for
    /// acceptable but noteworthy settings (A₀ violating Assumption 1).
    pub fn validate(&self, file: &str) -> Result<Vec<Warning>, ScenarioError> {
        let mut p = Problems::default();
        let mut warnings = Vec::new();
        self.check_time(&mut p);
        if let Some(w) = self.leader.check("leader", &mut p) {
            warnings.push(Warning(format!("{file}: {w}")));
        }
        self.observer.check("observer", &mut p);
        self.controller.check("controller", &mut p);
        self.lattice.check("lattice", &mut p);
        self.check_windows(&mut p);
        self.check_intervals(&mut p);
        self.channel.check("channel", self.dt_s, &mut p);
        self.environment.check("environment", &mut p);
        self.check_vehicles(&mut p);
        if let Some(s) = &self.start {
            s.check(&mut p);
        }
        if p.is_empty() {
            Ok(warnings)
        } else {
            Err(ScenarioError::Invalid {
                file: file.to_string(),
                problems: p.0,
            })
        }
    }

    /// `dt_s`, `duration_s`, `substeps`, `divergence_limit`.
    fn check_time(&self, p: &mut Problems) {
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
    }

    /// `learning.window_s`, `metrics.window_s` and the metrics' thresholds.
    fn check_windows(&self, p: &mut Problems) {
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
    }

    /// The sampling intervals: whole numbers of steps (the log's, of telemetry intervals).
    fn check_intervals(&self, p: &mut Problems) {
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
    }

    /// `[fleet]` or the listed vehicles, each, and their ids.
    fn check_vehicles(&self, p: &mut Problems) {
        if let Some(f) = &self.fleet {
            f.check(p);
        } else if self.vehicles.is_empty() {
            p.push("vehicles must list at least one vehicle, or [fleet] generate them (got none)");
        }
        for (i, v) in self.vehicles.iter().enumerate() {
            v.check(&format!("vehicles[{i}]"), p);
            if let Some(j) = self.vehicles[..i].iter().position(|o| o.id == v.id) {
                p.push(format!(
                    "vehicles[{i}].id = {} is already used by vehicles[{j}]",
                    v.id
                ));
            }
        }
    }
}
