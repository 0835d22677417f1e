//! The supervisor's side of a multi-host run: [`RemoteAgents`], the coordinator's agents
//! on the host daemons, reached over zenoh ([`super`] module docs). [`start`] finds the
//! daemons of hosts.toml, assigns the agents ([`crate::world::topology::partition`]), sends each
//! daemon its sealed plan and waits until every host reaches every other.

use std::collections::VecDeque;
use std::path::Path;
use std::sync::{Arc, mpsc};
use std::time::{Duration, Instant};

use zenoh::Wait;
use zenoh::qos::{CongestionControl, Priority};
use zenoh::sample::SampleKind;

use super::failover::{PlannedLoss, reassign};
use super::guard::{FAKED_END, Guard, Outlet, Tally, count, receive, seal_plan, still_alive};
use super::{HostsError, Keys, MultiHost, hello_key, plan_key, zenoh_config, zerr};
use crate::config::plan::{Plan, Resolved};
use crate::exit::AgentExit;
use crate::model::rbf::LatticeSpec;
use crate::model::weights::{Knowledge, file_name};
use crate::output::metrics::{RejectedCount, RejectedMessages};
use crate::run::coordinator::{AgentStart, Agents, Coordinator, CoordinatorOptions, Gone};
use crate::run::error::{BackendError, StepError};
use crate::run::signals::Watch;
use crate::wire::host::{Down, Hello, PlanMsg, PlanReply, Up};
use crate::wire::record_kind;
use crate::wire::sealed::{self, Inbox, Key, random};
use crate::wire::{Control, EstimateMsg, Record};
use crate::world::topology::Topology;
use crate::world::topology::partition::{Partition, partition};

/// The multi-host backend.
pub type MultiHostSupervisor<'p> = Coordinator<'p, RemoteAgents>;

/// What arrives from the hosts, in the order it arrived.
enum Event {
    /// A message of host `h`.
    Up(usize, Up),
    /// Host `h`'s message that could not be read.
    Bad(usize, crate::wire::net::DecodeError),
    /// Host `h`'s liveliness token went away.
    Gone(usize),
    /// Host `h`'s liveliness token is there (again).
    Back(usize),
}

/// A planned host loss on its way: it happens once every agent of the host has parked at
/// its boundary and been killed there.
struct Pending {
    loss: PlannedLoss,
    parked: Vec<u32>,
    killed: Vec<u32>,
}

/// The zenoh channels of the supervisor's side of a run: what each host sends up and its
/// liveliness (into one receiver), the supervisor's own token, a publisher down to each host.
struct Channels {
    rx: mpsc::Receiver<Event>,
    subscribers: Vec<zenoh::pubsub::Subscriber<()>>,
    inboxes: Vec<Arc<Inbox>>,
    watch: zenoh::pubsub::Subscriber<()>,
    alive: zenoh::liveliness::LivelinessToken,
    downs: Vec<Outlet>,
}

impl Channels {
    /// Declares them on `session` for run `run_id` and the hosts `names`, under `guard`.
    fn open(
        session: &zenoh::Session,
        run_id: &str,
        names: &[String],
        guard: &Guard,
    ) -> Result<Self, HostsError> {
        let keys = Keys::new(run_id);
        let (tx, rx) = mpsc::channel();
        let mut subscribers = Vec::new();
        let mut inboxes = Vec::new();
        for (h, name) in names.iter().enumerate() {
            let tx = tx.clone();
            // Only host h sends on its up key.
            let inbox = guard.inbox(&keys.up(name), vec![h as u32 + 1]);
            inboxes.extend(inbox.clone());
            let sub = session
                .declare_subscriber(keys.up(name))
                .callback(move |s| {
                    let bytes = s.payload().to_bytes();
                    let Some(body) = receive(inbox.as_deref(), &bytes) else {
                        return;
                    };
                    let _ = tx.send(match Up::from_bytes(&body) {
                        Ok(u) => Event::Up(h, u),
                        Err(e) => Event::Bad(h, e),
                    });
                })
                .wait()
                .map_err(zerr("subscribe to a host"))?;
            subscribers.push(sub);
        }
        let watch_names = names.to_vec();
        let prefix = keys.host_alive("");
        let watch = session
            .liveliness()
            .declare_subscriber(keys.host_alive("*"))
            .callback(move |s| {
                let k = s.key_expr().as_str();
                if let Some(h) = k
                    .strip_prefix(&prefix)
                    .and_then(|n| watch_names.iter().position(|m| m == n))
                {
                    let _ = tx.send(match s.kind() {
                        SampleKind::Delete => Event::Gone(h),
                        SampleKind::Put => Event::Back(h),
                    });
                }
            })
            .wait()
            .map_err(zerr("watch the hosts"))?;
        let alive = session
            .liveliness()
            .declare_token(keys.supervisor_alive())
            .wait()
            .map_err(zerr("declare the supervisor's token"))?;
        // One stream for everything the supervisor sends.
        let sealer = guard.sealer(0, 0);
        let mut downs = Vec::new();
        for name in names {
            let p = session
                .declare_publisher(keys.down(name))
                .congestion_control(CongestionControl::Block)
                .priority(Priority::RealTime)
                .express(true)
                .wait()
                .map_err(zerr("declare a publisher to a host"))?;
            downs.push(Outlet::new(Arc::new(p), keys.down(name), sealer.clone()));
        }
        Ok(Self {
            rx,
            subscribers,
            inboxes,
            watch,
            alive,
            downs,
        })
    }
}

