//! The multi-process lockstep over iceoryx2: a supervisor process steps simulated time and
//! every agent is its own process (services and payloads: [`crate::wire`]).
//!
//! Protocol (one wakeup and one acknowledgement per agent per step; completion is decided by
//! the step numbers carried in the samples, never by counting events):
//!
//! 1. The supervisor creates every service, sized from the topology, writes
//!    `OUT/resolved.toml` and spawns `agent --id i …` for every agent.
//! 2. Each agent reads `resolved.toml`, opens its ports (a subscriber for each node it hears,
//!    nothing else), and notifies `done` with its id: ready.
//! 3. Tick PUBLISH: every agent publishes its estimate at t_0 and notifies `done`.
//! 4. Step k: the supervisor publishes the leader's (χ₀(t_k), A₀) on `node/0/estimate`, a
//!    STEP tick, and notifies `wake` once (every agent's listener wakes). Each agent takes, from
//!    every in-neighbour, the sample with `step == k` (it may also find that neighbour's
//!    k + 1, which it keeps for the next step), calls [`crate::agent::Agent::step`], publishes
//!    its estimate at t_{k+1}, its telemetry and record for k, and notifies `done`. The
//!    supervisor counts agent i done when its telemetry and record for step k have arrived.
//!    No agent publishes k + 2 before every agent has consumed k, so two samples per
//!    subscriber suffice; the buffers hold four.
//! 5. Tick FINISH: every agent publishes its final-state vector, writes its W̄ (learning) to
//!    `OUT/weights/` and notifies `done`; once the supervisor has every final state, tick EXIT
//!    ends the agents (a publisher that exits takes its unread samples with it) and the
//!    supervisor writes the outputs.
//!
//! Rejoining (for restarts): every estimate carries its step, every tick a sequence number
//! and a command, and PUBLISH asks agents to re-publish their current estimate. A restarted
//! agent process can therefore join at a step boundary k: it opens the same services (its
//! estimate service keeps `max_publishers(1)`), takes its vehicle's state at t_k, publishes
//! its estimate for k and acknowledges; the lockstep then carries on with tick k.
//!
//! Agents sleep in a WaitSet on the `wake` listener (with a timeout to notice a dead
//! supervisor) and never busy-poll. The supervisor sleeps on the `done` listener in slices of
//! at most 50 ms and checks its children after a slice that brought no acknowledgement; an agent that exits, or does not
//! finish a step within the step timeout, stops the run with an error that names it and the
//! step, after the other agents are told to abort.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use iceoryx2::port::listener::Listener;
use iceoryx2::port::notifier::Notifier;
use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::prelude::*;

use crate::agent::{Agent, FINAL_STATE_HEAD, StepReport};
use crate::controller::Mode;
use crate::leader::{LeaderTrajectory, a0_matrix};
use crate::observer::{Coupling, Estimate};
use crate::rbf::LatticeSpec;
use crate::runner::{FinalAgent, Plan, Recorder, Resolved, RunError};
use crate::weights::Knowledge;
use crate::wire::{EstimateMsg, Record, Telemetry, Tick, command};
use crate::{Mat6, Vec3, Vec6};

/// Spare ports and nodes on every service beyond what the run needs, for outside tools
/// (e.g. a live telemetry subscriber).
const SPARE: usize = 4;
/// Samples each subscriber buffers (the protocol needs two).
const BUFFER: usize = 4;

/// Errors of the iceoryx2 plumbing.
#[derive(Debug, thiserror::Error)]
pub enum IpcError {
    /// An iceoryx2 call failed.
    #[error("iceoryx2: {what}: {detail}")]
    Iceoryx {
        /// What was being done.
        what: String,
        /// iceoryx2's error.
        detail: String,
    },
    /// The agent binary could not be started.
    #[error(
        "cannot start the agent binary {bin}: {source} (build it with `cargo build --release`, or give --agent-bin)"
    )]
    Spawn {
        /// The binary.
        bin: PathBuf,
        /// The OS error.
        source: std::io::Error,
    },
    /// An agent process stopped or misbehaved.
    #[error("agent {agent}, step {step}: {reason}")]
    Agent {
        /// The agent.
        agent: u32,
        /// The step it was in.
        step: u64,
        /// What happened.
        reason: String,
    },
    /// Stopped by SIGINT or SIGTERM.
    #[error(
        "stopped by {signal} at step {step}; the agents were stopped and the outputs so far kept"
    )]
    Interrupted {
        /// The step.
        step: u64,
        /// `"SIGINT"` or `"SIGTERM"`.
        signal: &'static str,
    },
}

fn open_err<E: std::fmt::Debug>(what: String) -> impl FnOnce(E) -> IpcError {
    iox(format!("open {what} (is the supervisor running?)"))
}

fn iox<E: std::fmt::Debug>(what: impl Into<String>) -> impl FnOnce(E) -> IpcError {
    let what = what.into();
    move |e| IpcError::Iceoryx {
        what,
        detail: format!("{e:?}"),
    }
}

