//! One AUV agent: its vehicle, its layer-1 observer and its layer-2 controller, and
//! [`Agent::step`], the only code that advances an agent. The in-process runner and the
//! agent process both call it, so both produce the same bits.
//!
//! Contract of a step k (model-decisions §16–17): given the messages its in-neighbours
//! sent at t_k, the agent passes them through its links ([`crate::world::channel`]: on the default
//! ideal channel it then holds exactly the t_k estimates), and integrates (η, ν, χ̂, Â, Ŵ)
//! from t_k to t_{k+1} with `substeps` RK4 substeps on the estimates it holds: fixed
//! (`neighbour_hold = "zoh"`) or each χ̂ⱼ propagated with its own Âⱼ from the time it was
//! sent (`"model"`, decisions B11, B13); an in-neighbour never heard from contributes
//! nothing. It adds Ŵ(t_{k+1}) into its W̄ window if t_{k+1} is in it (learning); checks
//! the new state for divergence (model-decisions §15); and reports the quantities at t_k.
//! The agent reads no clock, no global information and nothing of its neighbours but what
//! its links hold.

use sha2::Digest;

use std::sync::Arc;

use crate::model::controller::policy::Mlp;
use crate::model::controller::{ControllerConfig, Gains, Law, Mode};
use crate::model::expm::expm;
use crate::model::integration::{self, Drive, Dynamics, LawScratch, Moment, Scratch, Small};
use crate::model::observer::{Coupling, Estimate, NeighbourHold, ObserverGains};
use crate::model::plant::{Plant, VehicleConfig};
use crate::model::rbf::{self, Lattice, LatticeSpec, Weights};
use crate::model::weights::{Knowledge, WindowMean};
use crate::world::channel::{Links, LinksInto};
use crate::world::environment::{Environment, EnvironmentConfig, Noise};
use crate::world::modem::{Predict, Sender, held_as_sent};
use crate::{Mat6, Vec3, Vec6};

/// What node j sends at t_k: its estimate, and its true position (x, y), m, which only the
/// channel's physics reads (range), never an observer.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Message {
    /// (χ̂ⱼ(t_k), Âⱼ(t_k)), or (χ₀, A₀) for node 0, as the receivers decode it
    /// ([`crate::world::modem::Encoding`]).
    pub estimate: Estimate,
    /// The sender's (x, y) at t_k, m (node 0: the virtual leader's).
    pub position: [f64; 2],
    /// Whether its modem sent it at all (its chances and its event trigger,
    /// [`crate::world::modem::Sender`]); a message not sent reaches no one.
    pub sent: bool,
}

impl Message {
    /// Node 0's message as today's plain modem sends it: the leader's exact (χ₀, A₀), sent
    /// from the leader's position.
    pub fn of_leader(estimate: Estimate) -> Self {
        Self {
            position: [estimate.chi[0], estimate.chi[1]],
            estimate,
            sent: true,
        }
    }

    /// What a node whose modem is `sender` sends at step k of its `estimate` from
    /// `position`, its receivers holding what they have with `hold` (its event trigger
    /// compares with that) over steps of `dt_s`.
    pub fn sent_by(
        sender: &mut Sender,
        k: u64,
        estimate: Estimate,
        position: [f64; 2],
        (hold, dt_s): (NeighbourHold, f64),
    ) -> Self {
        let mut estimate = estimate;
        let model = |chi: &[f64], a: &[f64], steps: u64| -> [f64; 6] {
            let a = Mat6::from_column_slice(a);
            let held = expm(&(a * (steps as f64 * dt_s))) * Vec6::from_column_slice(chi);
            held.into()
        };
        let predict: &Predict<'_> = match hold {
            NeighbourHold::Zoh => &held_as_sent,
            NeighbourHold::Model => &model,
        };
        let sent = sender.send(
            k,
            estimate.chi.as_mut_slice(),
            estimate.a.as_mut_slice(),
            predict,
        );
        Self {
            estimate,
            position,
            sent,
        }
    }

    /// Node 0's message at step k through its modem `sender` (receivers holding with `hold`).
    pub fn of_leader_by(
        sender: &mut Sender,
        k: u64,
        estimate: Estimate,
        hold: (NeighbourHold, f64),
    ) -> Self {
        Self::sent_by(
            sender,
            k,
            estimate,
            [estimate.chi[0], estimate.chi[1]],
            hold,
        )
    }
}