/// The agents of a run on the host daemons.
pub struct RemoteAgents {
    session: zenoh::Session,
    names: Vec<String>,
    /// The publisher of what each host is sent.
    downs: Vec<Outlet>,
    rx: mpsc::Receiver<Event>,
    /// What opens each host's messages (none in an open run).
    inboxes: Vec<Arc<Inbox>>,
    /// The run's keys.
    keys: Keys,
    /// What the supervisor refused itself outside the inboxes (greetings, plan replies,
    /// faked token ends).
    tally: Tally,
    /// What each host reported it refused (cumulative).
    host_tallies: Vec<Vec<(String, String, u64)>>,
    _subscribers: Vec<zenoh::pubsub::Subscriber<()>>,
    _alive: Option<zenoh::liveliness::LivelinessToken>,
    _watch: Option<zenoh::pubsub::Subscriber<()>>,
    /// The host of agent i at i − 1.
    host_of: Vec<usize>,
    /// The hosts whose agents hear node 0.
    leader_hosts: Vec<usize>,
    records: Vec<VecDeque<Record>>,
    finals: Vec<Option<Vec<f64>>>,
    rss: Vec<Option<u64>>,
    exits: Vec<Gone>,
    alive: Vec<bool>,
    unswept: Vec<bool>,
    stopped: Vec<bool>,
    markers: Vec<u64>,
    seq: u64,
    linked: Vec<bool>,
    lost: Vec<bool>,
    finished: Vec<bool>,
    failure: Option<HostsError>,
    /// The W̄ file each agent's host sent with its final state.
    learned: Vec<Option<Vec<u8>>>,
    ended: bool,
    /// The graph, for [`reassign`].
    topology: Topology,
    /// The W̄ file of agent i at i − 1 (what a host that takes it over gets).
    knowledge: Vec<Option<Vec<u8>>>,
    /// Planned host losses not carried out yet.
    pending: Vec<Pending>,
    /// Starts held back until a planned loss has moved their agents.
    deferred: Vec<AgentStart>,
    quiet: bool,
}

fn hosts_err(e: HostsError) -> BackendError {
    BackendError::Hosts(Box::new(e))
}

/// The hosts' agents: hosts.toml's lists, the rest partitioned; printed unless `quiet`.
pub fn assign(plan: &Plan, mh: &MultiHost) -> Result<Partition, HostsError> {
    let pinned: Vec<Option<Vec<u32>>> = mh.hosts.hosts.iter().map(|h| h.agents.clone()).collect();
    partition(&plan.topology, &pinned).map_err(|source| HostsError::Partition {
        file: mh.hosts_source.clone(),
        source,
    })
}

