//! Many fleets per call (issue 36): a [`Batch`] steps B independent environments, each an
//! in-process run of its own plan ([`crate::run::stepping::Sim`]: the same plan, the same
//! run loop, the same `Agent::step`), together across threads, the caller's τ for the
//! external vehicles read from one (B, E, 3) buffer and every environment's state written
//! into preallocated (B, N, ·) buffers ([`Buffers`]). On one thread a step allocates nothing
//! (tests/alloc.rs); on more, each step spawns its scoped threads.
//!
//! **Environments.** Environment b's plan for its episode e comes from the caller's
//! [`PlanFor`] (its seed and parameters are the caller's to choose, e.g. keyed by b and e),
//! made when the batch starts (e = 0) and at each reset; a batch is the same for the same
//! plans whatever the number of threads, since no environment reads another's state and each
//! thread writes only its environments' rows.
//!
//! **Ends and resets** (Gymnasium 1.x's "next step" autoreset): a step that takes an
//! environment's last step marks it [`Ended::Truncated`], one that diverges
//! [`Ended::Diverged`] (naming what diverged); its rows then hold the state it ended in. At
//! the next [`Batch::step`] such an environment is not stepped (its τ is ignored) but reset to
//! its next episode's plan, and its rows hold the new episode's start, [`Ended::Reset`]. The
//! other environments go on untouched.

use std::sync::Arc;

use crate::Vec3;
use crate::config::plan::Plan;
use crate::output::Outputs;
use crate::run::error::RunError;
use crate::run::stepping::{Sim, StateRows};

/// How an environment's plan is made: for environment b's episode e.
pub type PlanFor = Arc<dyn Fn(usize, u64) -> Result<Plan, RunError> + Send + Sync>;

/// What happened to an environment in the last [`Batch::step`].
#[derive(Debug, Clone, PartialEq)]
pub enum Ended {
    /// It took a step and goes on.
    No,
    /// It took its last step (its rows: its final state); it is reset at the next step.
    Truncated,
    /// Its step diverged (what diverged); it is reset at the next step.
    Diverged(String),
    /// It was reset to a new episode (its rows: the episode's start), its τ ignored.
    Reset,
}

impl Ended {
    /// Whether it is reset at the next step.
    pub fn ended(&self) -> bool {
        matches!(self, Ended::Truncated | Ended::Diverged(_))
    }
}

/// Every environment's state, row-major (B, N, ·) as [`crate::run::stepping::State`]'s
/// fields per environment; allocated once.
#[derive(Debug, Clone, PartialEq)]
pub struct Buffers {
    /// η, (B, N, 3).
    pub eta: Vec<f64>,
    /// ν, (B, N, 3).
    pub nu: Vec<f64>,
    /// η as the sensors give it, (B, N, 3).
    pub eta_sensed: Vec<f64>,
    /// ν as the sensors give it, (B, N, 3).
    pub nu_sensed: Vec<f64>,
    /// χ̂, (B, N, 6).
    pub chi_hat: Vec<f64>,
    /// Â, (B, N, 6, 6).
    pub a_hat: Vec<f64>,
    /// η̂ᵢ + dᵢ*, (B, N, 3).
    pub eta_ref: Vec<f64>,
    /// η₀ + dᵢ*, (B, N, 3).
    pub reference: Vec<f64>,
    /// The τ commanded over the last step, (B, N, 3).
    pub tau: Vec<f64>,
    /// The planar tracking error, m, (B, N).
    pub tracking_error: Vec<f64>,
    /// χ₀, (B, 6).
    pub leader: Vec<f64>,
    /// Each environment's next step k, (B,).
    pub step: Vec<u64>,
    /// Each environment's episode, (B,).
    pub episode: Vec<u64>,
}

impl Buffers {
    fn new(b: usize, n: usize) -> Self {
        Self {
            eta: vec![0.0; b * n * 3],
            nu: vec![0.0; b * n * 3],
            eta_sensed: vec![0.0; b * n * 3],
            nu_sensed: vec![0.0; b * n * 3],
            chi_hat: vec![0.0; b * n * 6],
            a_hat: vec![0.0; b * n * 36],
            eta_ref: vec![0.0; b * n * 3],
            reference: vec![0.0; b * n * 3],
            tau: vec![0.0; b * n * 3],
            tracking_error: vec![0.0; b * n],
            leader: vec![0.0; b * 6],
            step: vec![0; b],
            episode: vec![0; b],
        }
    }
}

