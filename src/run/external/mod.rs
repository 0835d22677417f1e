//! Vehicles driven from outside, one mechanism for every source of their τ: the Python
//! package's stepping `Sim` (its caller gives τ between steps, [`crate::run::stepping`]) and a
//! ROS 2 node (`--ros2-external I`, [`ros2`]).
//!
//! An *external* vehicle takes the τ its source gives for each step (held over the step,
//! through its thrusters' limits) instead of its controller's ([`Drive::Replace`]: its network
//! neither acts nor learns, so no W̄ of it is saved), or on top of it with `residual`
//! ([`Drive::Add`]: the controller and its learning go on). Its observer (layer 1) still runs
//! and its estimates still reach its out-neighbours, so the rest of the formation sees no
//! difference in who drives it. External vehicles run in the in-process backend: before
//! step k, [`Driven`] asks its [`Commands`] for the τ of each of them, given the nodes at t_k
//! ([`State`]), and hands the step to [`InProcess`].

#[cfg(feature = "ros2")]
pub mod ros2;

use crate::Vec3;
use crate::config::plan::Plan;
use crate::model::integration::Drive;
use crate::output::metrics::planar_error;
use crate::run::error::{RunError, StepError};
use crate::run::in_process::InProcess;
use crate::run::lockstep::{Final, StepOutput, Stepper};

/// Every agent at the current time t_k of an in-process run, arrays row-major by agent
/// (index = id − 1).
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
    /// η(t_k) as the vehicle's sensors give it (what its layer 2 sees; η in a world without
    /// sensor noise), (N, 3).
    pub eta_sensed: Vec<f64>,
    /// ν(t_k) as its sensors give it, (N, 3).
    pub nu_sensed: Vec<f64>,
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

impl State {
    /// The nodes of `backend` before step k of steps of `dt_s`.
    pub fn of(backend: &InProcess, k: u64, dt_s: f64) -> Self {
        let n = backend.lockstep().agents().len();
        let mut s = State {
            step: k,
            t_s: k as f64 * dt_s,
            eta: vec![0.0; 3 * n],
            nu: vec![0.0; 3 * n],
            eta_sensed: vec![0.0; 3 * n],
            nu_sensed: vec![0.0; 3 * n],
            chi_hat: vec![0.0; 6 * n],
            a_hat: vec![0.0; 36 * n],
            eta_ref: vec![0.0; 3 * n],
            reference: vec![0.0; 3 * n],
            tau: vec![0.0; 3 * n],
            tracking_error: vec![0.0; n],
            leader: vec![0.0; 6],
        };
        let mut rows = StateRows {
            eta: &mut s.eta,
            nu: &mut s.nu,
            eta_sensed: &mut s.eta_sensed,
            nu_sensed: &mut s.nu_sensed,
            chi_hat: &mut s.chi_hat,
            a_hat: &mut s.a_hat,
            eta_ref: &mut s.eta_ref,
            reference: &mut s.reference,
            tau: &mut s.tau,
            tracking_error: &mut s.tracking_error,
            leader: &mut s.leader,
        };
        rows.write(backend);
        s
    }
}

/// Where one run's [`State`] arrays go, without allocating: slices of the shapes of
/// [`State`]'s fields ((N, 3), (N, 6), (N, 36), (N,), (6,)), e.g. one environment's rows of a
/// batch's buffers ([`crate::run::batch`]).
#[derive(Debug)]
pub struct StateRows<'a> {
    /// η, (N, 3).
    pub eta: &'a mut [f64],
    /// ν, (N, 3).
    pub nu: &'a mut [f64],
    /// η as the sensors give it, (N, 3).
    pub eta_sensed: &'a mut [f64],
    /// ν as the sensors give it, (N, 3).
    pub nu_sensed: &'a mut [f64],
    /// χ̂, (N, 6).
    pub chi_hat: &'a mut [f64],
    /// Â, (N, 6, 6).
    pub a_hat: &'a mut [f64],
    /// η̂ᵢ + dᵢ*, (N, 3).
    pub eta_ref: &'a mut [f64],
    /// η₀ + dᵢ*, (N, 3).
    pub reference: &'a mut [f64],
    /// The τ commanded over the last step, (N, 3).
    pub tau: &'a mut [f64],
    /// The planar tracking error, m, (N,).
    pub tracking_error: &'a mut [f64],
    /// χ₀, (6,).
    pub leader: &'a mut [f64],
}