impl RemoteAgents {
    /// Finds the daemons, sends them their plans and waits until the hosts are linked.
    pub fn create(
        plan: &Plan,
        mh: &MultiHost,
        window: u64,
        parts: &Partition,
    ) -> Result<Self, HostsError> {
        let key = mh.key_file.as_deref().map(Key::load).transpose()?;
        let hosts = &mh.hosts.hosts;
        let names: Vec<String> = hosts.iter().map(|h| h.name.clone()).collect();
        let endpoints: Vec<String> = hosts.iter().map(|h| h.endpoint.clone()).collect();
        let lease = mh.hosts.lease();
        let gate = key.as_ref().filter(|_| mh.link_auth).map(|k| (k, None));
        let cfg = zenoh_config(mh.zenoh_config.as_deref(), &[], &endpoints, lease, gate)?;
        let session = zenoh::open(cfg).wait().map_err(zerr("open a session"))?;
        let mut tally = Tally::new();
        let daemons = find_daemons(&session, mh, key.as_ref(), &mut tally)?;
        // The run's own key: salted with a nonce no earlier run had.
        let nonce: [u8; 32] = random();
        let guard = Guard::new(key.as_ref(), &nonce, &mh.run_id, mh.encrypt);
        let channels = Channels::open(&session, &mh.run_id, &names, &guard)?;
        let n = plan.topology.agents() as usize;
        let mut host_of = vec![0usize; n];
        for (h, agents) in parts.hosts.iter().enumerate() {
            for &i in agents {
                host_of[i as usize - 1] = h;
            }
        }
        let resolved = toml::to_string(&Resolved::of(plan)).expect("the resolved run serialises");
        let leader_hosts = leader_hosts(&plan.topology, &host_of);
        let h_count = names.len();
        let mut me = Self {
            session,
            names,
            downs: channels.downs,
            rx: channels.rx,
            inboxes: channels.inboxes,
            keys: Keys::new(&mh.run_id),
            tally,
            host_tallies: vec![Vec::new(); h_count],
            _subscribers: channels.subscribers,
            _alive: Some(channels.alive),
            _watch: Some(channels.watch),
            host_of,
            leader_hosts,
            records: vec![VecDeque::new(); n],
            finals: vec![None; n],
            rss: vec![None; n],
            exits: Vec::new(),
            alive: vec![false; n],
            unswept: vec![false; h_count],
            stopped: vec![false; h_count],
            markers: vec![0; h_count],
            seq: 0,
            linked: vec![false; h_count],
            lost: vec![false; h_count],
            finished: vec![false; h_count],
            failure: None,
            learned: vec![None; n],
            ended: false,
            topology: plan.topology.clone(),
            knowledge: (1..=n as u32)
                .map(|i| plan.restart_knowledge(i).map(|k| k.to_bytes()))
                .collect(),
            pending: mh
                .losses
                .iter()
                .map(|l| Pending {
                    loss: l.clone(),
                    parked: Vec::new(),
                    killed: Vec::new(),
                })
                .collect(),
            deferred: Vec::new(),
            quiet: mh.quiet,
        };
        let seal = key.as_ref().map(|k| (k, &guard));
        me.send_plans(plan, mh, parts, &daemons, seal, (&resolved, window, nonce))?;
        me.wait_linked(mh)
    }

    /// Sends every host its plan (sealed with `seal`'s key file, if any: the run's guard
    /// opens the answers) and waits for its answer: a refusal stops the run before any agent
    /// starts.
    fn send_plans(
        &mut self,
        plan: &Plan,
        mh: &MultiHost,
        parts: &Partition,
        daemons: &[(String, Hello)],
        seal: Option<(&Key, &Guard)>,
        (resolved, window, nonce): (&str, u64, [u8; 32]),
    ) -> Result<(), HostsError> {
        let n = plan.topology.agents() as usize;
        // Every host gets its plan; a refusal stops the run before any agent starts. A host
        // creates every agent's services before it answers (so that it can take over any
        // agent): four hosts of a 400-agent run on one machine took longer than 10 s.
        let plan_timeout = mh.find_timeout + Duration::from_millis(100) * n as u32;
        let expires_unix_ms = unix_ms() + PLAN_LIFETIME.as_millis() as u64;
        for (h, (zid, hello)) in daemons.iter().enumerate() {
            let weights = parts.hosts[h]
                .iter()
                .filter_map(|&i| plan.restart_knowledge(i).map(|k| (i, k.to_bytes())))
                .collect();
            let msg = PlanMsg {
                run_id: mh.run_id.clone(),
                host: self.names[h].clone(),
                resolved: resolved.to_string(),
                window,
                trivial: mh.trivial_agents,
                hosts: self.names.clone(),
                host_of: self.host_of.iter().map(|&h| h as u32).collect(),
                weights,
                nonce,
                challenge: hello.challenge,
                daemon: zid.clone(),
                listen: hello.listen.clone(),
                expires_unix_ms,
                encrypt: mh.encrypt,
            };
            let key_expr = plan_key(zid);
            let bytes = seal_plan(seal.map(|(k, _)| k), zid, &msg);
            // The daemon answers under the run's key; with a key file an answer that does
            // not open is counted and passed over (a refusal of a plan that did not open
            // comes as it is: it is the last resort's reason).
            let inbox = seal.and_then(|(_, g)| g.inbox(&key_expr, vec![h as u32 + 1]));
            let asked = ask(
                &self.session,
                &key_expr,
                bytes,
                plan_timeout,
                inbox.as_deref(),
            );
            if let Some(i) = &inbox {
                count(&mut self.tally, i);
            }
            let reply = asked.map_err(|why| HostsError::Refused {
                host: self.names[h].clone(),
                why,
            })?;
            match PlanReply::from_bytes(&reply) {
                Ok(PlanReply::Accepted) => {}
                Ok(PlanReply::Refused(why)) => {
                    return Err(HostsError::Refused {
                        host: self.names[h].clone(),
                        why,
                    });
                }
                Err(source) => {
                    return Err(HostsError::Decode {
                        from: format!("host {}", self.names[h]),
                        source,
                    });
                }
            }
        }
        Ok(())
    }

