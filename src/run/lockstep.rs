//! The lockstep (model-decisions §16–17) and the one run loop that drives it.
//!
//! Simulated time advances in steps of h. Step k of agent i integrates its vehicle, observer
//! and network over [t_k, t_k + h] from its own state at t_k and its in-neighbours'
//! estimates at t_k, nothing else ([`crate::model::agent::Agent::step`]). Because no agent
//! ever reads a value other than the t_k estimates of its in-neighbours, the result does not
//! depend on where or when the steps run: every backend gives the same bits.
//!
//! A backend computes the steps (it is a [`Stepper`]); [`drive`] is the one loop that drives
//! any of them and does everything else: planned-restart and crash records in order, the
//! outputs ([`crate::output::recorder::Recorder`], fed with the true leader χ₀(t_k)),
//! progress, the final states and the final W̄ policy. The backends ([`crate::run::Backend`]
//! chooses one):
//!
//! * [`crate::run::in_process::InProcess`]: every node in this process, one step for all
//!   agents at a time (the reference, `supervisor --in-process`);
//! * [`crate::run::ipc`]: one process per agent over iceoryx2 shared memory, without a global
//!   barrier: each agent starts step k as soon as its in-neighbours' t_k estimates are there
//!   (`supervisor` by default);
//! * [`crate::run::hosts`] (the `hosts` feature): the agents on the host daemons of several
//!   machines, over zenoh.
//!
//! A backend delivers the steps to the loop in order, k = 0, 1, …, each with every agent's
//! report for t_k and the restarts that took effect at boundary k (before step k); how far
//! its agents run ahead of what the loop has taken is its own business.

use super::signals::Watch;
use crate::config::faults::Reason;
use crate::config::plan::Plan;
use crate::model::agent::StepReport;
use crate::model::controller::Mode;
use crate::model::leader::LeaderTrajectory;
use crate::model::weights::Knowledge;
use crate::output::FinalAgent;
use crate::output::memory::Memory;
use crate::output::metrics::{RejectedMessages, RestartRecord, Summary};
use crate::output::recorder::Recorder;
use crate::run::error::{Interrupted, StepError};
use crate::world::medium::{Decision, Modems, Ocean};

/// What a backend delivers for step k.
#[derive(Debug)]
pub struct StepOutput<'a> {
    /// Restarts that took effect at boundary k, before step k (any order).
    pub restarts: Vec<RestartRecord>,
    /// Every agent's report for step k, index = agent id − 1.
    pub reports: &'a [StepReport],
    /// Whether node 0's message of t_k went out ([`crate::model::agent::Message::sent`]).
    pub leader_sent: bool,
}

/// An agent at the end of a run.
#[derive(Debug)]
pub struct Final {
    /// [`crate::model::agent::Agent::final_state`].
    pub state: Vec<f64>,
    /// Whether it was restarted during the run (it then runs the reloaded W̄ and has learned
    /// nothing of its own).
    pub restarted: bool,
    /// The W̄ it learned, handed over in memory: `None` in recall, for a restarted agent, or a
    /// benchmark's trivial agent.
    pub learned: Option<Knowledge>,
    /// Its process's peak resident memory, KiB (agents in their own process).
    pub peak_rss_kib: Option<u64>,
}

/// A way of computing the lockstep's steps: what every backend is to the run loop. [`drive`]
/// calls [`Stepper::step`] for k = 0, 1, … up to the last step, then [`Stepper::finish`]
/// once; a backend dropped before it finished stops whatever it started.
pub trait Stepper {
    /// Step k: every agent's report for t_k, and the restarts at boundary k.
    fn step(&mut self, k: u64) -> Result<StepOutput<'_>, StepError>;
    /// After step k, on the shared medium: the fates of the messages that arrive by step
    /// k + 1 ([`crate::world::medium::Ocean::decide`]), for each receiving agent before its
    /// step k + 1 (by receiver, then as decided), and `horizon(i)`, the last step agent i may
    /// take before the next round ([`crate::world::medium::Ocean::horizon`], computed only
    /// when asked: a backend whose agents cannot run ahead needs none).
    fn medium(
        &mut self,
        decisions: &[Decision],
        horizon: &dyn Fn(u32) -> u64,
    ) -> Result<(), StepError>;
    /// After the last step: every agent's final state, in id order.
    fn finish(&mut self) -> Result<Vec<Final>, StepError>;
    /// After [`Stepper::finish`]: the messages the backend refused, where it authenticates
    /// them (multi-host runs with a key file).
    fn rejected_messages(&mut self) -> Option<RejectedMessages> {
        None
    }
}