impl StateRows<'_> {
    /// Writes the nodes of `backend` at its current time (the τ of its last step).
    pub fn write(&mut self, backend: &InProcess) {
        let ls = backend.lockstep();
        let chi0 = *ls.leader().state();
        let leader_eta = chi0.fixed_rows::<3>(0).into_owned();
        self.leader.copy_from_slice(chi0.as_slice());
        for (i, a) in ls.agents().iter().enumerate() {
            let (eta, offset, est) = (a.eta(), a.offset(), a.estimate());
            self.eta[3 * i..3 * i + 3].copy_from_slice(eta.as_slice());
            self.nu[3 * i..3 * i + 3].copy_from_slice(a.nu().as_slice());
            let (se, sn) = a.sensed();
            self.eta_sensed[3 * i..3 * i + 3].copy_from_slice(se.as_slice());
            self.nu_sensed[3 * i..3 * i + 3].copy_from_slice(sn.as_slice());
            self.chi_hat[6 * i..6 * i + 6].copy_from_slice(est.chi.as_slice());
            for r in 0..6 {
                for c in 0..6 {
                    self.a_hat[36 * i + 6 * r + c] = est.a[(r, c)];
                }
            }
            let eta_ref = est.chi.fixed_rows::<3>(0).into_owned() + offset;
            self.eta_ref[3 * i..3 * i + 3].copy_from_slice(eta_ref.as_slice());
            let reference = leader_eta + offset;
            self.reference[3 * i..3 * i + 3].copy_from_slice(reference.as_slice());
            self.tracking_error[i] = planar_error(&eta, &leader_eta, &offset);
        }
        self.tau.fill(0.0);
        for (i, r) in backend.reports().iter().enumerate() {
            self.tau[3 * i..3 * i + 3].copy_from_slice(r.tau.as_slice());
        }
    }
}

/// The vehicles of a run driven from outside, checked against its plan.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct External {
    ids: Vec<u32>,
    residual: bool,
}

impl External {
    /// Vehicles `ids` of `plan` (sorted, each once), their τ replacing their controller's,
    /// or added to it if `residual`. Refused (bad input) for an id the run does not have.
    pub fn new(plan: &Plan, ids: &[u32], residual: bool) -> Result<Self, RunError> {
        let n = plan.topology.agents();
        let mut ids = ids.to_vec();
        ids.sort_unstable();
        ids.dedup();
        if let Some(bad) = ids.iter().find(|&&id| !(1..=n).contains(&id)) {
            return Err(RunError::usage(format!(
                "external vehicle {bad} is not an agent of {} (agents are 1..={n})",
                plan.topology_source
            )));
        }
        Ok(Self { ids, residual })
    }

    /// The vehicles, ascending.
    pub fn ids(&self) -> &[u32] {
        &self.ids
    }

    /// Whether their τ is added to their controller's.
    pub fn residual(&self) -> bool {
        self.residual
    }

    /// How a vehicle is driven by `tau`.
    pub fn drive(&self, tau: Vec3) -> Drive {
        if self.residual {
            Drive::Add(tau)
        } else {
            Drive::Replace(tau)
        }
    }
}

/// A source of the external vehicles' τ, step by step.
pub trait Commands {
    /// Before step k: the τ of step k of every external vehicle into `tau` (one `(id, τ)` per
    /// vehicle, ascending by id, as [`External::ids`]), given the nodes at t_k.
    fn commands(
        &mut self,
        k: u64,
        nodes: &InProcess,
        tau: &mut [(u32, Vec3)],
    ) -> Result<(), StepError>;
}

/// The τ a caller gave, held until it gives others (the stepping `Sim`'s source).
#[derive(Debug, Clone, PartialEq)]
pub struct Given(pub Vec<(u32, Vec3)>);

impl Commands for Given {
    fn commands(
        &mut self,
        _k: u64,
        _nodes: &InProcess,
        tau: &mut [(u32, Vec3)],
    ) -> Result<(), StepError> {
        tau.copy_from_slice(&self.0);
        Ok(())
    }
}

/// The in-process backend with its external vehicles driven by a [`Commands`] (module docs).
pub struct Driven<'a, C: Commands> {
    backend: &'a mut InProcess,
    external: &'a External,
    source: &'a mut C,
    tau: Vec<(u32, Vec3)>,
}

impl<'a, C: Commands> Driven<'a, C> {
    /// `backend` with `external` driven by `source`.
    pub fn new(backend: &'a mut InProcess, external: &'a External, source: &'a mut C) -> Self {
        Self::reusing(backend, external, source, Vec::new())
    }

    /// As [`Driven::new`], its τ kept in `scratch` (a stepping `Sim` hands the same one to
    /// every call: no allocation per step; [`Driven::into_scratch`] gives it back).
    pub fn reusing(
        backend: &'a mut InProcess,
        external: &'a External,
        source: &'a mut C,
        mut scratch: Vec<(u32, Vec3)>,
    ) -> Self {
        scratch.clear();
        scratch.extend(external.ids.iter().map(|&id| (id, Vec3::zeros())));
        Self {
            backend,
            external,
            source,
            tau: scratch,
        }
    }

    /// Its τ's storage, for the next [`Driven::reusing`].
    pub fn into_scratch(self) -> Vec<(u32, Vec3)> {
        self.tau
    }
}

impl<C: Commands> Stepper for Driven<'_, C> {
    fn step(&mut self, k: u64) -> Result<StepOutput<'_>, StepError> {
        if !self.tau.is_empty() {
            self.source.commands(k, self.backend, &mut self.tau)?;
            for &(id, t) in &self.tau {
                self.backend
                    .drive_externally(id, Some(self.external.drive(t)));
            }
        }
        self.backend.step(k)
    }

    fn medium(
        &mut self,
        decisions: &[crate::world::medium::Decision],
        horizon: &dyn Fn(u32) -> u64,
    ) -> Result<(), StepError> {
        self.backend.medium(decisions, horizon)
    }

    fn finish(&mut self) -> Result<Vec<Final>, StepError> {
        self.backend.finish()
    }
}
