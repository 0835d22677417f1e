//! One run on this host ([`HostRun`], decision B17): set up from an admitted plan (its
//! directory with `resolved.toml` and the W̄ files, every iceoryx2 service of the run, the
//! zenoh channels, the relays), then served as the supervisor's messages say, as the
//! supervisor serves its agents on one machine: it starts, wakes, replays to and kills the
//! agents, sends their records and final states up, reports what it refused (decision B22)
//! and adopts the agents of a lost host. When the run ends, or the supervisor goes away, it
//! stops its agents and removes everything of the run.

use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc;
use std::time::{Duration, Instant};

use super::DaemonOptions;
use super::relays::{Channels, DoneRelay, Keepalive, Msg, Relays, channels};
use crate::config::plan::Resolved;
use crate::model::weights::{STAGING_DIR, file_name, write_atomic};
use crate::run::error::BackendError;
use crate::run::hosts::guard::{
    FAKED_END, Guard, Outlet, STILL_ALIVE_TIMEOUT, Tally, count, still_alive,
};
use crate::run::hosts::{HostsError, Keys, zerr};
use crate::run::ipc::children::Children;
use crate::run::ipc::ports::{Nodes, Sizes, SupervisorPorts, send};
use crate::run::ipc::service::{Existing, IpcOptions, iox};
use crate::wire::host::{Down, PlanMsg, Up};
use crate::wire::sealed::Inbox;
use crate::wire::{AgentCommand, Control, phase, record_kind};
use crate::world::modem::Medium;
use crate::world::topology::Topology;

/// How often the daemon looks for agent processes that have gone and sends up the records
/// that have arrived.
const CHECK_EVERY: Duration = Duration::from_millis(25);
/// The longest wait for a message while the run is not linked yet: how soon the daemon sees
/// that every host's subscriber is there.
const LINK_POLL: Duration = Duration::from_millis(5);
/// How long the run's agents have to exit by themselves when it closes, before they are
/// killed.
const STOP_GRACE: Duration = Duration::from_secs(2);

/// One run on this host.
struct HostRun {
    plan: PlanMsg,
    dir: PathBuf,
    ipc: IpcOptions,
    /// The iceoryx2 folders there before the run: it leaves them.
    before: Existing,
    /// This host's index.
    me: usize,
    /// The host index of agent i at i − 1 (a failover changes it).
    host_of: Vec<u32>,
    /// Hosts that are gone: nothing they still send counts.
    lost: Vec<bool>,
    topology: Topology,
    /// This host's agents.
    local: Vec<u32>,
    ports: SupervisorPorts,
    children: Children,
    command: AgentCommand,
    session: zenoh::Session,
    keys: Keys,
    up: Outlet,
    /// What opens what comes down (none in an open run).
    inbox: Option<Arc<Inbox>>,
    /// Faked ends of the supervisor's token.
    faked: u64,
    /// The refusals last reported up.
    reported: Tally,
    /// The relays to the agents on other hosts, and the publishers to those hosts.
    relays: Relays,
    done: Option<DoneRelay>,
    linked: bool,
    /// Dropped after the ports.
    _nodes: Nodes,
}

/// Runs `plan` on this host: sets it up, tells `ready` whether that worked, serves it until
/// it ends, the supervisor goes away or `stop` is set, flags `ending` and removes
/// everything of it.
pub(super) fn run(
    session: &zenoh::Session,
    o: &DaemonOptions,
    plan: PlanMsg,
    stop: &AtomicBool,
    ready: mpsc::Sender<Result<(), String>>,
    ending: &AtomicBool,
) {
    let dir = o.work_dir.join(&plan.run_id);
    let (tx, rx) = mpsc::channel();
    let keys = Keys::new(&plan.run_id);
    let set_up = setup(session, o, plan, &dir, tx, &keys);
    let (mut r, subs) = match set_up {
        Ok(x) => x,
        Err(e) => {
            let _ = std::fs::remove_dir_all(&dir);
            let _ = ready.send(Err(e.to_string()));
            return;
        }
    };
    let _ = ready.send(Ok(()));
    let outcome = r.serve(&rx, stop);
    match &outcome {
        Ok(true) => eprintln!("shoal-host: run {} ended", r.plan.run_id),
        Ok(false) => eprintln!(
            "shoal-host: run {}: the supervisor is gone; its agents here were stopped",
            r.plan.run_id
        ),
        Err(e) => {
            eprintln!("shoal-host: run {}: {e}", r.plan.run_id);
            let _ = r.up.put(Up::Failed(e.to_string()).to_bytes());
        }
    }
    ending.store(true, Ordering::SeqCst);
    drop(subs);
    r.close();
}

