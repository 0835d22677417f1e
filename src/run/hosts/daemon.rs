//! The host daemon (`shoal-host`): serves one run after another on this machine. For a run
//! it accepts a plan sealed under its key and made for it ([`Admission`]), writes the run's
//! `resolved.toml` and W̄ files into a directory of its own, creates the run's iceoryx2 services under its own prefix and
//! root, and then does towards its agents what the supervisor does on one machine (it starts,
//! wakes, replays to and kills them, takes their records and final states), as the
//! supervisor's messages say; it relays its agents' estimates to the agents on other hosts
//! that hear them ([`super`] module docs). When the supervisor goes away (its liveliness
//! token vanishes) it stops the run's agents. A run ends with nothing of it left: no agent,
//! no iceoryx2 resource, no file.

use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};
use std::sync::mpsc;
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use iceoryx2::port::listener::ListenerWaitError;
use zenoh::Wait;
use zenoh::qos::{CongestionControl, Priority};
use zenoh::sample::SampleKind;

use super::guard::{FAKED_END, Guard, Outlet, Tally, count, receive, still_alive};
use super::{
    HostsError, Keys, check_endpoint, hello_key, plan_key, valid_name, zenoh_config, zerr,
};
use crate::config::plan::Resolved;
use crate::model::weights::{STAGING_DIR, file_name, write_atomic};
use crate::run::error::BackendError;
use crate::run::ipc::children::Children;
use crate::run::ipc::ports::{DonePort, Nodes, RelayPorts, Sizes, SupervisorPorts, send};
use crate::run::ipc::service::{Existing, IpcOptions, iox};
use crate::run::signals::stop_requested;
use crate::wire::host::{Down, Hello, PlanMsg, PlanReply, Up};
use crate::wire::sealed::{self, Inbox, Key, Origin, random};
use crate::wire::{AgentCommand, Control, EstimateMsg, phase, record_kind};
use crate::world::topology::Topology;

/// How a daemon serves.
#[derive(Debug, Clone)]
pub struct DaemonOptions {
    /// Where it listens (a zenoh endpoint).
    pub listen: String,
    /// The key of the runs it serves: plans and every message sealed under it.
    pub key: Option<Key>,
    /// With a key: authenticate zenoh's links with it (on unless `--no-link-auth`).
    pub link_auth: bool,
    /// iceoryx2 prefix of its runs' services.
    pub iox_prefix: Option<String>,
    /// iceoryx2 root of its runs' services.
    pub iox_root: Option<PathBuf>,
    /// The `agent` binary.
    pub agent_bin: PathBuf,
    /// A zenoh configuration file to start from.
    pub zenoh_config: Option<PathBuf>,
    /// The lease of its zenoh links.
    pub lease: Duration,
    /// Where its runs' directories go.
    pub work_dir: PathBuf,
}

impl DaemonOptions {
    /// Checks what can be checked before the daemon listens, the endpoint's form and the
    /// agent binary (a daemon that could not start its agents would fail every run), and
    /// makes the work directory.
    pub fn prepare(&self) -> Result<(), HostsError> {
        check_endpoint(&self.listen).map_err(|message| HostsError::Option {
            option: "--listen",
            value: self.listen.clone(),
            message,
        })?;
        let ipc = IpcOptions {
            run_id: String::new(),
            prefix: self.iox_prefix.clone(),
            root: self.iox_root.clone(),
        };
        if let Err(message) = ipc.check() {
            return Err(HostsError::Option {
                option: "--iox-root",
                value: self
                    .iox_root
                    .as_ref()
                    .map_or_else(|| "(iceoryx2's)".into(), |r| r.display().to_string()),
                message,
            });
        }
        if !self.agent_bin.is_file() {
            return Err(HostsError::Option {
                option: "--agent-bin",
                value: self.agent_bin.display().to_string(),
                message: "no such file: put the `agent` binary beside shoal-host (a workspace build does), or name it".into(),
            });
        }
        std::fs::create_dir_all(&self.work_dir).map_err(|e| HostsError::Option {
            option: "--work-dir",
            value: self.work_dir.display().to_string(),
            message: format!("cannot make it: {e}"),
        })
    }
}

