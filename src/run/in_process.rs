//! The in-process backend: every node of a run in this process, advanced one step for all
//! agents at a time. The reference that every other backend must reproduce bit for bit.
//!
//! Step k: node 0 sends (χ₀(t_k), A₀) and every agent its (χ̂(t_k), Â(t_k)), each with its
//! position ([`crate::model::agent::Message`]); then every agent, in id order (the order is
//! irrelevant: each reads only the t_k messages), steps on the messages of the nodes it
//! hears, ascending j, through its links. A planned kill at boundary k replaces the
//! agent before step k ([`Lockstep::restart`], semantics in [`crate::config::faults`]).

use std::collections::BTreeMap;
use std::sync::Arc;
use std::time::Instant;

use super::lockstep::{Final, StepOutput, Stepper, restart_record};
use crate::config::faults::{Reason, RejoinObserver, rejoin_value};
use crate::config::plan::Plan;
use crate::model::agent::Message;
use crate::model::agent::{Agent, AgentError, StepReport};
use crate::model::controller::Mode;
use crate::model::leader::LeaderTrajectory;
use crate::model::observer::Estimate;
use crate::model::observer::NeighbourHold;
use crate::model::weights::Knowledge;
use crate::run::error::{RunError, StepError};
use crate::world::channel::LinksInto;
use crate::world::medium::Decision;
use crate::world::modem::Sender;

/// Every node of a run in one process, advanced one lockstep step at a time.
#[derive(Debug, Clone)]
pub struct Lockstep {
    leader: LeaderTrajectory,
    /// Node 0's modem.
    leader_sender: Sender,
    /// How the receivers hold messages, and h (node 0's trigger compares with that).
    hold: (NeighbourHold, f64),
    agents: Vec<Agent>,
    /// The links into agent index i − 1 (with the nodes it hears, ascending).
    links: Vec<LinksInto>,
    /// What each node sent at the current step (index = node).
    published: Vec<Message>,
}

impl Lockstep {
    /// All nodes of `plan` at t = 0.
    pub fn new(plan: &Plan) -> Self {
        let agents = plan.agents();
        Self {
            leader: LeaderTrajectory::of(&plan.scenario.leader, plan.scenario.dt_s),
            leader_sender: plan.modems.senders[0],
            hold: (plan.scenario.neighbour_hold, plan.scenario.dt_s),
            published: vec![Message::of_leader(Estimate::zero()); agents.len() + 1],
            agents,
            links: plan.links.clone(),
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

    /// Restarts agents `ids` at the current step boundary k (docs: [`crate::config::faults`]): each
    /// starts afresh from its vehicle's η(t_k), ν(t_k) with the W̄ `knowledge(id)`, empty
    /// inboxes, and an observer from `how` over the t_k estimates its fresh links deliver at
    /// once (on an ideal channel: every in-neighbour's, as published; those of in-neighbours
    /// restarting at k too from before they went down).
    pub fn restart<'k>(
        &mut self,
        plan: &Plan,
        ids: &[u32],
        how: RejoinObserver,
        knowledge: impl Fn(u32) -> Option<&'k Knowledge>,
    ) {
        let k = self.leader.step();
        let mut current: Vec<Message> = Vec::with_capacity(self.agents.len() + 1);
        // Node 0's message of t_k as its modem sends it at step k (on a copy: the step itself
        // sends it).
        let mut sender = self.leader_sender;
        current.push(Message::of_leader_by(
            &mut sender,
            k,
            self.leader.estimate(),
            self.hold,
        ));
        current.extend(self.agents.iter().map(Agent::message));
        for &id in ids {
            let idx = id as usize - 1;
            let old = &self.agents[idx];
            let vehicle = (old.eta(), old.nu());
            let est = rejoin_value(
                &self.links[idx],
                plan.scenario.seed,
                how,
                k,
                vehicle.0,
                self.links[idx].nodes.iter().map(|&j| &current[j as usize]),
            );
            let links = &self.links[idx];
            let setup = plan.setup(id);
            self.agents[idx] = Agent::rejoin(&setup, links, knowledge(id), k, vehicle, est);
        }
    }

    /// Step k: every node publishes its t_k estimate, then every agent steps on its
    /// in-neighbours' published values; `on_report(index, report)` sees each agent's report
    /// for t_k. On divergence the step stops at that agent.
    pub fn step(&mut self, mut on_report: impl FnMut(usize, StepReport)) -> Result<(), AgentError> {
        let k = self.leader.step();
        self.published[0] = Message::of_leader_by(
            &mut self.leader_sender,
            k,
            self.leader.estimate(),
            self.hold,
        );
        for (slot, a) in self.published[1..].iter_mut().zip(&self.agents) {
            *slot = a.message();
        }
        for (idx, agent) in self.agents.iter_mut().enumerate() {
            let published = &self.published;
            let messages = self.links[idx]
                .nodes
                .iter()
                .map(|&j| &published[j as usize]);
            on_report(idx, agent.step(messages)?);
        }
        self.leader.advance();
        Ok(())
    }
}

/// The in-process backend of [`super::lockstep::drive`]: a [`Lockstep`], the plan's planned
/// kills, and the vehicles its caller drives ([`InProcess::drive_externally`]).
pub struct InProcess {
    plan: Arc<Plan>,
    lockstep: Lockstep,
    /// Planned kills by boundary.
    schedule: BTreeMap<u64, Vec<u32>>,
    restarted: Vec<bool>,
    reports: Vec<StepReport>,
}

impl InProcess {
    /// Every agent of `plan` at t = 0.
    pub fn new(plan: Arc<Plan>) -> Self {
        let lockstep = Lockstep::new(&plan);
        let n = lockstep.agents.len();
        Self {
            schedule: plan.faults.schedule(plan.scenario.dt_s),
            plan,
            lockstep,
            restarted: vec![false; n],
            reports: Vec::with_capacity(n),
        }
    }