/// Why an agent stopped.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum AgentError {
    /// The state became non-finite or absurdly large.
    #[error("agent {agent} diverged at t = {t_s} s: {quantity} = {value:e} {why}")]
    Diverged {
        /// The agent.
        agent: u32,
        /// Simulated time of the state found, s.
        t_s: f64,
        /// Which quantity, e.g. `nu[2] (r, rad/s)`.
        quantity: String,
        /// Its value.
        value: f64,
        /// "is not finite" or "exceeds divergence_limit = …".
        why: String,
    },
}

/// What an agent reports for the start t_k of a step.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StepReport {
    /// k.
    pub step: u64,
    /// t_k, s.
    pub t_s: f64,
    /// η(t_k).
    pub eta: Vec3,
    /// ν(t_k).
    pub nu: Vec3,
    /// χ̂(t_k) (the estimate of the leader's state).
    pub chi_hat: nalgebra::Vector6<f64>,
    /// Â(t_k) (the estimate of the leader's matrix A₀).
    pub a_hat: Mat6,
    /// η̂_d(t_k) = η̂ + dᵢ*, the reference the controller tracks.
    pub eta_ref: Vec3,
    /// α(t_k).
    pub alpha: Vec3,
    /// τ(t_k).
    pub tau: Vec3,
    /// ŴᵀS(Z(t_k)) (learning) or W̄ᵀS(Z(t_k)) (recall).
    pub nn: Vec3,
    /// Σ|Ŵₖ| at t_k, per output.
    pub w_abs_sum: Vec3,
    /// A sample of individual weights at t_k: Ŵₖ (or W̄ₖ) at the [`WEIGHT_SAMPLE`] neurons
    /// [`Agent::sampled_neurons`], index 8(k − 1) + m.
    pub w_sample: [f64; WEIGHT_SAMPLE_LEN],
    /// The mean wall time of the law's samples over the step from t_k ([`Law::sample`]: the
    /// `mpc` law's QP solves), s; 0 for a law that does not sample (or did not this step). A
    /// measurement, not part of the simulation: it differs from run to run and enters nothing
    /// but the solve-time KPIs.
    pub law_s: f64,
    /// Whether its t_k message went out ([`Message::sent`]): the shared medium's input.
    pub sent: bool,
}

/// Neurons per output in [`StepReport::w_sample`].
pub const WEIGHT_SAMPLE: usize = 8;
/// Length of [`StepReport::w_sample`] (three outputs).
pub const WEIGHT_SAMPLE_LEN: usize = 3 * WEIGHT_SAMPLE;

impl StepReport {
    /// An all-zero report for step `step` at `t_s` (benchmarks with trivial agents).
    pub fn zero(step: u64, t_s: f64) -> Self {
        Self {
            step,
            t_s,
            eta: Vec3::zeros(),
            nu: Vec3::zeros(),
            chi_hat: nalgebra::Vector6::zeros(),
            a_hat: Mat6::zeros(),
            eta_ref: Vec3::zeros(),
            alpha: Vec3::zeros(),
            tau: Vec3::zeros(),
            nn: Vec3::zeros(),
            w_abs_sum: Vec3::zeros(),
            w_sample: [0.0; WEIGHT_SAMPLE_LEN],
            law_s: 0.0,
            sent: true,
        }
    }
}

/// What one agent is made of: its vehicle and the scenario's tables that concern one agent
/// ([`crate::config::scenario::Scenario::agent`] gathers them).
#[derive(Debug, Clone, Copy)]
pub struct Setup<'a> {
    /// The vehicle (its id is the agent's).
    pub vehicle: &'a VehicleConfig,
    /// Layer-1 gains.
    pub observer: &'a ObserverGains,
    /// Layer-2 gains.
    pub controller: &'a ControllerConfig,
    /// The RBF lattice.
    pub lattice: LatticeSpec,
    /// The water and the sensors.
    pub environment: &'a EnvironmentConfig,
    /// How in-neighbours' estimates are held over a step.
    pub neighbour_hold: NeighbourHold,
    /// The communication step h, s.
    pub dt_s: f64,
    /// RK4 substeps per step.
    pub substeps: u32,
    /// The divergence limit (model-decisions §15).
    pub divergence_limit: f64,
    /// The W̄ window, s.
    pub learning_window_s: [f64; 2],
    /// The scenario seed.
    pub seed: u64,
    /// A law of the caller's own ([`crate::config::plan::Plan::with_law`]) instead of the
    /// one `controller.kind` names; `None`: that one.
    pub law: Option<&'a Arc<dyn Law>>,
    /// Its modem's sending side ([`crate::world::medium::Modems`]); today's plain one unless
    /// the plan gives another.
    pub sender: Sender,
    /// Whether the run has the shared medium (which tells its links each message's fate,
    /// [`Agent::medium`]) rather than per-link channels.
    pub shared_medium: bool,
}

