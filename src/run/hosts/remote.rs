//! The supervisor's side of a multi-host run: [`RemoteAgents`], the coordinator's agents
//! on the host daemons, reached over zenoh ([`super`] module docs). [`start`] finds the
//! daemons of hosts.toml, assigns the agents ([`crate::world::topology::partition`]), sends each
//! daemon its signed plan and waits until every host reaches every other.

use std::collections::VecDeque;
use std::path::Path;
use std::sync::mpsc;
use std::time::{Duration, Instant};

use zenoh::Wait;
use zenoh::qos::{CongestionControl, Priority};
use zenoh::sample::SampleKind;

use super::failover::{PlannedLoss, reassign};
use super::{HostsError, Keys, MultiHost, hello_key, plan_key, zenoh_config, zerr};
use crate::config::plan::{Plan, Resolved};
use crate::exit::AgentExit;
use crate::model::rbf::LatticeSpec;
use crate::model::weights::{Knowledge, file_name};
use crate::run::coordinator::{AgentStart, Agents, Coordinator, CoordinatorOptions, Gone};
use crate::run::error::{BackendError, StepError};
use crate::run::signals::Watch;
use crate::wire::host::{Down, Hello, PlanMsg, PlanReply, Up};
use crate::wire::record_kind;
use crate::wire::signed::{Key, sign};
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
    watch: zenoh::pubsub::Subscriber<()>,
    alive: zenoh::liveliness::LivelinessToken,
    downs: Vec<zenoh::pubsub::Publisher<'static>>,
}

