//! An agent process (`agent --id i …`): one vehicle's onboard computer in a multi-process
//! run. It steps as soon as it has its in-neighbours' estimates for its next step and the
//! supervisor's frontier allows it, and sleeps on its own `wake` event otherwise (protocol:
//! the [`super`] module docs). It acts only on what it receives, so another agent's crash
//! or restart never makes it fail.

use std::time::{Duration, Instant};

use iceoryx2::port::listener::ListenerWaitError;
use iceoryx2::port::subscriber::Subscriber;

use super::ports::{AgentPorts, Nodes, Sizes, send};
use super::service::{IpcOptions, Svc, iox};
use crate::config::plan::PlanError;
use crate::config::plan::Resolved;
use crate::model::agent::Message;
use crate::model::agent::{Agent, FINAL_STATE_HEAD, StepReport};
use crate::model::controller::Mode;
use crate::model::observer::Estimate;
use crate::model::weights::{Knowledge, STAGING_DIR};
use crate::run::error::BackendError;
use crate::wire::{
    AgentCommand, Control, EstimateMsg, FateMsg, Record, Telemetry, fate_kind, phase, record_kind,
};

/// Why an agent process stopped early.
#[derive(Debug, thiserror::Error)]
pub enum AgentProcessError {
    /// Bad configuration or an unusable weights file.
    #[error(transparent)]
    Plan(#[from] PlanError),
    /// Its W̄ could not be saved at the end.
    #[error(transparent)]
    Save(crate::model::weights::WeightsError),
    /// The iceoryx2 plumbing failed.
    #[error(transparent)]
    Ipc(#[from] BackendError),
    /// The agent diverged.
    #[error(transparent)]
    Diverged(crate::model::agent::AgentError),
    /// The supervisor aborted the run or went away.
    #[error("the run was aborted")]
    Aborted,
}

impl AgentProcessError {
    /// The process exit status ([`crate::exit`]).
    pub fn exit_status(&self) -> u8 {
        match self {
            AgentProcessError::Plan(_) => crate::exit::BAD_INPUT,
            AgentProcessError::Diverged(_) => crate::exit::DIVERGED,
            AgentProcessError::Ipc(_) | AgentProcessError::Save(_) | AgentProcessError::Aborted => {
                crate::exit::FAILURE
            }
        }
    }
}

/// How long an agent keeps trying to open its ports (after a crash, the dead process's
/// ports stay registered until iceoryx2 has cleaned them up).
const OPEN_RETRY: Duration = Duration::from_secs(5);
/// How long a subscriber may keep failing (a connection to a publisher that died) before
/// the agent gives up.
const FLAKY_FOR: Duration = Duration::from_secs(2);
/// The pause between two tries to open the ports.
const OPEN_PAUSE: Duration = Duration::from_millis(20);

/// What an agent has of one in-neighbour's estimates: a ring by step, keeping for each step
/// the latest incarnation's.
struct Cache {
    slots: Vec<Option<EstimateMsg>>,
}

impl Cache {
    fn new(size: usize) -> Self {
        Self {
            slots: vec![None; size],
        }
    }

    fn put(&mut self, m: EstimateMsg) {
        let n = self.slots.len();
        let slot = &mut self.slots[(m.step as usize) % n];
        let newer = match slot {
            None => true,
            Some(o) => m.step > o.step || (m.step == o.step && m.incarnation > o.incarnation),
        };
        if newer {
            *slot = Some(m);
        }
    }

    fn get(&self, step: u64) -> Option<&EstimateMsg> {
        let n = self.slots.len();
        self.slots[(step as usize) % n]
            .as_ref()
            .filter(|m| m.step == step)
    }
}

/// Makes the kernel SIGKILL this process when its parent, the supervisor, ends (Linux's
/// `PR_SET_PDEATHSIG`): an agent blocks on its wake event without a timeout, and must not
/// outlive a supervisor that was killed. Fails if the parent has gone already.
fn end_with_parent() -> Result<(), AgentProcessError> {
    let parent = std::os::unix::process::parent_id();
    #[cfg(target_os = "linux")]
    // SAFETY: prctl(PR_SET_PDEATHSIG) takes a signal number and touches no memory.
    unsafe {
        libc::prctl(libc::PR_SET_PDEATHSIG, libc::SIGKILL);
    }
    if std::os::unix::process::parent_id() != parent {
        return Err(AgentProcessError::Aborted);
    }
    Ok(())
}

/// Takes every sample of `sub` into `put`; a subscriber that fails (its publisher just
/// died) is retried on the next call, up to [`FLAKY_FOR`].
fn take(
    sub: &Subscriber<Svc, EstimateMsg, ()>,
    flaky: &mut Option<Instant>,
    mut put: impl FnMut(EstimateMsg),
) -> Result<(), BackendError> {
    loop {
        match sub.receive() {
            Ok(Some(s)) => put(*s),
            Ok(None) => {
                *flaky = None;
                return Ok(());
            }
            Err(e) => {
                let since = *flaky.get_or_insert_with(Instant::now);
                if since.elapsed() > FLAKY_FOR {
                    return Err(iox("receive estimates")(e));
                }
                return Ok(());
            }
        }
    }
}

/// The agent process: opens its ports and takes part in the lockstep until EXIT or ABORT.
pub fn run_agent_process(cmd: &AgentCommand) -> Result<(), AgentProcessError> {
    end_with_parent()?;
    let (resolved, topology) = Resolved::load(&cmd.resolved)?;
    let s = &resolved.scenario;
    let id = cmd.id;
    let n = topology.agents();
    if id == 0 || id > n {
        return Err(PlanError::Usage(format!(
            "--id {id} is not an agent of the run (agents are 1..={n})"
        ))
        .into());
    }
    let spec = s.lattice;
    let knowledge = match (resolved.mode, &cmd.rejoin) {
        (Mode::Learn, None) => None,
        // A law other than the DDL's restarts from its initial state: nothing to reload.
        (_, Some(_)) if !s.controller.learns() => None,
        _ => {
            let dir = cmd
                .weights
                .as_deref()
                .ok_or_else(|| PlanError::Usage("recall and restarts need --weights DIR".into()))?;
            Some(Knowledge::load(dir, id, &spec).map_err(PlanError::from)?)
        }
    };
    let links = resolved.links_into(&topology, id)?;
    let mut setup = s
        .agent(id)
        .ok_or_else(|| PlanError::Usage(format!("the scenario has no vehicle {id}")))?;
    setup.sender = resolved.modems(&topology)?.senders[id as usize];
    let agent = match &cmd.rejoin {
        None => Agent::new(&setup, &links, resolved.mode, knowledge.as_ref()),
        Some(r) => Agent::rejoin(
            &setup,
            &links,
            knowledge.as_ref(),
            r.step,
            (r.eta.into(), r.nu.into()),
            r.estimate,
        ),
    };
    let opts = IpcOptions {
        run_id: cmd.run_id.clone(),
        prefix: cmd.iox_prefix.clone(),
        root: cmd.iox_root.clone(),
    };
    let nodes = Nodes::create(&opts, &format!("shoal-agent-{id}"), false)?;
    let hears: Vec<(u32, f64)> = topology.in_neighbours(id).to_vec();
    let outs = topology.out_neighbours(id);
    let state_len = FINAL_STATE_HEAD + agent.weights().len();
    let sizes = Sizes::new(cmd.window);
    let give_up = Instant::now() + OPEN_RETRY;
    let p = loop {
        match AgentPorts::open(
            &nodes,
            &opts,
            id,
            (&hears, &outs),
            state_len,
            sizes,
            setup.shared_medium,
        ) {
            Ok(p) => break p,
            Err(e) if Instant::now() >= give_up => return Err(e.into()),
            Err(_) => {
                nodes.cleanup_dead();
                std::thread::sleep(OPEN_PAUSE);
            }
        }
    };
    let start = cmd.rejoin.map_or(0, |r| r.step);
    // A planned kill stops the process at its boundary (but not at the one it restarts at).
    let stop_at = resolved
        .faults
        .schedule(s.dt_s)
        .into_iter()
        .filter(|(_, ids)| ids.contains(&id))
        .map(|(k, _)| k)
        .find(|&k| {
            if cmd.rejoin.is_some() {
                k > start
            } else {
                k >= start
            }
        });
    // Where each node's samples go: its position in `hears`.
    let mut position = vec![None; n as usize + 1];
    for (pos, &(j, _)) in hears.iter().enumerate() {
        position[j as usize] = Some(pos);
    }
    let mut me = Process {
        cmd,
        resolved: &resolved,
        agent,
        p,
        caches: hears.iter().map(|_| Cache::new(sizes.cache)).collect(),
        flaky: vec![None; hears.len() + 1],
        held: vec![Message::of_leader(Estimate::zero()); hears.len()],
        position,
        hears,
        control: None,
        clear_through: 0,
        notice_at: None,
        k: start,
        steps: s.steps(),
        stop_at,
        half_window: (cmd.window / 2).max(1),
        since_control: 0,
        woken: true,
        parked: false,
        finished: false,
    };
    me.signal(record_kind::READY)?;
    loop {
        match me.turn()? {
            Turn::Stepped => {}
            Turn::Idle => me.wait()?,
            Turn::Exit => return Ok(()),
        }
    }
}

/// What one turn of an agent process did.
enum Turn {
    /// A step, or something else that may let it step again at once.
    Stepped,
    /// Nothing: it waits to be woken.
    Idle,
    /// The supervisor has everything: exit.
    Exit,
}

/// An agent process's state between turns.
struct Process<'a> {
    cmd: &'a AgentCommand,
    resolved: &'a Resolved,
    agent: Agent,
    p: AgentPorts,
    /// What it has of each in-neighbour's estimates (index: position in `hears`).
    caches: Vec<Cache>,
    /// When each subscriber (the in-neighbours', then the replay) started failing.
    flaky: Vec<Option<Instant>>,
    /// The in-neighbours' messages for the step being done.
    held: Vec<Message>,
    /// Node id → position in `hears`.
    position: Vec<Option<usize>>,
    hears: Vec<(u32, f64)>,
    control: Option<Control>,
    /// On the shared medium: the last step it may take with the fates it has.
    clear_through: u64,
    /// On the shared medium: the step whose record the supervisor waits for, to be told
    /// when it is out ([`fate_kind::NOTICE`]).
    notice_at: Option<u64>,
    /// Its boundary: the next step.
    k: u64,
    steps: u64,
    stop_at: Option<u64>,
    half_window: u64,
    /// Steps since it last read the control state.
    since_control: u64,
    /// A wakeup came (a control change or a replay may wait).
    woken: bool,
    parked: bool,
    finished: bool,
}

impl Process<'_> {
    fn signal(&self, kind: u32) -> Result<(), BackendError> {
        let r = Record::signal(kind, self.cmd.incarnation, self.k);
        send(&self.p.record, r, "signal")?;
        self.notify_supervisor()
    }