/// Everything of run `plan` on this host, in `dir`, before any agent starts; what comes
/// down goes to `tx`.
fn setup(
    session: &zenoh::Session,
    o: &DaemonOptions,
    plan: PlanMsg,
    dir: &Path,
    tx: mpsc::Sender<Msg>,
    keys: &Keys,
) -> Result<(HostRun, Keepalive), HostsError> {
    let me = plan
        .hosts
        .iter()
        .position(|h| *h == plan.host)
        .ok_or_else(|| HostsError::Setup(format!("host {} is not in the plan", plan.host)))?;
    let (resolved, weights) = write_run_dir(dir, &plan)?;
    let (topology, shared) = load_topology(&resolved, &plan)?;
    let ipc = IpcOptions {
        run_id: plan.run_id.clone(),
        prefix: o.iox_prefix.clone(),
        root: o.iox_root.clone(),
    };
    let sizes = Sizes::new(plan.window);
    // What the run must leave: looked at before it makes anything under the root.
    let before = ipc.existing();
    let (children, nodes, ports) = create_services(o, &ipc, (&topology, shared), sizes)?;
    let local: Vec<u32> = (1..=topology.agents())
        .filter(|&i| plan.host_of[i as usize - 1] as usize == me)
        .collect();
    let guard = Guard::new(o.key.as_ref(), &plan.nonce, &plan.run_id, plan.encrypt);
    let Channels {
        up,
        downs,
        inbox,
        keepalive,
    } = channels(session, keys, &plan, me, &tx, &guard)?;
    let mut relays = Relays::new(&ipc, me, sizes, downs, &guard);
    relays.start_for(&topology, &plan.host_of, |_| true)?;
    let done = DoneRelay::start(&ipc, tx)?;
    let command = agent_command(o, &plan, dir, resolved, weights);
    let (host_of, lost) = (plan.host_of.clone(), vec![false; plan.hosts.len()]);
    Ok((
        HostRun {
            plan,
            dir: dir.to_path_buf(),
            before,
            ipc,
            me,
            host_of,
            lost,
            topology,
            local,
            ports,
            children,
            command,
            session: session.clone(),
            keys: keys.clone(),
            up,
            inbox,
            faked: 0,
            reported: Tally::new(),
            relays,
            done: Some(done),
            linked: false,
            _nodes: nodes,
        },
        keepalive,
    ))
}

/// The run's directory on this host: `resolved.toml` and the W̄ files of the plan; returns
/// their paths (no W̄: `None`).
fn write_run_dir(dir: &Path, plan: &PlanMsg) -> Result<(PathBuf, Option<PathBuf>), HostsError> {
    let setup_err = |what: &str, e: std::io::Error| HostsError::Setup(format!("{what}: {e}"));
    std::fs::create_dir_all(dir).map_err(|e| setup_err(&dir.display().to_string(), e))?;
    let resolved = dir.join("resolved.toml");
    std::fs::write(&resolved, &plan.resolved)
        .map_err(|e| setup_err(&resolved.display().to_string(), e))?;
    let weights = (!plan.weights.is_empty()).then(|| dir.join("weights"));
    if let Some(w) = &weights {
        std::fs::create_dir_all(w).map_err(|e| setup_err(&w.display().to_string(), e))?;
        for (agent, bytes) in &plan.weights {
            write_atomic(&w.join(file_name(*agent)), bytes)
                .map_err(|e| setup_err(&w.display().to_string(), e))?;
        }
    }
    Ok((resolved, weights))
}