impl Channels {
    /// Declares them on `session` for run `run_id` and the hosts `names`.
    fn open(session: &zenoh::Session, run_id: &str, names: &[String]) -> Result<Self, HostsError> {
        let keys = Keys::new(run_id);
        let (tx, rx) = mpsc::channel();
        let mut subscribers = Vec::new();
        for (h, name) in names.iter().enumerate() {
            let tx = tx.clone();
            let sub = session
                .declare_subscriber(keys.up(name))
                .callback(move |s| {
                    let bytes = s.payload().to_bytes();
                    let _ = tx.send(match Up::from_bytes(&bytes) {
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
        let mut downs = Vec::new();
        for name in names {
            downs.push(
                session
                    .declare_publisher(keys.down(name))
                    .congestion_control(CongestionControl::Block)
                    .priority(Priority::RealTime)
                    .express(true)
                    .wait()
                    .map_err(zerr("declare a publisher to a host"))?,
            );
        }
        Ok(Self {
            rx,
            subscribers,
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
    downs: Vec<zenoh::pubsub::Publisher<'static>>,
    rx: mpsc::Receiver<Event>,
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
        let cfg = zenoh_config(mh.zenoh_config.as_deref(), &[], &endpoints, lease)?;
        let session = zenoh::open(cfg).wait().map_err(zerr("open a session"))?;
        let zids = find_daemons(&session, mh)?;
        let channels = Channels::open(&session, &mh.run_id, &names)?;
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
        let me = Self {
            session,
            names,
            downs: channels.downs,
            rx: channels.rx,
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
        me.send_plans(plan, mh, parts, &zids, key.as_ref(), &resolved, window)?;
        me.wait_linked(mh)
    }

    /// Sends every host its plan (signed with `key`, if any) and waits for its answer: a
    /// refusal stops the run before any agent starts.
    #[allow(clippy::too_many_arguments)]
    fn send_plans(
        &self,
        plan: &Plan,
        mh: &MultiHost,
        parts: &Partition,
        zids: &[String],
        key: Option<&Key>,
        resolved: &str,
        window: u64,
    ) -> Result<(), HostsError> {
        let n = plan.topology.agents() as usize;
        // Every host gets its plan; a refusal stops the run before any agent starts. A host
        // creates every agent's services before it answers (so that it can take over any
        // agent): four hosts of a 400-agent run on one machine took longer than 10 s.
        let plan_timeout = mh.find_timeout + Duration::from_millis(100) * n as u32;
        // Every host gets its plan; a refusal stops the run before any agent starts.
        for (h, zid) in zids.iter().enumerate() {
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
            };
            let bytes = match key {
                Some(k) => sign(k, msg.to_bytes()),
                None => msg.to_bytes(),
            };
            let reply = ask(&self.session, &plan_key(zid), bytes, plan_timeout).map_err(|why| {
                HostsError::Refused {
                    host: self.names[h].clone(),
                    why,
                }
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
            let ours = self
                .downs
                .iter()
                .all(|p| p.matching_status().wait().is_ok_and(|m| m.matching()));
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
            .wait()
            .map_err(|e| hosts_err(zerr("send to a host")(e)))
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

/// Asks `key` with `payload`; the first reply's bytes, or why there is none.
fn ask(
    session: &zenoh::Session,
    key: &str,
    payload: Vec<u8>,
    timeout: Duration,
) -> Result<Vec<u8>, String> {
    let replies = session
        .get(key)
        .payload(payload)
        .timeout(timeout)
        .wait()
        .map_err(|e| format!("zenoh: {e}"))?;
    match replies.recv() {
        Ok(r) => match r.result() {
            Ok(s) => Ok(s.payload().to_bytes().into_owned()),
            Err(e) => Err(format!(
                "it answered with an error: {}",
                String::from_utf8_lossy(&e.payload().to_bytes())
            )),
        },
        Err(_) => Err(format!("no answer within {:.0} s", timeout.as_secs_f64())),
    }
}

/// The zenoh id of each host's daemon: the daemon whose `--listen` is the host's endpoint.
fn find_daemons(session: &zenoh::Session, mh: &MultiHost) -> Result<Vec<String>, HostsError> {
    let hosts = &mh.hosts.hosts;
    let mut found: Vec<(String, Hello)> = Vec::new();
    let deadline = Instant::now() + mh.find_timeout;
    loop {
        let replies = session
            .get(hello_key("*"))
            .timeout(Duration::from_millis(500))
            .wait()
            .map_err(zerr("ask for the daemons"))?;
        while let Ok(r) = replies.recv() {
            let Ok(s) = r.result() else { continue };
            let zid = s
                .key_expr()
                .as_str()
                .trim_start_matches("shoal/daemon/")
                .trim_end_matches("/hello")
                .to_string();
            if let Ok(h) = Hello::from_bytes(&s.payload().to_bytes())
                && !found.iter().any(|(z, _)| *z == zid)
            {
                found.push((zid, h));
            }
        }
        let zids: Vec<Option<String>> = hosts
            .iter()
            .map(|e| {
                found
                    .iter()
                    .find(|(_, h)| h.listen == e.endpoint)
                    .map(|(z, _)| z.clone())
            })
            .collect();
        if zids.iter().all(Option::is_some) {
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
            if mh.key_file.is_none()
                && let Some((_, h)) = found.iter().find(|(_, h)| h.keyed)
            {
                return Err(HostsError::Refused {
                    host: hosts
                        .iter()
                        .find(|e| e.endpoint == h.listen)
                        .map_or(h.listen.clone(), |e| e.name.clone()),
                    why: "it runs only plans signed with its --key-file, and this supervisor has no --key-file".into(),
                });
            }
            return Ok(zids.into_iter().map(Option::unwrap).collect());
        }
        if Instant::now() >= deadline {
            let (k, e) = hosts
                .iter()
                .enumerate()
                .find(|(k, _)| zids[*k].is_none())
                .expect("one is missing");
            let _ = k;
            let list: Vec<&str> = found.iter().map(|(_, h)| h.listen.as_str()).collect();
            return Err(HostsError::NotFound {
                host: e.name.clone(),
                endpoint: e.endpoint.clone(),
                secs: mh.find_timeout.as_secs_f64(),
                found: if list.is_empty() {
                    String::new()
                } else {
                    format!("; daemons found at {}", list.join(", "))
                },
                hint: if e.endpoint.starts_with("quic/") {
                    "; over QUIC both sides need certificates the other trusts (the \
                     transport.link.tls keys of --zenoh-config, here and on the host)"
                        .into()
                } else {
                    String::new()
                },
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
