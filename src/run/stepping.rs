//! A run its caller steps: [`Sim`] takes the steps of an in-process run one call at a time,
//! through the one run loop ([`crate::run::lockstep::Loop`]) and the in-process backend
//! ([`crate::run::in_process::InProcess`]), into the in-memory outputs. Stepped to its end
//! it gives what [`crate::run::Run`] gives for the same plan on [`crate::run::Backend::InProcess`],
//! bit for bit (summary, `final_state_sha256`, telemetry).
//!
//! Between steps the caller may read the [`State`] at the current time t_k, plan a restart
//! of an agent at the next boundary (as `--kill`: it reloads the plan's W̄), and drive
//! vehicles from outside: an *external* vehicle takes the τ its caller gives for each step
//! (held over the step, through its thrusters' limits) instead of its controller's; its
//! observer (layer 1) still runs and its estimates still reach its out-neighbours, so the
//! rest of the formation sees no difference in who drives it. Its network neither acts nor
//! learns (no W̄ of it is saved). With `residual`, the τ given is added to its controller's
//! instead (the controller and its learning go on): a learned correction on top of the
//! paper's law.

use std::sync::Arc;

use crate::Vec3;
use crate::config::plan::Plan;
use crate::model::integration::Drive;
use crate::output::Outputs;
use crate::output::metrics::planar_error;
use crate::output::recorder::Recorder;
use crate::run::error::RunError;
use crate::run::in_process::InProcess;
use crate::run::lockstep::Loop;
use crate::run::signals::{StopFlag, Watch};
use crate::run::{Outcome, stopped};

/// Every agent at the current time t_k of a [`Sim`], arrays row-major by agent (index =
/// id − 1).
#[derive(Debug, Clone, PartialEq)]
pub struct State {
    /// k, the next step to take.
    pub step: u64,
    /// t_k, s.
    pub t_s: f64,
    /// η(t_k), (N, 3).
    pub eta: Vec<f64>,
    /// ν(t_k), (N, 3).
    pub nu: Vec<f64>,
    /// χ̂(t_k), each agent's estimate of the leader's state, (N, 6).
    pub chi_hat: Vec<f64>,
    /// Â(t_k), each agent's estimate of A₀, (N, 6, 6) (row, column).
    pub a_hat: Vec<f64>,
    /// η̂ᵢ(t_k) + dᵢ*, the reference its layer 1 gives it (what its controller tracks),
    /// (N, 3).
    pub eta_ref: Vec<f64>,
    /// η₀(t_k) + dᵢ*, its true reference, (N, 3).
    pub reference: Vec<f64>,
    /// The τ commanded over the last step (its controller's or its caller's; before the
    /// thrusters' limits), (N, 3); zeros before the first step.
    pub tau: Vec<f64>,
    /// ‖(x, y) − the true reference's (x, y)‖ at t_k, m, (N,) (telemetry's
    /// `tracking_error_m`).
    pub tracking_error: Vec<f64>,
    /// The leader's χ₀(t_k), (6,).
    pub leader: Vec<f64>,
}

/// An in-process run stepped by its caller (module docs).
pub struct Sim {
    plan: Arc<Plan>,
    backend: InProcess,
    lp: Loop,
    external: Vec<u32>,
    /// The external vehicles' τ is added to their controller's.
    residual: bool,
    /// Set once the run can take no more steps (finished, diverged or stopped).
    ended: bool,
}

impl Sim {
    /// The run of `plan` at t = 0, its telemetry kept in memory, with the vehicles
    /// `external` driven by the caller (τ = 0 until told otherwise), their τ added to their
    /// controller's if `residual`.
    pub fn new(plan: Plan, external: &[u32], residual: bool) -> Result<Self, RunError> {
        let n = plan.topology.agents();
        let mut external = external.to_vec();
        external.sort_unstable();
        external.dedup();
        if let Some(bad) = external.iter().find(|&&id| !(1..=n).contains(&id)) {
            return Err(RunError::usage(format!(
                "external vehicle {bad} is not an agent of {} (agents are 1..={n})",
                plan.topology_source
            )));
        }
        let recorder = Recorder::create(&plan, &Outputs::memory())?;
        // The caller watches for Ctrl-C itself between steps; nothing raises this flag.
        let lp = Loop::new(&plan, recorder, Watch::Flag(StopFlag::new()));
        let plan = Arc::new(plan);
        let backend = InProcess::new(plan.clone());
        let mut sim = Self {
            plan,
            backend,
            lp,
            external,
            residual,
            ended: false,
        };
        for id in sim.external.clone() {
            sim.drive(id, Vec3::zeros());
        }
        Ok(sim)
    }

    fn drive(&mut self, id: u32, tau: Vec3) {
        let d = if self.residual {
            Drive::Add(tau)
        } else {
            Drive::Replace(tau)
        };
        self.backend.drive_externally(id, Some(d));
    }

    /// Whether the external vehicles' τ is added to their controller's.
    pub fn residual(&self) -> bool {
        self.residual
    }

    /// The plan.
    pub fn plan(&self) -> &Plan {
        &self.plan
    }

    /// The vehicles driven from outside, ascending.
    pub fn external(&self) -> &[u32] {
        &self.external
    }

    /// The next step k.
    pub fn next_step(&self) -> u64 {
        self.lp.next_step()
    }