/// The run's topology, from its `resolved.toml`, if `plan` places every agent of it, and
/// whether its vehicles share one medium (the host then makes every agent's medium service).
fn load_topology(resolved: &Path, plan: &PlanMsg) -> Result<(Topology, bool), HostsError> {
    let (r, topology) = Resolved::load(resolved).map_err(|e| HostsError::Setup(e.to_string()))?;
    let shared = r.scenario.channel.modem.medium() == Medium::Shared;
    // (Resolved::load checked the scenario, topology and size before anything starts: the
    // plan came from outside this process.)
    let n = topology.agents();
    if plan.host_of.len() != n as usize {
        return Err(HostsError::Setup(format!(
            "the plan places {} agents, the topology has {n}",
            plan.host_of.len()
        )));
    }
    Ok((topology, shared))
}

/// The run's iceoryx2 side on this host: the agents' processes (none started yet), the
/// daemon's nodes and every service of the run (with `shared`, the medium's too), created
/// with these buffer sizes.
fn create_services(
    o: &DaemonOptions,
    ipc: &IpcOptions,
    (topology, shared): (&Topology, bool),
    sizes: Sizes,
) -> Result<(Children, Nodes, SupervisorPorts), HostsError> {
    let ipc_err = |e: BackendError| HostsError::Setup(e.to_string());
    let mut children = Children::new(
        o.agent_bin.clone(),
        Vec::new(),
        topology.agents() as usize,
        ipc.config().map_err(ipc_err)?,
        ipc.wake_config().map_err(ipc_err)?,
    );
    children.sweep_dead_nodes();
    let nodes = Nodes::create(ipc, "shoal-host", false).map_err(ipc_err)?;
    let ports = SupervisorPorts::create(&nodes, ipc, topology, sizes, shared).map_err(ipc_err)?;
    Ok((children, nodes, ports))
}

/// The command line of the run's agents (id, incarnation and rejoin filled in at each
/// spawn).
fn agent_command(
    o: &DaemonOptions,
    plan: &PlanMsg,
    dir: &Path,
    resolved: PathBuf,
    weights: Option<PathBuf>,
) -> AgentCommand {
    AgentCommand {
        id: 0,
        resolved,
        out: dir.to_path_buf(),
        weights,
        run_id: plan.run_id.clone(),
        iox_prefix: o.iox_prefix.clone(),
        iox_root: o.iox_root.clone(),
        trivial: plan.trivial,
        incarnation: 0,
        window: plan.window,
        rejoin: None,
    }
}

impl HostRun {
    fn up(&self, u: &Up) -> Result<(), HostsError> {
        self.up
            .put(u.to_bytes())
            .map_err(zerr("send to the supervisor"))
    }

    /// What this host refused so far.
    fn tally(&self) -> Tally {
        let mut t = Tally::new();
        if let Some(i) = &self.inbox {
            count(&mut t, i);
        }
        if self.faked > 0 {
            t.insert((self.keys.supervisor_alive(), FAKED_END.into()), self.faked);
        }
        t
    }

    /// Reports what this host refused to the supervisor, if it changed.
    fn report_rejected(&mut self) -> Result<(), HostsError> {
        let t = self.tally();
        if t != self.reported {
            let list = t
                .iter()
                .map(|((k, why), n)| (k.clone(), why.clone(), *n))
                .collect();
            self.up(&Up::Rejected(list))?;
            self.reported = t;
        }
        Ok(())
    }