    /// Waits until every host reaches the others and us, and we reach every host.
    fn wait_linked(mut self, mh: &MultiHost) -> Result<Self, HostsError> {
        let deadline = Instant::now() + mh.find_timeout;
        loop {
            self.pump(Duration::from_millis(20)).map_err(|e| match e {
                BackendError::Hosts(h) => *h,
                other => HostsError::Setup(other.to_string()),
            })?;
            let ours = self.downs.iter().all(Outlet::matching);
            if ours && self.linked.iter().all(|&l| l) {
                return Ok(self);
            }
            if Instant::now() >= deadline {
                let late: Vec<&str> = self
                    .names
                    .iter()
                    .zip(&self.linked)
                    .filter(|(_, l)| !**l)
                    .map(|(n, _)| n.as_str())
                    .collect();
                return Err(HostsError::Setup(format!(
                    "the hosts did not reach each other within {:.0} s (not linked: {late:?}); each host's --listen endpoint must be reachable from every other host",
                    mh.find_timeout.as_secs_f64()
                )));
            }
        }
    }

    fn send(&self, h: usize, d: &Down) -> Result<(), BackendError> {
        self.downs[h]
            .put(d.to_bytes())
            .map_err(|e| hosts_err(zerr("send to a host")(e)))
    }

    /// Everything refused in the run so far: by the supervisor (the hosts' messages,
    /// greetings, plan answers, faked token ends) and by every host (as each last reported).
    fn rejected(&self) -> Tally {
        let mut t = self.tally.clone();
        for i in &self.inboxes {
            count(&mut t, i);
        }
        for list in &self.host_tallies {
            for (key, why, n) in list {
                *t.entry((key.clone(), why.clone())).or_insert(0) += n;
            }
        }
        t
    }

    /// Takes what has arrived, waiting up to `first` for the first event.
    fn pump(&mut self, first: Duration) -> Result<(), BackendError> {
        let mut next = if first.is_zero() {
            self.rx.try_recv().ok()
        } else {
            self.rx.recv_timeout(first).ok()
        };
        while let Some(e) = next {
            self.event(e);
            next = self.rx.try_recv().ok();
        }
        match self.failure.take() {
            Some(f) => Err(hosts_err(f)),
            None => Ok(()),
        }
    }

    fn event(&mut self, e: Event) {
        match e {
            // Nothing a lost host still sends counts (a host that was only silent may
            // speak again).
            Event::Up(h, _) | Event::Bad(h, _) if self.lost[h] => {}
            Event::Up(h, u) => match u {
                Up::Records(list) => {
                    for (agent, r) in list {
                        if let Some(q) = self.records.get_mut(agent as usize - 1) {
                            q.push_back(r);
                        }
                    }
                }
                Up::Final {
                    agent,
                    state,
                    peak_rss_kib,
                    wbar,
                } => {
                    let idx = agent as usize - 1;
                    if wbar.is_some() {
                        self.learned[idx] = wbar;
                    }
                    self.finals[idx] = Some(state);
                    self.rss[idx] = peak_rss_kib;
                }
                Up::Exited { agent, exit } => {
                    self.alive[agent as usize - 1] = false;
                    self.exits.push(Gone {
                        agent,
                        exit,
                        at: Instant::now(),
                    });
                }
                Up::MarkerDone(seq) => self.markers[h] = self.markers[h].max(seq),
                Up::Stopped => self.stopped[h] = true,
                Up::Linked => self.linked[h] = true,
                Up::Ended => self.finished[h] = true,
                Up::Rejected(list) => self.host_tallies[h] = list,
                Up::Failed(why) => {
                    self.failure.get_or_insert(HostsError::Failed {
                        host: self.names[h].clone(),
                        why,
                    });
                }
            },
            Event::Bad(h, source) => {
                self.failure.get_or_insert(HostsError::Decode {
                    from: format!("host {}", self.names[h]),
                    source,
                });
            }
            Event::Gone(h) => {
                if self.lost[h] || self.ended {
                    self.stopped[h] = true;
                    self.lost[h] = true;
                    return;
                }
                let key = self.keys.host_alive(&self.names[h]);
                if still_alive(&self.session, &key, Duration::from_millis(500)) {
                    // Another session's token of that name ended: not the host's.
                    *self.tally.entry((key, FAKED_END.into())).or_insert(0) += 1;
                    return;
                }
                if let Err(e) = self.fail_over(h, true) {
                    self.failure.get_or_insert(e);
                }
            }
            Event::Back(h) => {
                // A host given up on that speaks again (it was only silent): it ends its
                // run, whose agents run elsewhere now.
                if self.lost[h] && !self.ended {
                    let _ = self.send(h, &Down::End);
                }
            }
        }
    }