/// How a run's processes find each other.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct IpcOptions {
    /// Names the run's services (`shoal/<run-id>/…`).
    pub run_id: String,
    /// iceoryx2 shared-memory prefix (default: iceoryx2's).
    pub prefix: Option<String>,
    /// iceoryx2 root path (default: iceoryx2's).
    pub root: Option<PathBuf>,
}

impl IpcOptions {
    /// The iceoryx2 configuration: iceoryx2's defaults, with the prefix and root if given
    /// (never reads a config file).
    pub fn config(&self) -> Result<Config, IpcError> {
        let mut cfg = Config::default();
        if let Some(p) = &self.prefix {
            cfg.global.prefix =
                FileName::new(p.as_bytes()).map_err(iox(format!("prefix {p:?}")))?;
        }
        if let Some(r) = &self.root {
            let mut s = r.display().to_string();
            if !s.ends_with('/') {
                s.push('/');
            }
            cfg.global.set_root_path(
                &iceoryx2::prelude::Path::new(s.as_bytes()).map_err(iox(format!("root {s:?}")))?,
            );
        }
        Ok(cfg)
    }

    /// After a run with its own prefix: if no iceoryx2 node of this prefix and root is left,
    /// removes the prefix's management segment in /dev/shm and the empty `services/` and
    /// `nodes/` folders under the root, so the run leaves nothing behind. With iceoryx2's
    /// default prefix (shared by every iceoryx2 application) nothing is touched.
    pub fn remove_isolated_leftovers(&self) -> Result<(), IpcError> {
        if self.prefix.is_none() {
            return Ok(());
        }
        let cfg = self.config()?;
        let mut nodes = 0usize;
        Node::<Svc>::list(&cfg, |_| {
            nodes += 1;
            CallbackProgression::Continue
        })
        .map_err(iox("list nodes"))?;
        if nodes > 0 {
            return Ok(());
        }
        // SAFETY: no node of this prefix exists any more, so no process uses the segment.
        unsafe { iceoryx2::testing::remove_global_mgmt_segment::<Svc>(&cfg) }
            .map_err(iox("remove the prefix's management segment"))?;
        if let Some(root) = &self.root {
            for sub in ["services", "nodes"] {
                let _ = std::fs::remove_dir(root.join(sub));
            }
            let _ = std::fs::remove_dir(root);
        }
        Ok(())
    }

    /// The arguments that give an agent process these options.
    fn agent_args(&self) -> Vec<String> {
        let mut a = vec!["--run-id".to_string(), self.run_id.clone()];
        if let Some(p) = &self.prefix {
            a.extend(["--iox-prefix".into(), p.clone()]);
        }
        if let Some(r) = &self.root {
            a.extend(["--iox-root".into(), r.display().to_string()]);
        }
        a
    }

    fn name(&self, tail: &str) -> Result<ServiceName, IpcError> {
        let s = format!("shoal/{}/{tail}", self.run_id);
        ServiceName::new(&s).map_err(iox(format!("service name {s:?}")))
    }

    /// `shoal/<run-id>/node/<j>/estimate`.
    pub fn estimate_service(&self, j: u32) -> String {
        format!("shoal/{}/node/{j}/estimate", self.run_id)
    }

    /// `shoal/<run-id>/agent/<i>/telemetry`.
    pub fn telemetry_service(&self, i: u32) -> String {
        format!("shoal/{}/agent/{i}/telemetry", self.run_id)
    }
}

type Svc = ipc::Service;

fn estimate_msg(step: u64, node: u32, e: &Estimate) -> EstimateMsg {
    let mut a = [0.0; 36];
    a.copy_from_slice(e.a.as_slice());
    EstimateMsg {
        step,
        node,
        _pad: 0,
        chi: e.chi.into(),
        a,
    }
}

fn estimate_of(m: &EstimateMsg) -> Estimate {
    Estimate {
        chi: Vec6::from(m.chi),
        a: Mat6::from_column_slice(&m.a),
    }
}

fn send<T: std::fmt::Debug + ZeroCopySend + Copy>(
    p: &Publisher<Svc, T, ()>,
    v: T,
    what: &str,
) -> Result<(), IpcError> {
    let sample = p.loan_uninit().map_err(iox(format!("loan for {what}")))?;
    sample
        .write_payload(v)
        .send()
        .map_err(iox(format!("send {what}")))?;
    Ok(())
}

/// The supervisor's side of a multi-process run.
struct Supervisor {
    opts: IpcOptions,
    /// The supervisor's iceoryx2 node (owns the services; also installs the SIGINT/SIGTERM
    /// handler the waits report).
    _node: Node<Svc>,
    n: usize,
    leader_pub: Publisher<Svc, EstimateMsg, ()>,
    tick_pub: Publisher<Svc, Tick, ()>,
    wake: Notifier<Svc>,
    done: Listener<Svc>,
    telemetry: Vec<Subscriber<Svc, Telemetry, ()>>,
    records: Vec<Subscriber<Svc, Record, ()>>,
    finals: Vec<Subscriber<Svc, [f64], ()>>,
    children: Vec<Option<Child>>,
    seq: u64,
    /// Ids of the `done` events received and not yet looked at (start-up phases only).
    acks: Vec<usize>,
    /// Keeps the agents' services alive while the supervisor runs.
    _services: Vec<Box<dyn std::any::Any>>,
}

