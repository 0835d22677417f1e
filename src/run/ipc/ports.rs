//! The run's iceoryx2 services and the ports on them: created by the supervisor, sized from
//! the topology and the window ([`Sizes`]), and opened by each agent. Names and payloads are
//! the wire contract ([`crate::wire`]).

use core::fmt::Debug;

use iceoryx2::port::listener::Listener;
use iceoryx2::port::notifier::Notifier;
use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::prelude::*;
use iceoryx2::service::port_factory::publish_subscribe::PortFactory;

use super::service::{IpcOptions, Svc, WakeService, iox, iox_at};
use crate::run::error::BackendError;
use crate::wire::{Control, EstimateMsg, FateMsg, Record, Telemetry};
use crate::world::topology::Topology;

/// A process's two iceoryx2 nodes: one for the run's services, one for the wake events.
pub struct Nodes {
    /// The run's services.
    pub main: Node<Svc>,
    /// The wake events.
    pub wake: Node<WakeService>,
}

/// Tries of a node's creation beyond the first.
const NODE_ATTEMPTS: u64 = 4;
/// The pause before a node's n-th try beyond the first: n times this.
const NODE_RETRY: std::time::Duration = std::time::Duration::from_millis(10);

impl Nodes {
    /// Both nodes of a process named `name`; the supervisor's handle SIGINT and SIGTERM
    /// (`catch_signals`: its waits report them), an agent's leave them alone.
    pub fn create(
        opts: &IpcOptions,
        name: &str,
        catch_signals: bool,
    ) -> Result<Self, BackendError> {
        let name = NodeName::new(name).map_err(iox("node name"))?;
        let mode = if catch_signals {
            SignalHandlingMode::HandleTerminationRequests
        } else {
            SignalHandlingMode::Disabled
        };
        fn node<S: iceoryx2::service::Service>(
            name: &NodeName,
            cfg: &Config,
            mode: SignalHandlingMode,
            what: &'static str,
        ) -> Result<Node<S>, BackendError> {
            // Two processes creating their first node under one root at once can fail with
            // InternalError (two runs of a `-j 2 --multi-process` sweep did once, in CI): a
            // second try, a little later, finds what the other made.
            let mut attempt = 0;
            loop {
                match NodeBuilder::new()
                    .name(name)
                    .config(cfg)
                    .signal_handling_mode(mode)
                    .create::<S>()
                {
                    Ok(n) => return Ok(n),
                    Err(_) if attempt < NODE_ATTEMPTS => {
                        attempt += 1;
                        std::thread::sleep(NODE_RETRY * attempt as u32);
                    }
                    Err(e) => return Err(iox(what)(e)),
                }
            }
        }
        Ok(Self {
            main: node(&name, &opts.config()?, mode, "create the process's node")?,
            wake: node(
                &name,
                &opts.wake_config()?,
                mode,
                "create the process's wake node",
            )?,
        })
    }

    /// Removes what dead processes left on both nodes' prefixes.
    pub fn cleanup_dead(&self) {
        self.main.try_cleanup_dead_nodes();
        self.wake.try_cleanup_dead_nodes();
    }
}

/// Spare ports and nodes on a service beyond what the run needs: for the ports of a
/// restarted process while its dead predecessor's are not cleaned up yet, and for outside
/// tools (a live telemetry subscriber).
const SPARE: usize = 4;

/// Keeps services alive while their ports are used.
type Keep = Vec<Box<dyn std::any::Any>>;

/// Buffer sizes, in samples, from the window W (the supervisor keeps every agent within W
/// steps of the last step it handed on, so at most W + 1 estimates of one sender are unread
/// at a time, and a restarted sender re-sends at most as many again).
#[derive(Debug, Clone, Copy)]
pub struct Sizes {
    /// An estimate subscriber.
    pub estimate: usize,
    /// A record subscriber.
    pub record: usize,
    /// The per-in-neighbour cache of an agent (a power of two).
    pub cache: usize,
    window: usize,
}