    /// Host `h` is gone (`unplanned`: its token vanished; else a planned loss whose
    /// agents have all parked): its agents move to the other hosts ([`reassign`]), which
    /// are told ([`Down::Adopt`], with the W̄ files of the agents they take over); those
    /// still running on it are gone for the coordinator, which restarts them there.
    fn fail_over(&mut self, h: usize, unplanned: bool) -> Result<(), HostsError> {
        let alive: Vec<bool> = self.lost.iter().map(|&l| !l).collect();
        let Some(next) = reassign(&self.topology, &self.host_of, h, &alive) else {
            self.lost[h] = true;
            return Err(HostsError::Lost {
                host: self.names[h].clone(),
            });
        };
        if !unplanned {
            let _ = self.send(h, &Down::End);
        }
        self.lost[h] = true;
        self.stopped[h] = true;
        self.finished[h] = true;
        let moved: Vec<u32> = (1..=next.len() as u32)
            .filter(|&i| self.host_of[i as usize - 1] == h)
            .collect();
        let host_of: Vec<u32> = next.iter().map(|&g| g as u32).collect();
        for g in 0..self.names.len() {
            if self.lost[g] {
                continue;
            }
            let weights = moved
                .iter()
                .filter(|&&i| next[i as usize - 1] == g)
                .filter_map(|&i| self.knowledge[i as usize - 1].clone().map(|k| (i, k)))
                .collect();
            let d = Down::Adopt {
                lost: h as u32,
                host_of: host_of.clone(),
                weights,
            };
            self.send(g, &d).map_err(|e| HostsError::Failed {
                host: self.names[g].clone(),
                why: format!("the failover from host {}: {e}", self.names[h]),
            })?;
        }
        self.host_of = next;
        let now = Instant::now();
        for &i in &moved {
            if std::mem::take(&mut self.alive[i as usize - 1]) {
                self.exits.push(Gone {
                    agent: i,
                    exit: AgentExit::Killed(None),
                    at: now,
                });
            }
            self.records[i as usize - 1].clear();
        }
        self.leader_hosts = leader_hosts(&self.topology, &self.host_of);
        // A planned loss of this host is moot now; one of another host keeps its agents'
        // kills (they park where they are now).
        self.pending.retain(|p| p.loss.host != h);
        if !self.quiet {
            let to: Vec<String> = moved
                .iter()
                .map(|&i| format!("{i}->{}", self.names[self.host_of[i as usize - 1]]))
                .collect();
            eprintln!(
                "supervisor: host {} {}; its agents move: {}",
                self.names[h],
                if unplanned {
                    "is gone (its liveliness token vanished: its daemon ended, or was silent for its --lease-s)"
                } else {
                    "is ended as planned"
                },
                to.join(", ")
            );
        }
        for start in std::mem::take(&mut self.deferred) {
            self.send_spawn(&start)
                .map_err(|e| HostsError::Setup(e.to_string()))?;
        }
        Ok(())
    }

    fn send_spawn(&mut self, start: &AgentStart) -> Result<(), BackendError> {
        let h = self.host_of[start.id as usize - 1];
        self.alive[start.id as usize - 1] = true;
        self.unswept[h] = true;
        self.send(
            h,
            &Down::Spawn {
                id: start.id,
                incarnation: start.incarnation,
                rejoin: start.rejoin,
            },
        )
    }

    /// Tells every host the run is over (once), and waits (a while) until each has removed
    /// everything of it.
    fn end(&mut self) {
        if std::mem::replace(&mut self.ended, true) {
            return;
        }
        for h in 0..self.downs.len() {
            if !self.lost[h] {
                let _ = self.send(h, &Down::End);
            }
        }
        let until = Instant::now() + Duration::from_secs(10);
        while (0..self.downs.len()).any(|h| !self.lost[h] && !self.finished[h])
            && Instant::now() < until
        {
            let _ = self.pump(Duration::from_millis(20));
        }
        self._alive.take();
        self._watch.take();
    }
}

impl Drop for RemoteAgents {
    fn drop(&mut self) {
        self.end();
        let _ = self.session.close().wait();
    }
}

/// The hosts of the agents that hear node 0.
fn leader_hosts(t: &Topology, host_of: &[usize]) -> Vec<usize> {
    let mut hosts: Vec<usize> = t
        .out_neighbours(0)
        .iter()
        .map(|&i| host_of[i as usize - 1])
        .collect();
    hosts.sort_unstable();
    hosts.dedup();
    hosts
}

