//! The iceoryx2 backend: one process per agent, the lockstep without a global barrier.
//!
//! The supervisor process runs node 0 and takes the records: the
//! [`crate::run::coordinator`], which decides, with [`supervisor::LocalAgents`], which
//! reaches the agents here; every agent is its own `agent` process ([`agent`]). Payloads,
//! service names and the agent's command line are the wire contract ([`crate::wire`]);
//! [`ports`] creates and opens the services; [`children`] starts, watches and stops the agent
//! processes.
//!
//! # Per-edge causality instead of a barrier
//!
//! Agent i may start step k as soon as it has the t_k estimate of each of its
//! in-neighbours (a conservative, causal synchronisation per edge, as in conservative
//! parallel discrete-event simulation): nobody waits for anybody it does not hear. An agent
//! loops: take what has arrived (its in-neighbours' `node/<j>/estimate` samples and its
//! `agent/<i>/replay` samples into a cache by step), and if it has every t_k estimate and
//! k is below the supervisor's frontier, call [`crate::model::agent::Agent::step`], publish its
//! record for k (with its vehicle and estimate at t_{k+1}), its telemetry, then its t_{k+1}
//! estimate, and notify its out-neighbours' `wake` events and the supervisor's `done` event;
//! else sleep on its own `wake` event. It never busy-polls.
//!
//! The supervisor is off the critical path. It publishes the leader's estimates ahead, up
//! to the frontier; it takes the records as they come, and hands step k to the run loop once
//! every agent's record of k is in (the outputs are written in step order, so they are the
//! same as in-process); and it bounds how far agents run ahead of what it has handed on: the
//! frontier (the `control` sample) is the next step to hand on plus the window
//! ([`MultiProcess::window`]), moved on by half a window at a time. So every buffer is
//! bounded: no subscriber ever holds more than about two windows of samples.
//!
//! Results are bit-identical to the in-process backend for every topology, hold, fault
//! schedule and substep count: an agent reads exactly its in-neighbours' t_k values, in
//! ascending j, whenever it runs.
//!
//! # Start and finish
//!
//! The supervisor creates every service (sized from the topology), writes
//! `OUT/resolved.toml` and starts `agent --id i …` for every agent (each in its own process
//! group). An agent reads `resolved.toml`, opens its ports and sends a READY record. Once all
//! are ready, the supervisor publishes every agent's estimate at t_0 (zero) to its
//! out-neighbours' replay services, the leader's estimates up to the frontier, and the
//! frontier. After the last step the phase becomes FINISH: every agent publishes its final
//! state (and saves its learned W̄ into `OUT/weights.partial/`); with every final state in,
//! the phase becomes EXIT and the agents exit (a publisher that exits takes its unread samples
//! with it, so they wait for this).
//!
//! # Restarts
//!
//! A restart keeps its semantics ([`crate::config::faults`]): the agent starts again at its last
//! completed boundary b (the step after its last record) from its vehicle's η, ν(t_b) (from
//! that record), with W̄ from `--weights` and an observer from the rejoin rule over its
//! in-neighbours' estimates at t_b as they were published (the supervisor computes it from the
//! records, waiting for those not in yet; an in-neighbour that restarts at the same boundary
//! counts with the estimate it had published before it went down). The supervisor
//! notices a dead agent by its child's exit status (every 25 ms) and removes what iceoryx2
//! resources it left. Then, without stopping anybody:
//!
//! 1. it replays the dead agent's estimates before b, from its records, to its out-neighbours
//!    (what they may not have read yet);
//! 2. once the rejoin value is known, it publishes it as the agent's estimate at t_b (a new
//!    incarnation: of two estimates for one step, receivers keep the later incarnation's) and
//!    starts `agent … --incarnation n --rejoin-step b --rejoin-state η,ν --rejoin-estimate …`
//!    (after a back-off for repeated attempts, within the restart budget);
//! 3. when the new process is ready it replays to it its in-neighbours' estimates from t_b on
//!    that were published before it subscribed, and sends it the control state.
//!
//! A planned `--kill i@t` is exact: the agent knows the schedule, so at its boundary it
//! records its last step but does not publish its estimate for t_b, parks (a PARKED record)
//! and is SIGKILLed and restarted as above; its out-neighbours use only the restarted
//! agent's estimate, as in-process. A crash at a random moment is not reproducible in the
//! same way: an out-neighbour may already have used the dead process's estimate at t_b (or
//! later, if records were lost with it) before the restart, and which it did depends on
//! timing. At consensus the difference is at rounding level.
//!
//! Exit statuses 2 (bad input) and 3 (divergence) of an agent are not restarted
//! ([`crate::exit::AgentExit`]); nor is an agent that fails before it is ready. A step that
//! takes longer than the step timeout stops the run with an error that names the agents
//! holding it up.