impl Sizes {
    /// The sizes for a run window of `window` steps.
    pub fn new(window: u64) -> Self {
        let w = window as usize;
        Self {
            estimate: 2 * w + 8,
            // Records are unread for at most a window of steps, and a few signals.
            record: w + 16,
            cache: (2 * w + 4).next_power_of_two(),
            window: w,
        }
    }

    /// Agent i's replay subscriber, for `in_degree` in-neighbours: a replay sends at most
    /// W + 1 estimates of each (and the agent takes them at its next wakeup); on a host of
    /// a multi-host run the estimates of in-neighbours on other hosts arrive here too, at
    /// most W + 1 of each unread.
    pub fn replay(&self, in_degree: usize) -> usize {
        2 * (in_degree + 1) * (self.window + 2) + 8
    }

    /// Agent i's medium subscriber, for `in_degree` in-neighbours: the supervisor sends a
    /// round only after the agent's record of its step, and the agent takes a round before
    /// its next step, so at most two rounds are unread (and a restart's replay of one); a
    /// round has the end and at most two fates per in-neighbour (a sender transmits at most
    /// once per step; two receptions of it may end in one step when its range changes); a
    /// notice is asked for only of the record the supervisor waits for, so one is unread.
    pub fn medium(in_degree: usize) -> usize {
        4 * (2 * in_degree + 1) + 8
    }
}

fn create_pubsub<T: std::fmt::Debug + ZeroCopySend + 'static>(
    node: &Node<Svc>,
    name: &str,
    subscribers: usize,
    buffer: usize,
    nodes: usize,
) -> Result<PortFactory<Svc, T, ()>, BackendError> {
    node.service_builder(&service_name(name)?)
        .publish_subscribe::<T>()
        .max_publishers(2)
        .max_subscribers(subscribers.max(1))
        .max_nodes(nodes)
        .history_size(0)
        .subscriber_max_buffer_size(buffer)
        .enable_safe_overflow(true)
        .create()
        .map_err(iox_at(|| format!("create {name}")))
}

fn open_pubsub<T: std::fmt::Debug + ZeroCopySend + 'static>(
    node: &Node<Svc>,
    name: &str,
) -> Result<PortFactory<Svc, T, ()>, BackendError> {
    node.service_builder(&service_name(name)?)
        .publish_subscribe::<T>()
        .open()
        .map_err(iox_at(|| {
            format!("open {name} (is the supervisor running?)")
        }))
}

fn service_name(name: &str) -> Result<ServiceName, BackendError> {
    ServiceName::new(name).map_err(iox_at(|| format!("service name {name:?}")))
}

fn subscriber<T: std::fmt::Debug + ZeroCopySend + 'static>(
    svc: &PortFactory<Svc, T, ()>,
    buffer: usize,
    what: &str,
) -> Result<Subscriber<Svc, T, ()>, BackendError> {
    svc.subscriber_builder()
        .buffer_size(buffer)
        .create()
        .map_err(iox_at(|| format!("{what} subscriber")))
}

fn publisher<T: std::fmt::Debug + ZeroCopySend + 'static>(
    svc: &PortFactory<Svc, T, ()>,
    what: &str,
) -> Result<Publisher<Svc, T, ()>, BackendError> {
    svc.publisher_builder()
        .create()
        .map_err(iox_at(|| format!("{what} publisher")))
}

/// The supervisor's ports (it creates every service of the run).
pub struct SupervisorPorts {
    /// Node 0's estimates.
    pub leader: Publisher<Svc, EstimateMsg, ()>,
    /// Agent i's replay service at index i − 1.
    pub replay: Vec<Publisher<Svc, EstimateMsg, ()>>,
    /// The control state.
    pub control: Publisher<Svc, Control, ()>,
    /// Agent i's wake event at index i − 1.
    pub wake: Vec<Notifier<WakeService>>,
    /// The agents' acknowledgements.
    pub done: Listener<Svc>,
    /// Agent i's records at index i − 1.
    pub records: Vec<Subscriber<Svc, Record, ()>>,
    /// Agent i's final state at index i − 1.
    pub finals: Vec<Subscriber<Svc, [f64], ()>>,
    /// On the shared medium: agent i's fates at index i − 1 (empty otherwise).
    pub medium: Vec<Publisher<Svc, FateMsg, ()>>,
    _services: Keep,
}