/// How long a plan may wait to be run: a daemon refuses it after that.
pub const PLAN_LIFETIME: Duration = Duration::from_secs(120);

/// Now, ms since the Unix epoch (a plan's expiry; never in the simulation).
pub fn unix_ms() -> u64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| d.as_millis() as u64)
}

/// Asks `key` with `payload`; the first reply's bytes (through `inbox`, if any: the first
/// reply it opens), or why there is none.
fn ask(
    session: &zenoh::Session,
    key: &str,
    payload: Vec<u8>,
    timeout: Duration,
    inbox: Option<&Inbox>,
) -> Result<Vec<u8>, String> {
    let replies = session
        .get(key)
        .payload(payload)
        .timeout(timeout)
        .wait()
        .map_err(|e| format!("zenoh: {e}"))?;
    let mut plain = None;
    while let Ok(r) = replies.recv() {
        let bytes = match r.result() {
            Ok(s) => s.payload().to_bytes().into_owned(),
            Err(e) => {
                plain.get_or_insert(format!(
                    "it answered with an error: {}",
                    String::from_utf8_lossy(&e.payload().to_bytes())
                ));
                continue;
            }
        };
        let Some(inbox) = inbox else {
            return Ok(bytes);
        };
        if let Some(body) = inbox.take(&bytes) {
            return Ok(body);
        }
        if let Ok(PlanReply::Refused(why)) = PlanReply::from_bytes(&bytes) {
            plain.get_or_insert(why);
        }
    }
    Err(plain.unwrap_or_else(|| format!("no answer within {:.0} s", timeout.as_secs_f64())))
}

/// The label under which greetings that do not open are counted.
const HELLO_KEYS: &str = "shoal/daemon/*/hello";

/// The greeting in a reply's `bytes`: with `key`, only one sealed under it for `key_expr`
/// that answers `query`; without, any (a sealed one is read unverified, to say that the
/// daemon has a key).
fn greeting(bytes: &[u8], key_expr: &str, key: Option<&Key>, query: &[u8; 16]) -> Option<Hello> {
    match key {
        Some(k) => {
            let m = sealed::open(&k.plan_key(), key_expr, bytes).ok()?;
            Hello::from_bytes(&m.body)
                .ok()
                .filter(|h| h.query == *query)
        }
        None => match sealed::body_unverified(bytes) {
            Some(body) => Hello::from_bytes(body).ok(),
            None => Hello::from_bytes(bytes).ok(),
        },
    }
}

