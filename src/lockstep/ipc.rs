//! The multi-process lockstep over iceoryx2: a supervisor process steps simulated time and
//! every agent is its own process (services and payloads: [`crate::wire`]), and agents that
//! die are restarted and rejoin (semantics: [`crate::faults`]).
//!
//! Protocol (one wakeup and one acknowledgement per agent per step; completion is decided by
//! the step numbers carried in the samples, never by counting events). Agents acknowledge a
//! step or FINISH with `done` event id i and a control tick (ready, PUBLISH, JOIN) with id
//! N + i ([`crate::wire::control_ack`]), so the two never mix:
//!
//! 1. The supervisor creates every service, sized from the topology, writes
//!    `OUT/resolved.toml` and spawns `agent --id i …` for every agent (each in its own
//!    process group).
//! 2. Each agent reads `resolved.toml`, opens its ports (a subscriber for each node it hears,
//!    nothing else), and acknowledges: ready.
//! 3. Tick PUBLISH: every agent publishes its estimate at t_0 and acknowledges.
//! 4. Step k: the supervisor publishes the leader's (χ₀(t_k), A₀) on `node/0/estimate`, a
//!    STEP tick, and notifies `wake` once (every agent's listener wakes). Each agent takes, from
//!    every in-neighbour, the sample with `step == k` (it may also find that neighbour's
//!    k + 1, which it keeps for the next step), calls [`crate::agent::Agent::step`], publishes
//!    its estimate at t_{k+1}, its telemetry and record for k (with its vehicle at t_{k+1}),
//!    and acknowledges. An agent that lacks a neighbour's sample (that neighbour died before
//!    it was read) waits for it instead. The supervisor counts agent i done when its
//!    telemetry and record for step k have arrived. No agent publishes k + 2 before every
//!    agent has consumed k, so two samples per subscriber suffice; a rejoin re-sends some
//!    (the buffers hold eight, and the oldest duplicates may go).
//! 5. Tick FINISH: every agent publishes its final-state vector, writes its W̄ (learning) to
//!    `OUT/weights.partial/` and acknowledges; once the supervisor has every final state,
//!    tick EXIT ends the agents (a publisher that exits takes its unread samples with it) and
//!    the supervisor writes the outputs (`weights.partial/` becomes `weights/`).
//!
//! Restarts. The supervisor notices a dead agent by its child's exit status and by iceoryx2's
//! dead-node list, whose stale resources it removes, after any 50 ms wait slice that brought
//! no acknowledgement. It restarts the agent at the current step boundary k (a planned
//! `--kill` SIGKILLs it at its boundary first): `agent … --rejoin-step k --rejoin-state
//! η,ν --rejoin-observer zero|neighbours`, with η, ν(t_k) from the records and W̄ from
//! `--weights`. If the agent had finished step k, that report is dropped and it does the
//! step again. The rejoin round: wait until the new process is ready; the leader's estimate
//! for k; PUBLISH k (every running agent re-sends its estimates for k and, if it has finished
//! step k, k + 1, which the new subscribers missed; a restarted agent sends nothing yet);
//! JOIN k (a restarted agent sets its observer from the samples for k that have arrived, or
//! to zero); PUBLISH k (now the restarted agents' estimates too); then STEP k again (agents
//! that finished it ignore it; waiting ones carry on). An agent that dies during the round
//! joins it and the round starts over, after a back-off and within the restart budget.
//! Exit statuses 2 (bad input) and 3 (divergence) are not restarted; nor is an agent that
//! fails before the first step.
//!
//! Agents sleep in a WaitSet on the `wake` listener (with a timeout to notice a dead
//! supervisor) and never busy-poll. The supervisor sleeps on the `done` listener in slices of
//! at most 50 ms. An agent that does not finish a step within the step timeout stops the run
//! with an error that names it and the step, after the other agents are told to abort.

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
use crate::faults::{Reason, RejoinObserver, RestartBudget, backoff, rejoin_estimate};
use crate::leader::{LeaderTrajectory, a0_matrix};
use crate::metrics::RestartRecord;
use crate::observer::Estimate;
use crate::rbf::LatticeSpec;
use crate::runner::{FinalAgent, Plan, Recorder, Resolved, RunError, restart_record};
use crate::weights::{Knowledge, STAGING_DIR};
use crate::wire::{EstimateMsg, Record, Telemetry, Tick, command, control_ack};
use crate::{Mat6, Vec3, Vec6};

