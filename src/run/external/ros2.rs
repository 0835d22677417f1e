//! Vehicles driven from ROS 2 (`--ros2-external I`, the `ros2` feature): software in the loop
//! in simulated time.
//!
//! Before step k, for every driven vehicle I, [`Ros2Commands`] publishes `/auv_I/pose`,
//! `/auv_I/odom` and `/auv_I/reference` at t_k (the state its controller needs) and `/clock`
//! = t_k, on the run's session ([`crate::output::ros2::live`]), then waits for a
//! `geometry_msgs/msg/WrenchStamped` on `/auv_I/cmd_wrench` whose header stamp is t_k: its
//! force's x and y and its torque's z are τ = (X, Y, N) of step k, in the vehicle's body
//! frame (`frame_id` empty or `auv_I`). Commands stamped earlier are stale and dropped; later
//! ones are kept for their step. While no command comes the step's state is published again
//! (after 20 ms, then twice as long each time, at most every 500 ms), so a node that
//! subscribed late, or whose subscription had not reached this session when the state went
//! out, still gets it; a node answers each state it receives (a repeated command of the same
//! stamp is the same command). A command that does not decode, is not finite or names
//! another frame is ignored (counted, and named if the step then times out); nothing a
//! publisher sends can stop the run but the absence of a command, which ends it after
//! `--step-timeout-s` with an error naming the topic and the step.

use std::collections::BTreeMap;
use std::sync::mpsc;
use std::time::{Duration, Instant};

use zenoh::Wait;

use super::{Commands, State};
use crate::Vec3;
use crate::config::plan::Plan;
use crate::output::OutputError;
use crate::output::ros2::live::{Participant, Publisher};
use crate::output::ros2::{Topic, VehicleState, VehicleTopic, dt_ns, encode_vehicle};
use crate::run::error::{BackendError, Interrupted, StepError};
use crate::run::in_process::InProcess;
use crate::run::signals::Watch;
use crate::wire::ros2::messages::{self, Planar, Stamp, decode_wrench_stamped};
use crate::wire::ros2::rmw::Kind;
use crate::wire::ros2::types;

/// Commands kept for later steps per vehicle, at most.
const MAX_PENDING: usize = 4096;

/// A step's state is published again if no command came within this, then twice as long
/// each time, up to [`MAX_RESEND`].
const FIRST_RESEND: Duration = Duration::from_millis(20);
/// The longest pause between two publications of a step's state.
const MAX_RESEND: Duration = Duration::from_millis(500);
/// The longest wait for a command: how soon a stop request is seen.
const COMMAND_POLL: Duration = Duration::from_millis(50);

/// The topic vehicle `id` takes its commands from.
pub fn command_topic(id: u32) -> Topic {
    Topic {
        name: format!("/auv_{id}/cmd_wrench"),
        ty: types::WRENCH_STAMPED,
    }
}

/// One driven vehicle.
struct Vehicle {
    id: u32,
    topic: String,
    /// Its publishers of [`VehicleTopic::STATE`].
    state: Vec<Publisher>,
    /// Commands for later steps, by stamp (ns).
    pending: BTreeMap<u64, Vec3>,
}

/// The τ of vehicles driven from ROS 2 (module docs).
pub struct Ros2Commands {
    vehicles: Vec<Vehicle>,
    clock: Publisher,
    rx: mpsc::Receiver<(usize, Vec<u8>)>,
    _subscribers: Vec<zenoh::pubsub::Subscriber<()>>,
    _tokens: Vec<zenoh::liveliness::LivelinessToken>,
    dt_ns: u64,
    dt_s: f64,
    timeout: Duration,
    watch: Watch,
    /// Commands ignored so far, and why the last one was.
    ignored: u64,
    last_ignored: String,
    buf: Vec<u8>,
}

impl Ros2Commands {
    /// Vehicles `ids` of `plan` driven over `participant`, each step waiting up to `timeout` (and
    /// stopping if `watch` says so).
    pub fn new(
        participant: &Participant,
        plan: &Plan,
        ids: &[u32],
        timeout: Duration,
        watch: Watch,
    ) -> Result<Self, OutputError> {
        let n = plan.topology.agents();
        let topics = crate::output::ros2::topics(n);
        let index = crate::output::ros2::Index::new(n);
        let (tx, rx) = mpsc::channel();
        let mut vehicles = Vec::new();
        let mut subscribers = Vec::new();
        let mut tokens = Vec::new();
        for (slot, &id) in ids.iter().enumerate() {
            let t = command_topic(id);
            let tx = tx.clone();
            subscribers.push(
                participant
                    .session()
                    .declare_subscriber(participant.key(&t))
                    .callback(move |s| {
                        let _ = tx.send((slot, s.payload().to_bytes().into_owned()));
                    })
                    .wait()
                    .map_err(|e| OutputError::Ros2 {
                        what: format!("subscribe to {}", t.name),
                        detail: e.to_string(),
                    })?,
            );
            tokens.push(participant.declare(&t, Kind::Subscription)?.0);
            let mut state = Vec::with_capacity(VehicleTopic::STATE.len());
            for vt in VehicleTopic::STATE {
                state.push(participant.publisher(&topics[index.vehicle(id, vt)])?);
            }
            vehicles.push(Vehicle {
                id,
                topic: t.name,
                state,
                pending: BTreeMap::new(),
            });
        }
        Ok(Self {
            vehicles,
            clock: participant.publisher(&topics[index.clock()])?,
            rx,
            _subscribers: subscribers,
            _tokens: tokens,
            dt_ns: dt_ns(plan.scenario.dt_s),
            dt_s: plan.scenario.dt_s,
            timeout,
            watch,
            ignored: 0,
            last_ignored: String::new(),
            buf: Vec::with_capacity(512),
        })
    }

