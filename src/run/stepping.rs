//! A run its caller steps: [`Sim`] takes the steps of an in-process run one call at a time,
//! through the one run loop ([`crate::run::lockstep::Loop`]) and the in-process backend
//! ([`crate::run::in_process::InProcess`]), into the in-memory outputs. Stepped to its end
//! it gives what [`crate::run::Run`] gives for the same plan on [`crate::run::Backend::InProcess`],
//! bit for bit (summary, `final_state_sha256`, telemetry).
//!
//! Between steps the caller may read the [`State`] at the current time t_k, plan a restart
//! of an agent at the next boundary (as `--kill`: it reloads the plan's W̄), and drive
//! vehicles from outside ([`crate::run::external`]: the τ it gives for a step is held over it;
//! with `residual` it is added to the controller's).

use std::sync::Arc;

use crate::Vec3;
use crate::config::plan::Plan;
use crate::output::Outputs;
use crate::output::recorder::Recorder;
use crate::run::error::RunError;
use crate::run::external::{Driven, External, Given};
use crate::run::in_process::InProcess;
use crate::run::lockstep::Loop;
use crate::run::signals::{StopFlag, Watch};
use crate::run::{Outcome, stopped};

pub use crate::run::external::{State, StateRows};

/// An in-process run stepped by its caller (module docs).
pub struct Sim {
    plan: Arc<Plan>,
    backend: InProcess,
    lp: Loop,
    external: External,
    /// The τ of the external vehicles for the next steps.
    given: Given,
    /// The storage of [`Driven`]'s τ, kept from step to step.
    scratch: Vec<(u32, Vec3)>,
    /// Set once the run can take no more steps (finished, diverged or stopped).
    ended: bool,
}

impl Sim {
    /// The run of `plan` at t = 0, its telemetry kept in memory, with the vehicles
    /// `external` driven by the caller (τ = 0 until told otherwise), their τ added to their
    /// controller's if `residual`.
    pub fn new(plan: Plan, external: &[u32], residual: bool) -> Result<Self, RunError> {
        Self::with_outputs(plan, external, residual, &Outputs::memory())
    }

    /// As [`Sim::new`], with these outputs (a batch's environments keep none,
    /// [`crate::run::batch`]).
    pub fn with_outputs(
        plan: Plan,
        external: &[u32],
        residual: bool,
        outputs: &Outputs,
    ) -> Result<Self, RunError> {
        let external = External::new(&plan, external, residual)?;
        let recorder = Recorder::create(&plan, outputs)?;
        // The caller watches for Ctrl-C itself between steps; nothing raises this flag.
        let lp = Loop::new(&plan, recorder, Watch::Flag(StopFlag::new()));
        let plan = Arc::new(plan);
        let backend = InProcess::new(plan.clone());
        let given = Given(
            external
                .ids()
                .iter()
                .map(|&id| (id, Vec3::zeros()))
                .collect(),
        );
        Ok(Self {
            plan,
            backend,
            lp,
            external,
            scratch: Vec::with_capacity(given.0.len()),
            given,
            ended: false,
        })
    }

    /// Whether the external vehicles' τ is added to their controller's.
    pub fn residual(&self) -> bool {
        self.external.residual()
    }

    /// The plan.
    pub fn plan(&self) -> &Plan {
        &self.plan
    }

    /// The vehicles driven from outside, ascending.
    pub fn external(&self) -> &[u32] {
        self.external.ids()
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
        for (id, t) in &mut self.given.0 {
            *t = tau.iter().find(|(j, _)| j == id).expect("checked").1;
        }
        let scratch = std::mem::take(&mut self.scratch);
        let mut driven =
            Driven::reusing(&mut self.backend, &self.external, &mut self.given, scratch);
        for _ in 0..n {
            if let Err(e) = self.lp.step(&mut driven, &mut |_| {}) {
                self.ended = true;
                return Err(stopped(self.lp.take_recorder(), e, None));
            }
        }
        self.scratch = driven.into_scratch();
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
            if !self.external.ids().contains(id) {
                return Err(RunError::usage(format!(
                    "tau for vehicle {id}: it is not external (external: {:?})",
                    self.external.ids()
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
            .ids()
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
        State::of(&self.backend, self.lp.next_step(), self.plan.scenario.dt_s)
    }

    /// [`Sim::state`]'s arrays written into `rows`, without allocating.
    pub fn write_state(&self, rows: &mut StateRows<'_>) {
        rows.write(&self.backend);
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