/// What the daemon's threads tell its run loop.
enum Msg {
    /// A message from the supervisor or another host.
    Down(Box<Down>),
    /// A message that could not be read.
    Bad(String),
    /// An agent notified `done`.
    Done,
    /// The supervisor's token went away.
    SupervisorGone,
}

/// Serves runs until SIGINT or SIGTERM.
pub fn serve(o: &DaemonOptions) -> Result<(), HostsError> {
    o.prepare()?;
    crate::run::signals::catch_termination_signals();
    // Before it listens: what a daemon before this one left (it was killed, or its
    // machine went down); with an --iox-prefix of its own nothing else has these.
    let earlier = IpcOptions {
        run_id: "earlier".into(),
        prefix: o.iox_prefix.clone(),
        root: o.iox_root.clone(),
    };
    let _ = earlier.remove_isolated_leftovers(earlier.existing());
    let gate = o
        .key
        .as_ref()
        .filter(|_| o.link_auth)
        .map(|k| (k, Some(o.work_dir.as_path())));
    let cfg = zenoh_config(
        o.zenoh_config.as_deref(),
        std::slice::from_ref(&o.listen),
        &[],
        o.lease,
        gate,
    )?;
    let session = zenoh::open(cfg)
        .wait()
        .map_err(zerr("open a session (is the --listen endpoint free?)"))?;
    let zid = session.zid().to_string();
    let admission = Arc::new(Admission::new(&zid));
    let hk = hello_key(&zid);
    let (ad, listen, key) = (admission.clone(), o.listen.clone(), o.key.clone());
    let _hello = session
        .declare_queryable(hk.clone())
        .callback(move |q| {
            let query = q
                .payload()
                .and_then(|p| <[u8; 16]>::try_from(&p.to_bytes()[..]).ok())
                .unwrap_or_default();
            let hello = Hello {
                listen: listen.clone(),
                version: env!("CARGO_PKG_VERSION").into(),
                keyed: key.is_some(),
                challenge: ad.challenge(),
                query,
            };
            let _ = q
                .reply(hk.as_str(), greeting(key.as_ref(), &hk, &hello))
                .wait();
        })
        .wait()
        .map_err(zerr("declare the greeting"))?;
    let (qtx, qrx) = mpsc::channel();
    let _plans = session
        .declare_queryable(plan_key(&zid))
        .callback(move |q| {
            let _ = qtx.send(q);
        })
        .wait()
        .map_err(zerr("declare the plan queryable"))?;
    eprintln!("shoal-host: listening on {} (zenoh id {zid})", o.listen);
    let mut current: Option<(String, Arc<AtomicBool>, JoinHandle<()>)> = None;
    // Set by a run thread once its run is over and it only cleans up.
    let ending = Arc::new(AtomicBool::new(false));
    loop {
        if let Some(signal) = stop_requested() {
            eprintln!("shoal-host: stopped by {signal}");
            if let Some((_, stop, t)) = current.take() {
                stop.store(true, Ordering::SeqCst);
                let _ = t.join();
            }
            return Ok(());
        }
        if current.as_ref().is_some_and(|(_, _, t)| t.is_finished()) {
            let _ = current.take().map(|(_, _, t)| t.join());
        }
        let Ok(q) = qrx.recv_timeout(Duration::from_millis(100)) else {
            continue;
        };
        let bytes = q
            .payload()
            .map(|p| p.to_bytes().into_owned())
            .unwrap_or_default();
        // The run before may still be cleaning up: the next one waits for that.
        if ending.load(Ordering::SeqCst)
            && let Some((_, _, t)) = current.take()
        {
            let _ = t.join();
        }
        let busy = current.as_ref().map(|c| c.0.clone());
        let (accepted, reply_sealer) = admission.admit(o, &bytes, busy.as_deref());
        let answer = match accepted {
            Err(why) => {
                eprintln!("shoal-host: refused a run: {why}");
                PlanReply::Refused(why)
            }
            Ok(plan) => {
                let (rtx, rrx) = mpsc::channel();
                let stop = Arc::new(AtomicBool::new(false));
                let (s, o2, st) = (session.clone(), o.clone(), stop.clone());
                let run_id = plan.run_id.clone();
                ending.store(false, Ordering::SeqCst);
                let end = ending.clone();
                let t = std::thread::spawn(move || run(&s, &o2, plan, &st, rtx, &end));
                match rrx.recv() {
                    Ok(Ok(())) => {
                        eprintln!("shoal-host: run {run_id} accepted");
                        current = Some((run_id, stop, t));
                        PlanReply::Accepted
                    }
                    other => {
                        let why = match other {
                            Ok(Err(w)) => w,
                            _ => why_dead(),
                        };
                        let _ = t.join();
                        eprintln!("shoal-host: run {run_id} refused: {why}");
                        PlanReply::Refused(why)
                    }
                }
            }
        };
        let reply = match reply_sealer {
            Some(sealer) => sealer.seal(&admission.key_expr, &answer.to_bytes()),
            None => answer.to_bytes(),
        };
        let _ = q.reply(q.key_expr().clone(), reply).wait();
    }
}

