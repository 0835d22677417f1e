//! A run prepared: [`Plan`] validates the scenario, the topology and the fault options against
//! each other and, in recall mode, loads and checks every agent's W̄, all before anything is
//! written, so bad input leaves the output directory untouched. [`Resolved`] is what a run
//! actually used, written as `OUT/resolved.toml` (agent processes read their configuration
//! from it, so every process of a run sees the same scenario).

use std::path::Path;

use serde::{Deserialize, Serialize};

use crate::agent::Agent;
use crate::channel::LinksInto;
use crate::controller::Mode;
use crate::error::RunError;
use crate::faults::{Faults, Reason};
use crate::metrics::RestartRecord;
use crate::rbf::LatticeSpec;
use crate::scenario::{Scenario, ScenarioError, Warning};
use crate::topology::{Topology, TopologyFile};
use crate::weights::Knowledge;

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
    ) -> Result<Self, RunError> {
        let warnings = scenario.validate(scenario_source)?;
        let n = topology.agents();
        let mut problems = Vec::new();
        for i in 1..=n {
            if scenario.vehicle(i).is_none() {
                problems.push(format!(
                    "agent {i} of the topology has no entry in vehicles"
                ));
            }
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
        if problems.is_empty() {
            for i in 1..=n {
                match topology.links_into(i, &scenario.channel, scenario.dt_s) {
                    Ok(l) => links.push(l),
                    Err(mut p) => problems.append(&mut p),
                }
            }
            problems.dedup();
        }
        if !problems.is_empty() {
            return Err(RunError::Mismatch {
                scenario: scenario_source.to_string(),
                topology: topology_source.to_string(),
                problems,
            });
        }
        let knowledge = match (mode, weights_dir) {
            (Mode::Learn, None) => Vec::new(),
            (Mode::Recall, None) => {
                return Err(RunError::Usage(
                    "--mode recall needs --weights DIR (the weights/ directory of a learning run)"
                        .into(),
                ));
            }
            // Recall runs on it; a learning run reloads it into agents that restart.
            (_, Some(dir)) => {
                let spec = LatticeSpec::from(&scenario.lattice);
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
        })
    }

    /// The plan with fault options, checked against it: every kill must fit the run and
    /// needs W̄ to restart with (`--weights`).
    pub fn with_faults(mut self, faults: Faults) -> Result<Self, RunError> {
        let s = &self.scenario;
        faults.validate(self.topology.agents(), s.steps(), s.dt_s)?;
        if let Some(k) = faults.kills.first()
            && self.knowledge.is_empty()
        {
            return Err(RunError::Usage(format!(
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

    /// The `summary.json` entry of a restart of `agent` at boundary `k` (its effects are
    /// filled in by the [`crate::recorder::Recorder`]).
    pub fn restart_record(
        &self,
        agent: u32,
        k: u64,
        reason: Reason,
        downtime_wall_ms: f64,
        attempts: u32,
    ) -> RestartRecord {
        RestartRecord {
            agent,
            step: k,
            t_s: k as f64 * self.scenario.dt_s,
            reason,
            downtime_wall_ms,
            attempts,
            rejoin_observer: self.faults.rejoin_observer,
            effects: Vec::new(),
        }
    }

    /// The agents at t = 0, in id order.
    pub fn agents(&self) -> Vec<Agent> {
        (1..=self.topology.agents())
            .map(|i| {
                Agent::new(
                    &self.scenario,
                    &self.links[i as usize - 1],
                    i,
                    self.mode,
                    self.knowledge.get(i as usize - 1),
                )
            })
            .collect()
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
    /// The scenario, overrides applied.
    pub scenario: Scenario,
    /// The topology as written.
    pub topology: TopologyFile,
    /// Planned kills, rejoin and restart budget.
    #[serde(default)]
    pub faults: Faults,
}

impl Resolved {
    /// What `plan` runs.
    pub fn of(plan: &Plan) -> Self {
        Self {
            mode: plan.mode,
            scenario_source: plan.scenario_source.clone(),
            topology_source: plan.topology_source.clone(),
            scenario: plan.scenario.clone(),
            topology: plan.topology.file().clone(),
            faults: plan.faults.clone(),
        }
    }

    /// The links into agent `i` of this run (checked when it was planned).
    pub fn links_into(&self, topology: &Topology, i: u32) -> Result<LinksInto, RunError> {
        topology
            .links_into(i, &self.scenario.channel, self.scenario.dt_s)
            .map_err(|problems| RunError::Mismatch {
                scenario: self.scenario_source.clone(),
                topology: self.topology_source.clone(),
                problems,
            })
    }

    /// Reads `resolved.toml` and validates its topology.
    pub fn load(path: &Path) -> Result<(Self, Topology), RunError> {
        let file = path.display().to_string();
        let text = std::fs::read_to_string(path).map_err(|source| {
            RunError::Scenario(ScenarioError::Read {
                file: file.clone(),
                source,
            })
        })?;
        let r: Resolved = toml::from_str(&text).map_err(|e| {
            RunError::Scenario(ScenarioError::Parse {
                file: file.clone(),
                message: e.to_string().trim_end().to_string(),
            })
        })?;
        let topology = Topology::new(r.topology.clone(), &file)?;
        Ok((r, topology))
    }
}
