//! The coordinator of a run whose agents are processes of their own: the [`Stepper`] that
//! the iceoryx2 backend ([`super::ipc`]) uses, and through which any backend that reaches its
//! agents some other way runs the same protocol. It starts the agents, publishes node 0 and
//! the frontier, takes the records as they come and hands the steps to the run loop in
//! order, and restarts agents that die while the others go on (the protocol: the
//! [`super::ipc`] module docs).
//!
//! What it decides is here; how its messages reach the agents and how their processes are
//! started and watched is an [`Agents`] implementation: [`super::ipc::supervisor::LocalAgents`]
//! (iceoryx2 services and child processes on this machine). The coordinator keeps, from the
//! records, every agent's vehicle at its last boundary and the estimates an out-neighbour or a
//! restart may still need, so it can replay and rejoin wherever an agent runs.

use std::collections::{BTreeMap, VecDeque};
use std::time::{Duration, Instant};

use crate::config::faults::{Reason, RejoinObserver, RestartBudget, backoff, rejoin_value};
use crate::config::plan::Plan;
use crate::exit::AgentExit;
use crate::model::agent::Message;
use crate::model::agent::StepReport;
use crate::model::controller::Mode;
use crate::model::leader::LeaderTrajectory;
use crate::model::observer::Estimate;
use crate::model::observer::NeighbourHold;
use crate::model::rbf::LatticeSpec;
use crate::model::weights::Knowledge;
use crate::output::metrics::{RejectedMessages, RestartRecord};
use crate::run::error::{BackendError, Interrupted, StepError};
use crate::run::lockstep::{Final, StepOutput, Stepper, restart_record};
use crate::run::signals::Watch;
use crate::wire::FateMsg;
use crate::wire::{Control, EstimateMsg, Record, Rejoin, phase, record_kind};
use crate::world::modem::Sender;

/// An agent process that has gone.
#[derive(Debug, Clone, Copy)]
pub struct Gone {
    /// The agent.
    pub agent: u32,
    /// How it ended.
    pub exit: AgentExit,
    /// When it was noticed.
    pub at: Instant,
}

/// Which process of which agent to start: its first (`incarnation` 0, no `rejoin`) or a
/// restart at a boundary.
#[derive(Debug, Clone, Copy)]
pub struct AgentStart {
    /// The agent.
    pub id: u32,
    /// Its process's incarnation (0 first, one more per restart).
    pub incarnation: u32,
    /// Where a restart starts from.
    pub rejoin: Option<Rejoin>,
}

/// How the coordinator reaches the agents: their processes, and the messages between it
/// and them. Messages to an agent arrive in the order they are sent; `replay` and `control`
/// samples an agent takes once it is ready (it is sent nothing before).
pub trait Agents {
    /// Starts a process of agent `start.id`.
    fn spawn(&mut self, start: &AgentStart) -> Result<(), BackendError>;
    /// SIGKILLs agent `id`'s process, if it has one (and reaps it).
    fn kill(&mut self, id: u32);
    /// The processes that have exited since the last call (reaped).
    fn exited(&mut self) -> Vec<Gone>;
    /// Whether any agent has a process.
    fn any_alive(&self) -> bool;
    /// Cleans up after processes that have gone since the last call (called once their
    /// replacements are started).
    fn sweep(&mut self);
    /// Agent `id`'s process's peak resident memory, KiB, if known.
    fn peak_rss_kib(&self, id: u32) -> Option<u64>;
    /// Waits up to `grace` for every process to exit by itself, then kills the rest.
    fn stop_all(&mut self, grace: Duration);
    /// Sends the control state to every agent and wakes them.
    fn control(&mut self, c: Control) -> Result<(), BackendError>;
    /// Sends node 0's estimate to the agents that hear it.
    fn leader(&mut self, m: EstimateMsg) -> Result<(), BackendError>;
    /// Sends an estimate to agent `to`'s replay (without waking it).
    fn replay(&mut self, to: u32, m: EstimateMsg) -> Result<(), BackendError>;
    /// Sends agent `to` a message of the shared medium (without waking it).
    fn medium(&mut self, to: u32, f: FateMsg) -> Result<(), BackendError>;
    /// Wakes agent `id`.
    fn wake(&mut self, id: u32) -> Result<(), BackendError>;
    /// Agent `id`'s next record, if one has arrived.
    fn record(&mut self, id: u32) -> Result<Option<Record>, BackendError>;
    /// Agent `id`'s final state, if it has arrived (the last, if several).
    fn final_state(&mut self, id: u32) -> Result<Option<Vec<f64>>, BackendError>;
    /// The W̄ agent `id` learned and handed over at the end (its process saved it with its
    /// final state), checked to be its own on `lattice`.
    fn learned(&mut self, id: u32, lattice: &LatticeSpec) -> Result<Knowledge, BackendError>;
    /// Sleeps until an agent signals (or `slice` has passed).
    fn wait(&mut self, slice: Duration) -> Result<(), BackendError>;
    /// Returns once every record the processes of `agents` published before the call can
    /// be taken with [`Agents::record`]. On one machine they can at once; across hosts a
    /// marker goes to their hosts and back.
    fn flush(&mut self, agents: &[u32]) -> Result<(), BackendError>;
    /// The messages refused so far, where they are authenticated (across hosts with a key
    /// file).
    fn rejected_messages(&mut self) -> Option<RejectedMessages> {
        None
    }
}

