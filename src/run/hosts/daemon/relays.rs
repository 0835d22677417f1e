//! What carries a run's messages between this host and the others (decision B17): the
//! zenoh channels of the host ([`channels`]: up to the supervisor, down to every other host,
//! the inbox of what comes down, the host's liveliness and its watch on the supervisor's),
//! the relay threads that send this host's agents' estimates to the out-neighbours on other
//! hosts ([`Relays`]), each sealing with a stream of its own (decision B22), and the done
//! relay ([`DoneRelay`]). All of them tell the run loop what happened as a [`Msg`].

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};
use std::sync::mpsc;
use std::thread::JoinHandle;
use std::time::Duration;

use iceoryx2::port::listener::ListenerWaitError;
use iceoryx2::port::notifier::Notifier;
use zenoh::Wait;
use zenoh::qos::{CongestionControl, Priority};
use zenoh::sample::SampleKind;

use crate::run::error::BackendError;
use crate::run::hosts::guard::{Guard, Outlet, receive};
use crate::run::hosts::{HostsError, Keys, zerr};
use crate::run::ipc::ports::{DonePort, Nodes, RelayPorts, Sizes};
use crate::run::ipc::service::{IpcOptions, WakeService};
use crate::wire::EstimateMsg;
use crate::wire::host::{Down, PlanMsg};
use crate::wire::sealed::Inbox;
use crate::world::topology::Topology;

/// How long a relay pauses after its wake event failed before it waits on it again.
const RELAY_RETRY: Duration = Duration::from_millis(1);
/// The longest wait of the done relay on the `done` event: how soon it sees that it is
/// stopped.
const DONE_POLL: Duration = Duration::from_millis(100);

/// What the daemon's threads tell its run loop.
pub(super) enum Msg {
    /// A message from the supervisor or another host.
    Down(Box<Down>),
    /// A message that could not be read.
    Bad(String),
    /// An agent notified `done`.
    Done,
    /// The supervisor's token went away.
    SupervisorGone,
}

/// The publishers to the other hosts, by host index (`None`: this host), unsealed: each
/// relay seals with a stream of its own ([`Outlet::with_sealer`]).
pub(super) type Downs = Arc<Vec<Option<Outlet>>>;

/// What [`channels`] keeps alive: the subscription to what comes down, the host's
/// liveliness token and the watch on the supervisor's.
pub(super) type Keepalive = (
    zenoh::pubsub::Subscriber<()>,
    zenoh::liveliness::LivelinessToken,
    zenoh::pubsub::Subscriber<()>,
);

/// What [`channels`] declares.
pub(super) struct Channels {
    pub(super) up: Outlet,
    pub(super) downs: Downs,
    pub(super) inbox: Option<Arc<Inbox>>,
    pub(super) keepalive: Keepalive,
}