/// One agent.
#[derive(Debug, Clone)]
pub struct Agent {
    id: u32,
    dynamics: Dynamics,
    dt: f64,
    substeps: u32,
    divergence_limit: f64,
    step: u64,
    x: Small,
    w: Weights,
    w_abs_sum: Vec3,
    window: Option<WindowMean>,
    window_s: [f64; 2],
    scratch: Scratch,
    sampled: [usize; WEIGHT_SAMPLE],
    hold: NeighbourHold,
    /// The couplings at every half substep (model hold), reused every step.
    sched: Vec<Coupling>,
    /// What it hears of its in-neighbours.
    links: Links<Estimate>,
    /// τ given from outside for its next steps, `None`: the paper's controller alone.
    command: Option<Drive>,
    /// The law of layer 2 when it is not the DDL's (`[controller] kind`), its state and its
    /// buffers.
    law: Option<LawRun>,
    /// Its modem's sending side.
    sender: Sender,
    /// What it sends at the current step.
    outgoing: Message,
    /// A trained policy that drives it (`kind = "policy"`), unless a caller does.
    policy: Option<PolicyRun>,
}

/// A trained policy as an agent runs it: the network and its buffers.
#[derive(Debug, Clone)]
struct PolicyRun {
    net: Mlp,
    scratch: Vec<f64>,
}

impl PolicyRun {
    /// How it drives the vehicle over the step from `x` at t_k: τ from η and ν as the sensors
    /// give them (`noise`) and the layer-1 reference η̂ + `offset`, held over the step.
    fn drive(&mut self, x: &Small, offset: &Vec3, noise: Option<&Noise>) -> Drive {
        let (eta, nu) = integration::sensed(x, noise);
        let eta_ref = x.est.chi.fixed_rows::<3>(0).into_owned() + offset;
        let tau = self.net.act(&eta, &nu, &eta_ref, &mut self.scratch);
        if self.net.residual {
            Drive::Add(tau)
        } else {
            Drive::Replace(tau)
        }
    }
}

/// A [`Law`] as an agent runs it: the law, its state (integrated with the vehicle) and the
/// buffers of its RK4.
#[derive(Debug, Clone)]
struct LawRun {
    law: Arc<dyn Law>,
    state: Vec<f64>,
    scratch: LawScratch,
}

impl LawRun {
    fn new(law: Arc<dyn Law>) -> Self {
        let n = law.states();
        let mut state = vec![0.0; n];
        law.initial_state(&mut state);
        Self {
            law,
            state,
            scratch: LawScratch::new(n),
        }
    }
}