/// Spare ports and nodes on every service beyond what the run needs, for outside tools
/// (e.g. a live telemetry subscriber).
const SPARE: usize = 4;
/// Samples each subscriber buffers: the lockstep needs two (steps k and k + 1); a rejoin
/// re-sends both twice, and the oldest duplicates may be dropped.
const BUFFER: usize = 8;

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
    /// Crashes exceeded the restart budget.
    #[error(
        "agent {agent} went down at step {step} once more than the restart budget allows (--max-restarts {max} within --restart-window-s {window_s}); the run was stopped and the outputs so far kept"
    )]
    RestartBudget {
        /// The agent that would have been restarted.
        agent: u32,
        /// The step boundary.
        step: u64,
        /// `--max-restarts`.
        max: u32,
        /// `--restart-window-s`.
        window_s: f64,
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

    /// After a run with its own prefix: removes what dead nodes left (also of processes
    /// killed while they created their node); then, if no iceoryx2 node of this prefix and
    /// root is alive, removes the prefix's management segment in /dev/shm and the empty `services/` and
    /// `nodes/` folders under the root, so the run leaves nothing behind. With iceoryx2's
    /// default prefix (shared by every iceoryx2 application) nothing is touched.
    pub fn remove_isolated_leftovers(&self) -> Result<(), IpcError> {
        if self.prefix.is_none() {
            return Ok(());
        }
        let cfg = self.config()?;
        let mut alive = 0usize;
        Node::<Svc>::list(&cfg, |state| {
            match state {
                NodeState::Alive(_) => alive += 1,
                NodeState::Dead(view) => {
                    let _ = view.try_remove_stale_resources();
                }
                _ => {}
            }
            CallbackProgression::Continue
        })
        .map_err(iox("list nodes"))?;
        if alive > 0 {
            return Ok(());
        }
        if let (Some(root), Some(prefix)) = (&self.root, &self.prefix) {
            // A process killed while it created its node leaves files iceoryx2 reports as
            // already cleaned up: `nodes/<prefix><id>.*` and `nodes/<id>/<prefix>…`.
            let nodes = root.join("nodes");
            let ours = |e: &std::fs::DirEntry| e.file_name().to_string_lossy().starts_with(prefix);
            for e in std::fs::read_dir(&nodes).into_iter().flatten().flatten() {
                if e.path().is_dir() {
                    for f in std::fs::read_dir(e.path()).into_iter().flatten().flatten() {
                        if ours(&f) {
                            let _ = std::fs::remove_file(f.path());
                        }
                    }
                    let _ = std::fs::remove_dir(e.path());
                } else if ours(&e) {
                    let _ = std::fs::remove_file(e.path());
                }
            }
        }
        // SAFETY: no node of this prefix is alive any more, so no process uses the segment.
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
    cfg: Config,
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
    /// Agent i's process at index i − 1 (`None` while it is down).
    children: Vec<Option<Child>>,
    /// Agents whose process has gone and that have not been dealt with yet.
    gone: Vec<Exit>,
    seq: u64,
    /// Ids of the `done` events received and not yet looked at.
    acks: Vec<usize>,
    /// Keeps the agents' services alive while the supervisor runs.
    _services: Vec<Box<dyn std::any::Any>>,
}

/// An agent process that has gone.
#[derive(Debug, Clone)]
struct Exit {
    agent: u32,
    /// Its exit status (`None`: killed by a signal).
    code: Option<i32>,
    why: String,
    /// When the supervisor noticed.
    at: Instant,
}

impl Exit {
    /// Exit status 3 (divergence) and 2 (bad configuration or weights) would only repeat:
    /// those stop the run. Anything else is a crash to restart.
    fn restartable(&self) -> bool {
        !matches!(self.code, Some(2) | Some(3))
    }
}

/// What a restarted agent process is told (`agent --rejoin-step …`; docs:
/// [`crate::faults`]).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Rejoin {
    /// The step boundary k it joins at.
    pub step: u64,
    /// η(t_k) of its vehicle.
    pub eta: [f64; 3],
    /// ν(t_k).
    pub nu: [f64; 3],
    /// How its observer restarts.
    pub observer: RejoinObserver,
}

impl Rejoin {
    /// The `agent` arguments for this rejoin (floats printed so they parse back exactly).
    pub fn args(&self) -> Vec<String> {
        let state: Vec<String> = self
            .eta
            .iter()
            .chain(&self.nu)
            .map(|v| format!("{v:?}"))
            .collect();
        vec![
            "--rejoin-step".into(),
            self.step.to_string(),
            // `=`: the first number may be negative.
            format!("--rejoin-state={}", state.join(",")),
            "--rejoin-observer".into(),
            self.observer.as_str().into(),
        ]
    }

    /// Parses `--rejoin-state x,y,psi,u,v,r` into (η, ν).
    pub fn parse_state(s: &str) -> Result<([f64; 3], [f64; 3]), String> {
        let v: Vec<f64> = s
            .split(',')
            .map(|x| {
                x.trim()
                    .parse::<f64>()
                    .map_err(|_| format!("{x:?} is not a number"))
            })
            .collect::<Result<_, _>>()?;
        if v.len() != 6 || v.iter().any(|x| !x.is_finite()) {
            return Err(format!("{s:?}: expected six finite numbers x,y,psi,u,v,r"));
        }
        Ok(([v[0], v[1], v[2]], [v[3], v[4], v[5]]))
    }
}

/// How the supervisor starts agent processes.
struct Launch<'a> {
    bin: &'a Path,
    out: &'a Path,
    weights: Option<&'a Path>,
    trivial: bool,
}

/// Whether a wait ended with its condition met or with agents gone.
enum Waited {
    Complete,
    Gone(Vec<Exit>),
}