    fn notify_supervisor(&self) -> Result<(), BackendError> {
        self.p.done.notify().map_err(iox("notify the supervisor"))?;
        Ok(())
    }

    /// The frontier and the phase (none yet: nothing may be done).
    fn state(&self) -> (u64, u32) {
        self.control
            .map_or((0, phase::RUN), |c| (c.frontier, c.phase))
    }

    /// Takes the latest control state.
    fn read_control(&mut self) -> Result<(), BackendError> {
        while let Some(c) = self.p.control.receive().map_err(iox("receive control"))? {
            if self.control.is_none_or(|o| c.seq > o.seq) {
                self.control = Some(*c);
            }
        }
        self.since_control = 0;
        Ok(())
    }

    /// Takes what has arrived from the in-neighbours, and with `replay` what the supervisor
    /// replayed.
    fn take(&mut self, replay: bool) -> Result<(), BackendError> {
        if replay {
            let (caches, position) = (&mut self.caches, &self.position);
            take(&self.p.replay, &mut self.flaky[self.hears.len()], |m| {
                if let Some(pos) = position.get(m.node as usize).copied().flatten() {
                    caches[pos].put(m);
                }
            })?;
        }
        for (pos, sub) in self.p.hears.iter().enumerate() {
            let cache = &mut self.caches[pos];
            take(sub, &mut self.flaky[pos], |m| cache.put(m))?;
        }
        self.take_medium()
    }