type PubSub<T> = iceoryx2::service::port_factory::publish_subscribe::PortFactory<Svc, T, ()>;
type SlicePubSub = iceoryx2::service::port_factory::publish_subscribe::PortFactory<Svc, [f64], ()>;

/// Creates the run's one-publisher publish-subscribe service `tail`, sized for
/// `subscribers` subscribers and `nodes` nodes.
fn create_pubsub<T: std::fmt::Debug + ZeroCopySend + 'static>(
    node: &Node<Svc>,
    opts: &IpcOptions,
    tail: &str,
    subscribers: usize,
    nodes: usize,
) -> Result<PubSub<T>, IpcError> {
    node.service_builder(&opts.name(tail)?)
        .publish_subscribe::<T>()
        .max_publishers(1)
        .max_subscribers(subscribers.max(1))
        .max_nodes(nodes)
        .history_size(0)
        .subscriber_max_buffer_size(BUFFER)
        .enable_safe_overflow(true)
        .create()
        .map_err(iox(format!("create shoal/{}/{tail}", opts.run_id)))
}

/// Opens the run's publish-subscribe service `tail` (created by the supervisor).
fn open_pubsub<T: std::fmt::Debug + ZeroCopySend + 'static>(
    node: &Node<Svc>,
    opts: &IpcOptions,
    tail: &str,
) -> Result<PubSub<T>, IpcError> {
    node.service_builder(&opts.name(tail)?)
        .publish_subscribe::<T>()
        .open()
        .map_err(open_err(format!("shoal/{}/{tail}", opts.run_id)))
}

impl Supervisor {
    fn new(plan: &Plan, opts: &IpcOptions) -> Result<Self, IpcError> {
        let cfg = opts.config()?;
        let node = NodeBuilder::new()
            .name(&NodeName::new("shoal-supervisor").map_err(iox("node name"))?)
            .config(&cfg)
            .signal_handling_mode(SignalHandlingMode::HandleTerminationRequests)
            .create::<Svc>()
            .map_err(iox("create the supervisor node"))?;
        let n = plan.topology.agents() as usize;
        let nodes = n + 1 + SPARE;
        let mut keep: Vec<Box<dyn std::any::Any>> = Vec::new();
        let mut leader_pub = None;
        for j in 0..=n as u32 {
            let subs = plan.topology.out_neighbours(j).len() + SPARE;
            let svc = create_pubsub::<EstimateMsg>(
                &node,
                opts,
                &format!("node/{j}/estimate"),
                subs,
                nodes,
            )?;
            if j == 0 {
                leader_pub = Some(
                    svc.publisher_builder()
                        .create()
                        .map_err(iox("leader publisher"))?,
                );
            }
            keep.push(Box::new(svc));
        }
        let tick = create_pubsub::<Tick>(&node, opts, "tick", n + SPARE, nodes)?;
        let tick_pub = tick
            .publisher_builder()
            .create()
            .map_err(iox("tick publisher"))?;
        let wake_svc = node
            .service_builder(&opts.name("wake")?)
            .event()
            .max_notifiers(1 + SPARE)
            .max_listeners(n + SPARE)
            .max_nodes(nodes)
            .create()
            .map_err(iox("wake service"))?;
        let wake = wake_svc
            .notifier_builder()
            .create()
            .map_err(iox("wake notifier"))?;
        let done_svc = node
            .service_builder(&opts.name("done")?)
            .event()
            .max_notifiers(n + SPARE)
            .max_listeners(1 + SPARE)
            .max_nodes(nodes)
            .event_id_max_value(n + 1)
            .create()
            .map_err(iox("done service"))?;
        let done = done_svc
            .listener_builder()
            .create()
            .map_err(iox("done listener"))?;
        let (mut telemetry, mut records, mut finals) = (Vec::new(), Vec::new(), Vec::new());
        let sub_err = |what: &'static str| iox(format!("{what} subscriber"));
        for i in 1..=n as u32 {
            let t = create_pubsub::<Telemetry>(
                &node,
                opts,
                &format!("agent/{i}/telemetry"),
                1 + SPARE,
                nodes,
            )?;
            telemetry.push(
                t.subscriber_builder()
                    .buffer_size(BUFFER)
                    .create()
                    .map_err(sub_err("telemetry"))?,
            );
            let r = create_pubsub::<Record>(
                &node,
                opts,
                &format!("agent/{i}/record"),
                1 + SPARE,
                nodes,
            )?;
            records.push(
                r.subscriber_builder()
                    .buffer_size(BUFFER)
                    .create()
                    .map_err(sub_err("record"))?,
            );
            let f: SlicePubSub = node
                .service_builder(&opts.name(&format!("agent/{i}/final"))?)
                .publish_subscribe::<[f64]>()
                .max_publishers(1)
                .max_subscribers(1 + SPARE)
                .max_nodes(nodes)
                .subscriber_max_buffer_size(BUFFER)
                .create()
                .map_err(iox("create the final-state service"))?;
            finals.push(
                f.subscriber_builder()
                    .buffer_size(BUFFER)
                    .create()
                    .map_err(sub_err("final-state"))?,
            );
            keep.push(Box::new(t));
            keep.push(Box::new(r));
            keep.push(Box::new(f));
        }
        keep.push(Box::new(tick));
        keep.push(Box::new(wake_svc));
        keep.push(Box::new(done_svc));
        Ok(Self {
            opts: opts.clone(),
            _node: node,
            n,
            leader_pub: leader_pub.expect("node 0 exists"),
            tick_pub,
            wake,
            done,
            telemetry,
            records,
            finals,
            children: Vec::new(),
            seq: 0,
            acks: Vec::new(),
            _services: keep,
        })
    }