/// The zenoh side of this host in a run: its outlet up to the supervisor, one down to each
/// other host, the inbox of what comes down, and (kept alive) its subscription to it, its
/// liveliness token and its watch on the supervisor's.
pub(super) fn channels(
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

/// A relay thread: agent `to`'s estimates from its in-neighbours `from` on this host, to
/// the host `target` holds (which a failover changes).
struct Relay {
    to: u32,
    target: Arc<AtomicUsize>,
    stop: Arc<AtomicBool>,
    thread: JoinHandle<()>,
}

impl Relay {
    /// Stops the relay: flags it, wakes it on agent `to`'s event in `wake` and joins it.
    fn end(self, wake: &[Notifier<WakeService>]) {
        self.stop.store(true, Ordering::SeqCst);
        let _ = wake[self.to as usize - 1].notify();
        let _ = self.thread.join();
    }
}

/// This host's relays, and what a new one is made of: the run's iceoryx2 options and buffer
/// sizes, the publishers to the other hosts and the guard that gives each relay a stream of
/// its own.
pub(super) struct Relays {
    ipc: IpcOptions,
    /// This host's index.
    me: usize,
    sizes: Sizes,
    downs: Downs,
    guard: Guard,
    /// The streams of the relays: each new relay takes the next.
    streams: u32,
    running: Vec<Relay>,
}

impl Relays {
    /// No relays yet, of host `me` (with `downs` to the other hosts).
    pub(super) fn new(
        ipc: &IpcOptions,
        me: usize,
        sizes: Sizes,
        downs: Downs,
        guard: &Guard,
    ) -> Self {
        Self {
            ipc: ipc.clone(),
            me,
            sizes,
            downs,
            guard: guard.clone(),
            streams: 0,
            running: Vec::new(),
        }
    }

    /// The publishers to the other hosts.
    pub(super) fn downs(&self) -> impl Iterator<Item = &Outlet> {
        self.downs.iter().flatten()
    }

    /// Starts a relay for every agent elsewhere (where `host_of`, the host index of agent i
    /// at i − 1, puts it) that hears agents of this host for which `new` holds: the agents
    /// of this host it hears then go to it.
    pub(super) fn start_for(
        &mut self,
        topology: &Topology,
        host_of: &[u32],
        new: impl Fn(u32) -> bool,
    ) -> Result<(), HostsError> {
        let me = self.me as u32;
        for i in 1..=topology.agents() {
            let h = host_of[i as usize - 1];
            if h == me {
                continue;
            }
            let from: Vec<u32> = topology
                .in_neighbours(i)
                .iter()
                .map(|&(j, _)| j)
                .filter(|&j| j > 0 && host_of[j as usize - 1] == me && new(j))
                .collect();
            if !from.is_empty() {
                self.start(i, from, h as usize)?;
            }
        }
        Ok(())
    }

    /// The agents are where `host_of` says now: a relay to an agent now on this host stops
    /// (woken on its event in `wake`), the others follow their agent.
    pub(super) fn follow(&mut self, host_of: &[u32], wake: &[Notifier<WakeService>]) {
        let me = self.me as u32;
        let mut kept = Vec::new();
        for r in std::mem::take(&mut self.running) {
            let t = host_of[r.to as usize - 1];
            if t == me {
                r.end(wake);
            } else {
                r.target.store(t as usize, Ordering::SeqCst);
                kept.push(r);
            }
        }
        self.running = kept;
    }

    /// Stops every relay (woken on its agent's event in `wake`).
    pub(super) fn end(&mut self, wake: &[Notifier<WakeService>]) {
        for r in std::mem::take(&mut self.running) {
            r.end(wake);
        }
    }

    /// Starts the relay of agent `to`'s estimates from `from` (agents of this host) to host
    /// `target`, with the next stream, and waits until its ports are open.
    fn start(&mut self, to: u32, from: Vec<u32>, target: usize) -> Result<(), HostsError> {
        self.streams += 1;
        let sealer = self.guard.sealer(self.me as u32 + 1, self.streams);
        let downs: Downs = Arc::new(
            self.downs
                .iter()
                .map(|o| o.as_ref().map(|o| o.with_sealer(sealer.clone())))
                .collect(),
        );
        let relay = self.spawn(to, from, target, downs)?;
        self.running.push(relay);
        Ok(())
    }

    /// The thread of [`Relays::start`], sending on `downs`.
    fn spawn(
        &self,
        to: u32,
        from: Vec<u32>,
        target: usize,
        downs: Downs,
    ) -> Result<Relay, HostsError> {
        let me = self.me;
        let stop = Arc::new(AtomicBool::new(false));
        let target = Arc::new(AtomicUsize::new(target));
        let (ipc, sizes, st, tg) = (self.ipc.clone(), self.sizes, stop.clone(), target.clone());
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
                    Err(_) => std::thread::sleep(RELAY_RETRY),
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
}

/// The thread that turns the agents' `done` notifications into [`Msg::Done`].
pub(super) struct DoneRelay {
    stop: Arc<AtomicBool>,
    thread: JoinHandle<()>,
}

impl DoneRelay {
    /// Starts it on the run's `done` event, sending to `tx`, and waits until its port is
    /// open.
    pub(super) fn start(ipc: &IpcOptions, tx: mpsc::Sender<Msg>) -> Result<Self, HostsError> {
        let stop = Arc::new(AtomicBool::new(false));
        let (ipc, st) = (ipc.clone(), stop.clone());
        let open = move || {
            let nodes = Nodes::create(&ipc, "shoal-host-done", false)?;
            let p = DonePort::open(&nodes, &ipc)?;
            Ok((nodes, p))
        };
        let body = move |(_nodes, p): (Nodes, DonePort)| {
            while !st.load(Ordering::SeqCst) {
                let mut any = false;
                let _ = p.done.timed_wait(|_| any = true, DONE_POLL);
                if any && tx.send(Msg::Done).is_err() {
                    return;
                }
            }
        };
        let thread = spawn_opened("the done relay".into(), open, body)?;
        Ok(Self { stop, thread })
    }

    /// Stops it and joins it.
    pub(super) fn end(self) {
        self.stop.store(true, Ordering::SeqCst);
        let _ = self.thread.join();
    }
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