/// The `summary.json` entry of a restart of `agent` at boundary `k` (its effects are filled
/// in by the [`Recorder`]).
pub fn restart_record(
    plan: &Plan,
    agent: u32,
    k: u64,
    reason: Reason,
    downtime_wall_ms: f64,
    attempts: u32,
) -> RestartRecord {
    RestartRecord {
        agent,
        step: k,
        t_s: k as f64 * plan.scenario.dt_s,
        reason,
        downtime_wall_ms,
        attempts,
        rejoin_observer: plan.faults.rejoin_observer,
        effects: Vec::new(),
    }
}

/// Why the loop stopped: the backend's reason, or an output that failed.
#[derive(Debug, thiserror::Error)]
pub enum DriveError {
    /// The backend stopped.
    #[error(transparent)]
    Step(#[from] StepError),
    /// An output could not be written.
    #[error(transparent)]
    Output(#[from] crate::output::OutputError),
}

/// What a completed run leaves: its summary, every agent at the end, the in-memory outputs.
pub struct Completed {
    /// The summary.
    pub summary: Summary,
    /// Every agent at the end, in id order.
    pub finals: Vec<FinalAgent>,
    /// The telemetry and W̄ in memory, if asked for.
    pub memory: Option<Memory>,
}

/// The run loop between two steps: the outputs, the true leader (the outputs measure
/// tracking against it), the next step and where a stop request comes from. [`drive`]
/// takes every step of a run through it; a caller that steps a run itself
/// ([`crate::run::stepping::Sim`]) takes them one by one, through the same code.
pub struct Loop {
    recorder: Option<Recorder>,
    leader: LeaderTrajectory,
    /// The shared medium (`[channel] medium = "shared"`): the ocean, deciding every
    /// message's fate from the true positions and who transmitted (decision B29).
    medium: Option<Medium>,
    next: u64,
    steps: u64,
    dt: f64,
    watch: Watch,
}

/// The shared medium as the loop runs it.
struct Medium {
    ocean: Ocean,
    modems: Modems,
}

impl Loop {
    /// The loop of `plan` at step 0, recording into `recorder`, stopped by `watch`.
    pub fn new(plan: &Plan, recorder: Recorder, watch: Watch) -> Self {
        let s = &plan.scenario;
        let medium = plan.modems.shared.map(|cfg| Medium {
            ocean: Ocean::new(cfg, plan.links.clone(), s.seed, s.dt_s),
            modems: plan.modems.clone(),
        });
        Self {
            recorder: Some(recorder),
            leader: LeaderTrajectory::of(&s.leader, s.dt_s),
            medium,
            next: 0,
            steps: s.steps(),
            dt: s.dt_s,
            watch,
        }
    }

    /// The next step k to take (`steps()` when every step is taken).
    pub fn next_step(&self) -> u64 {
        self.next
    }

    /// Whether every step of the run is taken.
    pub fn done(&self) -> bool {
        self.next >= self.steps
    }

    /// The true leader at the next step.
    pub fn leader(&self) -> &LeaderTrajectory {
        &self.leader
    }

    /// Takes step k = [`Loop::next_step`] of `backend` into the outputs (a stop request
    /// first stops it at this boundary), then calls `progress(k)`.
    pub fn step<S: Stepper>(
        &mut self,
        backend: &mut S,
        progress: &mut dyn FnMut(u64),
    ) -> Result<(), DriveError> {
        let k = self.next;
        debug_assert!(k < self.steps, "a step of the run");
        if let Some(signal) = self.watch.requested() {
            return Err(StepError::from(Interrupted { step: k, signal }).into());
        }
        let rec = self.recorder.as_mut().expect("a recorder until the end");
        let step = backend.step(k)?;
        if !step.restarts.is_empty() {
            let mut restarts = step.restarts;
            restarts.sort_by_key(|r| r.agent);
            rec.restarted(k, restarts);
        }
        let chi0 = *self.leader.state();
        rec.step(k, step.reports, &chi0, step.leader_sent)?;
        if let Some(m) = self.medium.as_mut() {
            let (positions, sent) = rec.nodes();
            let txs = m.modems.transmissions(k, sent);
            m.ocean.transmit(k, &txs, positions);
            let decisions = m.ocean.decide((k + 1) as f64 * self.dt);
            rec.medium(k, &txs, &decisions)?;
            let (ocean, modems) = (&m.ocean, &m.modems);
            backend.medium(&decisions, &|to| {
                ocean.horizon(to, k, |j| modems.next_chance(j, k))
            })?;
        }
        rec.end_step();
        self.leader.advance();
        self.next = k + 1;
        progress(k);
        Ok(())
    }

    /// After the last step: the backend's final states, the final W̄ policy, the summary;
    /// every output is finished.
    pub fn finish<S: Stepper>(
        &mut self,
        plan: &Plan,
        backend: &mut S,
    ) -> Result<Completed, DriveError> {
        debug_assert!(self.done(), "every step taken");
        let finals = backend.finish()?;
        let rec = self.recorder.as_mut().expect("a recorder to finish");
        if finals.iter().any(|f| f.peak_rss_kib.is_some()) {
            rec.agent_memory(finals.iter().map(|f| f.peak_rss_kib.unwrap_or(0)).collect());
        }
        if let Some(r) = backend.rejected_messages() {
            rec.rejected_messages(r);
        }
        if let Some(m) = &self.medium {
            let c = &plan.scenario.channel.modem;
            rec.medium_summary(m.ocean.summary(
                plan.scenario.duration_s,
                c.mac.unwrap_or_default(),
                c.encoding(),
            ));
        }
        let (outputs, learned) = final_weights(plan, finals);
        let rec = self.recorder.take().expect("a recorder to finish");
        let (summary, memory) = rec.finish(
            plan,
            self.leader.step(),
            self.leader.state(),
            &outputs,
            &learned,
        )?;
        Ok(Completed {
            summary,
            finals: outputs,
            memory,
        })
    }

    /// The outputs, to close after the run stopped early (`None` once finished).
    pub fn take_recorder(&mut self) -> Option<Recorder> {
        self.recorder.take()
    }
}

/// The one run loop: steps `backend` through the rest of the run in `lp`, calling
/// `progress(k)` after every completed step k; a stop request (SIGINT, SIGTERM or the
/// caller's flag) stops it at the next step boundary. On an error the outputs are left in
/// `lp` for the caller to close; on success they are finished.
pub fn drive<S: Stepper>(
    plan: &Plan,
    backend: &mut S,
    lp: &mut Loop,
    progress: &mut dyn FnMut(u64),
) -> Result<Completed, DriveError> {
    while !lp.done() {
        lp.step(backend, progress)?;
    }
    lp.finish(plan, backend)
}

/// The final W̄ policy: a recall agent, and one that restarted, is measured with the W̄ it ran
/// on (the loaded one); a learning agent with what it learned, which is saved.
fn final_weights(plan: &Plan, finals: Vec<Final>) -> (Vec<FinalAgent>, Vec<Knowledge>) {
    let mut learned = Vec::new();
    let mut outputs = Vec::with_capacity(finals.len());
    for (idx, f) in finals.into_iter().enumerate() {
        // (Recall and a restart under the DDL law have W̄, checked by the plan; a restart
        // under another law has none and learned nothing.)
        let reloaded = (plan.mode == Mode::Recall || f.restarted)
            .then(|| plan.knowledge.get(idx))
            .flatten();
        let wbar = if let Some(k) = reloaded {
            k.weights.clone()
        } else {
            match f.learned {
                Some(k) => {
                    let w = k.weights.clone();
                    learned.push(k);
                    w
                }
                None => vec![0.0; f.state.len() - crate::model::agent::FINAL_STATE_HEAD],
            }
        };
        outputs.push(FinalAgent {
            state: f.state,
            wbar,
        });
    }
    (outputs, learned)
}