    fn spawn(
        &mut self,
        bin: &Path,
        out: &Path,
        weights: Option<&Path>,
        trivial: bool,
    ) -> Result<(), IpcError> {
        for i in 1..=self.n {
            let mut cmd = Command::new(bin);
            cmd.arg("--id")
                .arg(i.to_string())
                .arg("--resolved")
                .arg(out.join("resolved.toml"))
                .arg("--out")
                .arg(out)
                .args(self.opts.agent_args())
                .stdin(Stdio::null());
            if let Some(w) = weights {
                cmd.arg("--weights").arg(w);
            }
            if trivial {
                cmd.arg("--trivial");
            }
            let child = cmd.spawn().map_err(|source| IpcError::Spawn {
                bin: bin.to_path_buf(),
                source,
            })?;
            self.children.push(Some(child));
        }
        Ok(())
    }

    fn tick(&mut self, step: u64, cmd: u32) -> Result<(), IpcError> {
        self.seq += 1;
        let t = Tick {
            seq: self.seq,
            step,
            command: cmd,
            _pad: 0,
        };
        send(&self.tick_pub, t, "tick")?;
        self.wake.notify().map_err(iox("wake the agents"))?;
        Ok(())
    }

    /// The agent processes that have exited since the last call (reaped), with why.
    fn exited(&mut self) -> Vec<(u32, Option<i32>, String)> {
        let mut gone = Vec::new();
        for (idx, c) in self.children.iter_mut().enumerate() {
            if let Some(child) = c
                && let Ok(Some(status)) = child.try_wait()
            {
                *c = None;
                let why = match status.code() {
                    Some(3) => "diverged (exit status 3; its message is above)".to_string(),
                    Some(code) => format!("exited with status {code}"),
                    None => format!("was killed ({status})"),
                };
                gone.push((idx as u32 + 1, status.code(), why));
            }
        }
        gone
    }

    /// When agents stop, the first to go is not always the cause (an agent whose neighbour
    /// died loses that neighbour's unread samples and stops too): collect the exits for a
    /// moment and name a divergence, else a killed agent, else the first.
    fn first_failure(&mut self, first: Vec<(u32, Option<i32>, String)>) -> (u32, String) {
        let mut all = first;
        let until = Instant::now() + Duration::from_millis(200);
        while Instant::now() < until && self.children.iter().any(Option::is_some) {
            std::thread::sleep(Duration::from_millis(10));
            all.extend(self.exited());
        }
        let rank = |code: Option<i32>| match code {
            Some(3) => 0,
            None => 1,
            _ => 2,
        };
        let (agent, _, why) = all
            .into_iter()
            .min_by_key(|(agent, code, _)| (rank(*code), *agent))
            .expect("at least one exit");
        (agent, why)
    }