    /// Runs until the supervisor ends the run (`true`) or goes away (`false`).
    fn serve(&mut self, rx: &mpsc::Receiver<Msg>, stop: &AtomicBool) -> Result<bool, HostsError> {
        let mut checked = Instant::now();
        loop {
            if stop.load(Ordering::SeqCst) {
                return Ok(false);
            }
            if !self.linked {
                let all = std::iter::once(&self.up)
                    .chain(self.relays.downs())
                    .all(Outlet::matching);
                if all {
                    self.linked = true;
                    self.up(&Up::Linked)?;
                }
            }
            let slice = if self.linked { CHECK_EVERY } else { LINK_POLL };
            let mut next = rx.recv_timeout(slice).ok();
            while let Some(m) = next {
                match m {
                    Msg::Down(d) if matches!(*d, Down::End) => return Ok(true),
                    Msg::Down(d) => self.handle(*d)?,
                    Msg::Done => self.forward_records()?,
                    Msg::Bad(e) => {
                        return Err(HostsError::Setup(format!("a message to this host: {e}")));
                    }
                    Msg::SupervisorGone => {
                        let key = self.keys.supervisor_alive();
                        if !still_alive(&self.session, &key, STILL_ALIVE_TIMEOUT) {
                            return Ok(false);
                        }
                        // Another session's token of that name ended.
                        self.faked += 1;
                    }
                }
                next = rx.try_recv().ok();
            }
            if checked.elapsed() >= CHECK_EVERY {
                // Records also go up without a `done`: a restart's rejoin value waits for
                // its in-neighbours' records of its boundary, and a failover starts from
                // the last boundary the supervisor has.
                checked = Instant::now();
                let gone = self.children.exited();
                self.forward_records()?;
                self.report_rejected()?;
                if !gone.is_empty() {
                    for g in gone {
                        self.up(&Up::Exited {
                            agent: g.agent,
                            exit: g.exit,
                        })?;
                    }
                }
            }
        }
    }

    fn handle(&mut self, d: Down) -> Result<(), HostsError> {
        let ipc = |e: BackendError| HostsError::Setup(e.to_string());
        match d {
            Down::Control(c) => {
                send(&self.ports.control, c, "control").map_err(ipc)?;
                for &i in &self.local {
                    self.ports.wake[i as usize - 1]
                        .notify()
                        .map_err(iox("wake an agent"))
                        .map_err(ipc)?;
                }
            }
            Down::Leader(m) => send(&self.ports.leader, m, "leader estimate").map_err(ipc)?,
            Down::Replay { to, m } => {
                let p = self
                    .ports
                    .replay
                    .get(to as usize - 1)
                    .ok_or_else(|| bad(to))?;
                send(p, m, "replayed estimate").map_err(ipc)?;
            }
            Down::Wake(id) => self.wake(id)?,
            Down::Medium { to, fates } => {
                // (Fates come only in a run on the shared medium, whose services this host
                // made.)
                let p = self
                    .ports
                    .medium
                    .get(to as usize - 1)
                    .ok_or_else(|| bad(to))?;
                for f in fates {
                    send(p, f, "medium fate").map_err(ipc)?;
                }
                self.wake(to)?;
            }
            Down::Spawn {
                id,
                incarnation,
                rejoin,
            } => {
                if !self.local.contains(&id) {
                    return Err(bad(id));
                }
                let cmd = AgentCommand {
                    id,
                    incarnation,
                    rejoin,
                    ..self.command.clone()
                };
                self.children.spawn(&cmd).map_err(ipc)?;
            }
            Down::Kill(id) => {
                if self.local.contains(&id) {
                    self.forward_records()?;
                    self.children.kill(id);
                }
            }
            Down::Sweep => self.children.sweep_if_any_went(),
            Down::StopAll { grace_ms } => {
                self.children.stop_all(Duration::from_millis(grace_ms));
                self.report_rejected()?;
                self.up(&Up::Stopped)?;
            }
            Down::Marker(seq) => {
                self.forward_records()?;
                self.up(&Up::MarkerDone(seq))?;
            }
            Down::Estimates { from, .. } if self.lost.get(from as usize) != Some(&false) => {}
            Down::Estimates { to, list, .. } => {
                let p = self
                    .ports
                    .replay
                    .get(to as usize - 1)
                    .ok_or_else(|| bad(to))?;
                for m in list {
                    send(p, m, "relayed estimate").map_err(ipc)?;
                }
                self.wake(to)?;
            }
            Down::End => {}
            Down::Adopt {
                lost,
                host_of,
                weights,
            } => self.adopt(lost, host_of, weights)?,
        }
        Ok(())
    }