/// How often the supervisor looks for agent processes that have gone.
const CHECK_EVERY: Duration = Duration::from_millis(25);
/// The longest single sleep on the `done` event.
const SLICE: Duration = Duration::from_millis(25);
/// How long a starting agent process may take to be ready (at least).
const START_TIMEOUT: Duration = Duration::from_secs(30);
/// How long the first failure waits for other agents' exits before it names the cause.
const FAILURE_GATHER: Duration = Duration::from_millis(200);
/// The pause between two looks for exits while a failure gathers them.
const FAILURE_POLL: Duration = Duration::from_millis(10);
/// How long the agents have to exit by themselves after an abort, before they are killed.
const ABORT_GRACE: Duration = Duration::from_secs(2);
/// How long the agents have to exit by themselves after the run's EXIT, before they are
/// killed.
const EXIT_GRACE: Duration = Duration::from_secs(5);
/// The step timeout of a run on processes of their own unless it says otherwise
/// ([`CoordinatorOptions::step_timeout`]).
pub const DEFAULT_STEP_TIMEOUT: Duration = Duration::from_secs(10);

/// One node's estimates by step, from `base` on, contiguous: what it published (from its
/// records) and what it started with; kept from the last step handed on, for replays and
/// rejoins.
#[derive(Debug, Default)]
struct History {
    base: u64,
    ests: VecDeque<(u32, Message)>,
}

impl History {
    fn get(&self, s: u64) -> Option<(u32, &Message)> {
        let i = s.checked_sub(self.base)? as usize;
        self.ests.get(i).map(|(inc, e)| (*inc, e))
    }

    /// One past the last step held.
    fn end(&self) -> u64 {
        self.base + self.ests.len() as u64
    }

    fn push(&mut self, s: u64, incarnation: u32, e: Message) {
        if self.ests.is_empty() {
            self.base = s;
        }
        debug_assert_eq!(s, self.end(), "estimates are kept contiguous");
        self.ests.push_back((incarnation, e));
    }

    /// Forgets the steps from `s` on.
    fn truncate_from(&mut self, s: u64) {
        while self.end() > s && !self.ests.is_empty() {
            self.ests.pop_back();
        }
    }

    /// Forgets the steps before `s`, keeping at least the last.
    fn prune_below(&mut self, s: u64) {
        while self.base < s && self.ests.len() > 1 {
            self.ests.pop_front();
            self.base += 1;
        }
    }
}

/// The leader's estimates by step, computed ahead as needed (with the same iteration as the
/// run loop's, so the same bits).
struct Leader {
    trajectory: LeaderTrajectory,
    /// Node 0's modem.
    sender: Sender,
    /// How its receivers hold its messages (its trigger compares with that), and h.
    hold: (NeighbourHold, f64),
    history: History,
    /// Steps below this are published on `node/0/estimate`.
    published: u64,
}

impl Leader {
    fn get(&mut self, s: u64) -> Message {
        while self.history.end() <= s {
            let k = self.trajectory.step();
            let est = self.trajectory.estimate();
            let m = Message::of_leader_by(&mut self.sender, k, est, self.hold);
            self.history.push(k, 0, m);
            self.trajectory.advance();
        }
        *self
            .history
            .get(s)
            .expect("kept from the last step handed on")
            .1
    }
}

/// An agent down at a boundary, until its new process is ready.
#[derive(Debug)]
struct Down {
    reason: Reason,
    /// When it went down (killed, or noticed dead).
    since: Instant,
    /// Processes started for this restart.
    attempts: u32,
    /// The boundary it restarts at.
    boundary: u64,
    /// Its observer's restart value, once its in-neighbours' estimates are known.
    estimate: Option<Estimate>,
    /// When to start the next process (after a back-off).
    start_at: Option<Instant>,
    /// When the current process was started.
    spawned: Option<Instant>,
}

#[derive(Debug)]
enum Life {
    /// The first process, not ready yet.
    Starting,
    /// Running.
    Up,
    /// Down, being restarted.
    Down(Box<Down>),
    /// Its final state is in.
    Finished,
}