/// One environment: its run and its scratch τ.
struct Env {
    sim: Sim,
    tau: Vec<(u32, Vec3)>,
    ended: Ended,
    episode: u64,
}

/// B environments stepped together (module docs).
pub struct Batch {
    envs: Vec<Env>,
    plan_for: PlanFor,
    external: Vec<u32>,
    residual: bool,
    agents: usize,
    threads: usize,
    buffers: Buffers,
}

impl Batch {
    /// `num_envs` environments, environment b's first plan `plan_for(b, 0)`, the vehicles
    /// `external` driven by the caller (their τ added to their controllers' if `residual`),
    /// stepped on `threads` threads. Refused (bad input) for no environment or thread, plans
    /// of different sizes, or an external vehicle a plan does not have.
    pub fn new(
        num_envs: usize,
        plan_for: PlanFor,
        external: &[u32],
        residual: bool,
        threads: usize,
    ) -> Result<Self, RunError> {
        if num_envs == 0 {
            return Err(RunError::usage(
                "num_envs = 0: a batch needs an environment",
            ));
        }
        if threads == 0 {
            return Err(RunError::usage("threads = 0: a batch needs a thread"));
        }
        let mut external = external.to_vec();
        external.sort_unstable();
        external.dedup();
        let mut envs = Vec::with_capacity(num_envs);
        let mut agents = None;
        for b in 0..num_envs {
            let sim = start(&plan_for, b, 0, &external, residual)?;
            let n = sim.plan().topology.agents() as usize;
            if *agents.get_or_insert(n) != n {
                return Err(RunError::usage(format!(
                    "environment {b} has {n} agents, environment 0 {}: a batch's plans share a topology's size",
                    agents.unwrap_or(0)
                )));
            }
            envs.push(Env {
                sim,
                tau: external.iter().map(|&id| (id, Vec3::zeros())).collect(),
                ended: Ended::Reset,
                episode: 0,
            });
        }
        let agents = agents.unwrap_or(0);
        let mut me = Self {
            envs,
            plan_for,
            external,
            residual,
            agents,
            threads,
            buffers: Buffers::new(num_envs, agents),
        };
        me.write_all();
        Ok(me)
    }

    /// B.
    pub fn len(&self) -> usize {
        self.envs.len()
    }

    /// Whether it has no environment (never: [`Batch::new`] refuses none).
    pub fn is_empty(&self) -> bool {
        self.envs.is_empty()
    }

    /// N, the agents of each environment.
    pub fn agents(&self) -> usize {
        self.agents
    }

    /// The external vehicles, ascending (E of them).
    pub fn external(&self) -> &[u32] {
        &self.external
    }

    /// The threads it steps on.
    pub fn threads(&self) -> usize {
        self.threads
    }

    /// Every environment's state after the last step.
    pub fn buffers(&self) -> &Buffers {
        &self.buffers
    }

    /// What happened to each environment in the last step.
    pub fn ended(&self) -> Vec<Ended> {
        self.envs.iter().map(|e| e.ended.clone()).collect()
    }

    /// Environment b's run (its plan, state, steps left).
    pub fn env(&self, b: usize) -> &Sim {
        &self.envs[b].sim
    }

