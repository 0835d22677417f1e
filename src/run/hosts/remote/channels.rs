//! What travels between the supervisor and the hosts (decision B17): the zenoh channels of
//! the supervisor's side of a run ([`Channels`]: a publisher down to each host, a
//! subscription to what each sends up, with an inbox that opens it under the run's key,
//! decision B22, and the hosts' liveliness), and how [`RemoteAgents`] sends to a host and
//! takes in what arrived ([`Event`]).

use std::sync::{Arc, mpsc};
use std::time::{Duration, Instant};

use zenoh::Wait;
use zenoh::qos::{CongestionControl, Priority};
use zenoh::sample::SampleKind;

use super::{RemoteAgents, hosts_err};
use crate::run::coordinator::Gone;
use crate::run::error::BackendError;
use crate::run::hosts::guard::{
    FAKED_END, Guard, Outlet, STILL_ALIVE_TIMEOUT, receive, still_alive,
};
use crate::run::hosts::{HostsError, Keys, zerr};
use crate::wire::host::{Down, Up};
use crate::wire::sealed::Inbox;

/// What arrives from the hosts, in the order it arrived.
pub(super) enum Event {
    /// A message of host `h`.
    Up(usize, Up),
    /// Host `h`'s message that could not be read.
    Bad(usize, crate::wire::net::DecodeError),
    /// Host `h`'s liveliness token went away.
    Gone(usize),
    /// Host `h`'s liveliness token is there (again).
    Back(usize),
}

/// The zenoh channels of the supervisor's side of a run: what each host sends up and its
/// liveliness (into one receiver), the supervisor's own token, a publisher down to each host.
pub(super) struct Channels {
    pub(super) rx: mpsc::Receiver<Event>,
    pub(super) subscribers: Vec<zenoh::pubsub::Subscriber<()>>,
    pub(super) inboxes: Vec<Arc<Inbox>>,
    pub(super) watch: zenoh::pubsub::Subscriber<()>,
    pub(super) alive: zenoh::liveliness::LivelinessToken,
    pub(super) downs: Vec<Outlet>,
}

impl Channels {
    /// Declares them on `session` for run `run_id` and the hosts `names`, under `guard`.
    pub(super) fn open(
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

impl RemoteAgents {
    pub(super) fn send(&self, h: usize, d: &Down) -> Result<(), BackendError> {
        self.downs[h]
            .put(d.to_bytes())
            .map_err(|e| hosts_err(zerr("send to a host")(e)))
    }

    /// Takes what has arrived, waiting up to `first` for the first event.
    pub(super) fn pump(&mut self, first: Duration) -> Result<(), BackendError> {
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
                if still_alive(&self.session, &key, STILL_ALIVE_TIMEOUT) {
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
}