/// What the supervisor knows of one agent.
struct Slot {
    id: u32,
    /// The current (or last) process's incarnation.
    incarnation: u32,
    life: Life,
    /// The next step whose record is expected.
    next_record: u64,
    /// Reports received and not handed on yet (steps from the loop's next step on).
    queue: VecDeque<StepReport>,
    /// Its vehicle (η, ν) at boundary `next_record`.
    vehicle: ([f64; 3], [f64; 3]),
    history: History,
    /// The estimate it had published for its last restart boundary (the history holds its
    /// restart value there now): what its out-neighbours restarting at that boundary too
    /// rejoin with.
    before_restart: Option<(u64, Message)>,
    restarted: bool,
    /// Processes started since it last completed a step (the back-off).
    consecutive: u32,
    final_state: Option<Vec<f64>>,
    /// A new process is ready and waits for its replay.
    replay_pending: bool,
}

/// How a coordinated run is paced and what its agents are.
#[derive(Debug, Clone)]
pub struct CoordinatorOptions {
    /// How long one step may take before the run is stopped.
    pub step_timeout: Duration,
    /// How many steps agents may run ahead of the last step handed on (≥ 2).
    pub window: u64,
    /// Benchmarks only: agents skip the dynamics (they are not restarted, learn nothing).
    pub trivial_agents: bool,
    /// Where the run learns that it should stop.
    pub watch: Watch,
}

/// The backend of a run whose agents are processes of their own (docs: [`self`]).
pub struct Coordinator<'p, A: Agents> {
    plan: &'p Plan,
    options: CoordinatorOptions,
    io: A,
    steps: u64,
    /// In-neighbours of agent index i − 1 (ascending node ids).
    hears: Vec<Vec<(u32, f64)>>,
    /// Agents that hear node j, index j.
    outs: Vec<Vec<u32>>,
    /// Planned kills of agent index i − 1 (boundaries ascending).
    kills: Vec<Vec<u64>>,
    leader: Leader,
    frontier: u64,
    phase: u32,
    seq: u64,
    slots: Vec<Slot>,
    /// The next step to hand to the run loop.
    next: u64,
    reports: Vec<StepReport>,
    /// Restarts by boundary, not handed on yet.
    restarts: BTreeMap<u64, Vec<RestartRecord>>,
    budget: RestartBudget,
    /// When a record last arrived (or a restart completed).
    progress_at: Instant,
    checked_at: Instant,
    /// Every agent has exited at the end of a completed run.
    done: bool,
    /// On the shared medium: the last round sent to agent index i − 1, its fates and its
    /// end, replayed to a restarted process (the only round it may miss: the next needs its
    /// own record; an earlier one has nothing for it, whose every message is from its
    /// boundary on).
    last_round: Vec<Vec<FateMsg>>,
    /// On the shared medium: per agent index, the step after the last whose record it was
    /// asked to give notice of ([`crate::wire::fate_kind::NOTICE`]); empty otherwise.
    asked: Vec<u64>,
}

impl<'p, A: Agents> Coordinator<'p, A> {
    /// Starts every agent through `io` and waits until all are ready; then publishes the
    /// t_0 estimates, the leader ahead and the first frontier.
    pub fn start(plan: &'p Plan, options: CoordinatorOptions, io: A) -> Result<Self, StepError> {
        debug_assert!(options.window >= 2, "a window of at least two steps");
        options.watch.arm();
        let n = plan.topology.agents();
        let t = &plan.topology;
        let s = &plan.scenario;
        let mut kills = vec![Vec::new(); n as usize];
        for (k, ids) in plan.faults.schedule(s.dt_s) {
            for id in ids {
                kills[id as usize - 1].push(k);
            }
        }
        let slots = (1..=n)
            .map(|i| {
                let v = s.vehicle(i).expect("validated");
                Slot {
                    id: i,
                    incarnation: 0,
                    life: Life::Starting,
                    next_record: 0,
                    queue: VecDeque::new(),
                    vehicle: (v.eta0, v.nu0),
                    history: History::default(),
                    before_restart: None,
                    restarted: false,
                    consecutive: 0,
                    final_state: None,
                    replay_pending: false,
                }
            })
            .collect();
        let mut sup = Self {
            plan,
            options,
            io,
            steps: s.steps(),
            hears: (1..=n).map(|i| t.in_neighbours(i).to_vec()).collect(),
            outs: (0..=n).map(|j| t.out_neighbours(j)).collect(),
            kills,
            leader: Leader {
                trajectory: LeaderTrajectory::of(&s.leader, s.dt_s),
                sender: plan.modems.senders[0],
                hold: (s.neighbour_hold, s.dt_s),
                history: History::default(),
                published: 0,
            },
            frontier: 0,
            phase: phase::RUN,
            seq: 0,
            slots,
            next: 0,
            reports: Vec::with_capacity(n as usize),
            restarts: BTreeMap::new(),
            budget: RestartBudget::new(
                plan.faults.max_restarts,
                Duration::from_secs_f64(plan.faults.restart_window_s),
            ),
            progress_at: Instant::now(),
            checked_at: Instant::now(),
            done: false,
            last_round: vec![Vec::new(); n as usize],
            asked: match plan.modems.shared {
                Some(_) => vec![0; n as usize],
                None => Vec::new(),
            },
        };
        for id in 1..=n {
            sup.io.spawn(&AgentStart {
                id,
                incarnation: 0,
                rejoin: None,
            })?;
        }
        let deadline = Instant::now() + START_TIMEOUT.max(sup.options.step_timeout);
        loop {
            sup.drain()?;
            let gone = sup.io.exited();
            if !gone.is_empty() {
                return Err(sup.first_failure(gone).into());
            }
            let waiting: Vec<u32> = sup
                .slots
                .iter()
                .filter(|a| matches!(a.life, Life::Starting))
                .map(|a| a.id)
                .collect();
            if waiting.is_empty() {
                break;
            }
            if Instant::now() >= deadline {
                return Err(BackendError::Stalled {
                    agent: waiting[0],
                    step: 0,
                    reason: format!(
                        "not ready within {:.0} s (agents not ready: {waiting:?})",
                        START_TIMEOUT.max(sup.options.step_timeout).as_secs_f64()
                    ),
                }
                .into());
            }
            sup.wait()?;
        }
        // Every subscriber exists now: the t_0 estimates (but of agents that park at 0,
        // whose t_0 estimate is their restart's), the leader ahead, the frontier.
        for idx in 0..n as usize {
            let position = {
                let v = &sup.slots[idx].vehicle.0;
                [v[0], v[1]]
            };
            let mut sender = sup.plan.modems.senders[idx + 1];
            let hold = (sup.plan.scenario.neighbour_hold, sup.plan.scenario.dt_s);
            let m = Message::sent_by(&mut sender, 0, Estimate::zero(), position, hold);
            sup.slots[idx].history.push(0, 0, m);
            if sup.kills[idx].first() != Some(&0) {
                sup.publish_start_estimate(idx, 0, 0, &m)?;
            }
        }
        sup.advance_frontier()?;
        sup.progress_at = Instant::now();
        Ok(sup)
    }