    /// Sleeps on `done` until `complete` holds, checking children and the deadline.
    fn wait_until(
        &mut self,
        step: u64,
        timeout: Duration,
        mut complete: impl FnMut(&mut Self) -> Result<Option<Vec<u32>>, IpcError>,
    ) -> Result<(), IpcError> {
        let deadline = Instant::now() + timeout;
        // Children are checked only after a wait slice that brought no acknowledgement (a
        // dead agent acknowledges nothing), not on every wakeup of a running step.
        let mut quiet = false;
        loop {
            match complete(self)? {
                None => return Ok(()),
                Some(missing) => {
                    let gone = if quiet { self.exited() } else { Vec::new() };
                    if !gone.is_empty() {
                        // What it sent before exiting may have arrived since.
                        if complete(self)?.is_none() {
                            return Ok(());
                        }
                        let (agent, reason) = self.first_failure(gone);
                        return Err(IpcError::Agent {
                            agent,
                            step,
                            reason,
                        });
                    }
                    let now = Instant::now();
                    if now >= deadline {
                        return Err(IpcError::Agent {
                            agent: missing[0],
                            step,
                            reason: format!(
                                "no acknowledgement within the step timeout of {:.1} s (agents not done: {missing:?})",
                                timeout.as_secs_f64()
                            ),
                        });
                    }
                    let slice = (deadline - now).min(Duration::from_millis(50));
                    let acks = &mut self.acks;
                    let waited = self
                        .done
                        .timed_wait(|ev| acks.push(ev.id.as_value()), slice);
                    // A signal interrupts the wait (iceoryx2's handler recorded which one).
                    use iceoryx2_bb_posix::signal::{
                        NonFatalFetchableSignal as Sig, SignalHandler,
                    };
                    match SignalHandler::last_signal() {
                        Some(Sig::Interrupt) => {
                            return Err(IpcError::Interrupted {
                                step,
                                signal: "SIGINT",
                            });
                        }
                        Some(Sig::Terminate) => {
                            return Err(IpcError::Interrupted {
                                step,
                                signal: "SIGTERM",
                            });
                        }
                        _ => {}
                    }
                    quiet = waited.map_err(iox("wait for acknowledgements"))? == 0;
                }
            }
        }
    }

    fn abort(&mut self) {
        let _ = self.tick(0, command::ABORT);
        let grace = Instant::now() + Duration::from_secs(2);
        for c in self.children.iter_mut().flatten() {
            while Instant::now() < grace {
                if let Ok(Some(_)) = c.try_wait() {
                    break;
                }
                std::thread::sleep(Duration::from_millis(10));
            }
            let _ = c.kill();
            let _ = c.wait();
        }
        self.children.clear();
    }
}

impl Drop for Supervisor {
    fn drop(&mut self) {
        if !self.children.is_empty() {
            self.abort();
        }
    }
}

/// Options of [`run_multi_process`].
#[derive(Debug, Clone)]
pub struct MultiProcess {
    /// The `agent` binary.
    pub agent_bin: PathBuf,
    /// Names and isolates the run.
    pub ipc: IpcOptions,
    /// How long one step may take before the run is stopped.
    pub step_timeout: Duration,
    /// Where the agents load W̄ from (recall).
    pub weights_dir: Option<PathBuf>,
    /// Benchmarks only: agents skip the dynamics and only take part in the protocol (their
    /// reports are zeros), so a run measures the lockstep itself.
    pub trivial_agents: bool,
}

/// [`run_multi_process`], also returning the wall time of every step (from publishing
/// its tick to the last agent's report arriving).
pub fn run_multi_process_timed(
    plan: &Plan,
    out: &Path,
    mp: &MultiProcess,
) -> Result<(crate::metrics::Summary, Vec<Duration>), RunError> {
    let mut times = Vec::with_capacity(plan.scenario.steps() as usize);
    let summary = run(plan, out, mp, &mut times)?;
    Ok((summary, times))
}

/// Runs `plan` with one process per agent, writing the same outputs as
/// [`crate::runner::run_in_process`] into `out`.
pub fn run_multi_process(
    plan: &Plan,
    out: &Path,
    mp: &MultiProcess,
) -> Result<crate::metrics::Summary, RunError> {
    run(plan, out, mp, &mut Vec::new())
}

fn run(
    plan: &Plan,
    out: &Path,
    mp: &MultiProcess,
    times: &mut Vec<Duration>,
) -> Result<crate::metrics::Summary, RunError> {
    let mut recorder = Recorder::create(plan, out)?;
    let mut sup = match Supervisor::new(plan, &mp.ipc) {
        Ok(s) => s,
        Err(e) => return Err(recorder.failed(e.into())),
    };
    let result = drive(plan, out, mp, &mut sup, &mut recorder, times);
    let outcome = match result {
        Ok((k_end, chi0, finals)) => {
            // Every agent has been told to exit; reap them.
            for c in sup.children.iter_mut().flatten() {
                let _ = c.wait();
            }
            sup.children.clear();
            drop(sup);
            recorder.finish(plan, k_end, &chi0, &finals, &[])
        }
        Err(e) => {
            sup.abort();
            drop(sup);
            Err(match e {
                DriveError::Run(r) => recorder.failed(r),
                DriveError::Ipc(i) => recorder.failed(i.into()),
            })
        }
    };
    let cleaned = mp.ipc.remove_isolated_leftovers();
    match (outcome, cleaned) {
        (Ok(summary), Ok(())) => Ok(summary),
        (Ok(_), Err(e)) => Err(e.into()),
        (Err(e), _) => Err(e),
    }
}

enum DriveError {
    Run(RunError),
    Ipc(IpcError),
}

impl From<IpcError> for DriveError {
    fn from(e: IpcError) -> Self {
        DriveError::Ipc(e)
    }
}