/// What a daemon lets in: a plan sealed under its key for its plan key expression, made for
/// it, with its current challenge, which it then replaces (so that a plan is run once).
pub struct Admission {
    zid: String,
    key_expr: String,
    challenge: std::sync::Mutex<[u8; 16]>,
}

impl Admission {
    /// The admission of the daemon with zenoh id `zid`, with a fresh challenge.
    pub fn new(zid: &str) -> Self {
        Self {
            zid: zid.to_string(),
            key_expr: plan_key(zid),
            challenge: std::sync::Mutex::new(random()),
        }
    }

    /// The challenge a plan must carry now.
    pub fn challenge(&self) -> [u8; 16] {
        *self.challenge.lock().expect("the challenge")
    }

    /// The plan in `bytes` if this daemon (`o`, busy with run `busy`) may run it, or why
    /// not; and the stream that seals the answer, if the plan opened under the daemon's key.
    pub fn admit(
        &self,
        o: &DaemonOptions,
        bytes: &[u8],
        busy: Option<&str>,
    ) -> (Result<PlanMsg, String>, Option<Arc<sealed::Sealer>>) {
        let plan = match open_plan(o, &self.zid, bytes) {
            Ok(plan) => plan,
            Err(why) => return (Err(why), None),
        };
        let challenge = std::mem::replace(
            &mut *self.challenge.lock().expect("the challenge"),
            random(),
        );
        let me = plan.hosts.iter().position(|h| *h == plan.host).unwrap_or(0);
        let sealer = Guard::new(o.key.as_ref(), &plan.nonce, &plan.run_id, plan.encrypt)
            .sealer(me as u32 + 1, u32::MAX);
        (accept(o, &self.zid, &challenge, plan, busy), sealer)
    }
}

/// The greeting's bytes: sealed under `key`'s plan key for `key_expr` if there is one.
fn greeting(key: Option<&Key>, key_expr: &str, hello: &Hello) -> Vec<u8> {
    match key {
        None => hello.to_bytes(),
        Some(k) => {
            let origin = Origin {
                sender: u32::MAX,
                stream: u32::from_le_bytes(random()),
                seq: u64::from_le_bytes(random()),
            };
            sealed::seal(&k.plan_key(), key_expr, origin, false, &hello.to_bytes())
        }
    }
}

/// The plan in `bytes`: opened under this daemon's key (its plan key, for this daemon's
/// plan key expression), or read as it is without one.
fn open_plan(o: &DaemonOptions, zid: &str, bytes: &[u8]) -> Result<PlanMsg, String> {
    let body = match &o.key {
        Some(k) => sealed::open(&k.plan_key(), &plan_key(zid), bytes)
            .map_err(|why| {
                format!(
                    "the plan is not sealed with this host's key (its --key-file; {why}); give the supervisor --key-file with the same key"
                )
            })?
            .body,
        None if sealed::body_unverified(bytes).is_some() || bytes.starts_with(&sealed::MAGIC) => {
            return Err(
                "the plan is sealed under a key file and this host has none (start it with --key-file)"
                    .into(),
            );
        }
        None => bytes.to_vec(),
    };
    PlanMsg::from_bytes(&body).map_err(|e| e.to_string())
}

fn why_dead() -> String {
    "the daemon's run thread ended before it was ready".into()
}