impl Agent {
    /// The agent of a validated `setup` at t = 0 with the paper's initial conditions (zero
    /// observer, Ŵ = 0 when learning), hearing its in-neighbours over `links`
    /// ([`crate::world::topology::Topology::links_into`]). `recall` must be given in recall
    /// mode (W̄, checked by [`Knowledge::load`]) and is ignored when learning.
    ///
    /// # Panics
    /// If recall mode lacks knowledge, or it does not fit the lattice.
    pub fn new(
        setup: &Setup<'_>,
        links: &LinksInto,
        mode: Mode,
        recall: Option<&Knowledge>,
    ) -> Self {
        let v = setup.vehicle;
        let id = v.id;
        let lattice = Lattice::new(setup.lattice);
        let len = 3 * lattice.neurons();
        let law = setup
            .law
            .cloned()
            .or_else(|| {
                setup
                    .controller
                    .law(v, setup.dt_s / f64::from(setup.substeps))
            })
            .map(LawRun::new);
        let replacing_policy = setup.law.is_none()
            && setup
                .controller
                .trained_policy()
                .is_some_and(|n| !n.residual);
        let (w, window) = match mode {
            // A law other than the DDL's, or a policy in its place, has no network: Ŵ stays 0
            // and nothing is learned.
            _ if law.is_some() || replacing_policy => (rbf::zero_weights(len), None),
            Mode::Learn => (
                rbf::zero_weights(len),
                Some(WindowMean::for_window(
                    setup.learning_window_s,
                    setup.dt_s,
                    len,
                )),
            ),
            Mode::Recall => {
                let k = recall.expect("recall mode needs W-bar");
                assert_eq!(k.weights.len(), len, "W-bar has the lattice's size");
                (rbf::weights_from(&k.weights), None)
            }
        };
        let scratch = Scratch::new(&lattice);
        let sampled = lattice.neurons_around(&Vec3::zeros());
        let mut agent = Self {
            id,
            dynamics: Dynamics {
                plant: Plant::new(v),
                observer: *setup.observer,
                gains: Gains::from(setup.controller),
                offset: Vec3::from(v.offset),
                lattice,
                mode,
                env: Environment::of(setup.environment, v.tau_limit, setup.seed),
            },
            dt: setup.dt_s,
            substeps: setup.substeps,
            divergence_limit: setup.divergence_limit,
            step: 0,
            x: Small {
                eta: Vec3::from(v.eta0),
                nu: Vec3::from(v.nu0),
                est: Estimate::zero(),
            },
            w,
            w_abs_sum: Vec3::zeros(),
            window,
            window_s: setup.learning_window_s,
            scratch,
            sampled,
            hold: setup.neighbour_hold,
            sched: match setup.neighbour_hold {
                NeighbourHold::Zoh => Vec::new(),
                NeighbourHold::Model => {
                    vec![Coupling::zoh(std::iter::empty()); 2 * setup.substeps as usize + 1]
                }
            },
            links: Links::on(links, setup.seed, setup.shared_medium),
            command: None,
            policy: match setup.law {
                Some(_) => None,
                None => setup.controller.trained_policy().map(|n| PolicyRun {
                    net: n.clone(),
                    scratch: vec![0.0; 2 * n.widest()],
                }),
            },
            law,
            sender: setup.sender,
            outgoing: Message::of_leader(Estimate::zero()),
        };
        agent.outgoing = agent.next_message();
        let n = agent.dynamics.lattice.neurons();
        agent.w_abs_sum =
            Vec3::from_fn(|k, _| agent.w[k * n..(k + 1) * n].iter().map(|x| x.abs()).sum());
        if let Some(win) = agent.window.as_mut() {
            win.add(0, &agent.w);
        }
        agent
    }

    /// The agent of `setup` restarted at step boundary `step` (docs: [`crate::config::faults`]): its vehicle at
    /// η, ν, its observer at `estimate`, and the constant-W̄ law of eq. (42) with `knowledge`,
    /// whatever the run's mode; under a law other than the DDL's ([`Law`]), that law from its
    /// initial state (it has no knowledge to reload). Everything else an agent remembers is
    /// gone, its links' inboxes too.
    ///
    /// # Panics
    /// As [`Agent::new`]: without `knowledge` under the DDL law.
    pub fn rejoin(
        setup: &Setup<'_>,
        links: &LinksInto,
        knowledge: Option<&Knowledge>,
        step: u64,
        (eta, nu): (Vec3, Vec3),
        estimate: Estimate,
    ) -> Self {
        let mut agent = Self::new(setup, links, Mode::Recall, knowledge);
        agent.step = step;
        agent.x = Small {
            eta,
            nu,
            est: estimate,
        };
        // A modem that restarts has forgotten what it sent.
        agent.sender.restart();
        agent.outgoing = agent.next_message();
        agent
    }

    /// The agent id.
    pub fn id(&self) -> u32 {
        self.id
    }

    /// The current step k (the state is at t_k).
    pub fn current_step(&self) -> u64 {
        self.step
    }

    /// Learning or recall.
    pub fn mode(&self) -> Mode {
        self.dynamics.mode
    }

    /// The simulated vehicle (for evaluation; the controller never uses it).
    pub fn plant(&self) -> &Plant {
        &self.dynamics.plant
    }

    /// The lattice.
    pub fn lattice(&self) -> &Lattice {
        &self.dynamics.lattice
    }

    /// The formation offset dᵢ*.
    pub fn offset(&self) -> Vec3 {
        self.dynamics.offset
    }

