//! A run as a user asks for it: [`Request`] holds what `supervisor`'s options and
//! `shoal.run(...)`'s arguments say (a scenario file or the built-in paper scenario, a
//! topology file or a generated graph, the duration, the seed, key-path overrides, the
//! controller's kind, the mode,
//! W̄, planned kills) and turns it into a validated [`Plan`] ([`Request::plan`]). Every front
//! builds its plan here, so the same inputs give the same plan, and the same bits, from the
//! CLI, the Python package and any other program.

use std::path::PathBuf;

use toml::Value;

use crate::config::faults::Faults;
use crate::config::keys::{KeyError, scenario_of, set_path, show};
use crate::config::plan::{Plan, PlanError};
use crate::config::scenario::{PAPER_SOURCE, Scenario};
use crate::model::controller::{Kind, Mode};
use crate::world::topology::Topology;

/// What a run is asked to be (module docs). [`Request::new`] gives the defaults: the
/// built-in paper scenario as written, a learning run, no kills.
#[derive(Debug, Clone, PartialEq)]
pub struct Request {
    /// The scenario file; `None`: the built-in paper scenario.
    pub scenario: Option<PathBuf>,
    /// A topology file, or a generated graph such as `ring:10` ([`Topology::from_arg`]).
    pub topology: String,
    /// Overrides the scenario's `duration_s`.
    pub duration_s: Option<f64>,
    /// Overrides the scenario's `seed`.
    pub seed: Option<u64>,
    /// Key paths of the scenario and their values, applied in order before the
    /// duration and the seed (`channel.loss`, `vehicles[2].mass_kg`: [`crate::config::keys`]).
    pub set: Vec<(String, Value)>,
    /// Overrides the scenario's `controller.kind` (after `set`).
    pub controller: Option<Kind>,
    /// Learning or recall.
    pub mode: Mode,
    /// W̄ (`weights/` of a learning run): what recall runs on, what a killed agent reloads.
    pub weights: Option<PathBuf>,
    /// Planned kills, the rejoin and the restart budget.
    pub faults: Faults,
}

impl Request {
    /// A learning run of the built-in paper scenario on `topology`.
    pub fn new(topology: impl Into<String>) -> Self {
        Self {
            scenario: None,
            topology: topology.into(),
            duration_s: None,
            seed: None,
            set: Vec::new(),
            controller: None,
            mode: Mode::Learn,
            weights: None,
            faults: Faults::default(),
        }
    }

    /// The scenario with its overrides, and where it came from.
    pub fn scenario(&self) -> Result<(Scenario, String), PlanError> {
        let (mut scenario, source) = match &self.scenario {
            Some(p) => (Scenario::load(p)?, p.display().to_string()),
            None => (Scenario::paper(), PAPER_SOURCE.to_string()),
        };
        if !self.set.is_empty() {
            let mut v = Value::try_from(&scenario).expect("a scenario serialises");
            for (path, value) in &self.set {
                set_path(&mut v, path, value.clone())
                    .and_then(|()| scenario_of(v.clone()).map(|_| ()))
                    .map_err(|e| {
                        KeyError(format!("{source}: set {path} = {}: {e}", show(value)))
                    })?;
            }
            scenario = scenario_of(v)?;
        }
        if let Some(t) = self.duration_s {
            scenario.duration_s = t;
        }
        if let Some(s) = self.seed {
            scenario.seed = s;
        }
        if let Some(k) = self.controller {
            scenario.controller.kind = k;
        }
        Ok((scenario, source))
    }

    /// The validated plan: scenario and topology together, W̄ loaded, faults checked;
    /// nothing is written.
    pub fn plan(&self) -> Result<Plan, PlanError> {
        let topology = Topology::from_arg(&self.topology)?;
        let (scenario, source) = self.scenario()?;
        Plan::new(
            scenario,
            &source,
            topology,
            &self.topology,
            self.mode,
            self.weights.as_deref(),
        )?
        .with_faults(self.faults.clone())
    }
}
