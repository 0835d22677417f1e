//! An agent process (`agent --id i …`): one vehicle's onboard computer in a multi-process
//! run. It steps as soon as it has its in-neighbours' estimates for its next step and the
//! supervisor's frontier allows it, and sleeps on its own `wake` event otherwise (protocol:
//! the [`super`] module docs). It acts only on what it receives, so another agent's crash
//! or restart never makes it fail.

use std::time::{Duration, Instant};

use iceoryx2::port::listener::ListenerWaitError;
use iceoryx2::port::subscriber::Subscriber;

use super::ports::{AgentPorts, Nodes, Sizes, send};
use super::{IpcError, IpcOptions, Svc, iox};
use crate::agent::{Agent, FINAL_STATE_HEAD, StepReport};
use crate::controller::Mode;
use crate::error::{RunError, no_window_step};
use crate::observer::Estimate;
use crate::plan::Resolved;
use crate::rbf::LatticeSpec;
use crate::weights::{Knowledge, STAGING_DIR};
use crate::wire::{AgentCommand, Control, EstimateMsg, Record, Telemetry, phase, record_kind};

/// Why an agent process stopped early.
#[derive(Debug, thiserror::Error)]
pub enum AgentProcessError {
    /// Bad configuration or an unusable weights file.
    #[error(transparent)]
    Run(#[from] RunError),
    /// The iceoryx2 plumbing failed.
    #[error(transparent)]
    Ipc(#[from] IpcError),
    /// The agent diverged.
    #[error(transparent)]
    Diverged(crate::agent::AgentError),
    /// The supervisor aborted the run or went away.
    #[error("the run was aborted")]
    Aborted,
}

impl AgentProcessError {
    /// The process exit status ([`crate::exit`]).
    pub fn exit_status(&self) -> u8 {
        match self {
            AgentProcessError::Run(r) => r.exit_status(),
            AgentProcessError::Diverged(_) => crate::exit::DIVERGED,
            AgentProcessError::Ipc(_) | AgentProcessError::Aborted => crate::exit::FAILURE,
        }
    }
}

/// How long an agent keeps trying to open its ports (after a crash, the dead process's
/// ports stay registered until iceoryx2 has cleaned them up).
const OPEN_RETRY: Duration = Duration::from_secs(5);
/// How long a subscriber may keep failing (a connection to a publisher that died) before
/// the agent gives up.
const FLAKY_FOR: Duration = Duration::from_secs(2);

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

fn spin_for() -> Duration {
    static SPIN: std::sync::OnceLock<Duration> = std::sync::OnceLock::new();
    *SPIN.get_or_init(|| {
        Duration::from_micros(
            std::env::var("SHOAL_SPIN_US")
                .ok()
                .and_then(|v| v.parse().ok())
                .unwrap_or(0),
        )
    })
}

/// Takes every sample of `sub` into `put`; a subscriber that fails (its publisher just
/// died) is retried on the next call, up to [`FLAKY_FOR`].
fn take(
    sub: &Subscriber<Svc, EstimateMsg, ()>,
    flaky: &mut Option<Instant>,
    mut put: impl FnMut(EstimateMsg),
) -> Result<(), IpcError> {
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
        return Err(RunError::Usage(format!(
            "--id {id} is not an agent of the run (agents are 1..={n})"
        ))
        .into());
    }
    let spec = LatticeSpec::from(&s.lattice);
    let knowledge = match (resolved.mode, &cmd.rejoin) {
        (Mode::Learn, None) => None,
        _ => {
            let dir = cmd
                .weights
                .as_deref()
                .ok_or_else(|| RunError::Usage("recall and restarts need --weights DIR".into()))?;
            Some(Knowledge::load(dir, id, &spec).map_err(RunError::from)?)
        }
    };
    let mut agent = match &cmd.rejoin {
        None => Agent::new(s, id, resolved.mode, knowledge.as_ref()),
        Some(r) => Agent::rejoin(
            s,
            id,
            knowledge.as_ref().expect("loaded above"),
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
        match AgentPorts::open(&nodes, &opts, id, (&hears, &outs), state_len, sizes) {
            Ok(p) => break p,
            Err(e) if Instant::now() >= give_up => return Err(e.into()),
            Err(_) => {
                nodes.cleanup_dead();
                std::thread::sleep(Duration::from_millis(20));
            }
        }
    };
    let inc = cmd.incarnation;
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
    let steps = s.steps();
    let half_window = (cmd.window / 2).max(1);
    let notify_done = |p: &AgentPorts| p.done.notify().map_err(iox("notify the supervisor"));
    send(
        &p.record,
        Record::signal(record_kind::READY, inc, start),
        "ready",
    )?;
    notify_done(&p)?;

    // Where each node's samples go: its position in `hears`.
    let mut position = vec![None; n as usize + 1];
    for (pos, &(j, _)) in hears.iter().enumerate() {
        position[j as usize] = Some(pos);
    }
    let mut caches: Vec<Cache> = hears.iter().map(|_| Cache::new(sizes.cache)).collect();
    let mut flaky: Vec<Option<Instant>> = vec![None; hears.len() + 1];
    let mut held: Vec<Estimate> = vec![Estimate::zero(); hears.len()];
    let mut control: Option<Control> = None;
    let mut k = start;
    let (mut parked, mut finished) = (false, false);
    loop {
        while let Some(c) = p.control.receive().map_err(iox("receive control"))? {
            if control.is_none_or(|o| c.seq > o.seq) {
                control = Some(*c);
            }
        }
        let (frontier, ph) = control.map_or((0, phase::RUN), |c| (c.frontier, c.phase));
        match ph {
            phase::ABORT => return Err(AgentProcessError::Aborted),
            phase::EXIT => return Ok(()),
            phase::FINISH if !finished && k == steps => {
                if resolved.mode == Mode::Learn && !cmd.trivial && cmd.rejoin.is_none() {
                    let kn = agent.knowledge().ok_or_else(|| no_window_step(s))?;
                    let wdir = cmd.out.join(STAGING_DIR);
                    std::fs::create_dir_all(&wdir).map_err(|source| RunError::Output {
                        file: wdir.clone(),
                        source,
                    })?;
                    kn.save(&wdir).map_err(RunError::from)?;
                }
                let state = agent.final_state();
                let sample = p
                    .final_state
                    .loan_slice_uninit(state.len())
                    .map_err(iox("loan the final state"))?;
                sample
                    .write_from_slice(&state)
                    .send()
                    .map_err(iox("send the final state"))?;
                send(
                    &p.record,
                    Record::signal(record_kind::FINISHED, inc, k),
                    "finished",
                )?;
                notify_done(&p)?;
                finished = true;
                continue;
            }
            _ => {}
        }
        let mut stepped = false;
        if stop_at == Some(k) && !parked {
            send(
                &p.record,
                Record::signal(record_kind::PARKED, inc, k),
                "parked",
            )?;
            notify_done(&p)?;
            parked = true;
        }
        if !parked && !finished {
            // Take what has arrived (also while waiting for the frontier: the buffers are
            // sized for a window of samples, not more).
            take(&p.replay, &mut flaky[hears.len()], |m| {
                if let Some(pos) = position.get(m.node as usize).copied().flatten() {
                    caches[pos].put(m);
                }
            })?;
            for (pos, sub) in p.hears.iter().enumerate() {
                let cache = &mut caches[pos];
                take(sub, &mut flaky[pos], |m| cache.put(m))?;
            }
        }
        if !parked && k < steps && k < frontier {
            let mut complete = true;
            for (pos, cache) in caches.iter().enumerate() {
                match cache.get(k) {
                    Some(m) => held[pos] = m.estimate(),
                    None => complete = false,
                }
            }
            if complete {
                let report = if cmd.trivial {
                    StepReport::zero(k, k as f64 * s.dt_s)
                } else {
                    let neighbours = hears.iter().zip(&held).map(|(&(_, w), e)| (w, e));
                    agent
                        .step(neighbours)
                        .map_err(AgentProcessError::Diverged)?
                };
                let est = if cmd.trivial {
                    Estimate::zero()
                } else {
                    agent.estimate()
                };
                // The record first: whatever estimate an out-neighbour has, the supervisor
                // has its record (a restart replays from the records).
                let vehicle = (agent.eta(), agent.nu());
                send(
                    &p.record,
                    Record::step(inc, &report, vehicle, &est),
                    "record",
                )?;
                send(
                    &p.telemetry,
                    Telemetry::of(id, agent.mode(), &report),
                    "telemetry",
                )?;
                k += 1;
                if stop_at != Some(k) && k < steps {
                    send(&p.estimate, EstimateMsg::new(k, id, inc, &est), "estimate")?;
                    for w in &p.out {
                        w.notify().map_err(iox("wake an out-neighbour"))?;
                    }
                }
                // The supervisor takes records in batches: it needs waking only to move the
                // frontier on (half a window before it) and at the end.
                if k == steps || k + half_window == frontier || k + 1 >= frontier {
                    notify_done(&p)?;
                }
                stepped = true;
            }
        }
        if !stepped {
            // Wait for a wakeup (an in-neighbour's estimate, a replay, or the control state):
            // first a short while yielding the CPU to anyone who needs it, then asleep. A
            // signal that interrupts the wait (a stop and continue) is a wakeup.
            let spin = spin_for();
            if !spin.is_zero() {
                let until = Instant::now() + spin;
                let mut woken = false;
                while Instant::now() < until {
                    if p.wake.try_wait(|_| {}).map_err(iox("poll for a wakeup"))? > 0 {
                        woken = true;
                        break;
                    }
                    // SAFETY: sched_yield has no preconditions.
                    unsafe { libc::sched_yield() };
                }
                if woken {
                    continue;
                }
            }
            match p.wake.blocking_wait(|_| {}) {
                Ok(_) | Err(ListenerWaitError::InterruptSignal) => {}
                Err(e) => return Err(iox("wait for a wakeup")(e).into()),
            }
        }
    }
}