    /// The steps left to take.
    pub fn steps_left(&self) -> u64 {
        if self.ended {
            0
        } else {
            self.plan.scenario.steps() - self.lp.next_step()
        }
    }

    /// Whether every step is taken.
    pub fn done(&self) -> bool {
        self.lp.done()
    }

    /// Takes `n` steps, the external vehicles driven by `tau` (one τ for each of them,
    /// `(id, τ)`, held over the `n` steps). Refused, with nothing done, if the run has
    /// fewer steps left or `tau` does not name exactly the external vehicles. A
    /// divergence ends the run: the error carries the telemetry so far.
    pub fn step(&mut self, n: u64, tau: &[(u32, Vec3)]) -> Result<(), RunError> {
        self.check_step(n, tau)?;
        for &(id, t) in tau {
            self.drive(id, t);
        }
        for _ in 0..n {
            if let Err(e) = self.lp.step(&mut self.backend, &mut |_| {}) {
                self.ended = true;
                return Err(stopped(self.lp.take_recorder(), e, None));
            }
        }
        Ok(())
    }

    /// The error [`Sim::step`] would refuse `n` steps with `tau` with, if any (nothing is
    /// done).
    pub fn check_step(&self, n: u64, tau: &[(u32, Vec3)]) -> Result<(), RunError> {
        let left = self.steps_left();
        if n > left {
            return Err(RunError::usage(format!(
                "step({n}): the run has {left} steps left (duration_s = {} s of {} s steps)",
                self.plan.scenario.duration_s, self.plan.scenario.dt_s
            )));
        }
        for (i, (id, t)) in tau.iter().enumerate() {
            if !self.external.contains(id) {
                return Err(RunError::usage(format!(
                    "tau for vehicle {id}: it is not external (external: {:?})",
                    self.external
                )));
            }
            if tau[..i].iter().any(|(j, _)| j == id) {
                return Err(RunError::usage(format!("tau for vehicle {id} given twice")));
            }
            if let Some(v) = t.iter().find(|v| !v.is_finite()) {
                return Err(RunError::usage(format!(
                    "tau for vehicle {id}: {v} is not a finite force or moment"
                )));
            }
        }
        if let Some(missing) = self
            .external
            .iter()
            .find(|id| !tau.iter().any(|(j, _)| j == *id))
        {
            return Err(RunError::usage(format!(
                "vehicle {missing} is external: give its tau for the step"
            )));
        }
        Ok(())
    }

    /// Restarts agent `id` at the next step boundary as `--kill` does (it reloads the
    /// plan's W̄; an external vehicle stays external).
    pub fn kill(&mut self, id: u32) -> Result<(), RunError> {
        if self.steps_left() == 0 {
            return Err(RunError::usage(format!(
                "kill({id}): the run has no step left"
            )));
        }
        self.backend.kill(id, self.lp.next_step())
    }

    /// Every agent at the current time (before the next step).
    pub fn state(&self) -> State {
        let ls = self.backend.lockstep();
        let agents = ls.agents();
        let n = agents.len();
        let chi0 = *ls.leader().state();
        let leader_eta = chi0.fixed_rows::<3>(0).into_owned();
        let mut s = State {
            step: self.lp.next_step(),
            t_s: self.lp.next_step() as f64 * self.plan.scenario.dt_s,
            eta: Vec::with_capacity(3 * n),
            nu: Vec::with_capacity(3 * n),
            chi_hat: Vec::with_capacity(6 * n),
            a_hat: Vec::with_capacity(36 * n),
            eta_ref: Vec::with_capacity(3 * n),
            reference: Vec::with_capacity(3 * n),
            tau: vec![0.0; 3 * n],
            tracking_error: Vec::with_capacity(n),
            leader: chi0.iter().copied().collect(),
        };
        for a in agents {
            let (eta, offset, est) = (a.eta(), a.offset(), a.estimate());
            s.eta.extend(eta.iter());
            s.nu.extend(a.nu().iter());
            s.chi_hat.extend(est.chi.iter());
            for r in 0..6 {
                s.a_hat.extend((0..6).map(|c| est.a[(r, c)]));
            }
            s.eta_ref
                .extend((est.chi.fixed_rows::<3>(0).into_owned() + offset).iter());
            s.reference.extend((leader_eta + offset).iter());
            s.tracking_error
                .push(planar_error(&eta, &leader_eta, &offset));
        }
        for (i, r) in self.backend.reports().iter().enumerate() {
            s.tau[3 * i..3 * i + 3].copy_from_slice(r.tau.as_slice());
        }
        s
    }

    /// After the last step: the outcome, as [`crate::run::Run::execute`] returns it (the
    /// telemetry and W̄ in `memory`). Refused while steps are left, or once taken.
    pub fn finish(&mut self) -> Result<Outcome, RunError> {
        if self.ended || !self.lp.done() {
            return Err(RunError::usage(format!(
                "finish(): {}",
                if self.ended {
                    "the run has ended already".to_string()
                } else {
                    format!("the run has {} steps left", self.steps_left())
                }
            )));
        }
        self.ended = true;
        match self.lp.finish(&self.plan, &mut self.backend) {
            Ok(c) => Ok(Outcome {
                summary: c.summary,
                finals: c.finals,
                memory: c.memory,
                files: Vec::new(),
            }),
            Err(e) => Err(stopped(self.lp.take_recorder(), e, None)),
        }
    }
}