    /// The nodes as they are now (before the next step).
    pub fn lockstep(&self) -> &Lockstep {
        &self.lockstep
    }

    /// Every agent's report of the last step taken (empty before the first).
    pub fn reports(&self) -> &[StepReport] {
        &self.reports
    }

    /// Plans a restart of agent `id` at boundary `k` (before step k), as `--kill` does
    /// (semantics in [`crate::config::faults`]): it reloads the plan's W̄ for it. A second
    /// request for the same agent and boundary is the same restart. Refused (bad input)
    /// for an agent the run does not have or without W̄ to reload.
    pub fn kill(&mut self, id: u32, k: u64) -> Result<(), RunError> {
        let n = self.lockstep.agents.len() as u32;
        if !(1..=n).contains(&id) {
            return Err(RunError::usage(format!(
                "agent {id} is not an agent of this run (agents are 1..={n})"
            )));
        }
        if !self.plan.can_restart(id) {
            return Err(RunError::usage(format!(
                "a restart of agent {id} needs W-bar to reload: give the weights/ directory of a learning run (as --kill needs --weights)"
            )));
        }
        let ids = self.schedule.entry(k).or_default();
        if !ids.contains(&id) {
            ids.push(id);
            ids.sort_unstable();
        }
        Ok(())
    }

    /// Drives agent `id` from outside from its next step on, or hands it back to its
    /// controller (`None`) ([`crate::model::agent::Agent::command`]; a restart keeps it).
    pub fn drive_externally(&mut self, id: u32, drive: Option<crate::model::integration::Drive>) {
        self.lockstep.agents[id as usize - 1].command(drive);
    }
}

impl Stepper for InProcess {
    fn step(&mut self, k: u64) -> Result<StepOutput<'_>, StepError> {
        let plan = &*self.plan;
        let mut restarts = Vec::new();
        if let Some(ids) = self.schedule.get(&k) {
            let started = Instant::now();
            let commands: Vec<_> = ids
                .iter()
                .map(|&id| self.lockstep.agents[id as usize - 1].commanded())
                .collect();
            self.lockstep
                .restart(plan, ids, plan.faults.rejoin_observer, |id| {
                    // Checked by Plan::with_faults and InProcess::kill (`Plan::can_restart`).
                    plan.restart_knowledge(id)
                });
            for (&id, tau) in ids.iter().zip(commands) {
                self.lockstep.agents[id as usize - 1].command(tau);
            }
            let ms = started.elapsed().as_secs_f64() * 1e3;
            for &id in ids {
                self.restarted[id as usize - 1] = true;
                restarts.push(restart_record(plan, id, k, Reason::Scheduled, ms, 1));
            }
        }
        self.reports.clear();
        let reports = &mut self.reports;
        self.lockstep
            .step(|_, r| reports.push(r))
            .map_err(StepError::Diverged)?;
        Ok(StepOutput {
            restarts,
            reports: &self.reports,
            leader_sent: self.lockstep.published[0].sent,
        })
    }

    fn medium(
        &mut self,
        decisions: &[Decision],
        _horizon: &dyn Fn(u32) -> u64,
    ) -> Result<(), StepError> {
        for d in decisions {
            self.lockstep.agents[d.to as usize - 1].medium(d.from, d.step, d.fate.arrival());
        }
        Ok(())
    }

    fn finish(&mut self) -> Result<Vec<Final>, StepError> {
        let mut finals = Vec::with_capacity(self.lockstep.agents.len());
        for (agent, &restarted) in self.lockstep.agents.iter().zip(&self.restarted) {
            // A restarted agent runs its reloaded W̄ (recall) and has learned nothing to
            // save; an agent driven from outside all along learned nothing either.
            let learned = match agent.mode() {
                Mode::Learn => agent.knowledge(),
                Mode::Recall => None,
            };
            finals.push(Final {
                state: agent.final_state(),
                restarted,
                learned,
                peak_rss_kib: None,
            });
        }
        Ok(finals)
    }
}