/// Each host's daemon, its zenoh id and greeting: the daemon whose `--listen` is the host's
/// endpoint (with `key`, one whose greeting is sealed under it; the others are counted in
/// `tally`).
fn find_daemons(
    session: &zenoh::Session,
    mh: &MultiHost,
    key: Option<&Key>,
    tally: &mut Tally,
) -> Result<Vec<(String, Hello)>, HostsError> {
    let hosts = &mh.hosts.hosts;
    let mut found: Vec<(String, Hello)> = Vec::new();
    // The endpoints of daemons whose greeting did not open under `key`.
    let mut others: Vec<String> = Vec::new();
    let deadline = Instant::now() + mh.find_timeout;
    loop {
        let query: [u8; 16] = random();
        let replies = session
            .get(hello_key("*"))
            .payload(query.to_vec())
            .timeout(Duration::from_millis(500))
            .wait()
            .map_err(zerr("ask for the daemons"))?;
        while let Ok(r) = replies.recv() {
            let Ok(s) = r.result() else { continue };
            let key_expr = s.key_expr().as_str().to_string();
            let zid = key_expr
                .trim_start_matches("shoal/daemon/")
                .trim_end_matches("/hello")
                .to_string();
            match greeting(&s.payload().to_bytes(), &key_expr, key, &query) {
                Some(h) => {
                    if let Some(f) = found.iter_mut().find(|(z, _)| *z == zid) {
                        // The latest challenge.
                        f.1 = h;
                    } else {
                        found.push((zid, h));
                    }
                }
                None if key.is_some() => {
                    *tally
                        .entry((HELLO_KEYS.into(), "forged".into()))
                        .or_insert(0) += 1;
                    // A daemon with another key says where it listens all the same.
                    if let Some(h) = greeting(&s.payload().to_bytes(), &key_expr, None, &query)
                        && !others.contains(&h.listen)
                    {
                        others.push(h.listen);
                    }
                }
                None => {}
            }
        }
        let chosen: Vec<Option<&(String, Hello)>> = hosts
            .iter()
            .map(|e| found.iter().find(|(_, h)| h.listen == e.endpoint))
            .collect();
        if chosen.iter().all(Option::is_some) {
            if let Some((_, h)) = found
                .iter()
                .find(|(_, h)| h.version != env!("CARGO_PKG_VERSION"))
            {
                return Err(HostsError::Setup(format!(
                    "the daemon at {} is shoal {}, this supervisor {} (run the same shoal on every host)",
                    h.listen,
                    h.version,
                    env!("CARGO_PKG_VERSION")
                )));
            }
            if key.is_none()
                && let Some((_, h)) = found.iter().find(|(_, h)| h.keyed)
            {
                return Err(HostsError::Refused {
                    host: hosts
                        .iter()
                        .find(|e| e.endpoint == h.listen)
                        .map_or(h.listen.clone(), |e| e.name.clone()),
                    why: "it runs only plans sealed with its --key-file, and this supervisor has no --key-file".into(),
                });
            }
            return Ok(chosen
                .into_iter()
                .map(|c| c.expect("all found").clone())
                .collect());
        }
        if Instant::now() >= deadline {
            let k = chosen
                .iter()
                .position(Option::is_none)
                .expect("one is missing");
            let e = &hosts[k];
            if others.contains(&e.endpoint) {
                return Err(HostsError::Refused {
                    host: e.name.clone(),
                    why: "its greeting is not sealed with this supervisor's key: the daemon has another --key-file".into(),
                });
            }
            let list: Vec<&str> = found.iter().map(|(_, h)| h.listen.as_str()).collect();
            let mut hint = String::new();
            if e.endpoint.starts_with("quic/") {
                hint.push_str(
                    "; over QUIC both sides need certificates the other trusts (the \
                     transport.link.tls keys of --zenoh-config, here and on the host)",
                );
            }
            if key.is_none() {
                hint.push_str(
                    "; a daemon started with --key-file refuses links from a supervisor \
                     without the same --key-file",
                );
            } else {
                hint.push_str(if mh.link_auth {
                    "; with --key-file zenoh refuses links to a daemon without the same key \
                     file (or started with --no-link-auth: both sides must agree)"
                } else {
                    "; with --no-link-auth the daemon must have it too, and the same key file"
                });
            }
            return Err(HostsError::NotFound {
                host: e.name.clone(),
                endpoint: e.endpoint.clone(),
                secs: mh.find_timeout.as_secs_f64(),
                found: if list.is_empty() {
                    String::new()
                } else {
                    format!("; daemons found at {}", list.join(", "))
                },
                hint,
            });
        }
        std::thread::sleep(Duration::from_millis(100));
    }
}

impl Agents for RemoteAgents {
    fn spawn(&mut self, start: &AgentStart) -> Result<(), BackendError> {
        let id = start.id;
        if self.pending.iter().any(|p| p.parked.contains(&id)) {
            // Its host is being lost as planned: it starts where it goes.
            self.deferred.push(*start);
            return Ok(());
        }
        self.send_spawn(start)
    }

    fn kill(&mut self, id: u32) {
        let h = self.host_of[id as usize - 1];
        self.alive[id as usize - 1] = false;
        let _ = self.send(h, &Down::Kill(id));
        let Some(k) = self
            .pending
            .iter()
            .position(|p| p.loss.host == h && p.parked.contains(&id))
        else {
            return;
        };
        let p = &mut self.pending[k];
        if !p.killed.contains(&id) {
            p.killed.push(id);
        }
        if p.killed.len() == p.loss.agents.len() {
            let p = self.pending.remove(k);
            if let Err(e) = self.fail_over(p.loss.host, false) {
                self.failure.get_or_insert(e);
            }
        }
    }

    fn exited(&mut self) -> Vec<Gone> {
        let _ = self.pump(Duration::ZERO).map_err(|e| {
            self.failure.get_or_insert(match e {
                BackendError::Hosts(h) => *h,
                other => HostsError::Setup(other.to_string()),
            })
        });
        std::mem::take(&mut self.exits)
    }

    fn any_alive(&self) -> bool {
        self.alive.iter().any(|&a| a)
    }

    fn sweep(&mut self) {
        for h in 0..self.unswept.len() {
            if std::mem::take(&mut self.unswept[h]) {
                let _ = self.send(h, &Down::Sweep);
            }
        }
    }

    fn peak_rss_kib(&self, id: u32) -> Option<u64> {
        self.rss[id as usize - 1]
    }

    fn stop_all(&mut self, grace: Duration) {
        let grace_ms = grace.as_millis() as u64;
        for h in 0..self.downs.len() {
            self.stopped[h] = self.lost[h];
            if !self.lost[h] {
                let _ = self.send(h, &Down::StopAll { grace_ms });
            }
        }
        let until = Instant::now() + grace + Duration::from_secs(3);
        while !self.stopped.iter().all(|&s| s) && Instant::now() < until {
            let _ = self.pump(Duration::from_millis(20));
        }
        self.alive.iter_mut().for_each(|a| *a = false);
    }