pub mod agent;
pub mod children;
pub mod ports;
pub mod service;
pub mod supervisor;

use std::path::{Path, PathBuf};
use std::time::Duration;

use crate::run::coordinator::DEFAULT_STEP_TIMEOUT;

pub use service::{IpcOptions, Svc};

/// The window of a run whose steps have `substeps` RK4 substeps, unless
/// [`MultiProcess::window`] sets one: about 512 substeps of run-ahead, at least 32 and at most
/// 256 steps, so that agents keep going for a few milliseconds while the supervisor waits
/// for a CPU to take their records (BENCHMARKS.md, "The window").
pub fn default_window(substeps: u32) -> u64 {
    (512 / u64::from(substeps.max(1))).clamp(32, 256)
}

/// The window a run uses: `given`, or [`default_window`] of its substeps; at least 2.
pub fn window(given: Option<u64>, substeps: u32) -> u64 {
    given.unwrap_or_else(|| default_window(substeps)).max(2)
}

/// The `agent` binary: `given`, or the one beside this executable; an error naming it if it
/// does not exist (bad input).
pub fn agent_binary(given: Option<&Path>) -> Result<PathBuf, crate::run::error::RunError> {
    let agent_bin = match given {
        Some(p) => p.to_path_buf(),
        None => std::env::current_exe()
            .ok()
            .and_then(|e| e.parent().map(|d| d.join("agent")))
            .unwrap_or_else(|| PathBuf::from("agent")),
    };
    if !agent_bin.is_file() {
        return Err(crate::run::error::RunError::usage(format!(
            "the agent binary {} does not exist: build it with `cargo build --release` (it is placed beside the supervisor), or give --agent-bin",
            agent_bin.display()
        )));
    }
    Ok(agent_bin)
}

/// Options of a multi-process run.
#[derive(Debug, Clone)]
pub struct MultiProcess {
    /// The `agent` binary (or a program that runs the library's agent, with
    /// [`MultiProcess::agent_args`]).
    pub agent_bin: PathBuf,
    /// Arguments before the agent's own: empty for the `agent` binary; the Python package
    /// starts its agents as `python -m shoal._agent …`.
    pub agent_args: Vec<std::ffi::OsString>,
    /// Names and isolates the run.
    pub ipc: IpcOptions,
    /// How long one step may take before the run is stopped.
    pub step_timeout: Duration,
    /// Where the agents load W̄ from (recall, and any agent that restarts).
    pub weights_dir: Option<PathBuf>,
    /// Benchmarks only: agents skip the dynamics and only take part in the protocol (their
    /// reports are zeros), so a run measures the lockstep itself.
    pub trivial_agents: bool,
    /// How many steps agents may run ahead of the last step the supervisor has handed on
    /// (≥ 2; speed only, never results). `None`: [`default_window`] of the scenario.
    pub window: Option<u64>,
}

impl MultiProcess {
    /// Options with the default step timeout (10 s) and window.
    pub fn new(agent_bin: PathBuf, ipc: IpcOptions) -> Self {
        Self {
            agent_bin,
            agent_args: Vec::new(),
            ipc,
            step_timeout: DEFAULT_STEP_TIMEOUT,
            weights_dir: None,
            trivial_agents: false,
            window: None,
        }
    }
}
