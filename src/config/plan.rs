//! A run prepared: [`Plan`] validates the scenario, the topology and the fault options against
//! each other and, in recall mode, loads and checks every agent's W̄, all before anything is
//! written, so bad input leaves the output directory untouched. [`Resolved`] is what a run
//! actually used, written as `OUT/resolved.toml` (agent processes read their configuration
//! from it, so every process of a run sees the same scenario).

use std::path::{Path, PathBuf};
use std::sync::Arc;

use serde::{Deserialize, Serialize};

use crate::check::{Warning, bullet_list, window_steps};
use crate::config::faults::{FaultError, Faults};
use crate::config::fleet::FleetConfig;
use crate::config::scenario::{Scenario, ScenarioError};
use crate::config::start::StartSpread;
use crate::model::agent::{Agent, Setup};
use crate::model::controller::{Law, Mode};
use crate::model::weights::{Knowledge, WeightsError};
use crate::world::channel::LinksInto;
use crate::world::medium::Modems;
use crate::world::topology::{Generated, Topology, TopologyError, TopologyFile};

/// Why a run cannot be planned: bad input, and nothing has been written (exit status 2).
#[derive(Debug, thiserror::Error)]
pub enum PlanError {
    /// Bad scenario.
    #[error(transparent)]
    Scenario(#[from] ScenarioError),
    /// Bad topology.
    #[error(transparent)]
    Topology(#[from] TopologyError),
    /// Scenario and topology do not fit together.
    #[error("{scenario} does not fit {topology}:{}", bullet_list(problems))]
    Mismatch {
        /// The scenario source.
        scenario: String,
        /// The topology source.
        topology: String,
        /// What does not fit.
        problems: Vec<String>,
    },
    /// A weights file is missing or unusable.
    #[error(transparent)]
    Weights(#[from] WeightsError),
    /// Bad fault options.
    #[error(transparent)]
    Faults(#[from] FaultError),
    /// A key path of the scenario that cannot be set to the value given
    /// ([`crate::config::request::Request::set`]).
    #[error(transparent)]
    Key(#[from] crate::config::keys::KeyError),
    /// Inconsistent options (the message names the option and its rule).
    #[error("{0}")]
    Usage(String),
    /// `SHOAL_ISA` names no instruction set of the kernels.
    #[error(transparent)]
    Isa(#[from] crate::model::kernels::IsaError),
    /// `controller.policy.file` cannot be used.
    #[error(transparent)]
    Policy(#[from] crate::model::controller::policy::PolicyError),
}

impl PlanError {
    /// Always [`crate::exit::BAD_INPUT`]: a plan that cannot run is bad input.
    pub fn exit_status(&self) -> u8 {
        crate::exit::BAD_INPUT
    }

    /// [`PlanError::exit_status`] as an `i32`.
    pub fn exit_code(&self) -> i32 {
        i32::from(self.exit_status())
    }
}

/// A validated run, ready to go: nothing has been written yet.
#[derive(Debug, Clone)]
pub struct Plan {
    /// The scenario (with overrides applied).
    pub scenario: Scenario,
    /// Where the scenario came from.
    pub scenario_source: String,
    /// The topology.
    pub topology: Topology,
    /// The topology file as given.
    pub topology_source: String,
    /// Learning or recall.
    pub mode: Mode,
    /// W̄ per agent, index i − 1: what recall runs on, and what an agent that restarts
    /// reloads (both modes; empty in a learning run without `--weights`).
    pub knowledge: Vec<Knowledge>,
    /// Non-fatal remarks on the scenario.
    pub warnings: Vec<Warning>,
    /// Planned kills, rejoin and restart budget ([`Plan::with_faults`]).
    pub faults: Faults,
    /// The links into every agent, index i − 1 (the scenario's `[channel]` with each edge's
    /// own keys, at its step).
    pub links: Vec<LinksInto>,
    /// Every node's modem and, on the shared medium, the ocean's figures (from `[channel]`
    /// and the links).
    pub modems: Modems,
    /// The `[fleet]` table the scenario's vehicles were generated from, if any (the
    /// scenario itself then lists them and has no fleet left, [`crate::config::fleet`]).
    pub fleet: Option<FleetConfig>,
    /// The `[start]` table the vehicles' initial poses and velocities were drawn with, if
    /// any (the scenario then lists the drawn starts and has no table left,
    /// [`crate::config::start`]).
    pub start: Option<StartSpread>,
    /// A law of the caller's own that every agent runs instead of `controller.kind`'s
    /// ([`Plan::with_law`]; in-process only).
    pub law: Option<Arc<dyn Law>>,
}

/// The most memory the agents' RBF weights may take together, bytes: a run over it is refused
/// before anything starts (each agent holds Ŵ and W̄, 3 × P³ weights each, 8 bytes a weight).
pub const MAX_WEIGHT_BYTES: u64 = 16 << 30;

/// Whether `agents` agents on `lattice` fit: at most [`crate::world::topology::MAX_AGENTS`]
/// agents, and at most [`MAX_WEIGHT_BYTES`] of RBF weights.
pub fn check_size(agents: u32, lattice: &crate::model::rbf::LatticeSpec) -> Result<(), PlanError> {
    let max = crate::world::topology::MAX_AGENTS;
    if agents > max {
        return Err(PlanError::Usage(format!(
            "the run has {agents} agents; shoal runs at most {max}"
        )));
    }
    let p = u64::from(lattice.points_per_axis);
    // Saturating: a lattice from outside may be any u32 (p³ alone overflows u64).
    let bytes = [2, 3, p, p, p, 8]
        .iter()
        .fold(u64::from(agents), |b, &f| b.saturating_mul(f));
    if bytes > MAX_WEIGHT_BYTES {
        return Err(PlanError::Usage(format!(
            "the run is too large: {agents} agents x 2 weight matrices of 3 x {p}^3 weights = {:.1} GiB of RBF weights, over shoal's limit of {} GiB; use fewer agents or a coarser lattice (lattice.points_per_axis)",
            bytes as f64 / (1u64 << 30) as f64,
            MAX_WEIGHT_BYTES >> 30
        )));
    }
    Ok(())
}

impl Plan {
    /// Validates everything and loads W̄ from `weights_dir` (required in recall mode; in a
    /// learning run it is the knowledge restarted agents reload).
    pub fn new(
        scenario: Scenario,
        scenario_source: &str,
        topology: Topology,
        topology_source: &str,
        mode: Mode,
        weights_dir: Option<&Path>,
    ) -> Result<Self, PlanError> {
        crate::model::kernels::requested()?;
        let mut scenario = scenario;
        let mut warnings = scenario.validate(scenario_source)?;
        let n = topology.agents();
        check_size(n, &scenario.lattice)?;
        let mut problems = Vec::new();
        let fleet = scenario.fleet.take();
        if let Some(f) = &fleet {
            if let Some(m) = f.agents.filter(|&m| m != n) {
                return Err(PlanError::Mismatch {
                    scenario: scenario_source.to_string(),
                    topology: topology_source.to_string(),
                    problems: vec![format!(
                        "fleet.agents = {m} but the topology has {n} agents"
                    )],
                });
            }
            let mut generated = scenario.clone();
            generated.fleet = Some(f.clone());
            scenario.vehicles = generated.expand_fleet(n);
            let source = format!("{scenario_source} (vehicles generated by [fleet])");
            warnings = scenario.validate(&source)?;
        }
        let start = scenario.start.take();
        if let Some(s) = &start {
            s.apply(&mut scenario.vehicles, scenario.seed);
        }
        let missing: Vec<String> = (1..=n)
            .filter(|&i| scenario.vehicle(i).is_none())
            .map(|i| i.to_string())
            .collect();
        if !missing.is_empty() {
            problems.push(format!(
                "agent(s) {} of the topology have no entry in vehicles (the scenario lists {}; a [fleet] table generates vehicles for any number of agents, see scenarios/fleet.toml)",
                missing.join(", "),
                scenario.vehicles.len()
            ));
        }
        for (idx, v) in scenario.vehicles.iter().enumerate() {
            if v.id > n {
                problems.push(format!(
                    "vehicles[{idx}].id = {} is not an agent of the topology (agents are 1..={n})",
                    v.id
                ));
            }
        }
        let mut links = Vec::with_capacity(n as usize);
        let mut modems = None;
        if problems.is_empty() {
            for i in 1..=n {
                match topology.links_into(i, &scenario.channel, scenario.dt_s) {
                    Ok(l) => links.push(l),
                    Err(mut p) => problems.append(&mut p),
                }
            }
            problems.dedup();
        }
        if problems.is_empty() {
            match Modems::resolve(&scenario.channel, &links, scenario.seed, scenario.dt_s) {
                Ok(m) => modems = Some(m),
                Err(mut p) => problems.append(&mut p),
            }
        }
        if !problems.is_empty() {
            return Err(PlanError::Mismatch {
                scenario: scenario_source.to_string(),
                topology: topology_source.to_string(),
                problems,
            });
        }
        let kind = scenario.controller.kind;
        if kind == crate::model::controller::Kind::Policy
            && let Some(p) = scenario.controller.policy.as_mut()
        {
            p.resolve()?;
        }
        let learns = scenario.controller.learns();
        if mode == Mode::Recall && !learns {
            let what = match kind {
                crate::model::controller::Kind::Policy => {
                    "a policy that replaces the DDL law learns nothing to recall (one trained as a residual on it does)".to_string()
                }
                _ => format!(
                    "controller.kind = \"{kind}\" learns nothing to recall (only \"ddl\" does)"
                ),
            };
            return Err(PlanError::Usage(format!(
                "--mode recall: {what}; run it without --mode recall"
            )));
        }
        if mode == Mode::Learn && learns {
            let (first, last) = window_steps(scenario.learning_window_s(), scenario.dt_s);
            if first > last.min(scenario.steps()) {
                return Err(PlanError::Usage(format!(
                    "learning.window_s {:?} contains no step of this run",
                    scenario.learning_window_s()
                )));
            }
        }
        let knowledge = match (mode, weights_dir) {
            (Mode::Learn, None) => Vec::new(),
            (Mode::Recall, None) => {
                return Err(PlanError::Usage(
                    "--mode recall needs --weights DIR (the weights/ directory of a learning run)"
                        .into(),
                ));
            }
            // Recall runs on it; a learning run reloads it into agents that restart.
            (_, Some(dir)) => {
                let spec = scenario.lattice;
                (1..=n)
                    .map(|i| Knowledge::load(dir, i, &spec))
                    .collect::<Result<_, _>>()?
            }
        };
        Ok(Self {
            scenario,
            scenario_source: scenario_source.to_string(),
            topology,
            topology_source: topology_source.to_string(),
            mode,
            knowledge,
            warnings,
            faults: Faults::default(),
            links,
            modems: modems.expect("resolved when there are no problems"),
            fleet,
            start,
            law: None,
        })
    }

    /// The plan with every agent running `law` (a [`Law`] of the caller's own, e.g. the one of
    /// `examples/custom_law`) instead of the one `controller.kind` names: in-process only
    /// (the agent processes run the built-in kinds), and, as every law but the DDL's, with no
    /// recall.
    pub fn with_law(mut self, law: Arc<dyn Law>) -> Result<Self, PlanError> {
        if self.mode == Mode::Recall {
            return Err(PlanError::Usage(format!(
                "--mode recall: the law {:?} learns nothing to recall (only \"ddl\" does)",
                law.name()
            )));
        }
        self.law = Some(law);
        Ok(self)
    }

    /// Whether the run's law learns (the DDL law's; no law of the caller's own does): what
    /// decides W̄, its window and the network's outputs.
    pub fn learns(&self) -> bool {
        self.law.is_none() && self.scenario.controller.learns()
    }

    /// The name of the law the agents run (`"ddl"`, `"pid"`, or a law of the caller's own).
    pub fn law_name(&self) -> String {
        match &self.law {
            Some(l) => l.name().to_string(),
            None => self.scenario.controller.kind.as_str().to_string(),
        }
    }

    /// The setup of agent `id` as this plan runs it (its vehicle, the scenario's tables and
    /// the plan's law).
    pub fn setup(&self, id: u32) -> Setup<'_> {
        let mut setup = self
            .scenario
            .agent(id)
            .expect("validated: every agent has a vehicle");
        setup.law = self.law.as_ref();
        setup.sender = self.modems.senders[id as usize];
        setup
    }

    /// The plan with fault options, checked against it: every kill must fit the run and
    /// needs W̄ to restart with (`--weights`).
    pub fn with_faults(mut self, faults: Faults) -> Result<Self, PlanError> {
        let s = &self.scenario;
        faults.validate(self.topology.agents(), s.steps(), s.dt_s)?;
        if let Some(k) = faults.kills.first()
            && !self.can_restart(k.agent)
        {
            return Err(PlanError::Usage(format!(
                "--kill {k} needs --weights DIR: a restarted agent reloads its W-bar from there"
            )));
        }
        self.faults = faults;
        Ok(self)
    }

    /// The W̄ agent `id` restarts with, if the run has any.
    pub fn restart_knowledge(&self, id: u32) -> Option<&Knowledge> {
        self.knowledge.get(id as usize - 1)
    }

    /// Whether agent `id` can be restarted: under the DDL law with W̄ to reload
    /// ([`Plan::restart_knowledge`]); under another law always (it starts that law again).
    pub fn can_restart(&self, id: u32) -> bool {
        !self.learns() || self.restart_knowledge(id).is_some()
    }

    /// The run's name, after its topology: a file's stem (`ring`), or a generated graph with
    /// `:` and `.` as `-` (`ring:10` → `ring-10`).
    pub fn name(&self) -> String {
        run_name(&self.topology_source)
    }

    /// Where the run writes unless told otherwise: `runs/<name>-<mode>`.
    pub fn default_out(&self) -> PathBuf {
        PathBuf::from("runs").join(format!("{}-{}", self.name(), self.mode.as_str()))
    }

    /// The agents at t = 0, in id order.
    pub fn agents(&self) -> Vec<Agent> {
        (1..=self.topology.agents())
            .map(|i| {
                Agent::new(
                    &self.setup(i),
                    &self.links[i as usize - 1],
                    self.mode,
                    self.knowledge.get(i as usize - 1),
                )
            })
            .collect()
    }
}

/// The name of a run on the topology `source` ([`Plan::name`]).
pub fn run_name(source: &str) -> String {
    if Generated::parse(source).is_some() {
        source.replace([':', '.'], "-")
    } else {
        Path::new(source)
            .file_stem()
            .map_or_else(|| "run".into(), |s| s.to_string_lossy().into_owned())
    }
}

/// `resolved.toml`: what a run actually used. Agent processes read their configuration
/// from it, so every process of a run sees exactly the same scenario.
#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Resolved {
    /// `"learn"` or `"recall"`.
    pub mode: Mode,
    /// Where the scenario came from.
    pub scenario_source: String,
    /// The topology file as given.
    pub topology_source: String,
    /// The name of a law of the caller's own that ran instead of `controller.kind`'s
    /// ([`Plan::with_law`]); absent otherwise.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub law: Option<String>,
    /// The scenario, overrides applied.
    pub scenario: Scenario,
    /// The topology as written.
    pub topology: TopologyFile,
    /// Planned kills, rejoin and restart budget.
    #[serde(default)]
    pub faults: Faults,
    /// The `[fleet]` table `scenario.vehicles` were generated from (for the record: they are
    /// listed in full in `scenario`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub fleet: Option<FleetConfig>,
    /// The `[start]` table the starts in `scenario` were drawn with (for the record).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub start: Option<StartSpread>,
}

impl Resolved {
    /// What `plan` runs.
    pub fn of(plan: &Plan) -> Self {
        Self {
            mode: plan.mode,
            scenario_source: plan.scenario_source.clone(),
            topology_source: plan.topology_source.clone(),
            law: plan.law.as_ref().map(|l| l.name().to_string()),
            scenario: plan.scenario.clone(),
            topology: plan.topology.file().clone(),
            faults: plan.faults.clone(),
            fleet: plan.fleet.clone(),
            start: plan.start.clone(),
        }
    }

    /// Whether the run's law learned ([`Plan::learns`]).
    pub fn learns(&self) -> bool {
        self.law.is_none() && self.scenario.controller.learns()
    }

    /// The links into agent `i` of this run (checked when it was planned).
    pub fn links_into(&self, topology: &Topology, i: u32) -> Result<LinksInto, PlanError> {
        topology
            .links_into(i, &self.scenario.channel, self.scenario.dt_s)
            .map_err(|problems| PlanError::Mismatch {
                scenario: self.scenario_source.clone(),
                topology: self.topology_source.clone(),
                problems,
            })
    }

    /// Every node's modem of this run (checked when it was planned): what an agent process
    /// sends with ([`Modems::senders`]).
    pub fn modems(&self, topology: &Topology) -> Result<Modems, PlanError> {
        let links = (1..=topology.agents())
            .map(|i| self.links_into(topology, i))
            .collect::<Result<Vec<_>, _>>()?;
        let s = &self.scenario;
        Modems::resolve(&s.channel, &links, s.seed, s.dt_s).map_err(|problems| {
            PlanError::Mismatch {
                scenario: self.scenario_source.clone(),
                topology: self.topology_source.clone(),
                problems,
            }
        })
    }

    /// Reads `resolved.toml` ([`Resolved::parse`]).
    pub fn load(path: &Path) -> Result<(Self, Topology), PlanError> {
        let file = path.display().to_string();
        let text = std::fs::read_to_string(path).map_err(|source| {
            PlanError::Scenario(ScenarioError::Read {
                file: file.clone(),
                source,
            })
        })?;
        Self::parse(&text, &file)
    }

    /// Parses `resolved.toml`'s text (`file` names it in errors) and checks all of it, as
    /// every reader gets it from outside its process (an agent from the supervisor, a host
    /// daemon in a plan): the scenario validated, the topology, and the run's size
    /// ([`check_size`]).
    pub fn parse(text: &str, file: &str) -> Result<(Self, Topology), PlanError> {
        let r: Resolved = toml::from_str(text).map_err(|e| {
            PlanError::Scenario(ScenarioError::Parse {
                file: file.to_string(),
                message: e.to_string().trim_end().to_string(),
            })
        })?;
        r.scenario.validate(file)?;
        let topology = Topology::new(r.topology.clone(), file)?;
        check_size(topology.agents(), &r.scenario.lattice)?;
        Ok((r, topology))
    }
}