fn drive(
    plan: &Plan,
    out: &Path,
    mp: &MultiProcess,
    sup: &mut Supervisor,
    recorder: &mut Recorder,
    times: &mut Vec<Duration>,
) -> Result<(u64, Vec6, Vec<FinalAgent>), DriveError> {
    let s = &plan.scenario;
    let n = sup.n;
    sup.spawn(
        &mp.agent_bin,
        out,
        mp.weights_dir.as_deref(),
        mp.trivial_agents,
    )?;
    // Ready, then the initial estimates: acknowledged by event id (one each).
    for phase in 0..2 {
        if phase == 1 {
            sup.tick(0, command::PUBLISH)?;
        }
        let mut seen = vec![false; n];
        let start_timeout = mp.step_timeout.max(Duration::from_secs(30));
        sup.wait_until(0, start_timeout, |sup| {
            let acks = &mut sup.acks;
            sup.done
                .try_wait(|ev| acks.push(ev.id.as_value()))
                .map_err(iox("read acknowledgements"))?;
            for id in sup.acks.drain(..) {
                if (1..=n).contains(&id) {
                    seen[id - 1] = true;
                }
            }
            let missing: Vec<u32> = (1..=n as u32).filter(|i| !seen[*i as usize - 1]).collect();
            Ok((!missing.is_empty()).then_some(missing))
        })?;
    }
    let a0 = a0_matrix(&s.leader.a0);
    let mut leader = LeaderTrajectory::new(a0, Vec6::from(s.leader.chi0), s.dt_s);
    let mut tel: Vec<Option<Telemetry>> = vec![None; n];
    let mut rec: Vec<Option<Record>> = vec![None; n];
    for k in 0..s.steps() {
        let started = Instant::now();
        let chi0 = *leader.state();
        send(
            &sup.leader_pub,
            estimate_msg(k, 0, &Estimate { chi: chi0, a: a0 }),
            "leader estimate",
        )?;
        sup.tick(k, command::STEP)?;
        sup.wait_until(k, mp.step_timeout, |sup| {
            sup.acks.clear();
            for i in 0..n {
                while let Some(t) = sup.telemetry[i]
                    .receive()
                    .map_err(iox("receive telemetry"))?
                {
                    if t.step == k {
                        tel[i] = Some(*t);
                    }
                }
                while let Some(r) = sup.records[i].receive().map_err(iox("receive record"))? {
                    if r.step == k {
                        rec[i] = Some(*r);
                    }
                }
            }
            let missing: Vec<u32> = (0..n)
                .filter(|&i| {
                    !(tel[i].is_some_and(|t| t.step == k) && rec[i].is_some_and(|r| r.step == k))
                })
                .map(|i| i as u32 + 1)
                .collect();
            Ok((!missing.is_empty()).then_some(missing))
        })?;
        times.push(started.elapsed());
        for i in 0..n {
            let (t, r) = (
                tel[i].take().expect("complete"),
                rec[i].take().expect("complete"),
            );
            let report = StepReport {
                step: k,
                t_s: t.t_s,
                eta: Vec3::from(t.eta),
                nu: Vec3::from(t.nu),
                chi_hat: Vec6::from(r.chi_hat),
                eta_ref: Vec3::from(t.eta_ref),
                alpha: Vec3::from(r.alpha),
                tau: Vec3::from(t.tau),
                nn: Vec3::from(r.nn),
                w_abs_sum: Vec3::from(t.w_abs_sum),
            };
            recorder
                .record(i, i as u32 + 1, report, &chi0)
                .map_err(DriveError::Run)?;
        }
        recorder.end_step();
        leader.advance();
    }
    let k_end = leader.step();
    sup.tick(k_end, command::FINISH)?;
    let mut states: Vec<Option<Vec<f64>>> = vec![None; n];
    sup.wait_until(k_end, mp.step_timeout.max(Duration::from_secs(30)), |sup| {
        for (slot, sub) in states.iter_mut().zip(&sup.finals) {
            while let Some(f) = sub.receive().map_err(iox("receive final state"))? {
                *slot = Some(f.payload().to_vec());
            }
        }
        let missing: Vec<u32> = (0..n)
            .filter(|&i| states[i].is_none())
            .map(|i| i as u32 + 1)
            .collect();
        Ok((!missing.is_empty()).then_some(missing))
    })?;
    sup.tick(k_end, command::EXIT)?;
    let spec = LatticeSpec::from(&s.lattice);
    let mut finals = Vec::with_capacity(n);
    for (idx, st) in states.into_iter().enumerate() {
        let id = idx as u32 + 1;
        let state = st.expect("complete");
        let wbar = match plan.mode {
            Mode::Learn if mp.trivial_agents => vec![0.0; state.len() - FINAL_STATE_HEAD],
            Mode::Learn => {
                Knowledge::load(&out.join("weights"), id, &spec)
                    .map_err(|e| DriveError::Run(e.into()))?
                    .weights
            }
            Mode::Recall => plan.knowledge[idx].weights.clone(),
        };
        finals.push(FinalAgent { state, wbar });
    }
    Ok((k_end, *leader.state(), finals))
}