    /// Host `lost` is gone: the agents are where `host_of` says from now on. Relays to an
    /// agent now here stop, relays to an agent that moved follow it, and the agents that
    /// came here get relays to their out-neighbours elsewhere; their W̄ files are written.
    fn adopt(
        &mut self,
        lost: u32,
        host_of: Vec<u32>,
        weights: Vec<(u32, Vec<u8>)>,
    ) -> Result<(), HostsError> {
        let n = self.host_of.len();
        if host_of.len() != n || lost as usize >= self.lost.len() {
            return Err(HostsError::Setup(format!(
                "a failover placing {} agents after host {lost} of {} (the run has {n} agents)",
                host_of.len(),
                self.lost.len()
            )));
        }
        let me = self.me as u32;
        self.lost[lost as usize] = true;
        if !weights.is_empty() {
            let w = self.dir.join("weights");
            let err = |e: std::io::Error| HostsError::Setup(format!("{}: {e}", w.display()));
            std::fs::create_dir_all(&w).map_err(err)?;
            for (agent, bytes) in &weights {
                write_atomic(&w.join(file_name(*agent)), bytes).map_err(err)?;
            }
            self.command.weights = Some(w);
        }
        let old = std::mem::replace(&mut self.host_of, host_of);
        self.relays.follow(&self.host_of, &self.ports.wake);
        // The agents that came here: relays to their out-neighbours elsewhere.
        self.relays
            .start_for(&self.topology, &self.host_of, |j| old[j as usize - 1] != me)?;
        self.local = (1..=n as u32)
            .filter(|&i| self.host_of[i as usize - 1] == me)
            .collect();
        Ok(())
    }

    fn wake(&self, id: u32) -> Result<(), HostsError> {
        self.ports
            .wake
            .get(id as usize - 1)
            .ok_or_else(|| bad(id))?
            .notify()
            .map_err(iox("wake an agent"))
            .map_err(|e| HostsError::Setup(e.to_string()))?;
        Ok(())
    }

    /// Sends the supervisor every record that has arrived, an agent's final state before
    /// the records that hold its FINISHED signal.
    fn forward_records(&mut self) -> Result<(), HostsError> {
        let mut batch = Vec::new();
        for k in 0..self.local.len() {
            let i = self.local[k];
            loop {
                let r = self.ports.records[i as usize - 1]
                    .receive()
                    .map_err(iox("receive a record"))
                    .map_err(|e| HostsError::Setup(e.to_string()))?;
                let Some(r) = r else { break };
                let r = *r;
                if r.kind == record_kind::FINISHED {
                    if !batch.is_empty() {
                        self.up(&Up::Records(std::mem::take(&mut batch)))?;
                    }
                    self.send_final(i)?;
                }
                batch.push((i, r));
            }
        }
        if !batch.is_empty() {
            self.up(&Up::Records(batch))?;
        }
        Ok(())
    }

    fn send_final(&self, i: u32) -> Result<(), HostsError> {
        let mut state = None;
        while let Some(f) = self.ports.finals[i as usize - 1]
            .receive()
            .map_err(iox("receive a final state"))
            .map_err(|e| HostsError::Setup(e.to_string()))?
        {
            state = Some(f.payload().to_vec());
        }
        let Some(state) = state else {
            return Ok(());
        };
        let staged = self.dir.join(STAGING_DIR).join(file_name(i));
        let wbar = std::fs::read(&staged).ok();
        self.up(&Up::Final {
            agent: i,
            state,
            peak_rss_kib: self.children.peak_rss_kib(i),
            wbar,
        })
    }

    /// Stops everything of the run and removes what it left.
    fn close(mut self) {
        if self.children.any() {
            let c = Control {
                seq: u64::MAX,
                frontier: 0,
                phase: phase::ABORT,
                _pad: 0,
            };
            let _ = send(&self.ports.control, c, "control");
            for &i in &self.local {
                let _ = self.ports.wake[i as usize - 1].notify();
            }
        }
        self.children.stop_all(STOP_GRACE);
        self.relays.end(&self.ports.wake);
        if let Some(d) = self.done.take() {
            d.end();
        }
        let (ipc, dir, before) = (self.ipc.clone(), self.dir.clone(), self.before);
        let up = self.up.clone();
        drop(self);
        let _ = ipc.remove_isolated_leftovers(before);
        let _ = std::fs::remove_dir_all(dir);
        let _ = up.put(Up::Ended.to_bytes());
    }
}

fn bad(agent: u32) -> HostsError {
    HostsError::Setup(format!("agent {agent} is not an agent of this host"))
}