    /// The estimate this agent publishes at the current step: (χ̂(t_k), Â(t_k)).
    pub fn estimate(&self) -> Estimate {
        self.x.est
    }

    /// What it sends at the current step: its estimate (as the receivers decode it) and its
    /// true position at t_k, and whether its modem sends it.
    pub fn message(&self) -> Message {
        self.outgoing
    }

    /// Its modem's message of the current state (once per step: the trigger remembers).
    fn next_message(&mut self) -> Message {
        let position = [self.x.eta.x, self.x.eta.y];
        let hold = (self.hold, self.dt);
        Message::sent_by(&mut self.sender, self.step, self.x.est, position, hold)
    }

    /// η(t_k).
    pub fn eta(&self) -> Vec3 {
        self.x.eta
    }

    /// ν(t_k).
    pub fn nu(&self) -> Vec3 {
        self.x.nu
    }

    /// Ŵ (learning) or W̄ (recall), output-major.
    pub fn weights(&self) -> &[f64] {
        &self.w
    }

    /// The neurons whose weights [`StepReport::w_sample`] holds: the 2×2×2 around Z = 0
    /// ([`Lattice::neurons_around`]).
    pub fn sampled_neurons(&self) -> [usize; WEIGHT_SAMPLE] {
        self.sampled
    }

    /// What it hears of its in-neighbours (counts and held estimates).
    pub fn links(&self) -> &Links<Estimate> {
        &self.links
    }

    /// The shared medium's fate of the message node `from` sent at `step` (`Some(m)`: it is
    /// used from step m; `None`: lost): told by the runtime before the step it arrives at.
    pub fn medium(&mut self, from: u32, step: u64, arrival: Option<u64>) {
        self.links.decide(from, step, arrival);
    }

    /// η and ν as its sensors give them at its current time t_k (with the noise held over
    /// the step from t_k; the truth in a world without sensor noise): what layer 2 sees.
    pub fn sensed(&self) -> (Vec3, Vec3) {
        integration::sensed(
            &self.x,
            self.dynamics.env.noise_at(self.id, self.step).as_ref(),
        )
    }

    /// Drives the vehicle from outside from its next step on, the τ held over each step
    /// and applied through the thrusters' limits: [`Drive::Replace`] instead of the
    /// controller's τ (the network neither acts nor learns: Ŵ stays as it is, no W̄ is
    /// formed), [`Drive::Add`] on top of it (the controller and its learning go on). Its
    /// observer (layer 1) runs as before. `None` hands it back to the paper's controller.
    pub fn command(&mut self, drive: Option<Drive>) {
        self.command = drive;
    }

    /// How it is driven from outside, if it is.
    pub fn commanded(&self) -> Option<Drive> {
        self.command
    }

