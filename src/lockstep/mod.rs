//! The lockstep (model-decisions §16–17) and the one run loop that drives it.
//!
//! Simulated time advances in steps of h. Step k of agent i integrates its vehicle, observer
//! and network over [t_k, t_k + h] from its own state at t_k and its in-neighbours'
//! estimates at t_k, nothing else ([`crate::agent::Agent::step`]). Because no agent ever
//! reads a value other than the t_k estimates of its in-neighbours, the result does not
//! depend on where or when the steps run: every backend gives the same bits.
//!
//! A backend ([`Backend`]) computes the steps; [`run`] is the one loop that drives any of
//! them and does everything else: planned-restart and crash records in order, the outputs
//! ([`crate::recorder::Recorder`], fed with the true leader χ₀(t_k)), progress, the final
//! states and the final W̄ policy. Two backends:
//!
//! * [`in_process::InProcess`]: every node in this process, one step for all agents at a
//!   time (the reference, `supervisor --in-process`; [`run_in_process`]);
//! * [`ipc`]: one process per agent over iceoryx2 shared memory, without a global barrier:
//!   each agent starts step k as soon as its in-neighbours' t_k estimates are there
//!   (`supervisor` by default; [`ipc::run_multi_process`]).
//!
//! A backend delivers the steps to the loop in order, k = 0, 1, …, each with every agent's
//! report for t_k and the restarts that took effect at boundary k (before step k); how far
//! its agents run ahead of what the loop has taken is its own business.

pub mod coordinator;
pub mod hosts;
pub mod in_process;
pub mod ipc;
pub mod signals;

use std::path::Path;

pub use in_process::{InProcess, Lockstep};

use crate::agent::{AgentError, StepReport};
use crate::controller::Mode;
use crate::error::RunError;
use crate::leader::LeaderTrajectory;
use crate::metrics::{RestartRecord, Summary};
use crate::plan::Plan;
use crate::rbf::LatticeSpec;
use crate::recorder::{FinalAgent, Recorder};
use crate::weights::{Knowledge, STAGING_DIR};

/// What a backend delivers for step k.
#[derive(Debug)]
pub struct StepOutput<'a> {
    /// Restarts that took effect at boundary k, before step k (any order).
    pub restarts: Vec<RestartRecord>,
    /// Every agent's report for step k, index = agent id − 1.
    pub reports: &'a [StepReport],
}

/// What an agent learned by the end of a run, as its backend hands it over.
#[derive(Debug)]
pub enum Learned {
    /// W̄ learned in this process; the run loop saves it.
    Here(Knowledge),
    /// W̄ saved by the agent's own process into `OUT/weights.partial/`.
    Staged,
    /// Nothing (recall, a restarted agent, or a benchmark's trivial agent).
    Nothing,
}

/// An agent at the end of a run.
#[derive(Debug)]
pub struct Final {
    /// [`crate::agent::Agent::final_state`].
    pub state: Vec<f64>,
    /// Whether it was restarted during the run (it then runs the reloaded W̄ and has learned
    /// nothing of its own).
    pub restarted: bool,
    /// What it learned.
    pub learned: Learned,
    /// Its process's peak resident memory, KiB (agents in their own process).
    pub peak_rss_kib: Option<u64>,
}

/// Why a backend stopped.
#[derive(Debug)]
pub enum StepError {
    /// An agent diverged (its report of what and when).
    Diverged(AgentError),
    /// Anything else.
    Failed(RunError),
}

impl From<RunError> for StepError {
    fn from(e: RunError) -> Self {
        StepError::Failed(e)
    }
}

/// A way of computing the lockstep's steps. [`run`] calls [`Backend::step`] for k = 0, 1, …
/// up to the last step, then [`Backend::finish`] once; a backend dropped before it finished
/// stops whatever it started.
pub trait Backend {
    /// Step k: every agent's report for t_k, and the restarts at boundary k.
    fn step(&mut self, k: u64) -> Result<StepOutput<'_>, StepError>;
    /// After the last step: every agent's final state, in id order.
    fn finish(&mut self) -> Result<Vec<Final>, StepError>;
}