    /// Sends the control state (the frontier and the phase) and wakes every agent.
    fn publish_control(&mut self) -> Result<(), BackendError> {
        self.seq += 1;
        let c = Control {
            seq: self.seq,
            frontier: self.frontier,
            phase: self.phase,
            _pad: 0,
        };
        self.io.control(c)
    }

    /// Moves the frontier to the next step handed on plus the window, half a window at a
    /// time, publishing the leader's estimates up to it first.
    fn advance_frontier(&mut self) -> Result<(), BackendError> {
        let target = (self.next + self.options.window).min(self.steps);
        if target <= self.frontier
            || (target < self.steps && target - self.frontier < self.options.window / 2)
        {
            return Ok(());
        }
        while self.leader.published < target {
            let k = self.leader.published;
            let e = self.leader.get(k);
            self.io.leader(EstimateMsg::new(k, 0, 0, &e))?;
            self.leader.published += 1;
        }
        self.frontier = target;
        self.publish_control()
    }

    /// Publishes agent index `idx`'s message `e` at step `s` (incarnation `inc`) to its
    /// out-neighbours' replay services: the estimate it starts with.
    fn publish_start_estimate(
        &mut self,
        idx: usize,
        s: u64,
        inc: u32,
        e: &Message,
    ) -> Result<(), BackendError> {
        let id = idx as u32 + 1;
        let m = EstimateMsg::new(s, id, inc, e);
        for &j in &self.outs[id as usize] {
            self.io.replay(j, m)?;
            self.io.wake(j)?;
        }
        Ok(())
    }

    /// Takes every record that has arrived.
    fn drain(&mut self) -> Result<(), BackendError> {
        for idx in 0..self.slots.len() {
            self.drain_agent(idx)?;
        }
        Ok(())
    }

    fn drain_agent(&mut self, idx: usize) -> Result<(), BackendError> {
        loop {
            let Some(r) = self.io.record(idx as u32 + 1)? else {
                return Ok(());
            };
            self.handle(idx, &r)?;
        }
    }