    fn control(&mut self, c: Control) -> Result<(), BackendError> {
        for h in 0..self.downs.len() {
            if !self.lost[h] {
                self.send(h, &Down::Control(c))?;
            }
        }
        Ok(())
    }

    fn leader(&mut self, m: EstimateMsg) -> Result<(), BackendError> {
        for k in 0..self.leader_hosts.len() {
            self.send(self.leader_hosts[k], &Down::Leader(m))?;
        }
        Ok(())
    }

    fn replay(&mut self, to: u32, m: EstimateMsg) -> Result<(), BackendError> {
        self.send(self.host_of[to as usize - 1], &Down::Replay { to, m })
    }

    fn wake(&mut self, id: u32) -> Result<(), BackendError> {
        self.send(self.host_of[id as usize - 1], &Down::Wake(id))
    }

    fn record(&mut self, id: u32) -> Result<Option<Record>, BackendError> {
        if self.records[id as usize - 1].is_empty() {
            self.pump(Duration::ZERO)?;
        }
        let r = self.records[id as usize - 1].pop_front();
        if let Some(r) = &r
            && r.kind == record_kind::PARKED
        {
            for p in &mut self.pending {
                if p.loss.step == r.step && p.loss.agents.contains(&id) && !p.parked.contains(&id) {
                    p.parked.push(id);
                }
            }
        }
        Ok(r)
    }

    fn final_state(&mut self, id: u32) -> Result<Option<Vec<f64>>, BackendError> {
        Ok(self.finals[id as usize - 1].take())
    }

    fn learned(&mut self, id: u32, lattice: &LatticeSpec) -> Result<Knowledge, BackendError> {
        let what = Path::new("<W-bar sent by agent's host>").join(file_name(id));
        let bytes = self.learned[id as usize - 1].take().ok_or_else(|| {
            hosts_err(HostsError::Failed {
                host: self.names[self.host_of[id as usize - 1]].clone(),
                why: format!("agent {id} finished without its learned W-bar"),
            })
        })?;
        Ok(Knowledge::decode_for(&bytes, &what, id, lattice)?)
    }

    fn wait(&mut self, slice: Duration) -> Result<(), BackendError> {
        self.pump(slice)
    }

    fn rejected_messages(&mut self) -> Option<RejectedMessages> {
        // An open run (no key file) has no inboxes and refuses nothing.
        if self.inboxes.is_empty() {
            return None;
        }
        let _ = self.pump(Duration::ZERO);
        let by_key: Vec<RejectedCount> = self
            .rejected()
            .into_iter()
            .filter(|(_, n)| *n > 0)
            .map(|((key, why), count)| RejectedCount { key, why, count })
            .collect();
        Some(RejectedMessages {
            total: by_key.iter().map(|c| c.count).sum(),
            by_key,
        })
    }

    fn flush(&mut self, agents: &[u32]) -> Result<(), BackendError> {
        let mut hosts: Vec<usize> = agents
            .iter()
            .map(|&i| self.host_of[i as usize - 1])
            .filter(|&h| !self.lost[h])
            .collect();
        hosts.sort_unstable();
        hosts.dedup();
        if hosts.is_empty() {
            return Ok(());
        }
        self.seq += 1;
        let seq = self.seq;
        for &h in &hosts {
            self.send(h, &Down::Marker(seq))?;
        }
        let until = Instant::now() + Duration::from_secs(30);
        while !hosts
            .iter()
            .all(|&h| self.markers[h] >= seq || self.lost[h])
        {
            if Instant::now() >= until {
                return Err(hosts_err(HostsError::Failed {
                    host: self.names[hosts[0]].clone(),
                    why: "no answer to a marker within 30 s".into(),
                }));
            }
            self.pump(Duration::from_millis(20))?;
        }
        Ok(())
    }
}

/// Finds the daemons, sends the plans and starts every agent on its host
/// ([`Coordinator::start`]).
pub fn start<'p>(
    plan: &'p Plan,
    mh: &MultiHost,
    parts: &Partition,
    watch: Watch,
) -> Result<MultiHostSupervisor<'p>, StepError> {
    let window = crate::run::ipc::window(mh.window, plan.scenario.substeps);
    let io = RemoteAgents::create(plan, mh, window, parts).map_err(hosts_err)?;
    let options = CoordinatorOptions {
        step_timeout: mh.step_timeout,
        window,
        trivial_agents: mh.trivial_agents,
        watch,
    };
    Coordinator::start(plan, options, io)
}