impl SupervisorPorts {
    /// Creates every service of a run of `topology` with these buffer sizes, and with
    /// `shared` (the shared medium) every agent's medium service.
    pub fn create(
        nodes: &Nodes,
        opts: &IpcOptions,
        topology: &Topology,
        sizes: Sizes,
        shared: bool,
    ) -> Result<Self, BackendError> {
        let (node, wake_node) = (&nodes.main, &nodes.wake);
        let names = opts.names();
        let n = topology.agents();
        let nodes = n as usize + 1 + 2 * SPARE;
        let mut keep: Keep = Vec::new();
        let mut leader = None;
        for j in 0..=n {
            // Two spare: a restarted subscriber while its predecessor is not cleaned up yet.
            let subs = topology.out_neighbours(j).len() + 2;
            let svc = create_pubsub::<EstimateMsg>(
                node,
                &names.estimate(j),
                subs,
                sizes.estimate,
                nodes,
            )?;
            if j == 0 {
                leader = Some(publisher(&svc, "leader estimate")?);
            }
            keep.push(Box::new(svc));
        }
        let control_svc =
            create_pubsub::<Control>(node, &names.control(), n as usize + SPARE, 4, nodes)?;
        let control = publisher(&control_svc, "control")?;
        keep.push(Box::new(control_svc));
        let done_svc = node
            .service_builder(&service_name(&names.done())?)
            .event()
            .max_notifiers(n as usize + 2 * SPARE)
            .max_listeners(2)
            .max_nodes(nodes)
            .create()
            .map_err(iox("create the done event"))?;
        let done = done_svc
            .listener_builder()
            .create()
            .map_err(iox("done listener"))?;
        keep.push(Box::new(done_svc));
        let (mut replay, mut wake, mut records, mut finals) =
            (Vec::new(), Vec::new(), Vec::new(), Vec::new());
        let mut medium = Vec::new();
        for i in 1..=n {
            let hears = topology.in_neighbours(i);
            if shared {
                let m = create_pubsub::<FateMsg>(
                    node,
                    &names.medium(i),
                    2,
                    Sizes::medium(hears.len()),
                    nodes,
                )?;
                medium.push(publisher(&m, "medium")?);
                keep.push(Box::new(m));
            }
            let r = create_pubsub::<EstimateMsg>(
                node,
                &names.replay(i),
                2,
                sizes.replay(hears.len()),
                nodes,
            )?;
            replay.push(publisher(&r, "replay")?);
            keep.push(Box::new(r));
            let agents_heard = hears.iter().filter(|(j, _)| *j > 0).count();
            let w = wake_node
                .service_builder(&service_name(&names.wake(i))?)
                .event()
                .max_notifiers(agents_heard + 1 + SPARE)
                .max_listeners(1 + SPARE)
                .max_nodes(nodes)
                .create()
                .map_err(iox_at(|| format!("create {}", names.wake(i))))?;
            wake.push(
                w.notifier_builder()
                    .create()
                    .map_err(iox("wake notifier"))?,
            );
            keep.push(Box::new(w));
            let rec = create_pubsub::<Record>(node, &names.record(i), 2, sizes.record, nodes)?;
            records.push(subscriber(&rec, sizes.record, "record")?);
            keep.push(Box::new(rec));
            let tel = create_pubsub::<Telemetry>(node, &names.telemetry(i), SPARE, 8, nodes)?;
            keep.push(Box::new(tel));
            let fin: PortFactory<Svc, [f64], ()> = node
                .service_builder(&service_name(&names.final_state(i))?)
                .publish_subscribe::<[f64]>()
                .max_publishers(2)
                .max_subscribers(2)
                .max_nodes(nodes)
                .subscriber_max_buffer_size(2)
                .create()
                .map_err(iox("create the final-state service"))?;
            finals.push(
                fin.subscriber_builder()
                    .buffer_size(2)
                    .create()
                    .map_err(iox("final-state subscriber"))?,
            );
            keep.push(Box::new(fin));
        }
        Ok(Self {
            leader: leader.expect("node 0 exists"),
            replay,
            control,
            wake,
            done,
            records,
            finals,
            medium,
            _services: keep,
        })
    }
}