/// `plan` if this daemon may run it now: made for this daemon (its zenoh id and `--listen`)
/// with its current challenge (so never run before: a replayed plan is refused), not
/// expired (with a key), the daemon not busy, and names fit for zenoh keys.
fn accept(
    o: &DaemonOptions,
    zid: &str,
    challenge: &[u8; 16],
    plan: PlanMsg,
    busy: Option<&str>,
) -> Result<PlanMsg, String> {
    if plan.daemon != zid || plan.listen != o.listen {
        return Err(format!(
            "the plan is for the daemon {} at {}, this is {zid} at {} (a plan replayed to another daemon?)",
            plan.daemon, plan.listen, o.listen
        ));
    }
    if plan.challenge != *challenge {
        return Err(
            "the plan does not carry this daemon's current challenge: it was run already (a replayed plan) or it is stale (another run started since the supervisor's greeting); start the run again"
                .into(),
        );
    }
    if o.key.is_some() {
        let now = super::remote::unix_ms();
        let lifetime = super::remote::PLAN_LIFETIME.as_millis() as u64;
        if now > plan.expires_unix_ms {
            return Err(format!(
                "the plan expired {:.1} s ago (a plan is valid for {} s; is this host's clock behind the supervisor's?)",
                (now - plan.expires_unix_ms) as f64 / 1e3,
                lifetime / 1000
            ));
        }
        if plan.expires_unix_ms - now > 2 * lifetime {
            return Err(format!(
                "the plan expires in {:.0} s, more than a plan's {} s (is the supervisor's clock ahead of this host's?)",
                (plan.expires_unix_ms - now) as f64 / 1e3,
                lifetime / 1000
            ));
        }
    }
    if let Some(run) = busy {
        return Err(format!("this host is busy with run {run}"));
    }
    if !valid_name(&plan.run_id) || !valid_name(&plan.host) {
        return Err(format!(
            "run id {:?} or host name {:?} cannot name zenoh keys",
            plan.run_id, plan.host
        ));
    }
    Ok(plan)
}

/// A relay thread: agent `to`'s estimates from its in-neighbours `from` on this host, to
/// the host `target` holds (which a failover changes).
struct Relay {
    to: u32,
    target: Arc<AtomicUsize>,
    stop: Arc<AtomicBool>,
    thread: JoinHandle<()>,
}

/// The publishers to the other hosts, by host index (`None`: this host), unsealed: each
/// relay seals with a stream of its own ([`Outlet::with_sealer`]).
type Downs = Arc<Vec<Option<Outlet>>>;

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
    sizes: Sizes,
    /// This host's agents.
    local: Vec<u32>,
    ports: SupervisorPorts,
    children: Children,
    command: AgentCommand,
    session: zenoh::Session,
    keys: Keys,
    guard: Guard,
    /// The streams of the relays: each new relay takes the next.
    streams: u32,
    up: Outlet,
    downs: Downs,
    /// What opens what comes down (none in an open run).
    inbox: Option<Arc<Inbox>>,
    /// Faked ends of the supervisor's token.
    faked: u64,
    /// The refusals last reported up.
    reported: Tally,
    relays: Vec<Relay>,
    done_stop: Arc<AtomicBool>,
    done_thread: Option<JoinHandle<()>>,
    linked: bool,
    /// Dropped after the ports.
    _nodes: Nodes,
}