/// The end of a wait for control acknowledgements.
struct Control {
    /// Agents whose process went meanwhile.
    gone: Vec<Exit>,
    /// Expected agents that neither acknowledged nor went within the timeout.
    late: Vec<u32>,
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
            .event_id_max_value(2 * n + 1)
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
            cfg,
            _node: node,
            n,
            leader_pub: leader_pub.expect("node 0 exists"),
            tick_pub,
            wake,
            done,
            telemetry,
            records,
            finals,
            children: (0..n).map(|_| None).collect(),
            gone: Vec::new(),
            seq: 0,
            acks: Vec::new(),
            _services: keep,
        })
    }

    /// Starts agent `id`'s process (a fresh one, or a restart that joins at a boundary).
    fn spawn(&mut self, launch: &Launch, id: u32, rejoin: Option<&Rejoin>) -> Result<(), IpcError> {
        let mut cmd = Command::new(launch.bin);
        cmd.arg("--id")
            .arg(id.to_string())
            .arg("--resolved")
            .arg(launch.out.join("resolved.toml"))
            .arg("--out")
            .arg(launch.out)
            .args(self.opts.agent_args())
            .stdin(Stdio::null());
        // Its own process group: a Ctrl-C in the terminal reaches the supervisor, which then
        // stops the agents itself (and does not mistake them for crashed ones).
        std::os::unix::process::CommandExt::process_group(&mut cmd, 0);
        if let Some(w) = launch.weights {
            cmd.arg("--weights").arg(w);
        }
        if launch.trivial {
            cmd.arg("--trivial");
        }
        if let Some(r) = rejoin {
            cmd.args(r.args());
        }
        let child = cmd.spawn().map_err(|source| IpcError::Spawn {
            bin: launch.bin.to_path_buf(),
            source,
        })?;
        self.children[id as usize - 1] = Some(child);
        Ok(())
    }

    /// SIGKILLs agent `id`'s process (if it runs) and reaps it.
    fn kill(&mut self, id: u32) {
        if let Some(mut c) = self.children[id as usize - 1].take() {
            let _ = c.kill();
            let _ = c.wait();
        }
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

    /// Notices agent processes that have gone (reaped; appended to `self.gone`): the child's
    /// exit status, and iceoryx2's view, whose dead nodes are also cleaned up here.
    fn exited(&mut self) {
        for (idx, c) in self.children.iter_mut().enumerate() {
            if let Some(child) = c
                && let Ok(Some(status)) = child.try_wait()
            {
                *c = None;
                let why = match status.code() {
                    Some(3) => "diverged (exit status 3; its message is above)".to_string(),
                    Some(2) => "exited with status 2 (bad input, its message is above)".into(),
                    Some(code) => format!("exited with status {code}"),
                    None => format!("was killed ({status})"),
                };
                self.gone.push(Exit {
                    agent: idx as u32 + 1,
                    code: status.code(),
                    why,
                    at: Instant::now(),
                });
            }
        }
        for pid in self.sweep_dead_nodes() {
            let idx = self
                .children
                .iter()
                .position(|c| c.as_ref().is_some_and(|c| c.id() == pid));
            if let Some(idx) = idx {
                self.kill(idx as u32 + 1);
                self.gone.push(Exit {
                    agent: idx as u32 + 1,
                    code: None,
                    why: "was found dead by iceoryx2".into(),
                    at: Instant::now(),
                });
            }
        }
    }

    /// Removes the stale iceoryx2 resources of dead nodes of this run's prefix and root;
    /// returns the process ids they belonged to.
    fn sweep_dead_nodes(&self) -> Vec<u32> {
        let mut dead = Vec::new();
        let _ = Node::<Svc>::list(&self.cfg, |state| {
            if let NodeState::Dead(view) = state {
                if let Some(d) = iceoryx2::node::NodeView::details(&view) {
                    dead.push(d.process_id().value() as u32);
                }
                let _ = view.try_remove_stale_resources();
            }
            CallbackProgression::Continue
        });
        dead
    }

    /// SIGINT or SIGTERM seen by iceoryx2's handler: the run stops.
    fn check_signal(step: u64) -> Result<(), IpcError> {
        use iceoryx2_bb_posix::signal::{NonFatalFetchableSignal as Sig, SignalHandler};
        match SignalHandler::last_signal() {
            Some(Sig::Interrupt) => Err(IpcError::Interrupted {
                step,
                signal: "SIGINT",
            }),
            Some(Sig::Terminate) => Err(IpcError::Interrupted {
                step,
                signal: "SIGTERM",
            }),
            _ => Ok(()),
        }
    }

    /// Sleeps on `done` for at most `slice`, collecting event ids into `self.acks`; `true`
    /// if the slice passed quietly: nothing arrived for all of it (a wait can also return
    /// early without events, which is not quiet).
    fn wait_slice(&mut self, step: u64, slice: Duration) -> Result<bool, IpcError> {
        let acks = &mut self.acks;
        let started = Instant::now();
        let waited = self
            .done
            .timed_wait(|ev| acks.push(ev.id.as_value()), slice);
        // A signal interrupts the wait (iceoryx2's handler recorded which one).
        Self::check_signal(step)?;
        let got = waited.map_err(iox("wait for acknowledgements"))? > 0;
        Ok(!got && started.elapsed() >= slice)
    }

    /// Sleeps for `d`, still noticing SIGINT and SIGTERM.
    fn sleep(&self, step: u64, d: Duration) -> Result<(), IpcError> {
        let until = Instant::now() + d;
        while Instant::now() < until {
            std::thread::sleep((until - Instant::now()).min(Duration::from_millis(20)));
            Self::check_signal(step)?;
        }
        Ok(())
    }

    /// When agents stop, the first to go is not always the cause: collect the exits for a
    /// moment and name a divergence, else a killed agent, else the first.
    fn first_failure(&mut self, step: u64, first: Vec<Exit>) -> IpcError {
        let mut all = first;
        let until = Instant::now() + Duration::from_millis(200);
        while Instant::now() < until && self.children.iter().any(Option::is_some) {
            std::thread::sleep(Duration::from_millis(10));
            self.exited();
            all.append(&mut self.gone);
        }
        let rank = |code: Option<i32>| match code {
            Some(3) => 0,
            None => 1,
            _ => 2,
        };
        let e = all
            .into_iter()
            .min_by_key(|e| (rank(e.code), e.agent))
            .expect("at least one exit");
        IpcError::Agent {
            agent: e.agent,
            step,
            reason: e.why,
        }
    }

    /// Sleeps on `done` until `complete` holds (→ [`Waited::Complete`], even if agents went
    /// meanwhile: they stay in `self.gone`) or agents have gone (→ [`Waited::Gone`]),
    /// checking the deadline.
    fn wait_until(
        &mut self,
        step: u64,
        timeout: Duration,
        mut complete: impl FnMut(&mut Self) -> Result<Option<Vec<u32>>, IpcError>,
    ) -> Result<Waited, IpcError> {
        let deadline = Instant::now() + timeout;
        // Children are checked only after a wait slice that brought no acknowledgement (a
        // dead agent acknowledges nothing), not on every wakeup of a running step.
        let mut quiet = false;
        loop {
            let Some(missing) = complete(self)? else {
                return Ok(Waited::Complete);
            };
            if quiet {
                self.exited();
            }
            if !self.gone.is_empty() {
                // What it sent before going may have arrived since.
                if complete(self)?.is_none() {
                    return Ok(Waited::Complete);
                }
                return Ok(Waited::Gone(std::mem::take(&mut self.gone)));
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
            quiet = self.wait_slice(step, (deadline - now).min(Duration::from_millis(50)))?;
        }
    }

    /// Waits until every agent of `expected` has acknowledged a control tick (or has gone),
    /// at most `timeout`.
    fn control_wait(
        &mut self,
        step: u64,
        expected: &[u32],
        timeout: Duration,
    ) -> Result<Control, IpcError> {
        let n = self.n as u32;
        let deadline = Instant::now() + timeout;
        let mut acked = vec![false; self.n];
        let mut quiet = false;
        loop {
            for id in self.acks.drain(..) {
                if let Some(i) = (id as u32).checked_sub(n)
                    && (1..=n).contains(&i)
                {
                    acked[i as usize - 1] = true;
                }
            }
            if quiet {
                self.exited();
            }
            let missing: Vec<u32> = expected
                .iter()
                .copied()
                .filter(|&i| !acked[i as usize - 1] && !self.gone.iter().any(|e| e.agent == i))
                .collect();
            let now = Instant::now();
            if missing.is_empty() || now >= deadline {
                return Ok(Control {
                    gone: std::mem::take(&mut self.gone),
                    late: missing,
                });
            }
            quiet = self.wait_slice(step, (deadline - now).min(Duration::from_millis(50)))?;
        }
    }

    /// The agents whose process runs.
    fn running(&self) -> Vec<u32> {
        (1..=self.n as u32)
            .filter(|&i| self.children[i as usize - 1].is_some())
            .collect()
    }

    /// Discards what agent `id`'s previous process published and nobody read.
    fn discard_outputs(&mut self, id: u32) -> Result<(), IpcError> {
        let idx = id as usize - 1;
        while self.telemetry[idx]
            .receive()
            .map_err(iox("receive telemetry"))?
            .is_some()
        {}
        while self.records[idx]
            .receive()
            .map_err(iox("receive record"))?
            .is_some()
        {}
        Ok(())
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
        for c in &mut self.children {
            *c = None;
        }
        // Agents killed here or before leave their nodes behind.
        self.sweep_dead_nodes();
    }
}

impl Drop for Supervisor {
    fn drop(&mut self) {
        if self.children.iter().any(Option::is_some) {
            self.abort();
        }
    }
}

/// VmHWM of process `pid`, KiB (Linux `/proc`), if readable.
fn peak_rss_kib(pid: u32) -> Option<u64> {
    let status = std::fs::read_to_string(format!("/proc/{pid}/status")).ok()?;
    let line = status.lines().find(|l| l.starts_with("VmHWM:"))?;
    line.split_whitespace().nth(1)?.parse().ok()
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
    /// Where the agents load W̄ from (recall, and any agent that restarts).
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
    let summary = run(plan, out, mp, &mut times, &mut |_| {})?;
    Ok((summary, times))
}

/// Runs `plan` with one process per agent, writing the same outputs as
/// [`crate::runner::run_in_process`] into `out`.
pub fn run_multi_process(
    plan: &Plan,
    out: &Path,
    mp: &MultiProcess,
) -> Result<crate::metrics::Summary, RunError> {
    run(plan, out, mp, &mut Vec::new(), &mut |_| {})
}

/// [`run_multi_process`], calling `progress(k)` after every completed step k.
pub fn run_multi_process_with(
    plan: &Plan,
    out: &Path,
    mp: &MultiProcess,
    progress: &mut dyn FnMut(u64),
) -> Result<crate::metrics::Summary, RunError> {
    run(plan, out, mp, &mut Vec::new(), progress)
}

fn run(
    plan: &Plan,
    out: &Path,
    mp: &MultiProcess,
    times: &mut Vec<Duration>,
    progress: &mut dyn FnMut(u64),
) -> Result<crate::metrics::Summary, RunError> {
    let mut recorder = Recorder::create(plan, out)?;
    let mut sup = match Supervisor::new(plan, &mp.ipc) {
        Ok(s) => s,
        Err(e) => return Err(recorder.failed(e.into())),
    };
    let result = drive(plan, out, mp, &mut sup, &mut recorder, times, progress);
    let outcome = match result {
        Ok((k_end, chi0, finals)) => {
            // Every agent has been told to exit; reap them.
            for c in sup.children.iter_mut().flatten() {
                let _ = c.wait();
            }
            for c in &mut sup.children {
                *c = None;
            }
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

/// The supervisor's bookkeeping of faults during a run.
struct Faulting {
    budget: RestartBudget,
    /// Processes started for each agent since it last completed a step (back-off).
    consecutive: Vec<u32>,
    /// Each vehicle's (η, ν) at the current step boundary.
    vehicle: Vec<([f64; 3], [f64; 3])>,
    /// Agents restarted at least once (they save no W̄ of their own).
    restarted: Vec<bool>,
}

/// One agent down at a boundary, until it has rejoined.
struct Down {
    reason: Reason,
    since: Instant,
    attempts: u32,
}

/// Checks that the agents of `gone` can be restarted: else the error that stops the run.
fn check_restartable(
    sup: &mut Supervisor,
    plan: &Plan,
    mp: &MultiProcess,
    step: u64,
    gone: &[Exit],
) -> Result<(), IpcError> {
    if gone.iter().any(|e| !e.restartable()) {
        return Err(sup.first_failure(step, gone.to_vec()));
    }
    for e in gone {
        let why = if mp.trivial_agents {
            Some("trivial agents are not restarted")
        } else if plan.restart_knowledge(e.agent).is_none() {
            Some(
                "it cannot be restarted without --weights DIR (a restarted agent reloads its W-bar)",
            )
        } else {
            None
        };
        if let Some(why) = why {
            return Err(IpcError::Agent {
                agent: e.agent,
                step,
                reason: format!("{}; {why}", e.why),
            });
        }
    }
    Ok(())
}

/// Restarts the agents of `down` at boundary k and brings them back into the lockstep:
/// start (with back-off and within the budget), wait until ready, the leader's and every
/// running agent's estimate for k (PUBLISH), the restarted agents take their observer
/// (JOIN), their estimates for k (PUBLISH). If any agent goes meanwhile, it joins `down`
/// and the round starts over. Returns their `summary.json` entries.
#[allow(clippy::too_many_arguments)]
fn rejoin(
    sup: &mut Supervisor,
    plan: &Plan,
    mp: &MultiProcess,
    launch: &Launch,
    f: &mut Faulting,
    k: u64,
    leader: &Estimate,
    mut down: BTreeMap<u32, Down>,
) -> Result<Vec<RestartRecord>, IpcError> {
    let start_timeout = mp.step_timeout.max(Duration::from_secs(30));
    'round: loop {
        for &id in down.keys() {
            sup.kill(id);
        }
        sup.sweep_dead_nodes();
        let mut delay = Duration::ZERO;
        for (&id, d) in down.iter_mut() {
            d.attempts += 1;
            let c = &mut f.consecutive[id as usize - 1];
            *c += 1;
            let planned = d.reason == Reason::Scheduled && d.attempts == 1;
            if !planned && !f.budget.take(Instant::now()) {
                return Err(IpcError::RestartBudget {
                    agent: id,
                    step: k,
                    max: plan.faults.max_restarts,
                    window_s: plan.faults.restart_window_s,
                });
            }
            delay = delay.max(backoff(*c));
        }
        sup.sleep(k, delay)?;
        // Acknowledgements still queued belong to processes that are gone.
        sup.done
            .try_wait(|_| {})
            .map_err(iox("drain acknowledgements"))?;
        sup.acks.clear();
        for (&id, _) in down.iter() {
            sup.discard_outputs(id)?;
            let (eta, nu) = f.vehicle[id as usize - 1];
            let r = Rejoin {
                step: k,
                eta,
                nu,
                observer: plan.faults.rejoin_observer,
            };
            sup.spawn(launch, id, Some(&r))?;
            f.restarted[id as usize - 1] = true;
        }
        let ids: Vec<u32> = down.keys().copied().collect();
        let ready = sup.control_wait(k, &ids, start_timeout)?;
        let failed = !ready.gone.is_empty() || !ready.late.is_empty();
        check_restartable(sup, plan, mp, k, &ready.gone)?;
        for e in &ready.gone {
            down.entry(e.agent).or_insert(Down {
                reason: Reason::Crashed,
                since: e.at,
                attempts: 0,
            });
        }
        if failed {
            continue 'round;
        }
        send(
            &sup.leader_pub,
            estimate_msg(k, 0, leader),
            "leader estimate",
        )?;
        for cmd in [command::PUBLISH, command::JOIN, command::PUBLISH] {
            sup.acks.clear();
            sup.tick(k, cmd)?;
            let all = sup.running();
            let c = sup.control_wait(k, &all, mp.step_timeout)?;
            if let Some(&late) = c.late.first() {
                return Err(IpcError::Agent {
                    agent: late,
                    step: k,
                    reason: format!(
                        "no acknowledgement of the rejoin within the step timeout of {:.1} s (agents not done: {:?})",
                        mp.step_timeout.as_secs_f64(),
                        c.late
                    ),
                });
            }
            if !c.gone.is_empty() {
                check_restartable(sup, plan, mp, k, &c.gone)?;
                for e in &c.gone {
                    down.entry(e.agent).or_insert(Down {
                        reason: Reason::Crashed,
                        since: e.at,
                        attempts: 0,
                    });
                }
                continue 'round;
            }
        }
        break;
    }
    Ok(down
        .into_iter()
        .map(|(id, d)| {
            let ms = d.since.elapsed().as_secs_f64() * 1e3;
            restart_record(plan, id, k, d.reason, ms, d.attempts)
        })
        .collect())
}

fn drive(
    plan: &Plan,
    out: &Path,
    mp: &MultiProcess,
    sup: &mut Supervisor,
    recorder: &mut Recorder,
    times: &mut Vec<Duration>,
    progress: &mut dyn FnMut(u64),
) -> Result<(u64, Vec6, Vec<FinalAgent>), DriveError> {
    let s = &plan.scenario;
    let n = sup.n;
    let launch = Launch {
        bin: &mp.agent_bin,
        out,
        weights: mp.weights_dir.as_deref(),
        trivial: mp.trivial_agents,
    };
    let everyone: Vec<u32> = (1..=n as u32).collect();
    for &i in &everyone {
        sup.spawn(&launch, i, None)?;
    }
    // Ready, then the initial estimates: control acknowledgements (one each).
    let start_timeout = mp.step_timeout.max(Duration::from_secs(30));
    for phase in 0..2 {
        sup.acks.clear();
        if phase == 1 {
            sup.tick(0, command::PUBLISH)?;
        }
        let c = sup.control_wait(0, &everyone, start_timeout)?;
        if !c.gone.is_empty() {
            return Err(sup.first_failure(0, c.gone).into());
        }
        if let Some(&late) = c.late.first() {
            return Err(IpcError::Agent {
                agent: late,
                step: 0,
                reason: format!(
                    "not ready within {:.0} s (agents not ready: {:?})",
                    start_timeout.as_secs_f64(),
                    c.late
                ),
            }
            .into());
        }
    }
    let mut f = Faulting {
        budget: RestartBudget::new(
            plan.faults.max_restarts,
            Duration::from_secs_f64(plan.faults.restart_window_s),
        ),
        consecutive: vec![0; n],
        vehicle: (1..=n as u32)
            .map(|i| {
                let v = s.vehicle(i).expect("validated");
                (v.eta0, v.nu0)
            })
            .collect(),
        restarted: vec![false; n],
    };
    let schedule = plan.faults.schedule(s.dt_s);
    let a0 = a0_matrix(&s.leader.a0);
    let mut leader = LeaderTrajectory::new(a0, Vec6::from(s.leader.chi0), s.dt_s);
    let mut tel: Vec<Option<Telemetry>> = vec![None; n];
    let mut rec: Vec<Option<Record>> = vec![None; n];
    for k in 0..s.steps() {
        let chi0 = *leader.state();
        let leader_est = Estimate { chi: chi0, a: a0 };
        // Agents that went after finishing the last step, and the planned kills.
        let mut down: BTreeMap<u32, Down> = BTreeMap::new();
        let gone = std::mem::take(&mut sup.gone);
        check_restartable(sup, plan, mp, k, &gone)?;
        for e in gone {
            down.insert(
                e.agent,
                Down {
                    reason: Reason::Crashed,
                    since: e.at,
                    attempts: 0,
                },
            );
        }
        for &id in schedule.get(&k).into_iter().flatten() {
            let since = Instant::now();
            sup.kill(id);
            down.entry(id).or_insert(Down {
                reason: Reason::Scheduled,
                since,
                attempts: 0,
            });
        }
        if !down.is_empty() {
            let records = rejoin(sup, plan, mp, &launch, &mut f, k, &leader_est, down)?;
            recorder.restarted(k, records);
        }
        let started = Instant::now();
        send(
            &sup.leader_pub,
            estimate_msg(k, 0, &leader_est),
            "leader estimate",
        )?;
        sup.tick(k, command::STEP)?;
        loop {
            let waited = sup.wait_until(k, mp.step_timeout, |sup| {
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
                        !(tel[i].is_some_and(|t| t.step == k)
                            && rec[i].is_some_and(|r| r.step == k))
                    })
                    .map(|i| i as u32 + 1)
                    .collect();
                Ok((!missing.is_empty()).then_some(missing))
            })?;
            let Waited::Gone(gone) = waited else { break };
            // Agents died during step k: they redo it from t_k (what they reported of it
            // is dropped), the others carry on; then step k is asked for again (agents
            // that finished it ignore that).
            check_restartable(sup, plan, mp, k, &gone)?;
            let mut down = BTreeMap::new();
            for e in gone {
                tel[e.agent as usize - 1] = None;
                rec[e.agent as usize - 1] = None;
                down.insert(
                    e.agent,
                    Down {
                        reason: Reason::Crashed,
                        since: e.at,
                        attempts: 0,
                    },
                );
            }
            let records = rejoin(sup, plan, mp, &launch, &mut f, k, &leader_est, down)?;
            recorder.restarted(k, records);
            sup.tick(k, command::STEP)?;
        }
        times.push(started.elapsed());
        for i in 0..n {
            let (t, r) = (
                tel[i].take().expect("complete"),
                rec[i].take().expect("complete"),
            );
            f.vehicle[i] = (r.eta_end, r.nu_end);
            f.consecutive[i] = 0;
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
                w_sample: r.w_sample,
            };
            recorder
                .record(i, i as u32 + 1, report, &chi0)
                .map_err(DriveError::Run)?;
        }
        recorder.end_step();
        leader.advance();
        progress(k);
    }
    let k_end = leader.step();
    sup.tick(k_end, command::FINISH)?;
    let mut states: Vec<Option<Vec<f64>>> = vec![None; n];
    let waited = sup.wait_until(k_end, mp.step_timeout.max(Duration::from_secs(30)), |sup| {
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
    if let Waited::Gone(gone) = waited {
        return Err(sup.first_failure(k_end, gone).into());
    }
    // Every agent waits for EXIT now: read its peak memory while it is alive.
    recorder.agent_memory(
        sup.children
            .iter()
            .map(|c| c.as_ref().and_then(|c| peak_rss_kib(c.id())).unwrap_or(0))
            .collect(),
    );
    sup.tick(k_end, command::EXIT)?;
    let spec = LatticeSpec::from(&s.lattice);
    let staging = out.join(STAGING_DIR);
    let mut finals = Vec::with_capacity(n);
    for (idx, st) in states.into_iter().enumerate() {
        let id = idx as u32 + 1;
        let state = st.expect("complete");
        let wbar = if plan.mode == Mode::Recall || f.restarted[idx] {
            plan.knowledge[idx].weights.clone()
        } else if mp.trivial_agents {
            vec![0.0; state.len() - FINAL_STATE_HEAD]
        } else {
            Knowledge::load(&staging, id, &spec)
                .map_err(|e| DriveError::Run(e.into()))?
                .weights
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
    /// The run's output directory (W̄ is written to `OUT/weights.partial/`).
    pub out: PathBuf,
    /// Where W̄ is loaded from (recall, or a restart).
    pub weights_dir: Option<PathBuf>,
    /// Names and isolates the run.
    pub ipc: IpcOptions,
    /// Benchmarks only: take part in the protocol without the dynamics (zero reports).
    pub trivial: bool,
    /// A restarted agent: where and how it joins.
    pub rejoin: Option<Rejoin>,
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

/// An agent process's iceoryx2 ports.
struct Ports {
    /// A subscriber per in-neighbour, in the order of `hears`.
    subs: Vec<Subscriber<Svc, EstimateMsg, ()>>,
    est_pub: Publisher<Svc, EstimateMsg, ()>,
    tick_sub: Subscriber<Svc, Tick, ()>,
    wake: Listener<Svc>,
    done: Notifier<Svc>,
    tel_pub: Publisher<Svc, Telemetry, ()>,
    rec_pub: Publisher<Svc, Record, ()>,
    fin_pub: Publisher<Svc, [f64], ()>,
    _services: Vec<Box<dyn std::any::Any>>,
}

fn open_ports(
    node: &Node<Svc>,
    opts: &IpcOptions,
    id: u32,
    hears: &[(u32, f64)],
    state_len: usize,
) -> Result<Ports, IpcError> {
    let mut keep: Vec<Box<dyn std::any::Any>> = Vec::new();
    let mut subs = Vec::with_capacity(hears.len());
    for &(j, _) in hears {
        let svc = open_pubsub::<EstimateMsg>(node, opts, &format!("node/{j}/estimate"))?;
        subs.push(
            svc.subscriber_builder()
                .buffer_size(BUFFER)
                .create()
                .map_err(iox("estimate subscriber"))?,
        );
        keep.push(Box::new(svc));
    }
    let own = open_pubsub::<EstimateMsg>(node, opts, &format!("node/{id}/estimate"))?;
    let est_pub = own
        .publisher_builder()
        .create()
        .map_err(iox("estimate publisher"))?;
    let tick_svc = open_pubsub::<Tick>(node, opts, "tick")?;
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
    let tel_svc = open_pubsub::<Telemetry>(node, opts, &format!("agent/{id}/telemetry"))?;
    let tel_pub = tel_svc
        .publisher_builder()
        .create()
        .map_err(iox("telemetry publisher"))?;
    let rec_svc = open_pubsub::<Record>(node, opts, &format!("agent/{id}/record"))?;
    let rec_pub = rec_svc
        .publisher_builder()
        .create()
        .map_err(iox("record publisher"))?;
    let fin_svc: SlicePubSub = node
        .service_builder(&opts.name(&format!("agent/{id}/final"))?)
        .publish_subscribe::<[f64]>()
        .open()
        .map_err(open_err("final".into()))?;
    let fin_pub = fin_svc
        .publisher_builder()
        .initial_max_slice_len(state_len)
        .create()
        .map_err(iox("final-state publisher"))?;
    keep.push(Box::new(own));
    keep.push(Box::new(tick_svc));
    keep.push(Box::new(wake_svc));
    keep.push(Box::new(done_svc));
    keep.push(Box::new(tel_svc));
    keep.push(Box::new(rec_svc));
    keep.push(Box::new(fin_svc));
    Ok(Ports {
        subs,
        est_pub,
        tick_sub,
        wake,
        done,
        tel_pub,
        rec_pub,
        fin_pub,
        _services: keep,
    })
}

/// How long an agent keeps trying to open its ports (after a crash, the dead process's
/// ports stay registered until iceoryx2 has cleaned them up).
const OPEN_RETRY: Duration = Duration::from_secs(5);

/// The agent process: opens its ports and serves ticks until EXIT or ABORT.
pub fn run_agent_process(a: &AgentProcess) -> Result<(), AgentProcessError> {
    let (resolved, topology) = Resolved::load(&a.resolved)?;
    let s = &resolved.scenario;
    let id = a.id;
    let n = topology.agents();
    if id == 0 || id > n {
        return Err(RunError::Usage(format!(
            "--id {id} is not an agent of the run (agents are 1..={n})"
        ))
        .into());
    }
    let spec = LatticeSpec::from(&s.lattice);
    let knowledge = match (resolved.mode, &a.rejoin) {
        (Mode::Learn, None) => None,
        _ => {
            let dir = a
                .weights_dir
                .as_deref()
                .ok_or_else(|| RunError::Usage("recall and restarts need --weights DIR".into()))?;
            Some(Knowledge::load(dir, id, &spec).map_err(RunError::from)?)
        }
    };
    let mut agent = match &a.rejoin {
        None => Agent::new(s, id, resolved.mode, knowledge.as_ref()),
        Some(r) => Agent::rejoin(
            s,
            id,
            knowledge.as_ref().expect("loaded above"),
            r.step,
            (Vec3::from(r.eta), Vec3::from(r.nu)),
            Estimate::zero(),
        ),
    };
    let opts = &a.ipc;
    let cfg = opts.config()?;
    let node = NodeBuilder::new()
        .name(&NodeName::new(&format!("shoal-agent-{id}")).map_err(iox("node name"))?)
        .config(&cfg)
        .create::<Svc>()
        .map_err(iox("create the agent node"))?;
    let hears: Vec<(u32, f64)> = topology.in_neighbours(id).to_vec();
    let state_len = FINAL_STATE_HEAD + agent.weights().len();
    let give_up = Instant::now() + OPEN_RETRY;
    let p = loop {
        match open_ports(&node, opts, id, &hears, state_len) {
            Ok(p) => break p,
            Err(e) if Instant::now() >= give_up => return Err(e.into()),
            Err(_) => {
                node.try_cleanup_dead_nodes();
                std::thread::sleep(Duration::from_millis(50));
            }
        }
    };
    let waitset = WaitSetBuilder::new()
        .signal_handling_mode(SignalHandlingMode::Disabled)
        .create::<Svc>()
        .map_err(iox("waitset"))?;
    let _guard = waitset
        .attach_notification(&p.wake)
        .map_err(iox("attach the wake listener"))?;
    let parent = std::os::unix::process::parent_id();
    let mode_code = |m: Mode| match m {
        Mode::Learn => 0,
        Mode::Recall => 1,
    };
    let ack_control = EventId::new(control_ack(n, id));
    // Neighbours' samples by step parity: at most steps k and k + 1 are ever outstanding.
    let mut cache: Vec<[Option<EstimateMsg>; 2]> = vec![[None, None]; hears.len()];
    let mut held: Vec<Estimate> = vec![Estimate::zero(); hears.len()];
    // What this agent published, by step parity (re-sent on PUBLISH).
    let mut sent: [Option<EstimateMsg>; 2] = [None, None];
    let mut joined = a.rejoin.is_none();
    let mut pending: Option<u64> = None;
    let mut trivial_step = a.rejoin.map_or(0, |r| r.step);
    p.done
        .notify_with_custom_event_id(ack_control)
        .map_err(iox("notify ready"))?;
    let mut handled = 0u64;
    let mut ticks = Vec::with_capacity(BUFFER);
    loop {
        // Sleep until woken (or a second passes: then check that the supervisor lives).
        waitset
            .wait_and_process_once_with_timeout(
                |_| CallbackProgression::Stop,
                Duration::from_secs(1),
            )
            .map_err(iox("wait for a tick"))?;
        p.wake.try_wait(|_| {}).map_err(iox("consume wakeups"))?;
        ticks.clear();
        while let Some(t) = p.tick_sub.receive().map_err(iox("receive tick"))? {
            if t.seq > handled {
                ticks.push(*t);
            }
        }
        if ticks.is_empty() && pending.is_none() {
            if std::os::unix::process::parent_id() != parent {
                return Err(AgentProcessError::Aborted);
            }
            continue;
        }
        for t in &ticks {
            handled = t.seq;
            let at = if a.trivial {
                trivial_step
            } else {
                agent.current_step()
            };
            let k = t.step;
            match t.command {
                command::PUBLISH => {
                    if joined {
                        // Its estimate for k, and for k + 1 if it has finished step k
                        // already (a restarted neighbour has missed both).
                        if sent[(k % 2) as usize].is_none_or(|m| m.step != k) {
                            if k != at {
                                return Err(IpcError::Agent {
                                    agent: id,
                                    step: k,
                                    reason: format!(
                                        "asked for its estimate of step {k} at step {at}"
                                    ),
                                }
                                .into());
                            }
                            let e = if a.trivial {
                                Estimate::zero()
                            } else {
                                agent.estimate()
                            };
                            sent[(k % 2) as usize] = Some(estimate_msg(k, id, &e));
                        }
                        for step in [k, k + 1] {
                            if let Some(m) = sent[(step % 2) as usize].filter(|m| m.step == step) {
                                send(&p.est_pub, m, "estimate")?;
                            }
                        }
                    }
                    p.done
                        .notify_with_custom_event_id(ack_control)
                        .map_err(iox("acknowledge"))?;
                }
                command::JOIN => {
                    if let (false, Some(r)) = (joined, &a.rejoin) {
                        // The in-neighbours that are up have re-published their step-k
                        // estimates before this tick; restarting ones have not.
                        for (sub, c) in p.subs.iter().zip(cache.iter_mut()) {
                            while let Some(m) = sub.receive().map_err(iox("receive estimate"))? {
                                c[(m.step % 2) as usize] = Some(*m);
                            }
                        }
                        let up: Vec<Estimate> = cache
                            .iter()
                            .filter_map(|c| c[(k % 2) as usize].filter(|m| m.step == k))
                            .map(|m| estimate_of(&m))
                            .collect();
                        let est = rejoin_estimate(r.observer, up.iter());
                        let kn = knowledge.as_ref().expect("loaded for a rejoin");
                        agent = Agent::rejoin(s, id, kn, k, (agent.eta(), agent.nu()), est);
                        joined = true;
                    }
                    p.done
                        .notify_with_custom_event_id(ack_control)
                        .map_err(iox("acknowledge"))?;
                }
                command::STEP => {
                    if k + 1 == at {
                        // Asked again after a restart elsewhere: done already.
                    } else if k == at && joined {
                        pending = Some(k);
                    } else {
                        return Err(IpcError::Agent {
                            agent: id,
                            step: k,
                            reason: format!("asked for step {k} while at step {at}"),
                        }
                        .into());
                    }
                }
                command::FINISH => {
                    if resolved.mode == Mode::Learn && !a.trivial && a.rejoin.is_none() {
                        let k = agent
                            .knowledge()
                            .ok_or_else(|| crate::runner::no_window_step(s))?;
                        let wdir = a.out.join(STAGING_DIR);
                        std::fs::create_dir_all(&wdir).map_err(|source| RunError::Output {
                            file: wdir.clone(),
                            source,
                        })?;
                        k.save(&wdir).map_err(RunError::from)?;
                    }
                    let state = agent.final_state();
                    let sample = p
                        .fin_pub
                        .loan_slice_uninit(state.len())
                        .map_err(iox("loan the final state"))?;
                    sample
                        .write_from_slice(&state)
                        .send()
                        .map_err(iox("send the final state"))?;
                    // Then stay (and keep the sample alive) until told to exit.
                    p.done.notify().map_err(iox("acknowledge"))?;
                }
                command::EXIT => return Ok(()),
                _ => return Err(AgentProcessError::Aborted),
            }
        }
        let Some(k) = pending else { continue };
        // Step k needs every in-neighbour's estimate for k; one whose process died before
        // this agent read it arrives again when it has restarted.
        let mut complete = true;
        for ((slot, sub), c) in held.iter_mut().zip(&p.subs).zip(cache.iter_mut()) {
            while let Some(m) = sub.receive().map_err(iox("receive estimate"))? {
                c[(m.step % 2) as usize] = Some(*m);
            }
            match c[(k % 2) as usize] {
                Some(m) if m.step == k => *slot = estimate_of(&m),
                _ => complete = false,
            }
        }
        if !complete {
            continue;
        }
        pending = None;
        let neighbours = hears.iter().zip(&held).map(|(&(_, w), e)| (w, e));
        let (r, est) = if a.trivial {
            trivial_step += 1;
            (StepReport::zero(k, k as f64 * s.dt_s), Estimate::zero())
        } else {
            let r = agent
                .step(neighbours)
                .map_err(AgentProcessError::Diverged)?;
            (r, agent.estimate())
        };
        let m = estimate_msg(k + 1, id, &est);
        send(&p.est_pub, m, "estimate")?;
        sent[((k + 1) % 2) as usize] = Some(m);
        send(
            &p.tel_pub,
            Telemetry {
                step: k,
                t_s: r.t_s,
                agent: id,
                mode: mode_code(agent.mode()),
                eta: r.eta.into(),
                nu: r.nu.into(),
                eta_ref: r.eta_ref.into(),
                tau: r.tau.into(),
                w_abs_sum: r.w_abs_sum.into(),
            },
            "telemetry",
        )?;
        send(
            &p.rec_pub,
            Record {
                step: k,
                chi_hat: r.chi_hat.into(),
                alpha: r.alpha.into(),
                nn: r.nn.into(),
                eta_end: agent.eta().into(),
                nu_end: agent.nu().into(),
                w_sample: r.w_sample,
            },
            "record",
        )?;
        p.done.notify().map_err(iox("acknowledge"))?;
    }
}