/// An agent process's ports.
pub struct AgentPorts {
    /// A subscriber per in-neighbour, in the order of `hears`.
    pub hears: Vec<Subscriber<Svc, EstimateMsg, ()>>,
    /// What the supervisor replays to this agent.
    pub replay: Subscriber<Svc, EstimateMsg, ()>,
    /// This agent's estimates.
    pub estimate: Publisher<Svc, EstimateMsg, ()>,
    /// The supervisor's control state.
    pub control: Subscriber<Svc, Control, ()>,
    /// This agent's wake event.
    pub wake: Listener<WakeService>,
    /// The out-neighbours' wake events.
    pub out: Vec<Notifier<WakeService>>,
    /// The supervisor's `done` event.
    pub done: Notifier<Svc>,
    /// This agent's records.
    pub record: Publisher<Svc, Record, ()>,
    /// This agent's public telemetry.
    pub telemetry: Publisher<Svc, Telemetry, ()>,
    /// This agent's final state.
    pub final_state: Publisher<Svc, [f64], ()>,
    /// On the shared medium: what the supervisor tells of its messages' fates.
    pub medium: Option<Subscriber<Svc, FateMsg, ()>>,
    _services: Keep,
}

impl AgentPorts {
    /// Agent `id`'s ports: it hears `hears` (ascending node ids), is heard by the agents
    /// `outs`, its final-state vector has `state_len` values, and with `shared` it hears
    /// the shared medium's fates.
    pub fn open(
        nodes: &Nodes,
        opts: &IpcOptions,
        id: u32,
        (hears, outs): (&[(u32, f64)], &[u32]),
        state_len: usize,
        sizes: Sizes,
        shared: bool,
    ) -> Result<Self, BackendError> {
        let (node, wake_node) = (&nodes.main, &nodes.wake);
        let names = opts.names();
        let mut keep: Keep = Vec::new();
        let mut subs = Vec::with_capacity(hears.len());
        for &(j, _) in hears {
            let svc = open_pubsub::<EstimateMsg>(node, &names.estimate(j))?;
            subs.push(subscriber(&svc, sizes.estimate, "estimate")?);
            keep.push(Box::new(svc));
        }
        let rsvc = open_pubsub::<EstimateMsg>(node, &names.replay(id))?;
        let replay = subscriber(&rsvc, sizes.replay(hears.len()), "replay")?;
        keep.push(Box::new(rsvc));
        let medium = if shared {
            let msvc = open_pubsub::<FateMsg>(node, &names.medium(id))?;
            let sub = subscriber(&msvc, Sizes::medium(hears.len()), "medium")?;
            keep.push(Box::new(msvc));
            Some(sub)
        } else {
            None
        };
        let own = open_pubsub::<EstimateMsg>(node, &names.estimate(id))?;
        let estimate = publisher(&own, "estimate")?;
        keep.push(Box::new(own));
        let csvc = open_pubsub::<Control>(node, &names.control())?;
        let control = subscriber(&csvc, 4, "control")?;
        keep.push(Box::new(csvc));
        let open_wake = |name: String| {
            wake_node
                .service_builder(&service_name(&name)?)
                .event()
                .open()
                .map_err(iox_at(|| {
                    format!("open {name} (is the supervisor running?)")
                }))
        };
        let wsvc = open_wake(names.wake(id))?;
        let wake = wsvc
            .listener_builder()
            .create()
            .map_err(iox("wake listener"))?;
        keep.push(Box::new(wsvc));
        let mut out = Vec::with_capacity(outs.len());
        for &j in outs {
            let svc = open_wake(names.wake(j))?;
            out.push(
                svc.notifier_builder()
                    .create()
                    .map_err(iox("out-neighbour notifier"))?,
            );
            keep.push(Box::new(svc));
        }
        let dsvc = node
            .service_builder(&service_name(&names.done())?)
            .event()
            .open()
            .map_err(iox("open the done event (is the supervisor running?)"))?;
        let done = dsvc
            .notifier_builder()
            .create()
            .map_err(iox("done notifier"))?;
        keep.push(Box::new(dsvc));
        let rec = open_pubsub::<Record>(node, &names.record(id))?;
        let record = publisher(&rec, "record")?;
        keep.push(Box::new(rec));
        let tel = open_pubsub::<Telemetry>(node, &names.telemetry(id))?;
        let telemetry = publisher(&tel, "telemetry")?;
        keep.push(Box::new(tel));
        let fin: PortFactory<Svc, [f64], ()> = node
            .service_builder(&service_name(&names.final_state(id))?)
            .publish_subscribe::<[f64]>()
            .open()
            .map_err(iox("open the final-state service"))?;
        let final_state = fin
            .publisher_builder()
            .initial_max_slice_len(state_len)
            .create()
            .map_err(iox("final-state publisher"))?;
        keep.push(Box::new(fin));
        Ok(Self {
            hears: subs,
            replay,
            estimate,
            control,
            wake,
            out,
            done,
            record,
            telemetry,
            final_state,
            medium,
            _services: keep,
        })
    }
}