/// Options of one agent process (`agent --id …`).
#[derive(Debug, Clone)]
pub struct AgentProcess {
    /// The agent id.
    pub id: u32,
    /// The run's `resolved.toml`.
    pub resolved: PathBuf,
    /// The run's output directory (W̄ is written to `OUT/weights/`).
    pub out: PathBuf,
    /// Where W̄ is loaded from (recall).
    pub weights_dir: Option<PathBuf>,
    /// Names and isolates the run.
    pub ipc: IpcOptions,
    /// Benchmarks only: take part in the protocol without the dynamics (zero reports).
    pub trivial: bool,
}

/// Why an agent process stopped early.
#[derive(Debug, thiserror::Error)]
pub enum AgentProcessError {
    /// Bad configuration or an unusable weights file.
    #[error(transparent)]
    Run(#[from] RunError),
    /// The iceoryx2 plumbing failed.
    #[error(transparent)]
    Ipc(#[from] IpcError),
    /// The agent diverged (exit status 3).
    #[error(transparent)]
    Diverged(crate::agent::AgentError),
    /// The supervisor aborted the run or went away.
    #[error("the run was aborted")]
    Aborted,
}

/// The agent process: opens its ports and serves ticks until FINISH or ABORT.
pub fn run_agent_process(a: &AgentProcess) -> Result<(), AgentProcessError> {
    let (resolved, topology) = Resolved::load(&a.resolved)?;
    let s = &resolved.scenario;
    let id = a.id;
    if id == 0 || id > topology.agents() {
        return Err(RunError::Usage(format!(
            "--id {id} is not an agent of the run (agents are 1..={})",
            topology.agents()
        ))
        .into());
    }
    let knowledge = match resolved.mode {
        Mode::Learn => None,
        Mode::Recall => {
            let dir = a
                .weights_dir
                .as_deref()
                .ok_or_else(|| RunError::Usage("recall needs --weights".into()))?;
            Some(Knowledge::load(dir, id, &LatticeSpec::from(&s.lattice)).map_err(RunError::from)?)
        }
    };
    let mut agent = Agent::new(s, id, resolved.mode, knowledge.as_ref());
    let opts = &a.ipc;
    let cfg = opts.config()?;
    let node = NodeBuilder::new()
        .name(&NodeName::new(&format!("shoal-agent-{id}")).map_err(iox("node name"))?)
        .config(&cfg)
        .create::<Svc>()
        .map_err(iox("create the agent node"))?;
    let hears: Vec<(u32, f64)> = topology.in_neighbours(id).to_vec();
    let mut subs = BTreeMap::new();
    for &(j, _) in &hears {
        let svc = open_pubsub::<EstimateMsg>(&node, opts, &format!("node/{j}/estimate"))?;
        let sub = svc
            .subscriber_builder()
            .buffer_size(BUFFER)
            .create()
            .map_err(iox("estimate subscriber"))?;
        subs.insert(j, (sub, svc));
    }
    let own = open_pubsub::<EstimateMsg>(&node, opts, &format!("node/{id}/estimate"))?;
    let est_pub = own
        .publisher_builder()
        .create()
        .map_err(iox("estimate publisher"))?;
    let tick_svc = open_pubsub::<Tick>(&node, opts, "tick")?;
    let tick_sub = tick_svc
        .subscriber_builder()
        .buffer_size(BUFFER)
        .create()
        .map_err(iox("tick subscriber"))?;
    let wake_svc = node
        .service_builder(&opts.name("wake")?)
        .event()
        .open()
        .map_err(open_err("wake".into()))?;
    let wake = wake_svc
        .listener_builder()
        .create()
        .map_err(iox("wake listener"))?;
    let done_svc = node
        .service_builder(&opts.name("done")?)
        .event()
        .open()
        .map_err(open_err("done".into()))?;
    let done = done_svc
        .notifier_builder()
        .default_event_id(EventId::new(id as usize))
        .create()
        .map_err(iox("done notifier"))?;
    let tel_svc = open_pubsub::<Telemetry>(&node, opts, &format!("agent/{id}/telemetry"))?;
    let tel_pub = tel_svc
        .publisher_builder()
        .create()
        .map_err(iox("telemetry publisher"))?;
    let rec_svc = open_pubsub::<Record>(&node, opts, &format!("agent/{id}/record"))?;
    let rec_pub = rec_svc
        .publisher_builder()
        .create()
        .map_err(iox("record publisher"))?;
    let fin_svc: SlicePubSub = node
        .service_builder(&opts.name(&format!("agent/{id}/final"))?)
        .publish_subscribe::<[f64]>()
        .open()
        .map_err(open_err("final".into()))?;
    let state_len = FINAL_STATE_HEAD + agent.weights().len();
    let fin_pub = fin_svc
        .publisher_builder()
        .initial_max_slice_len(state_len)
        .create()
        .map_err(iox("final-state publisher"))?;
    let waitset = WaitSetBuilder::new()
        .signal_handling_mode(SignalHandlingMode::Disabled)
        .create::<Svc>()
        .map_err(iox("waitset"))?;
    let _guard = waitset
        .attach_notification(&wake)
        .map_err(iox("attach the wake listener"))?;
    let parent = std::os::unix::process::parent_id();
    let mode_code = match resolved.mode {
        Mode::Learn => 0,
        Mode::Recall => 1,
    };
    // Neighbours' samples by step parity: at most steps k and k + 1 are ever outstanding.
    let mut cache: BTreeMap<u32, [Option<EstimateMsg>; 2]> =
        hears.iter().map(|&(j, _)| (j, [None, None])).collect();
    let mut held: Vec<Estimate> = vec![Estimate::zero(); hears.len()];
    done.notify().map_err(iox("notify ready"))?;
    let mut handled = 0u64;
    let mut trivial_step = 0u64;
    loop {
        // Sleep until woken (or a second passes: then check that the supervisor lives).
        waitset
            .wait_and_process_once_with_timeout(
                |_| CallbackProgression::Stop,
                Duration::from_secs(1),
            )
            .map_err(iox("wait for a tick"))?;
        wake.try_wait(|_| {}).map_err(iox("consume wakeups"))?;
        let mut latest = None;
        while let Some(t) = tick_sub.receive().map_err(iox("receive tick"))? {
            latest = Some(*t);
        }
        let Some(t) = latest.filter(|t| t.seq > handled) else {
            if std::os::unix::process::parent_id() != parent {
                return Err(AgentProcessError::Aborted);
            }
            continue;
        };
        handled = t.seq;
        match t.command {
            command::PUBLISH => {
                send(
                    &est_pub,
                    estimate_msg(agent.current_step(), id, &agent.estimate()),
                    "estimate",
                )?;
            }
            command::STEP => {
                let k = t.step;
                let at = if a.trivial {
                    trivial_step
                } else {
                    agent.current_step()
                };
                if k != at {
                    return Err(IpcError::Agent {
                        agent: id,
                        step: k,
                        reason: format!("asked for step {k} while at step {at}"),
                    }
                    .into());
                }
                for (slot, &(j, _)) in held.iter_mut().zip(&hears) {
                    let (sub, _) = &subs[&j];
                    let c = cache.get_mut(&j).expect("every neighbour has a cache");
                    while let Some(m) = sub.receive().map_err(iox("receive estimate"))? {
                        c[(m.step % 2) as usize] = Some(*m);
                    }
                    match c[(k % 2) as usize] {
                        Some(m) if m.step == k => *slot = estimate_of(&m),
                        _ => {
                            return Err(IpcError::Agent {
                                agent: id,
                                step: k,
                                reason: format!("no estimate of node {j} for step {k}"),
                            }
                            .into());
                        }
                    }
                }
                let coupling = Coupling::zoh(hears.iter().zip(&held).map(|(&(_, w), e)| (w, e)));
                let (r, est) = if a.trivial {
                    trivial_step += 1;
                    (StepReport::zero(k, k as f64 * s.dt_s), Estimate::zero())
                } else {
                    let r = agent.step(&coupling).map_err(AgentProcessError::Diverged)?;
                    (r, agent.estimate())
                };
                send(&est_pub, estimate_msg(k + 1, id, &est), "estimate")?;
                send(
                    &tel_pub,
                    Telemetry {
                        step: k,
                        t_s: r.t_s,
                        agent: id,
                        mode: mode_code,
                        eta: r.eta.into(),
                        nu: r.nu.into(),
                        eta_ref: r.eta_ref.into(),
                        tau: r.tau.into(),
                        w_abs_sum: r.w_abs_sum.into(),
                    },
                    "telemetry",
                )?;
                send(
                    &rec_pub,
                    Record {
                        step: k,
                        chi_hat: r.chi_hat.into(),
                        alpha: r.alpha.into(),
                        nn: r.nn.into(),
                    },
                    "record",
                )?;
            }
            command::FINISH => {
                if resolved.mode == Mode::Learn && !a.trivial {
                    let k = agent
                        .knowledge()
                        .ok_or_else(|| crate::runner::no_window_step(s))?;
                    let wdir = a.out.join("weights");
                    std::fs::create_dir_all(&wdir).map_err(|source| RunError::Output {
                        file: wdir.clone(),
                        source,
                    })?;
                    k.save(&wdir).map_err(RunError::from)?;
                }
                let state = agent.final_state();
                let sample = fin_pub
                    .loan_slice_uninit(state.len())
                    .map_err(iox("loan the final state"))?;
                sample
                    .write_from_slice(&state)
                    .send()
                    .map_err(iox("send the final state"))?;
                // Then stay (and keep the sample alive) until told to exit.
            }
            command::EXIT => return Ok(()),
            _ => return Err(AgentProcessError::Aborted),
        }
        done.notify().map_err(iox("acknowledge"))?;
    }
}