    fn handle(&mut self, idx: usize, r: &Record) -> Result<(), BackendError> {
        let a = &mut self.slots[idx];
        if r.incarnation != a.incarnation {
            // A process that is gone (its samples may still arrive).
            return Ok(());
        }
        match r.kind {
            record_kind::READY => match &mut a.life {
                Life::Starting => a.life = Life::Up,
                Life::Down(d) if d.spawned.is_some() => {
                    let d = std::mem::replace(&mut a.life, Life::Up);
                    let Life::Down(d) = d else { unreachable!() };
                    a.restarted = true;
                    a.replay_pending = true;
                    let ms = d.since.elapsed().as_secs_f64() * 1e3;
                    debug_assert!(d.boundary >= self.next);
                    let rec = restart_record(self.plan, a.id, d.boundary, d.reason, ms, d.attempts);
                    self.restarts.entry(d.boundary).or_default().push(rec);
                    self.progress_at = Instant::now();
                }
                _ => {}
            },
            record_kind::STEP => {
                if r.step != a.next_record || !matches!(a.life, Life::Up) {
                    return Ok(());
                }
                let mut report = r.report();
                // Â(t_k) is the estimate the agent published for t_k (or restarted from).
                report.a_hat = a
                    .history
                    .get(r.step)
                    .expect("the estimate of a step not yet handed on is held")
                    .1
                    .estimate
                    .a;
                a.queue.push_back(report);
                a.vehicle = (r.eta_end, r.nu_end);
                a.history.push(r.step + 1, r.incarnation, r.message_end());
                a.next_record += 1;
                a.consecutive = 0;
                self.progress_at = Instant::now();
            }
            record_kind::PARKED if r.step == a.next_record && matches!(a.life, Life::Up) => {
                // A planned kill at this boundary.
                let since = Instant::now();
                self.io.kill(a.id);
                self.go_down(idx, Reason::Scheduled, since)?;
            }
            record_kind::FINISHED => {
                if matches!(a.life, Life::Up)
                    && let Some(st) = self.io.final_state(a.id)?
                {
                    a.final_state = Some(st);
                    a.life = Life::Finished;
                    self.progress_at = Instant::now();
                }
            }
            _ => {}
        }
        Ok(())
    }

    /// Agent index `idx` is down at its boundary: replay to its out-neighbours its
    /// estimates they may not have read yet, and start its restart.
    fn go_down(&mut self, idx: usize, reason: Reason, since: Instant) -> Result<(), BackendError> {
        self.drain_agent(idx)?;
        let id = idx as u32 + 1;
        let b = self.slots[idx].next_record;
        for &j in &self.outs[id as usize] {
            let from = self.slots[j as usize - 1].next_record;
            for s in from..b {
                if let Some((inc, e)) = self.slots[idx].history.get(s) {
                    self.io.replay(j, EstimateMsg::new(s, id, inc, e))?;
                }
            }
            self.io.wake(j)?;
        }
        let a = &mut self.slots[idx];
        if a.before_restart.is_none_or(|(at, _)| at != b) {
            a.before_restart = a.history.get(b).map(|(_, e)| (b, *e));
        }
        a.life = Life::Down(Box::new(Down {
            reason,
            since,
            attempts: 0,
            boundary: b,
            estimate: None,
            start_at: None,
            spawned: None,
        }));
        Ok(())
    }

    /// The observer value agent index `idx` restarts with at boundary `b`, once its
    /// in-neighbours' estimates for t_b are known (`None`: not yet): as they published them,
    /// so an in-neighbour that restarts at `b` too counts with its estimate from before.
    fn rejoin_value(&mut self, idx: usize, b: u64) -> Option<Estimate> {
        let plan = self.plan;
        let how = plan.faults.rejoin_observer;
        let eta = crate::Vec3::from(self.slots[idx].vehicle.0);
        let (links, seed) = (&plan.links[idx], plan.scenario.seed);
        if how == RejoinObserver::Zero {
            return Some(rejoin_value(links, seed, how, b, eta, std::iter::empty()));
        }
        let mut heard = Vec::with_capacity(self.hears[idx].len());
        for &(j, _) in &self.hears[idx] {
            if j == 0 {
                heard.push(self.leader.get(b));
                continue;
            }
            let other = &self.slots[j as usize - 1];
            match other.before_restart {
                Some((at, e)) if at == b => heard.push(e),
                _ => heard.push(*other.history.get(b)?.1),
            }
        }
        Some(rejoin_value(links, seed, how, b, eta, heard.iter()))
    }