/// Runs `plan` into `out` on the backend that `start` sets up once the output directory is
/// prepared (`resolved.toml` written), calling `progress(k)` after every completed step k.
/// Returns the summary (also written as `out/summary.json`).
pub fn run<B: Backend>(
    plan: &Plan,
    out: &Path,
    start: impl FnOnce() -> Result<B, RunError>,
    progress: &mut dyn FnMut(u64),
) -> Result<Summary, RunError> {
    let mut recorder = Recorder::create(plan, out)?;
    let mut backend = match start() {
        Ok(b) => b,
        Err(e) => return Err(recorder.failed(e)),
    };
    let driven = drive(plan, out, &mut backend, &mut recorder, progress);
    // A backend that did not finish stops its agents here, before the outputs are closed.
    drop(backend);
    match driven {
        Ok(end) => recorder.finish(plan, end.k, &end.chi0, &end.finals, &end.learned),
        Err(StepError::Diverged(source)) => Err(recorder.diverged(source)),
        Err(StepError::Failed(e)) => Err(recorder.failed(e)),
    }
}

/// Runs `plan` with every agent in this process ([`InProcess`]), writing the outputs into
/// `out`. Returns the summary (also written as `out/summary.json`).
pub fn run_in_process(plan: &Plan, out: &Path) -> Result<Summary, RunError> {
    run_in_process_with(plan, out, &mut |_| {})
}

/// [`run_in_process`], calling `progress(k)` after every completed step k (the caller's
/// progress display; the run itself reads no clock).
pub fn run_in_process_with(
    plan: &Plan,
    out: &Path,
    progress: &mut dyn FnMut(u64),
) -> Result<Summary, RunError> {
    run(plan, out, || Ok(InProcess::new(plan)), progress)
}

/// The end of a run that completed every step.
struct End {
    k: u64,
    chi0: crate::Vec6,
    finals: Vec<FinalAgent>,
    learned: Vec<Knowledge>,
}

fn drive<B: Backend>(
    plan: &Plan,
    out: &Path,
    backend: &mut B,
    recorder: &mut Recorder,
    progress: &mut dyn FnMut(u64),
) -> Result<End, StepError> {
    let s = &plan.scenario;
    // The true leader, for the outputs (tracking is measured against it).
    let mut leader = LeaderTrajectory::of(s);
    for k in 0..s.steps() {
        if let Some(signal) = signals::stop_requested() {
            return Err(StepError::Failed(RunError::Interrupted { step: k, signal }));
        }
        let step = backend.step(k)?;
        if !step.restarts.is_empty() {
            let mut restarts = step.restarts;
            restarts.sort_by_key(|r| r.agent);
            recorder.restarted(k, restarts);
        }
        let chi0 = *leader.state();
        recorder.step(k, step.reports, &chi0)?;
        recorder.end_step();
        leader.advance();
        progress(k);
    }
    let finals = backend.finish()?;
    // The final W̄ policy: a recall agent, and one that restarted, is measured with the W̄
    // it ran on (the loaded one); a learning agent with what it learned, which is saved.
    let spec = LatticeSpec::from(&s.lattice);
    let staging = out.join(STAGING_DIR);
    let mut learned = Vec::new();
    let mut outputs = Vec::with_capacity(finals.len());
    if finals.iter().any(|f| f.peak_rss_kib.is_some()) {
        recorder.agent_memory(finals.iter().map(|f| f.peak_rss_kib.unwrap_or(0)).collect());
    }
    for (idx, f) in finals.into_iter().enumerate() {
        let id = idx as u32 + 1;
        let wbar = if plan.mode == Mode::Recall || f.restarted {
            // A process that died after it had saved its W̄ leaves the file behind.
            crate::weights::discard_staged_agent(out, id);
            plan.knowledge[idx].weights.clone()
        } else {
            match f.learned {
                Learned::Here(k) => {
                    let w = k.weights.clone();
                    learned.push(k);
                    w
                }
                Learned::Staged => {
                    Knowledge::load(&staging, id, &spec)
                        .map_err(RunError::from)?
                        .weights
                }
                Learned::Nothing => vec![0.0; f.state.len() - crate::agent::FINAL_STATE_HEAD],
            }
        };
        outputs.push(FinalAgent {
            state: f.state,
            wbar,
        });
    }
    Ok(End {
        k: leader.step(),
        chi0: *leader.state(),
        finals: outputs,
        learned,
    })
}
