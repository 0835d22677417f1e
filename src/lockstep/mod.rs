//! The lockstep (model-decisions §16–17): simulated time advances in steps of h, and at
//! step k every node first publishes its estimate at t_k, then every agent integrates over
//! [t_k, t_k + h] from its in-neighbours' t_k values only. Because no agent ever reads a value
//! newer than t_k, the result does not depend on scheduling, so the two implementations
//! here give the same bits:
//!
//! * [`Lockstep`]: every node in one process (the reference, and `supervisor --in-process`);
//! * [`ipc`]: one process per agent over iceoryx2 shared memory (`supervisor` by default).

pub mod ipc;

use crate::agent::{Agent, AgentError, StepReport};
use crate::faults::{RejoinObserver, rejoin_estimate};
use crate::leader::{LeaderTrajectory, a0_matrix};
use crate::observer::Estimate;
use crate::runner::{Plan, RunError};
use crate::scenario::Scenario;
use crate::weights::Knowledge;
use crate::{Mat6, Vec6};

/// Every node of a run in one process, advanced one lockstep step at a time.
#[derive(Debug, Clone)]
pub struct Lockstep {
    a0: Mat6,
    leader: LeaderTrajectory,
    agents: Vec<Agent>,
    /// In-neighbours (j, aᵢⱼ) of agent index i − 1, ascending j.
    neighbours: Vec<Vec<(usize, f64)>>,
    /// What each node published at the current step (index = node).
    published: Vec<Estimate>,
}

impl Lockstep {
    /// All nodes of `plan` at t = 0.
    pub fn new(plan: &Plan) -> Self {
        let s = &plan.scenario;
        let a0 = a0_matrix(&s.leader.a0);
        let agents = plan.agents();
        let neighbours = (1..=agents.len() as u32)
            .map(|i| {
                plan.topology
                    .in_neighbours(i)
                    .iter()
                    .map(|&(j, w)| (j as usize, w))
                    .collect()
            })
            .collect();
        Self {
            a0,
            leader: LeaderTrajectory::new(a0, Vec6::from(s.leader.chi0), s.dt_s),
            published: vec![Estimate::zero(); agents.len() + 1],
            agents,
            neighbours,
        }
    }

    /// The leader (its state is χ₀ at the current step).
    pub fn leader(&self) -> &LeaderTrajectory {
        &self.leader
    }

    /// The agents, in id order.
    pub fn agents(&self) -> &[Agent] {
        &self.agents
    }

    /// Restarts agents `ids` at the current step boundary k (docs: [`crate::faults`]): each
    /// starts afresh from its vehicle's η(t_k), ν(t_k) with the W̄ `knowledge(id)` and an
    /// observer from `how` over its in-neighbours that are not restarting.
    pub fn restart<'k>(
        &mut self,
        scenario: &Scenario,
        ids: &[u32],
        how: RejoinObserver,
        knowledge: impl Fn(u32) -> &'k Knowledge,
    ) {
        let k = self.leader.step();
        let mut current: Vec<Estimate> = Vec::with_capacity(self.agents.len() + 1);
        current.push(Estimate {
            chi: *self.leader.state(),
            a: self.a0,
        });
        current.extend(self.agents.iter().map(Agent::estimate));
        for &id in ids {
            let idx = id as usize - 1;
            let up = self.neighbours[idx]
                .iter()
                .filter(|(j, _)| !ids.contains(&(*j as u32)))
                .map(|&(j, _)| &current[j]);
            let est = rejoin_estimate(how, up);
            let old = &self.agents[idx];
            let vehicle = (old.eta(), old.nu());
            self.agents[idx] = Agent::rejoin(scenario, id, knowledge(id), k, vehicle, est);
        }
    }

    /// Step k: every node publishes its t_k estimate, then every agent steps on its
    /// in-neighbours' published values. `on_report(index, agent, report, leader χ₀(t_k))`
    /// sees each agent's report for t_k. On divergence the step stops at that agent.
    pub fn step(
        &mut self,
        mut on_report: impl FnMut(usize, &Agent, StepReport, &Vec6) -> Result<(), RunError>,
    ) -> Result<(), StepError> {
        self.published[0] = Estimate {
            chi: *self.leader.state(),
            a: self.a0,
        };
        for (slot, a) in self.published[1..].iter_mut().zip(&self.agents) {
            *slot = a.estimate();
        }
        let chi0 = *self.leader.state();
        for (idx, agent) in self.agents.iter_mut().enumerate() {
            let published = &self.published;
            let neighbours = self.neighbours[idx]
                .iter()
                .map(|&(j, w)| (w, &published[j]));
            let report = agent.step(neighbours).map_err(StepError::Agent)?;
            on_report(idx, agent, report, &chi0).map_err(StepError::Run)?;
        }
        self.leader.advance();
        Ok(())
    }
}

/// Why [`Lockstep::step`] stopped.
#[derive(Debug)]
pub enum StepError {
    /// An agent diverged.
    Agent(AgentError),
    /// The report callback failed.
    Run(RunError),
}