    /// Advances the agent from t_k to t_{k+1} (see the module docs), from the messages the
    /// nodes of its links (`links().nodes()`: every node it hears in some epoch, ascending)
    /// sent at t_k, in that order, as its links deliver them and held
    /// over the step as the scenario's `neighbour_hold` says.
    pub fn step<'a>(
        &mut self,
        messages: impl IntoIterator<Item = &'a Message>,
    ) -> Result<StepReport, AgentError> {
        let k = self.step;
        let position = [self.x.eta.x, self.x.eta.y];
        self.links.receive(
            k,
            position,
            messages
                .into_iter()
                .map(|m| (m.position, m.sent, m.estimate)),
        );
        match self.hold {
            NeighbourHold::Zoh => {
                let c = Coupling::zoh(
                    self.links
                        .held()
                        .filter_map(|h| h.message.map(|(_, e)| (h.weight, e))),
                );
                self.advance(|_| [&c; 3])
            }
            NeighbourHold::Model => {
                // The coupling at every half substep: Σⱼ aᵢⱼ e^{Âⱼτ} χ̂ⱼ(t_k), τ = m·h_s/2,
                // χ̂ⱼ(t_k) = e^{Âⱼ(t_k − t_s)} χ̂ⱼ(t_s) for an estimate sent at t_s.
                let mut sched = std::mem::take(&mut self.sched);
                let half = self.dt / f64::from(self.substeps) / 2.0;
                for c in sched.iter_mut() {
                    *c = Coupling::zoh(std::iter::empty());
                }
                for h in self.links.held() {
                    let Some((age, e)) = h.message else { continue };
                    let w = h.weight;
                    let phi = expm(&(e.a * half));
                    let mut chi = if age == 0 {
                        e.chi
                    } else {
                        expm(&(e.a * (age as f64 * self.dt))) * e.chi
                    };
                    for c in sched.iter_mut() {
                        c.chi_sum += chi * w;
                        c.a_sum += e.a * w;
                        c.degree += w;
                        chi = phi * chi;
                    }
                }
                let r = self.advance(|sub| {
                    let m = 2 * sub as usize;
                    [&sched[m], &sched[m + 1], &sched[m + 2]]
                });
                self.sched = sched;
                r
            }
        }
    }

    fn advance<'c>(
        &mut self,
        coupling: impl Fn(u32) -> integration::SubstepCoupling<'c>,
    ) -> Result<StepReport, AgentError> {
        let h = self.dt / f64::from(self.substeps);
        let k = self.step;
        let noise = self.dynamics.env.noise_at(self.id, k);
        // A caller's τ, else the trained policy's from the state at t_k, held over the step.
        let drive = match (self.command, self.policy.as_mut()) {
            (Some(d), _) => Some(d),
            (None, Some(p)) => Some(p.drive(&self.x, &self.dynamics.offset, noise.as_ref())),
            (None, None) => None,
        };
        let t_k = k as f64 * self.dt;
        let before = self.x;
        let abs_before = self.w_abs_sum;
        let n = self.dynamics.lattice.neurons();
        let w_sample = std::array::from_fn(|i| {
            self.w[(i / WEIGHT_SAMPLE) * n + self.sampled[i % WEIGHT_SAMPLE]]
        });
        let mut first = None;
        let mut law_s = 0.0;
        if let Some(run) = self.law.as_mut() {
            let replaced = matches!(drive, Some(Drive::Replace(_)));
            let every = run.law.sample_every().filter(|_| !replaced);
            let mut samples = 0u32;
            for sub in 0..self.substeps {
                let global = k * u64::from(self.substeps) + u64::from(sub);
                if every.is_some_and(|p| global.is_multiple_of(u64::from(p))) {
                    let started = std::time::Instant::now();
                    integration::law_sample(
                        &self.dynamics,
                        run.law.as_ref(),
                        &self.x,
                        &mut run.state,
                        coupling(sub)[0],
                        t_k + f64::from(sub) * h,
                        noise.as_ref(),
                    );
                    law_s += started.elapsed().as_secs_f64();
                    samples += 1;
                }
                let stage = integration::law_substep(
                    &self.dynamics,
                    run.law.as_ref(),
                    &mut self.x,
                    &mut run.state,
                    coupling(sub),
                    h,
                    Moment {
                        t: t_k + f64::from(sub) * h,
                        noise,
                        tau: drive,
                    },
                    &mut run.scratch,
                );
                if sub == 0 {
                    first = Some(stage);
                }
            }
            if samples > 0 {
                law_s /= f64::from(samples);
            }
        }
        // The DDL law's substeps (none under another law: it ran above).
        let ddl_substeps = if self.law.is_some() { 0 } else { self.substeps };
        for sub in 0..ddl_substeps {
            // The step's last weight pass also forms Σ|Ŵ| (reported and checked) and adds Ŵ
            // into the learning window.
            let extras = if sub + 1 == self.substeps {
                integration::PassExtras {
                    accumulate: match drive {
                        Some(Drive::Replace(_)) => None,
                        _ => self.window.as_mut().and_then(|win| win.slot(k + 1)),
                    },
                    abs_sum: true,
                }
            } else {
                integration::PassExtras::default()
            };
            let (stage, abs) = integration::substep(
                &self.dynamics,
                &mut self.x,
                &mut self.w,
                coupling(sub),
                h,
                Moment {
                    t: t_k + f64::from(sub) * h,
                    noise,
                    tau: drive,
                },
                &mut self.scratch,
                extras,
            );
            if let Some(abs) = abs {
                self.w_abs_sum = abs;
            }
            if sub == 0 {
                first = Some(stage);
            }
        }
        self.step = k + 1;
        self.check_divergence()?;
        let sent = self.outgoing.sent;
        self.outgoing = self.next_message();
        let stage = first.expect("at least one substep");
        Ok(StepReport {
            step: k,
            t_s: k as f64 * self.dt,
            eta: before.eta,
            nu: before.nu,
            chi_hat: before.est.chi,
            a_hat: before.est.a,
            eta_ref: stage.eta_ref,
            alpha: stage.backstep.alpha,
            tau: stage.tau,
            nn: stage.nn,
            w_abs_sum: abs_before,
            w_sample,
            law_s,
            sent,
        })
    }

    fn check_divergence(&self) -> Result<(), AgentError> {
        const ETA: [&str; 3] = ["x, m", "y, m", "psi, rad"];
        const NU: [&str; 3] = ["u, m/s", "v, m/s", "r, rad/s"];
        let limit = self.divergence_limit;
        let t_s = self.step as f64 * self.dt;
        let fail = |quantity: String, value: f64| {
            let why = if value.is_finite() {
                format!("exceeds divergence_limit = {limit:e}")
            } else {
                "is not finite".to_string()
            };
            Err(AgentError::Diverged {
                agent: self.id,
                t_s,
                quantity,
                value,
                why,
            })
        };
        let bad = |v: f64| !(v.abs() <= limit);
        for (i, (v, name)) in self.x.eta.iter().zip(ETA).enumerate() {
            if bad(*v) {
                return fail(format!("eta[{i}] ({name})"), *v);
            }
        }
        for (i, (v, name)) in self.x.nu.iter().zip(NU).enumerate() {
            if bad(*v) {
                return fail(format!("nu[{i}] ({name})"), *v);
            }
        }
        for i in 0..6 {
            if bad(self.x.est.chi[i]) {
                return fail(format!("chi_hat[{i}]"), self.x.est.chi[i]);
            }
        }
        for (i, v) in self.x.est.a.iter().enumerate() {
            if bad(*v) {
                return fail(format!("a_hat[{}][{}]", i % 6, i / 6), *v);
            }
        }
        for k in 0..3 {
            // Σ|Ŵₖ| is NaN or ∞ as soon as one weight is.
            if !self.w_abs_sum[k].is_finite() {
                return fail(format!("w_hat[{k}] (sum of |weights|)"), self.w_abs_sum[k]);
            }
        }
        Ok(())
    }

    /// W̄ from the learning window, or `None` in recall mode or if no step fell in the
    /// window.
    pub fn knowledge(&self) -> Option<Knowledge> {
        let win = self.window.as_ref()?;
        Some(Knowledge {
            agent: self.id,
            lattice: *self.dynamics.lattice.spec(),
            window_s: self.window_s,
            samples: win.count(),
            weights: win.mean()?,
        })
    }

    /// The internal state of its law when that is not the DDL's ([`Law::states`] numbers:
    /// the `pid` and `smc` laws' integral, the `adaptive` law's θ̂, the τ the `mpc` law
    /// holds); `None` under the DDL law.
    pub fn law_state(&self) -> Option<&[f64]> {
        self.law.as_ref().map(|run| run.state.as_slice())
    }

    /// The final-state vector: η, ν, χ̂, Â (row-major) and Ŵ (output-major), in that order.
    /// `final_state_sha256` is the SHA-256 of the little-endian bytes of these vectors,
    /// agents in order ([`hash_final_states`]).
    pub fn final_state(&self) -> Vec<f64> {
        let mut v = Vec::with_capacity(48 + self.w.len());
        v.extend(self.x.eta.iter());
        v.extend(self.x.nu.iter());
        v.extend(self.x.est.chi.iter());
        let a: &Mat6 = &self.x.est.a;
        for r in 0..6 {
            for c in 0..6 {
                v.push(a[(r, c)]);
            }
        }
        v.extend(self.w.iter());
        v
    }
}

/// The length of the small part of [`Agent::final_state`] (η, ν, χ̂, Â).
pub const FINAL_STATE_HEAD: usize = 3 + 3 + 6 + 36;

/// SHA-256 (hex) of the little-endian bytes of the agents' final-state vectors, in order.
pub fn hash_final_states<'a>(states: impl IntoIterator<Item = &'a [f64]>) -> String {
    let mut hasher = sha2::Sha256::new();
    for s in states {
        for v in s {
            hasher.update(v.to_le_bytes());
        }
    }
    hasher
        .finalize()
        .iter()
        .map(|b| format!("{b:02x}"))
        .collect()
}