    /// What the supervisor sent on the shared medium: fates, rounds' ends, notices asked
    /// for.
    fn take_medium(&mut self) -> Result<(), BackendError> {
        if let Some(sub) = &self.p.medium {
            while let Some(f) = sub.receive().map_err(iox("receive a fate"))? {
                let f: FateMsg = *f;
                match f.kind {
                    fate_kind::FATE => self.agent.medium(f.from, f.step, f.arrival()),
                    fate_kind::NOTICE => {
                        self.notice_at =
                            Some(self.notice_at.map_or(f.arrival, |a| a.min(f.arrival)));
                    }
                    _ => self.clear_through = self.clear_through.max(f.arrival),
                }
            }
        }
        Ok(())
    }

    /// Whether it has the shared medium's fates for step k (a round's end allows it), or
    /// needs none.
    fn fates_in(&self) -> bool {
        self.p.medium.is_none() || self.k == 0 || self.k <= self.clear_through
    }

    /// Whether every in-neighbour's estimate for step k is there (then in `held`).
    fn inputs(&mut self) -> bool {
        let k = self.k;
        let mut complete = true;
        for (held, cache) in self.held.iter_mut().zip(&self.caches) {
            match cache.get(k) {
                Some(m) => *held = m.message(),
                None => complete = false,
            }
        }
        complete
    }