fn run(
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

type Keepalive = (
    zenoh::pubsub::Subscriber<()>,
    zenoh::liveliness::LivelinessToken,
    zenoh::pubsub::Subscriber<()>,
);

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
    let (_, topology) = Resolved::load(&resolved).map_err(|e| HostsError::Setup(e.to_string()))?;
    // (Resolved::load checked the scenario, topology and size before anything starts: the
    // plan came from outside this process.)
    let n = topology.agents();
    if plan.host_of.len() != n as usize {
        return Err(HostsError::Setup(format!(
            "the plan places {} agents, the topology has {n}",
            plan.host_of.len()
        )));
    }
    let ipc = IpcOptions {
        run_id: plan.run_id.clone(),
        prefix: o.iox_prefix.clone(),
        root: o.iox_root.clone(),
    };
    let ipc_err = |e: BackendError| HostsError::Setup(e.to_string());
    let mut children = Children::new(
        o.agent_bin.clone(),
        Vec::new(),
        n as usize,
        ipc.config().map_err(ipc_err)?,
        ipc.wake_config().map_err(ipc_err)?,
    );
    children.sweep_dead_nodes();
    let nodes = Nodes::create(&ipc, "shoal-host", false).map_err(ipc_err)?;
    let sizes = Sizes::new(plan.window);
    let ports = SupervisorPorts::create(&nodes, &ipc, &topology, sizes).map_err(ipc_err)?;
    let local: Vec<u32> = (1..=n)
        .filter(|&i| plan.host_of[i as usize - 1] as usize == me)
        .collect();
    let guard = Guard::new(o.key.as_ref(), &plan.nonce, &plan.run_id, plan.encrypt);
    let Channels {
        up,
        downs,
        inbox,
        keepalive: (sub, token, watch),
    } = channels(session, keys, &plan, me, &tx, &guard)?;
    let mut streams = 0;
    let relays = start_relays(
        &ipc,
        &plan,
        &topology,
        me,
        sizes,
        &downs,
        &guard,
        &mut streams,
    )?;
    let done_stop = Arc::new(AtomicBool::new(false));
    let done_thread = start_done_relay(&ipc, done_stop.clone(), tx)?;
    let command = AgentCommand {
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
    };
    let (host_of, lost) = (plan.host_of.clone(), vec![false; plan.hosts.len()]);
    Ok((
        HostRun {
            plan,
            dir: dir.to_path_buf(),
            before: ipc.existing(),
            ipc,
            me,
            host_of,
            lost,
            topology,
            sizes,
            local,
            ports,
            children,
            command,
            session: session.clone(),
            keys: keys.clone(),
            guard,
            streams,
            up,
            downs,
            inbox,
            faked: 0,
            reported: Tally::new(),
            relays,
            done_stop,
            done_thread: Some(done_thread),
            linked: false,
            _nodes: nodes,
        },
        (sub, token, watch),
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

/// What [`channels`] declares.
struct Channels {
    up: Outlet,
    downs: Downs,
    inbox: Option<Arc<Inbox>>,
    keepalive: Keepalive,
}

/// The zenoh side of this host in a run: its outlet up to the supervisor, one down to each
/// other host, the inbox of what comes down, and (kept alive) its subscription to it, its
/// liveliness token and its watch on the supervisor's.
fn channels(
    session: &zenoh::Session,
    keys: &Keys,
    plan: &PlanMsg,
    me: usize,
    tx: &mpsc::Sender<Msg>,
    guard: &Guard,
) -> Result<Channels, HostsError> {
    let publisher = |key: &str| {
        session
            .declare_publisher(key.to_string())
            .congestion_control(CongestionControl::Block)
            .priority(Priority::RealTime)
            .express(true)
            .wait()
            .map(Arc::new)
            .map_err(zerr("declare a publisher"))
    };
    let sender = me as u32 + 1;
    let up_key = keys.up(&plan.host);
    let up = Outlet::new(publisher(&up_key)?, up_key, guard.sealer(sender, 0));
    let mut downs = Vec::new();
    for (h, name) in plan.hosts.iter().enumerate() {
        downs.push(match h == me {
            true => None,
            false => {
                let k = keys.down(name);
                Some(Outlet::new(publisher(&k)?, k, None))
            }
        });
    }
    let downs: Downs = Arc::new(downs);
    // The supervisor (0) and every other host send here.
    let senders = (0..=plan.hosts.len() as u32)
        .filter(|&s| s != sender)
        .collect();
    let inbox = guard.inbox(&keys.down(&plan.host), senders);
    let (dtx, dinbox) = (tx.clone(), inbox.clone());
    let sub = session
        .declare_subscriber(keys.down(&plan.host))
        .callback(move |s| {
            let bytes = s.payload().to_bytes();
            let Some(b) = receive(dinbox.as_deref(), &bytes) else {
                return;
            };
            let _ = dtx.send(match Down::from_bytes(&b) {
                Ok(d) => Msg::Down(Box::new(d)),
                Err(e) => Msg::Bad(e.to_string()),
            });
        })
        .wait()
        .map_err(zerr("subscribe to the run"))?;
    let token = session
        .liveliness()
        .declare_token(keys.host_alive(&plan.host))
        .wait()
        .map_err(zerr("declare the host's token"))?;
    let gtx = tx.clone();
    let watch = session
        .liveliness()
        .declare_subscriber(keys.supervisor_alive())
        .callback(move |s| {
            if s.kind() == SampleKind::Delete {
                let _ = gtx.send(Msg::SupervisorGone);
            }
        })
        .wait()
        .map_err(zerr("watch the supervisor"))?;
    Ok(Channels {
        up,
        downs,
        inbox,
        keepalive: (sub, token, watch),
    })
}

/// The relays of this host: a thread for every agent elsewhere that hears an agent here.
#[allow(clippy::too_many_arguments)]
fn start_relays(
    ipc: &IpcOptions,
    plan: &PlanMsg,
    topology: &Topology,
    me: usize,
    sizes: Sizes,
    downs: &Downs,
    guard: &Guard,
    streams: &mut u32,
) -> Result<Vec<Relay>, HostsError> {
    let n = topology.agents();
    // The relays: every agent elsewhere that hears an agent here.
    let mut relays = Vec::new();
    for i in 1..=n {
        let h = plan.host_of[i as usize - 1] as usize;
        if h == me {
            continue;
        }
        let from: Vec<u32> = topology
            .in_neighbours(i)
            .iter()
            .map(|&(j, _)| j)
            .filter(|&j| j > 0 && plan.host_of[j as usize - 1] as usize == me)
            .collect();
        if from.is_empty() {
            continue;
        }
        let outs = relay_outlets(downs, guard, me, streams);
        relays.push(start_relay(ipc, me, i, from, h, sizes, outs)?);
    }
    Ok(relays)
}

/// The outlets of a new relay: `downs` with a stream of its own (the next of `streams`).
fn relay_outlets(downs: &Downs, guard: &Guard, me: usize, streams: &mut u32) -> Downs {
    *streams += 1;
    let sealer = guard.sealer(me as u32 + 1, *streams);
    Arc::new(
        downs
            .iter()
            .map(|o| o.as_ref().map(|o| o.with_sealer(sealer.clone())))
            .collect(),
    )
}

/// Starts a thread that opens its iceoryx2 ports with `open` (on the thread: the ports stay
/// where they were made) and then runs `body` on them; returns once they are open.
fn spawn_opened<P: 'static>(
    what: String,
    open: impl FnOnce() -> Result<P, BackendError> + Send + 'static,
    body: impl FnOnce(P) + Send + 'static,
) -> Result<JoinHandle<()>, HostsError> {
    let (tx, rx) = mpsc::channel();
    let thread = std::thread::spawn(move || match open() {
        Ok(p) => {
            let _ = tx.send(Ok(()));
            body(p);
        }
        Err(e) => {
            let _ = tx.send(Err(e.to_string()));
        }
    });
    match rx.recv() {
        Ok(Ok(())) => Ok(thread),
        Ok(Err(e)) => Err(HostsError::Setup(format!("{what}: {e}"))),
        Err(_) => Err(HostsError::Setup(format!("{what} ended"))),
    }
}

/// Starts the relay of agent `to`'s estimates from `from` (agents of host `me`) to host
/// `target`, and waits until its ports are open.
fn start_relay(
    ipc: &IpcOptions,
    me: usize,
    to: u32,
    from: Vec<u32>,
    target: usize,
    sizes: Sizes,
    downs: Downs,
) -> Result<Relay, HostsError> {
    let stop = Arc::new(AtomicBool::new(false));
    let target = Arc::new(AtomicUsize::new(target));
    let (ipc, st, tg) = (ipc.clone(), stop.clone(), target.clone());
    let open = move || {
        let nodes = Nodes::create(&ipc, &format!("shoal-host-relay-{to}"), false)?;
        let p = RelayPorts::open(&nodes, &ipc, to, &from, sizes)?;
        Ok((nodes, p))
    };
    let body = move |(_nodes, p): (Nodes, RelayPorts)| {
        let mut list: Vec<EstimateMsg> = Vec::new();
        loop {
            match p.wake.blocking_wait(|_| {}) {
                Ok(_) | Err(ListenerWaitError::InterruptSignal) => {}
                Err(_) => std::thread::sleep(Duration::from_millis(1)),
            }
            if st.load(Ordering::SeqCst) {
                return;
            }
            for sub in &p.estimates {
                // A failing subscriber (its publisher just died) is read again next time.
                while let Ok(Some(s)) = sub.receive() {
                    list.push(*s);
                }
            }
            if !list.is_empty() {
                let d = Down::Estimates {
                    from: me as u32,
                    to,
                    list: std::mem::take(&mut list),
                };
                if let Some(Some(p)) = downs.get(tg.load(Ordering::SeqCst)) {
                    let _ = p.put(d.to_bytes());
                }
            }
        }
    };
    let thread = spawn_opened(format!("the relay of agent {to}"), open, body)?;
    Ok(Relay {
        to,
        target,
        stop,
        thread,
    })
}

/// A thread that turns the agents' `done` notifications into [`Msg::Done`].
fn start_done_relay(
    ipc: &IpcOptions,
    stop: Arc<AtomicBool>,
    tx: mpsc::Sender<Msg>,
) -> Result<JoinHandle<()>, HostsError> {
    let ipc = ipc.clone();
    let open = move || {
        let nodes = Nodes::create(&ipc, "shoal-host-done", false)?;
        let p = DonePort::open(&nodes, &ipc)?;
        Ok((nodes, p))
    };
    let body = move |(_nodes, p): (Nodes, DonePort)| {
        while !stop.load(Ordering::SeqCst) {
            let mut any = false;
            let _ = p
                .done
                .timed_wait(|_| any = true, Duration::from_millis(100));
            if any && tx.send(Msg::Done).is_err() {
                return;
            }
        }
    };
    spawn_opened("the done relay".into(), open, body)
}

/// How often the daemon looks for agent processes that have gone and sends up the records
/// that have arrived.
const CHECK_EVERY: Duration = Duration::from_millis(25);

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
                    .chain(self.downs.iter().flatten())
                    .all(Outlet::matching);
                if all {
                    self.linked = true;
                    self.up(&Up::Linked)?;
                }
            }
            let slice = if self.linked {
                CHECK_EVERY
            } else {
                Duration::from_millis(5)
            };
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
                        if !still_alive(&self.session, &key, Duration::from_millis(500)) {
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
        let mut kept = Vec::new();
        for r in std::mem::take(&mut self.relays) {
            let t = self.host_of[r.to as usize - 1];
            if t == me {
                r.stop.store(true, Ordering::SeqCst);
                let _ = self.ports.wake[r.to as usize - 1].notify();
                let _ = r.thread.join();
            } else {
                r.target.store(t as usize, Ordering::SeqCst);
                kept.push(r);
            }
        }
        self.relays = kept;
        for i in 1..=n as u32 {
            let h = self.host_of[i as usize - 1];
            if h == me {
                continue;
            }
            let from: Vec<u32> = self
                .topology
                .in_neighbours(i)
                .iter()
                .map(|&(j, _)| j)
                .filter(|&j| {
                    j > 0 && self.host_of[j as usize - 1] == me && old[j as usize - 1] != me
                })
                .collect();
            if !from.is_empty() {
                let outs = relay_outlets(&self.downs, &self.guard, self.me, &mut self.streams);
                let r = start_relay(&self.ipc, self.me, i, from, h as usize, self.sizes, outs)?;
                self.relays.push(r);
            }
        }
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
        self.children.stop_all(Duration::from_secs(2));
        for r in std::mem::take(&mut self.relays) {
            r.stop.store(true, Ordering::SeqCst);
            let _ = self.ports.wake[r.to as usize - 1].notify();
            let _ = r.thread.join();
        }
        self.done_stop.store(true, Ordering::SeqCst);
        if let Some(t) = self.done_thread.take() {
            let _ = t.join();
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

#[cfg(test)]
mod tests {
    use super::*;
    use crate::run::hosts::guard::seal_plan;

    fn options(key: Option<Key>) -> DaemonOptions {
        DaemonOptions {
            listen: "tcp/127.0.0.1:7501".into(),
            key,
            link_auth: true,
            iox_prefix: None,
            iox_root: None,
            agent_bin: PathBuf::from("agent"),
            zenoh_config: None,
            lease: Duration::from_secs(1),
            work_dir: PathBuf::from("/nonexistent"),
        }
    }

    fn plan(a: &Admission, expires_unix_ms: u64) -> PlanMsg {
        PlanMsg {
            run_id: "r".into(),
            host: "a".into(),
            resolved: String::new(),
            window: 2,
            trivial: false,
            hosts: vec!["a".into()],
            host_of: vec![0],
            weights: vec![],
            nonce: random(),
            challenge: a.challenge(),
            daemon: a.zid.clone(),
            listen: "tcp/127.0.0.1:7501".into(),
            expires_unix_ms,
            encrypt: false,
        }
    }

    fn now() -> u64 {
        crate::run::hosts::remote::unix_ms()
    }

    #[test]
    fn a_plan_is_admitted_once_for_its_daemon_only_and_before_it_expires() {
        let key = Key::from_bytes(b"0123456789abcdef0123");
        let o = options(Some(key.clone()));
        let a = Admission::new("d1");
        let bytes = seal_plan(Some(&key), "d1", &plan(&a, now() + 60_000));
        let (first, sealer) = a.admit(&o, &bytes, None);
        assert!(first.is_ok(), "{first:?}");
        assert!(sealer.is_some(), "the answer is sealed under the run's key");
        // The same bytes again (a captured plan replayed): refused, naming why.
        let (again, _) = a.admit(&o, &bytes, None);
        let why = again.unwrap_err();
        assert!(why.contains("a replayed plan"), "{why}");
        // A plan for this daemon replayed to another: refused (its challenge and zid
        // differ; the key expression is in the tag).
        let b = Admission::new("d2");
        let (other, sealer) = b.admit(
            &o,
            &seal_plan(Some(&key), "d1", &plan(&a, now() + 60_000)),
            None,
        );
        assert!(
            other
                .unwrap_err()
                .contains("not sealed with this host's key")
        );
        assert!(
            sealer.is_none(),
            "a plan that did not open gets a plain answer"
        );
        let mut p = plan(&b, now() + 60_000);
        p.daemon = "d1".into();
        let (other, _) = b.admit(&o, &seal_plan(Some(&key), "d2", &p), None);
        let why = other.unwrap_err();
        assert!(why.contains("replayed to another daemon"), "{why}");
        // Expired, or valid for too long (clocks apart).
        let (old, _) = a.admit(
            &o,
            &seal_plan(Some(&key), "d1", &plan(&a, now() - 1_000)),
            None,
        );
        let why = old.unwrap_err();
        assert!(why.contains("expired"), "{why}");
        let (far, _) = a.admit(
            &o,
            &seal_plan(Some(&key), "d1", &plan(&a, now() + 3_600_000)),
            None,
        );
        let why = far.unwrap_err();
        assert!(why.contains("clock ahead"), "{why}");
        // Sealed under another key, altered, or not sealed at all.
        let other_key = Key::from_bytes(b"0123456789abcdef0124");
        let (forged, _) = a.admit(
            &o,
            &seal_plan(Some(&other_key), "d1", &plan(&a, now() + 60_000)),
            None,
        );
        assert!(
            forged
                .unwrap_err()
                .contains("not sealed with this host's key")
        );
        let mut flipped = seal_plan(Some(&key), "d1", &plan(&a, now() + 60_000));
        flipped[30] ^= 1;
        assert!(a.admit(&o, &flipped, None).0.is_err());
        let (plain, _) = a.admit(&o, &plan(&a, now() + 60_000).to_bytes(), None);
        assert!(plain.unwrap_err().contains("not sealed"));
        // A daemon with no key says that it has none.
        let (keyless, _) = Admission::new("d1").admit(&options(None), &bytes, None);
        assert!(keyless.unwrap_err().contains("this host has none"));
        // Busy.
        let bytes = seal_plan(Some(&key), "d1", &plan(&a, now() + 60_000));
        let (busy, _) = a.admit(&o, &bytes, Some("earlier"));
        assert!(busy.unwrap_err().contains("busy with run earlier"));
    }
}
