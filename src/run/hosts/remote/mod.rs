//! The supervisor's side of a multi-host run (decision B17): [`RemoteAgents`], the
//! coordinator's agents on the host daemons, reached over zenoh ([`super`] module docs).
//! [`start`] finds the daemons of hosts.toml (`discovery`), assigns the agents
//! ([`crate::world::topology::partition`]), sends each daemon its sealed plan (`plans`,
//! decision B22) and waits until every host reaches every other; from then on the
//! coordinator reaches the agents through [`RemoteAgents`] (`agents`), over the channels to
//! the hosts (`channels`), and a host that is lost is failed over (`host_loss`).

mod agents;
mod channels;
mod discovery;
mod host_loss;
mod plans;

use std::collections::VecDeque;
use std::sync::{Arc, mpsc};
use std::time::{Duration, Instant};

use channels::{Channels, Event};
use discovery::{connect, find_daemons};
use host_loss::Pending;

use super::guard::{Guard, Outlet, Tally};
use super::{HostsError, Keys, MultiHost};
use crate::config::plan::{Plan, Resolved};
use crate::run::coordinator::{AgentStart, Coordinator, CoordinatorOptions, Gone};
use crate::run::error::{BackendError, StepError};
use crate::run::signals::Watch;
use crate::wire::sealed::{Inbox, Key, random};
use crate::wire::{FateMsg, Record};
use crate::world::topology::Topology;
use crate::world::topology::partition::{Partition, partition};

/// The multi-host backend.
pub type MultiHostSupervisor<'p> = Coordinator<'p, RemoteAgents>;

/// The longest wait for the hosts' messages while the supervisor waits for all of them to
/// have linked, stopped, ended or answered a marker.
const PUMP_SLICE: Duration = Duration::from_millis(20);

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
    /// The graph, for [`super::failover::reassign`].
    topology: Topology,
    /// The W̄ file of agent i at i − 1 (what a host that takes it over gets).
    knowledge: Vec<Option<Vec<u8>>>,
    /// Planned host losses not carried out yet.
    pending: Vec<Pending>,
    /// Starts held back until a planned loss has moved their agents.
    deferred: Vec<AgentStart>,
    /// The shared medium's fates for agent i at i − 1 not sent yet: they go down in one
    /// message with its next wakeup (or before the next control state).
    fates: Vec<Vec<FateMsg>>,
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
        let names: Vec<String> = mh.hosts.hosts.iter().map(|h| h.name.clone()).collect();
        let session = connect(mh, key.as_ref())?;
        let mut tally = Tally::new();
        let daemons = find_daemons(&session, mh, key.as_ref(), &mut tally)?;
        // The run's own key: salted with a nonce no earlier run had.
        let nonce: [u8; 32] = random();
        let guard = Guard::new(key.as_ref(), &nonce, &mh.run_id, mh.encrypt);
        let channels = Channels::open(&session, &mh.run_id, &names, &guard)?;
        let resolved = toml::to_string(&Resolved::of(plan)).expect("the resolved run serialises");
        let mut me = Self::new(plan, mh, parts, session, names, channels, tally);
        let seal = key.as_ref().map(|k| (k, &guard));
        me.send_plans(plan, mh, parts, &daemons, seal, (&resolved, window, nonce))?;
        me.wait_linked(mh)
    }

    /// The run of `plan` with agents where `parts` puts them, on the hosts `names` reached
    /// through `session` and `channels`, nothing heard from them yet.
    fn new(
        plan: &Plan,
        mh: &MultiHost,
        parts: &Partition,
        session: zenoh::Session,
        names: Vec<String>,
        channels: Channels,
        tally: Tally,
    ) -> Self {
        let n = plan.topology.agents() as usize;
        let mut host_of = vec![0usize; n];
        for (h, agents) in parts.hosts.iter().enumerate() {
            for &i in agents {
                host_of[i as usize - 1] = h;
            }
        }
        let leader_hosts = leader_hosts(&plan.topology, &host_of);
        let h_count = names.len();
        Self {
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
            pending: mh.losses.iter().map(Pending::new).collect(),
            deferred: Vec::new(),
            fates: vec![Vec::new(); n],
            quiet: mh.quiet,
        }
    }

    /// Waits until every host reaches the others and us, and we reach every host.
    fn wait_linked(mut self, mh: &MultiHost) -> Result<Self, HostsError> {
        let deadline = Instant::now() + mh.find_timeout;
        loop {
            self.pump(PUMP_SLICE).map_err(|e| match e {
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