    /// One turn: the control state when it can matter (at the frontier or the end, after a
    /// wakeup, every half window), then a step if the inputs are there.
    fn turn(&mut self) -> Result<Turn, AgentProcessError> {
        let (frontier, _) = self.state();
        if self.woken
            || self.k >= frontier
            || self.k >= self.steps
            || self.since_control >= self.half_window
        {
            self.read_control()?;
        }
        let (frontier, ph) = self.state();
        match ph {
            phase::ABORT => return Err(AgentProcessError::Aborted),
            phase::EXIT => return Ok(Turn::Exit),
            phase::FINISH if !self.finished && self.k == self.steps => {
                self.finish()?;
                return Ok(Turn::Stepped);
            }
            _ => {}
        }
        if self.stop_at == Some(self.k) && !self.parked {
            self.signal(record_kind::PARKED)?;
            self.parked = true;
        }
        if self.parked || self.finished {
            self.woken = false;
            return Ok(Turn::Idle);
        }
        // What has arrived is taken also while it waits for the frontier: the buffers hold
        // about two windows of samples, not more. Replays are looked at after a wakeup, when
        // an estimate is missing, and every half window.
        let replay = self.woken || self.since_control >= self.half_window;
        self.take(replay)?;
        self.woken = false;
        if self.k >= self.steps || self.k >= frontier {
            return Ok(Turn::Idle);
        }
        if !self.inputs() {
            self.take(true)?;
            if !self.inputs() {
                return Ok(Turn::Idle);
            }
        }
        if !self.fates_in() {
            return Ok(Turn::Idle);
        }
        self.step(frontier)?;
        Ok(Turn::Stepped)
    }