    /// One step of every environment, the external vehicles driven by `tau`, (B, E, 3)
    /// row-major (E = [`Batch::external`]'s length); environments that ended in the last
    /// step are reset instead (module docs). Refused, with nothing done, for a `tau` of
    /// another length or with a value that is not finite (naming the environment and
    /// vehicle) for an environment that steps (one that is reset ignores its τ). A plan that cannot be made at a reset fails the step.
    pub fn step(&mut self, tau: &[f64]) -> Result<(), RunError> {
        let e = self.external.len();
        let want = self.envs.len() * e * 3;
        if tau.len() != want {
            return Err(RunError::usage(format!(
                "tau has {} values; a batch of {} environments with {e} external vehicles takes (B, E, 3) = {want}",
                tau.len(),
                self.envs.len()
            )));
        }
        // (An environment reset at this step ignores its τ, which may be anything: the
        // policy's answer to a diverged state.)
        let resets = |i: usize| self.envs[i / (3 * e)].ended.ended();
        if let Some(i) = tau
            .iter()
            .enumerate()
            .position(|(i, v)| !v.is_finite() && !resets(i))
        {
            return Err(RunError::usage(format!(
                "tau[{}, {}, {}] = {}: not a finite force or moment (environment {}, vehicle {})",
                i / (3 * e),
                (i / 3) % e,
                i % 3,
                tau[i],
                i / (3 * e),
                self.external[(i / 3) % e]
            )));
        }
        let per = self.envs.len().div_ceil(self.threads);
        let n = self.agents;
        let (plan_for, external, residual) = (&self.plan_for, &self.external[..], self.residual);
        let mut rest = Rows::of(&mut self.buffers);
        if self.threads == 1 {
            // One thread: no spawn, nothing allocated.
            let mut all = Chunk {
                first: 0,
                envs: &mut self.envs[..],
                rows: rest,
                tau,
            };
            return step_chunk(&mut all, plan_for, external, residual, n);
        }
        let mut chunks: Vec<Chunk<'_>> = Vec::with_capacity(self.threads);
        let mut envs = &mut self.envs[..];
        let mut taus = tau;
        let mut first = 0;
        while !envs.is_empty() {
            let m = per.min(envs.len());
            let (here, later) = envs.split_at_mut(m);
            let (head, tail) = rest.split(m, n);
            let (t_here, t_later) = taus.split_at(m * e * 3);
            chunks.push(Chunk {
                first,
                envs: here,
                rows: head,
                tau: t_here,
            });
            envs = later;
            rest = tail;
            taus = t_later;
            first += m;
        }
        // The first chunk on the calling thread, the others on threads of their own (one
        // spawn fewer a step; none for a batch that makes one chunk).
        let (mine, others) = chunks.split_first_mut().expect("at least one environment");
        std::thread::scope(|s| {
            let handles: Vec<_> = others
                .iter_mut()
                .map(|c| s.spawn(move || step_chunk(c, plan_for, external, residual, n)))
                .collect();
            let mut result = step_chunk(mine, plan_for, external, residual, n);
            for h in handles {
                let r = h.join().unwrap_or_else(|p| std::panic::resume_unwind(p));
                if result.is_ok() {
                    result = r;
                }
            }
            result
        })
    }

    /// Writes every environment's rows.
    fn write_all(&mut self) {
        let n = self.agents;
        let mut rows = Rows::of(&mut self.buffers);
        for (j, env) in self.envs.iter().enumerate() {
            rows.write(j, n, env);
        }
    }
}

/// Steps (or resets) one thread's environments and writes their rows.
fn step_chunk(
    c: &mut Chunk<'_>,
    plan_for: &PlanFor,
    external: &[u32],
    residual: bool,
    n: usize,
) -> Result<(), RunError> {
    for (j, env) in c.envs.iter_mut().enumerate() {
        let b = c.first + j;
        if env.ended.ended() {
            env.episode += 1;
            env.sim = start(plan_for, b, env.episode, external, residual)?;
            env.ended = Ended::Reset;
        } else {
            for (x, (_, t)) in env.tau.iter_mut().enumerate() {
                let at = (j * external.len() + x) * 3;
                *t = Vec3::new(c.tau[at], c.tau[at + 1], c.tau[at + 2]);
            }
            env.ended = match env.sim.step(1, &env.tau) {
                Ok(()) if env.sim.steps_left() == 0 => Ended::Truncated,
                Ok(()) => Ended::No,
                Err(RunError::Diverged { source, .. }) => Ended::Diverged(source.to_string()),
                Err(e) => return Err(e),
            };
        }
        c.rows.write(j, n, env);
    }
    Ok(())
}

/// Environment b's run for episode e, keeping no outputs.
fn start(
    plan_for: &PlanFor,
    b: usize,
    e: u64,
    external: &[u32],
    residual: bool,
) -> Result<Sim, RunError> {
    let plan = plan_for(b, e)?;
    let outputs = Outputs {
        memory: false,
        ..Outputs::memory()
    };
    Sim::with_outputs(plan, external, residual, &outputs)
}

/// Some environments' rows of the buffers.
struct Rows<'a> {
    eta: &'a mut [f64],
    nu: &'a mut [f64],
    eta_sensed: &'a mut [f64],
    nu_sensed: &'a mut [f64],
    chi_hat: &'a mut [f64],
    a_hat: &'a mut [f64],
    eta_ref: &'a mut [f64],
    reference: &'a mut [f64],
    tau: &'a mut [f64],
    tracking_error: &'a mut [f64],
    leader: &'a mut [f64],
    step: &'a mut [u64],
    episode: &'a mut [u64],
}