    /// Moves every restart on: its observer value (then its t_b estimate is published), a
    /// back-off and the budget, its process, its replay.
    fn advance_restarts(&mut self) -> Result<(), BackendError> {
        if self.slots.iter().any(|a| a.replay_pending) {
            // Everything published before the new processes subscribed has a record by now
            // (once it has come from the in-neighbours' hosts).
            let mut heard: Vec<u32> = (0..self.slots.len())
                .filter(|&idx| self.slots[idx].replay_pending)
                .flat_map(|idx| self.hears[idx].iter().map(|&(j, _)| j))
                .filter(|&j| j > 0)
                .collect();
            heard.sort_unstable();
            heard.dedup();
            self.io.flush(&heard)?;
            self.drain()?;
            for idx in 0..self.slots.len() {
                if std::mem::take(&mut self.slots[idx].replay_pending) {
                    self.replay_to(idx)?;
                }
            }
        }
        let now = Instant::now();
        for idx in 0..self.slots.len() {
            let Life::Down(d) = &self.slots[idx].life else {
                continue;
            };
            let (b, need_value) = (d.boundary, d.estimate.is_none());
            if need_value {
                let Some(e) = self.rejoin_value(idx, b) else {
                    continue;
                };
                let a = &mut self.slots[idx];
                let inc = a.incarnation + 1;
                // A fresh modem (it has forgotten what it sent), as the new process's.
                let mut sender = self.plan.modems.senders[idx + 1];
                let hold = (self.plan.scenario.neighbour_hold, self.plan.scenario.dt_s);
                let m = Message::sent_by(&mut sender, b, e, [a.vehicle.0[0], a.vehicle.0[1]], hold);
                a.history.truncate_from(b);
                a.history.push(b, inc, m);
                if let Life::Down(d) = &mut a.life {
                    d.estimate = Some(e);
                }
                self.publish_start_estimate(idx, b, inc, &m)?;
            }
            let a = &mut self.slots[idx];
            let Life::Down(d) = &mut a.life else {
                unreachable!()
            };
            if d.spawned
                .is_some_and(|t| now.duration_since(t) > START_TIMEOUT)
            {
                // Not ready in time: start it again.
                self.io.kill(a.id);
                d.spawned = None;
            }
            if d.spawned.is_none() && d.start_at.is_none() {
                d.attempts += 1;
                a.consecutive += 1;
                let planned = d.reason == Reason::Scheduled && d.attempts == 1;
                if !planned && !self.budget.take(now) {
                    return Err(BackendError::RestartBudget {
                        agent: a.id,
                        step: b,
                        max: self.plan.faults.max_restarts,
                        window_s: self.plan.faults.restart_window_s,
                    });
                }
                d.start_at = Some(now + backoff(a.consecutive));
            }
            if d.spawned.is_none() && d.start_at.is_some_and(|t| now >= t) {
                let (eta, nu) = a.vehicle;
                let rejoin = Rejoin {
                    step: b,
                    eta,
                    nu,
                    estimate: d.estimate.expect("known before the start"),
                };
                d.start_at = None;
                d.spawned = Some(now);
                a.incarnation += 1;
                let start = AgentStart {
                    id: a.id,
                    incarnation: a.incarnation,
                    rejoin: Some(rejoin),
                };
                self.io.spawn(&start)?;
            }
        }
        // After the spawns, not before them.
        self.io.sweep();
        Ok(())
    }

    /// A restarted agent's process is ready: send it its in-neighbours' estimates from its
    /// boundary on (those published before it subscribed), the shared medium's last round,
    /// and the control state.
    fn replay_to(&mut self, idx: usize) -> Result<(), BackendError> {
        // It needs nothing before the step after its last record.
        let (id, b) = (idx as u32 + 1, self.slots[idx].next_record);
        for f in self.last_round[idx].clone() {
            self.io.medium(id, f)?;
        }
        for (j, _) in self.hears[idx].clone() {
            if j == 0 {
                for s in b..self.leader.published {
                    let e = self.leader.get(s);
                    self.io.replay(id, EstimateMsg::new(s, 0, 0, &e))?;
                }
                continue;
            }
            let other = &self.slots[j as usize - 1];
            let h = &other.history;
            // An in-neighbour down at its own boundary whose restart value is not known yet
            // still holds there the estimate it never published: that one comes later, from
            // publish_start_estimate, once the value is known.
            let end = match &other.life {
                Life::Down(d) if d.estimate.is_none() => h.end().min(d.boundary),
                _ => h.end(),
            };
            for s in b.max(h.base)..end {
                let (inc, e) = h.get(s).expect("held");
                self.io.replay(id, EstimateMsg::new(s, j, inc, e))?;
            }
        }
        self.publish_control()
    }

    /// Looks for agents that have gone, and restarts or fails.
    fn check_children(&mut self) -> Result<(), BackendError> {
        self.checked_at = Instant::now();
        let gone = self.io.exited();
        if gone.is_empty() {
            return Ok(());
        }
        // What they sent before they went first; what they left is swept once the
        // restarts are under way (advance_restarts).
        self.drain()?;
        for g in &gone {
            let idx = g.agent as usize - 1;
            if self.phase == phase::EXIT {
                continue;
            }
            match &mut self.slots[idx].life {
                Life::Finished => continue,
                Life::Starting => return Err(self.first_failure(gone.clone())),
                Life::Down(d) => {
                    if d.spawned.take().is_some() {
                        // The new process died before it was ready: another attempt.
                        if !g.exit.restartable() {
                            return Err(self.first_failure(gone.clone()));
                        }
                    }
                    continue;
                }
                Life::Up => {}
            }
            if !g.exit.restartable() {
                return Err(self.first_failure(gone.clone()));
            }
            let why = if self.options.trivial_agents {
                Some("; trivial agents are not restarted")
            } else if !self.plan.can_restart(g.agent) {
                Some(
                    "; it cannot be restarted without --weights DIR (a restarted agent reloads its W-bar)",
                )
            } else {
                None
            };
            if let Some(why) = why {
                return Err(BackendError::AgentExited {
                    agent: g.agent,
                    step: self.slots[idx].next_record,
                    exit: g.exit,
                    why: why.into(),
                });
            }
            self.go_down(idx, Reason::Crashed, g.at)?;
        }
        Ok(())
    }