    /// Step k on the held estimates; publishes the record, the telemetry and the estimate
    /// for t_{k+1}, and wakes the out-neighbours.
    fn step(&mut self, frontier: u64) -> Result<(), AgentProcessError> {
        let (k, inc) = (self.k, self.cmd.incarnation);
        let s = &self.resolved.scenario;
        let (report, end) = if self.cmd.trivial {
            // A trivial agent does not move: its position is the one it started from.
            let vehicle = self.agent.eta();
            let end = Message {
                estimate: Estimate::zero(),
                position: [vehicle.x, vehicle.y],
                sent: true,
            };
            (StepReport::zero(k, k as f64 * s.dt_s), end)
        } else {
            let r = self
                .agent
                .step(&self.held)
                .map_err(AgentProcessError::Diverged)?;
            (r, self.agent.message())
        };
        // The record first: whatever estimate an out-neighbour has, the supervisor has its
        // record (a restart replays from the records).
        let vehicle = (self.agent.eta(), self.agent.nu());
        send(
            &self.p.record,
            Record::step(inc, &report, vehicle, &end),
            "record",
        )?;
        let t = Telemetry::of(self.cmd.id, self.agent.mode(), &report);
        send(&self.p.telemetry, t, "telemetry")?;
        self.k += 1;
        self.since_control += 1;
        let k = self.k;
        if self.stop_at != Some(k) && k < self.steps {
            let m = EstimateMsg::new(k, self.cmd.id, inc, &end);
            send(&self.p.estimate, m, "estimate")?;
            for w in &self.p.out {
                w.notify().map_err(iox("wake an out-neighbour"))?;
            }
        }
        // The supervisor takes records in batches: it needs waking only to move the frontier
        // on (half a window before it) and at the end; on the shared medium also when this
        // agent has no fates for its next step (the round it waits for needs the records of
        // every agent, which the supervisor then takes all of; notifying at every step cost
        // as much wall and more CPU, BENCHMARKS.md).
        // (A notice asked for the record just sent is read after sending it: whichever came
        // first, the supervisor sees the record or the agent the notice.)
        self.take_medium()?;
        let noticed = self.notice_at.is_some_and(|s| s < k);
        if k == self.steps
            || k + self.half_window == frontier
            || k + 1 >= frontier
            || (self.p.medium.is_some() && k + 1 > self.clear_through)
            || noticed
        {
            if noticed {
                self.notice_at = None;
            }
            self.notify_supervisor()?;
        }
        Ok(())
    }

    /// At the end: saves W̄ (a learning agent of the DDL law that was never restarted) and
    /// publishes the final state.
    fn finish(&mut self) -> Result<(), AgentProcessError> {
        let cmd = self.cmd;
        let learns = self.resolved.scenario.controller.learns();
        if self.resolved.mode == Mode::Learn && learns && !cmd.trivial && cmd.rejoin.is_none() {
            let kn = self
                .agent
                .knowledge()
                .expect("planned: the W-bar window holds a step");
            let wdir = cmd.out.join(STAGING_DIR);
            std::fs::create_dir_all(&wdir)
                .map_err(|source| crate::model::weights::WeightsError::Io {
                    file: wdir.clone(),
                    source,
                })
                .and_then(|()| kn.save(&wdir))
                .map_err(AgentProcessError::Save)?;
        }
        let state = self.agent.final_state();
        let sample = self
            .p
            .final_state
            .loan_slice_uninit(state.len())
            .map_err(iox("loan the final state"))?;
        sample
            .write_from_slice(&state)
            .send()
            .map_err(iox("send the final state"))?;
        self.signal(record_kind::FINISHED)?;
        self.finished = true;
        Ok(())
    }

    /// Sleeps until woken: by an in-neighbour's estimate, a replay, or the control state. A
    /// signal that interrupts the wait (a stop and continue) is a wakeup. (Polling first,
    /// yielding the CPU, gained nothing measurable at h = 1 ms or 20 ms on these machines.)
    fn wait(&mut self) -> Result<(), BackendError> {
        match self.p.wake.blocking_wait(|_| {}) {
            Ok(_) | Err(ListenerWaitError::InterruptSignal) => {}
            Err(e) => return Err(iox("wait for a wakeup")(e)),
        }
        self.woken = true;
        Ok(())
    }
}