impl<'a> Rows<'a> {
    /// Every environment's rows.
    fn of(b: &'a mut Buffers) -> Self {
        Rows {
            eta: &mut b.eta,
            nu: &mut b.nu,
            eta_sensed: &mut b.eta_sensed,
            nu_sensed: &mut b.nu_sensed,
            chi_hat: &mut b.chi_hat,
            a_hat: &mut b.a_hat,
            eta_ref: &mut b.eta_ref,
            reference: &mut b.reference,
            tau: &mut b.tau,
            tracking_error: &mut b.tracking_error,
            leader: &mut b.leader,
            step: &mut b.step,
            episode: &mut b.episode,
        }
    }

    /// The rows of the first `m` environments (of N agents) and those of the rest.
    fn split(self, m: usize, n: usize) -> (Rows<'a>, Rows<'a>) {
        let (eta, eta2) = self.eta.split_at_mut(m * n * 3);
        let (nu, nu2) = self.nu.split_at_mut(m * n * 3);
        let (eta_sensed, eta_sensed2) = self.eta_sensed.split_at_mut(m * n * 3);
        let (nu_sensed, nu_sensed2) = self.nu_sensed.split_at_mut(m * n * 3);
        let (chi_hat, chi_hat2) = self.chi_hat.split_at_mut(m * n * 6);
        let (a_hat, a_hat2) = self.a_hat.split_at_mut(m * n * 36);
        let (eta_ref, eta_ref2) = self.eta_ref.split_at_mut(m * n * 3);
        let (reference, reference2) = self.reference.split_at_mut(m * n * 3);
        let (tau, tau2) = self.tau.split_at_mut(m * n * 3);
        let (te, te2) = self.tracking_error.split_at_mut(m * n);
        let (leader, leader2) = self.leader.split_at_mut(m * 6);
        let (step, step2) = self.step.split_at_mut(m);
        let (episode, episode2) = self.episode.split_at_mut(m);
        (
            Rows {
                eta,
                nu,
                eta_sensed,
                nu_sensed,
                chi_hat,
                a_hat,
                eta_ref,
                reference,
                tau,
                tracking_error: te,
                leader,
                step,
                episode,
            },
            Rows {
                eta: eta2,
                nu: nu2,
                eta_sensed: eta_sensed2,
                nu_sensed: nu_sensed2,
                chi_hat: chi_hat2,
                a_hat: a_hat2,
                eta_ref: eta_ref2,
                reference: reference2,
                tau: tau2,
                tracking_error: te2,
                leader: leader2,
                step: step2,
                episode: episode2,
            },
        )
    }

    /// Writes environment `env`'s state as its j-th rows (N agents).
    fn write(&mut self, j: usize, n: usize, env: &Env) {
        let mut rows = StateRows {
            eta: &mut self.eta[j * n * 3..(j + 1) * n * 3],
            nu: &mut self.nu[j * n * 3..(j + 1) * n * 3],
            eta_sensed: &mut self.eta_sensed[j * n * 3..(j + 1) * n * 3],
            nu_sensed: &mut self.nu_sensed[j * n * 3..(j + 1) * n * 3],
            chi_hat: &mut self.chi_hat[j * n * 6..(j + 1) * n * 6],
            a_hat: &mut self.a_hat[j * n * 36..(j + 1) * n * 36],
            eta_ref: &mut self.eta_ref[j * n * 3..(j + 1) * n * 3],
            reference: &mut self.reference[j * n * 3..(j + 1) * n * 3],
            tau: &mut self.tau[j * n * 3..(j + 1) * n * 3],
            tracking_error: &mut self.tracking_error[j * n..(j + 1) * n],
            leader: &mut self.leader[j * 6..(j + 1) * 6],
        };
        env.sim.write_state(&mut rows);
        self.step[j] = env.sim.next_step();
        self.episode[j] = env.episode;
    }
}

/// One thread's environments: the first one's index, the runs, their rows and τ.
struct Chunk<'a> {
    first: usize,
    envs: &'a mut [Env],
    rows: Rows<'a>,
    tau: &'a [f64],
}