    /// When agents stop, the first to go is not always the cause: collect the exits for a
    /// moment and name a divergence, else a killed agent, else the first.
    fn first_failure(&mut self, first: Vec<Gone>) -> BackendError {
        let mut all = first;
        let until = Instant::now() + FAILURE_GATHER;
        while Instant::now() < until && self.io.any_alive() {
            std::thread::sleep(FAILURE_POLL);
            all.extend(self.io.exited());
        }
        let rank = |e: AgentExit| match e {
            AgentExit::Diverged => 0,
            AgentExit::Killed(_) => 1,
            _ => 2,
        };
        let g = all
            .into_iter()
            .min_by_key(|g| (rank(g.exit), g.agent))
            .expect("at least one exit");
        BackendError::AgentExited {
            agent: g.agent,
            step: self.slots[g.agent as usize - 1].next_record,
            exit: g.exit,
            why: String::new(),
        }
    }

    /// A step that takes longer than the step timeout: name the agents holding it up (the
    /// furthest behind whose inputs are all there; the others wait on them).
    fn check_stall(&self) -> Result<(), BackendError> {
        if self.progress_at.elapsed() < self.options.step_timeout
            || self.slots.iter().any(|a| matches!(a.life, Life::Down(_)))
        {
            return Ok(());
        }
        if self.phase == phase::FINISH {
            let late: Vec<u32> = self
                .slots
                .iter()
                .filter(|a| !matches!(a.life, Life::Finished))
                .map(|a| a.id)
                .collect();
            if let Some(&agent) = late.first()
                && self.progress_at.elapsed() >= self.options.step_timeout.max(START_TIMEOUT)
            {
                return Err(BackendError::Stalled {
                    agent,
                    step: self.steps,
                    reason: format!(
                        "no final state within {:.0} s (agents not finished: {late:?})",
                        self.options.step_timeout.max(START_TIMEOUT).as_secs_f64()
                    ),
                });
            }
            return Ok(());
        }
        let behind = |a: &Slot| matches!(a.life, Life::Up) && a.next_record < self.steps;
        let lowest = self
            .slots
            .iter()
            .filter(|a| behind(a))
            .map(|a| a.next_record)
            .min();
        let Some(k) = lowest else {
            return Ok(());
        };
        let waiting: Vec<u32> = self
            .slots
            .iter()
            .filter(|a| behind(a) && a.next_record < self.frontier)
            .map(|a| a.id)
            .collect();
        let has_inputs = |a: &Slot| {
            self.hears[a.id as usize - 1].iter().all(|&(j, _)| {
                j == 0
                    || self.slots[j as usize - 1]
                        .history
                        .get(a.next_record)
                        .is_some()
            })
        };
        let holding: Vec<u32> = self
            .slots
            .iter()
            .filter(|a| behind(a) && a.next_record < self.frontier && has_inputs(a))
            .map(|a| a.id)
            .collect();
        let first = self
            .slots
            .iter()
            .find(|a| holding.contains(&a.id))
            .or_else(|| self.slots.iter().find(|a| behind(a) && a.next_record == k))
            .expect("some agent is behind");
        let others: Vec<u32> = waiting
            .iter()
            .copied()
            .filter(|i| !holding.contains(i))
            .collect();
        Err(BackendError::Stalled {
            agent: first.id,
            step: first.next_record,
            reason: format!(
                "no record within the step timeout of {:.1} s (holding up the run: {holding:?}; waiting on them: {others:?})",
                self.options.step_timeout.as_secs_f64()
            ),
        })
    }

    /// Sleeps on the `done` event for at most a slice, noticing SIGINT and SIGTERM.
    fn wait(&mut self) -> Result<(), StepError> {
        let waited = self.io.wait(SLICE);
        if let Some(signal) = self.options.watch.requested() {
            return Err(Interrupted {
                step: self.next,
                signal,
            }
            .into());
        }
        Ok(waited?)
    }

    /// Runs the protocol until `done` holds.
    fn pump_until(&mut self, done: impl Fn(&Self) -> bool) -> Result<(), StepError> {
        loop {
            self.drain()?;
            self.advance_restarts()?;
            if done(self) {
                return Ok(());
            }
            self.advance_frontier()?;
            if self.checked_at.elapsed() >= CHECK_EVERY {
                self.check_children()?;
                self.advance_restarts()?;
            }
            self.check_stall()?;
            if self.ask_notice()? {
                // (What arrived before the notices went out is taken first.)
                continue;
            }
            self.wait()?;
        }
    }