    fn driver(e: OutputError) -> StepError {
        StepError::Backend(BackendError::Driver(e.to_string()))
    }

    /// Publishes step k's `/clock` and every driven vehicle's state at t_k.
    fn publish(&mut self, k: u64, nodes: &InProcess) -> Result<(), StepError> {
        let stamp = Stamp::of_ns(k * self.dt_ns);
        messages::clock(&mut self.buf, stamp);
        self.clock.put(&self.buf).map_err(Self::driver)?;
        let s = State::of(nodes, k, self.dt_s);
        for v in &mut self.vehicles {
            let i = 3 * (v.id as usize - 1);
            let planar = |a: &[f64]| Planar {
                x: a[i],
                y: a[i + 1],
                psi: a[i + 2],
            };
            let state = VehicleState {
                pose: planar(&s.eta),
                twist: [s.nu[i], s.nu[i + 1], s.nu[i + 2]],
                reference: planar(&s.eta_ref),
                tau: [s.tau[i], s.tau[i + 1], s.tau[i + 2]],
            };
            for (p, t) in v.state.iter_mut().zip(VehicleTopic::STATE) {
                encode_vehicle(&mut self.buf, t, stamp, v.id, &state);
                p.put(&self.buf).map_err(Self::driver)?;
            }
        }
        Ok(())
    }

    /// A command received for vehicle `slot`, kept for its step (`now_ns`: the step waited
    /// for; earlier ones are stale).
    fn take(&mut self, slot: usize, data: &[u8], now_ns: u64) {
        let v = &mut self.vehicles[slot];
        let frame = format!("auv_{}", v.id);
        let why = match decode_wrench_stamped(data) {
            Err(e) => Some(format!("not a WrenchStamped: {e}")),
            Ok(c) if !(c.frame_id.is_empty() || c.frame_id == frame) => Some(format!(
                "frame_id {:?}, not {frame:?} (the body frame)",
                c.frame_id
            )),
            Ok(c) => {
                let tau = Vec3::new(c.force[0], c.force[1], c.torque[2]);
                let ns = c.stamp.ns();
                if c.stamp.sec < 0 || c.stamp.nanosec >= 1_000_000_000 {
                    Some(format!(
                        "stamp {}.{:09} is not a time",
                        c.stamp.sec, c.stamp.nanosec
                    ))
                } else if !tau.iter().all(|t| t.is_finite()) {
                    Some(format!(
                        "τ = ({}, {}, {}) is not finite",
                        tau[0], tau[1], tau[2]
                    ))
                } else if ns < now_ns {
                    Some(format!(
                        "stamped t = {} s, before the step waited for",
                        ns as f64 * 1e-9
                    ))
                } else if v.pending.len() >= MAX_PENDING && !v.pending.contains_key(&ns) {
                    Some(format!("more than {MAX_PENDING} commands ahead of the run"))
                } else {
                    v.pending.insert(ns, tau);
                    None
                }
            }
        };
        if let Some(w) = why {
            self.ignored += 1;
            self.last_ignored = format!("{}: {w}", v.topic);
        }
    }
}

impl Commands for Ros2Commands {
    fn commands(
        &mut self,
        k: u64,
        nodes: &InProcess,
        tau: &mut [(u32, Vec3)],
    ) -> Result<(), StepError> {
        self.publish(k, nodes)?;
        let ns = k * self.dt_ns;
        let start = Instant::now();
        let deadline = start + self.timeout;
        let mut resend = FIRST_RESEND;
        let mut resend_at = start + resend;
        loop {
            // Whatever has arrived first, so that the step's own command is seen.
            while let Ok((slot, data)) = self.rx.try_recv() {
                self.take(slot, &data, ns);
            }
            for v in &mut self.vehicles {
                v.pending.retain(|&t, _| t >= ns);
            }
            if self.vehicles.iter().all(|v| v.pending.contains_key(&ns)) {
                for (slot, v) in tau.iter_mut().zip(&mut self.vehicles) {
                    *slot = (v.id, v.pending.remove(&ns).expect("there"));
                }
                return Ok(());
            }
            if let Some(signal) = self.watch.requested() {
                return Err(Interrupted { step: k, signal }.into());
            }
            let now = Instant::now();
            if now >= deadline {
                let v = self
                    .vehicles
                    .iter()
                    .find(|v| !v.pending.contains_key(&ns))
                    .expect("one is missing");
                return Err(BackendError::NoCommand {
                    vehicle: v.id,
                    topic: v.topic.clone(),
                    step: k,
                    t_s: ns as f64 * 1e-9,
                    timeout_s: self.timeout.as_secs_f64(),
                    ignored: match self.ignored {
                        0 => String::new(),
                        n => format!(
                            "; {n} commands ignored, the last one on {}",
                            self.last_ignored
                        ),
                    },
                }
                .into());
            }
            if now >= resend_at {
                // Nobody answered: the node may have missed the state (it subscribed late, or
                // its subscription had not reached this session yet). Say it again, less and
                // less often.
                self.publish(k, nodes)?;
                resend = (resend * 2).min(MAX_RESEND);
                resend_at = now + resend;
            }
            let wait = deadline.min(resend_at) - now;
            if let Ok((slot, data)) = self.rx.recv_timeout(wait.min(COMMAND_POLL)) {
                self.take(slot, &data, ns);
            }
        }
    }
}