/// Sends `v` on `p` (loaned and written in place).
pub fn send<T: std::fmt::Debug + ZeroCopySend + Copy>(
    p: &Publisher<Svc, T, ()>,
    v: T,
    what: &str,
) -> Result<(), BackendError> {
    let sample = p
        .loan_uninit()
        .map_err(iox_at(|| format!("loan for {what}")))?;
    sample
        .write_payload(v)
        .send()
        .map_err(iox_at(|| format!("send {what}")))?;
    Ok(())
}

/// A host daemon's relay for agent `to`, which runs on another host: `to`'s wake event
/// (nobody else listens on it on this host) and subscribers to the estimates of `to`'s
/// in-neighbours on this host ([`crate::run::hosts`]).
pub struct RelayPorts {
    /// `agent/<to>/wake`: an in-neighbour here has published.
    pub wake: Listener<WakeService>,
    /// The in-neighbours' estimates, in the order of `from`.
    pub estimates: Vec<Subscriber<Svc, EstimateMsg, ()>>,
    _services: Keep,
}

impl RelayPorts {
    /// Opens the relay's ports on services the daemon created.
    pub fn open(
        nodes: &Nodes,
        opts: &IpcOptions,
        to: u32,
        from: &[u32],
        sizes: Sizes,
    ) -> Result<Self, BackendError> {
        let names = opts.names();
        let mut keep: Keep = Vec::new();
        let w = nodes
            .wake
            .service_builder(&service_name(&names.wake(to))?)
            .event()
            .open()
            .map_err(iox_at(|| format!("open {}", names.wake(to))))?;
        let wake = w
            .listener_builder()
            .create()
            .map_err(iox("relay listener"))?;
        keep.push(Box::new(w));
        let mut estimates = Vec::with_capacity(from.len());
        for &j in from {
            let svc = open_pubsub::<EstimateMsg>(&nodes.main, &names.estimate(j))?;
            estimates.push(subscriber(&svc, sizes.estimate, "relayed estimate")?);
            keep.push(Box::new(svc));
        }
        Ok(Self {
            wake,
            estimates,
            _services: keep,
        })
    }
}

/// A second listener on the run's `done` event (a host daemon's, on a thread of its own).
pub struct DonePort {
    /// The listener.
    pub done: Listener<Svc>,
    _service: Keep,
}

impl DonePort {
    /// Opens it on the service the daemon created.
    pub fn open(nodes: &Nodes, opts: &IpcOptions) -> Result<Self, BackendError> {
        let svc = nodes
            .main
            .service_builder(&service_name(&opts.names().done())?)
            .event()
            .open()
            .map_err(iox("open the done event"))?;
        let done = svc
            .listener_builder()
            .create()
            .map_err(iox("done listener"))?;
        Ok(Self {
            done,
            _service: vec![Box::new(svc)],
        })
    }
}