    /// On the shared medium: asks every running agent whose record of step `next` is not
    /// in to notify once it is (the round of that step waits for it, and an agent that needs
    /// nothing does not notify on its own); whether it asked any.
    fn ask_notice(&mut self) -> Result<bool, BackendError> {
        let k = self.next;
        let mut any = false;
        for idx in 0..self.asked.len() {
            let a = &self.slots[idx];
            if matches!(a.life, Life::Up) && a.next_record <= k && self.asked[idx] <= k {
                self.asked[idx] = k + 1;
                self.io.medium(idx as u32 + 1, FateMsg::notice(k))?;
                any = true;
            }
        }
        Ok(any)
    }

    /// Forgets what no replay or rejoin can need any more.
    fn prune(&mut self) {
        let below = self.next;
        for a in &mut self.slots {
            a.history.prune_below(below);
        }
        self.leader.history.prune_below(below);
    }

    fn abort(&mut self) {
        self.phase = phase::ABORT;
        let _ = self.publish_control();
        self.io.stop_all(ABORT_GRACE);
    }
}

impl<A: Agents> Stepper for Coordinator<'_, A> {
    fn step(&mut self, k: u64) -> Result<StepOutput<'_>, StepError> {
        debug_assert_eq!(k, self.next, "steps are taken in order");
        self.pump_until(|s| {
            s.slots
                .iter()
                .all(|a| a.queue.front().is_some_and(|r| r.step == k))
        })?;
        self.reports.clear();
        for a in &mut self.slots {
            self.reports
                .push(a.queue.pop_front().expect("every record of step k is in"));
        }
        // (Before the prune: the leader's message of k is kept until k is handed on.)
        let leader_sent = self.leader.get(k).sent;
        self.next = k + 1;
        self.prune();
        self.advance_frontier()?;
        Ok(StepOutput {
            restarts: self.restarts.remove(&k).unwrap_or_default(),
            reports: &self.reports,
            leader_sent,
        })
    }

    fn medium(
        &mut self,
        decisions: &[crate::world::medium::Decision],
        horizon: &dyn Fn(u32) -> u64,
    ) -> Result<(), StepError> {
        // Round k: the step just handed on. Every agent gets its fates and the round's end
        // with the last step it may take before the next (it waits for that), and is woken;
        // an agent with no fate whose horizon did not move is sent nothing.
        let k = self.next - 1;
        let mut fates: Vec<Vec<FateMsg>> = vec![Vec::new(); self.last_round.len()];
        for d in decisions {
            fates[d.to as usize - 1].push(FateMsg::of(k, d));
        }
        for (idx, mut round) in fates.into_iter().enumerate() {
            let id = idx as u32 + 1;
            let horizon = horizon(id);
            let moved = self.last_round[idx]
                .last()
                .is_none_or(|end| horizon > end.arrival);
            if round.is_empty() && !moved {
                continue;
            }
            round.push(FateMsg::end(k, horizon));
            self.last_round[idx] = round;
            if matches!(self.slots[idx].life, Life::Down(_)) {
                // Its new process gets the round when it is ready (replay_to).
                continue;
            }
            for i in 0..self.last_round[idx].len() {
                let f = self.last_round[idx][i];
                self.io.medium(id, f)?;
            }
            self.io.wake(id)?;
        }
        Ok(())
    }

    fn finish(&mut self) -> Result<Vec<Final>, StepError> {
        self.phase = phase::FINISH;
        self.publish_control()?;
        self.pump_until(|s| s.slots.iter().all(|a| matches!(a.life, Life::Finished)))?;
        // Every agent waits for EXIT now: read its peak memory while it is alive.
        let memory: Vec<Option<u64>> = (1..=self.slots.len() as u32)
            .map(|id| self.io.peak_rss_kib(id))
            .collect();
        self.phase = phase::EXIT;
        self.publish_control()?;
        self.io.stop_all(EXIT_GRACE);
        self.done = true;
        // (A law other than the DDL's learns nothing: no W̄ to collect.)
        let learn =
            self.plan.mode == Mode::Learn && self.plan.learns() && !self.options.trivial_agents;
        let lattice = self.plan.scenario.lattice;
        let mut finals = Vec::with_capacity(self.slots.len());
        for (a, peak_rss_kib) in self.slots.iter_mut().zip(memory) {
            let learned = if learn && !a.restarted {
                Some(self.io.learned(a.id, &lattice)?)
            } else {
                None
            };
            finals.push(Final {
                state: a.final_state.take().expect("finished"),
                restarted: a.restarted,
                learned,
                peak_rss_kib,
            });
        }
        Ok(finals)
    }

    fn rejected_messages(&mut self) -> Option<RejectedMessages> {
        self.io.rejected_messages()
    }
}

impl<A: Agents> Drop for Coordinator<'_, A> {
    fn drop(&mut self) {
        if !self.done {
            self.abort();
        }
    }
}
