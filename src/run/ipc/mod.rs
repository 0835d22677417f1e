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
pub mod supervisor;

use std::path::{Path, PathBuf};
use std::time::Duration;

use iceoryx2::prelude::*;

pub use agent::{AgentProcessError, run_agent_process};

pub use supervisor::start;

use crate::run::error::BackendError;
use crate::wire::ServiceNames;

/// The iceoryx2 service type of every service of a run.
pub type Svc = ipc::Service;

/// The window of a run whose steps have `substeps` RK4 substeps, unless
/// [`MultiProcess::window`] sets one: about 512 substeps of run-ahead, at least 32 and at most
/// 256 steps, so that agents keep going for a few milliseconds while the supervisor waits
/// for a CPU to take their records (BENCHMARKS.md, "The window").
pub fn default_window(substeps: u32) -> u64 {
    (512 / u64::from(substeps.max(1))).clamp(32, 256)
}

/// An `BackendError::Iceoryx` maker for `map_err` (allocates nothing unless it fails: these
/// calls are on every step).
pub(crate) fn iox<E: std::fmt::Debug>(what: &'static str) -> impl FnOnce(E) -> BackendError {
    move |e| BackendError::Iceoryx {
        what: what.to_string(),
        detail: format!("{e:?}"),
    }
}

/// [`iox`] with a context formatted only if it fails.
pub(crate) fn iox_at<E: std::fmt::Debug>(
    what: impl FnOnce() -> String,
) -> impl FnOnce(E) -> BackendError {
    move |e| BackendError::Iceoryx {
        what: what(),
        detail: format!("{e:?}"),
    }
}

/// How a run's processes find each other.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct IpcOptions {
    /// Names the run's services (`shoal/<run-id>/…`).
    pub run_id: String,
    /// iceoryx2 shared-memory prefix (default: iceoryx2's).
    pub prefix: Option<String>,
    /// iceoryx2 root path (default: iceoryx2's).
    pub root: Option<PathBuf>,
}

impl IpcOptions {
    /// The iceoryx2 configuration: iceoryx2's defaults, with the prefix and root if given
    /// (never reads a config file), and without iceoryx2's automatic sweeps for dead nodes.
    /// By default every node creation, node drop and service open lists every node of the
    /// prefix and inspects each: O(N) per call, O(N²) for a run's start (12 s of the start
    /// of a 100-agent run, BENCHMARKS.md, "Many agents"). shoal sweeps where processes die
    /// instead: the supervisor before it starts a run and once it has started a dead agent's
    /// replacement ([`children`]), and an agent whose ports do not open at once.
    pub fn config(&self) -> Result<Config, BackendError> {
        let mut cfg = Config::default();
        cfg.global.node.cleanup_dead_nodes_on_creation = false;
        cfg.global.node.cleanup_dead_nodes_on_destruction = false;
        cfg.global.service.cleanup_dead_nodes_on_open = false;
        if let Some(p) = &self.prefix {
            cfg.global.prefix =
                FileName::new(p.as_bytes()).map_err(iox_at(|| format!("prefix {p:?}")))?;
        }
        if let Some(r) = &self.root {
            let mut s = r.display().to_string();
            if !s.ends_with('/') {
                s.push('/');
            }
            cfg.global.set_root_path(
                &iceoryx2::prelude::Path::new(s.as_bytes())
                    .map_err(iox_at(|| format!("root {s:?}")))?,
            );
        }
        Ok(cfg)
    }

    /// The configuration of the agents' wake events ([`ports::WakeService`]): the same root,
    /// and the prefix with a `w` appended, so the two service types never see each other's
    /// nodes.
    pub fn wake_config(&self) -> Result<Config, BackendError> {
        let mut cfg = self.config()?;
        let p = format!("{}w", cfg.global.prefix);
        cfg.global.prefix =
            FileName::new(p.as_bytes()).map_err(iox_at(|| format!("prefix {p:?}")))?;
        Ok(cfg)
    }

    /// The run's service names.
    pub fn names(&self) -> ServiceNames<'_> {
        ServiceNames {
            run_id: &self.run_id,
        }
    }

    /// `shoal/<run-id>/node/<j>/estimate`.
    pub fn estimate_service(&self, j: u32) -> String {
        self.names().estimate(j)
    }

    /// After a run with its own prefix: removes what dead nodes left (also of processes
    /// killed while they created their node); then, if no iceoryx2 node of this prefix and
    /// root is alive, removes the prefix's management segments in /dev/shm and the empty
    /// `services/` and `nodes/` folders under the root, so the run leaves nothing behind.
    /// With iceoryx2's default prefix (shared by every iceoryx2 application) nothing is
    /// touched.
    pub fn remove_isolated_leftovers(&self) -> Result<(), BackendError> {
        if self.prefix.is_none() {
            return Ok(());
        }
        let (cfg, wake) = (self.config()?, self.wake_config()?);
        if remove_dead::<Svc>(&cfg)? + remove_dead::<ports::WakeService>(&wake)? > 0 {
            return Ok(());
        }
        if let Some(root) = &self.root {
            // A process killed while it created its node leaves files iceoryx2 reports as
            // already cleaned up: `nodes/<prefix><id>.*` and `nodes/<id>/<prefix>…` (the
            // wake prefix starts with the run's prefix).
            remove_node_files(root, &cfg.global.prefix.to_string());
        }
        // SAFETY: no node of these prefixes is alive any more, so no process uses the
        // segments.
        unsafe { iceoryx2::testing::remove_global_mgmt_segment::<Svc>(&self.config()?) }
            .map_err(iox("remove the prefix's management segment"))?;
        unsafe {
            iceoryx2::testing::remove_global_mgmt_segment::<ports::WakeService>(
                &self.wake_config()?,
            )
        }
        .map_err(iox("remove the wake prefix's management segment"))?;
        if let Some(root) = &self.root {
            for sub in ["services", "nodes"] {
                let _ = std::fs::remove_dir(root.join(sub));
            }
            let _ = std::fs::remove_dir(root);
        }
        Ok(())
    }
}

/// Removes what the dead nodes of `cfg`'s prefix left; returns how many are alive.
pub(super) fn remove_dead<S: iceoryx2::service::Service>(
    cfg: &Config,
) -> Result<usize, BackendError> {
    let mut alive = 0usize;
    Node::<S>::list(cfg, |state| {
        match state {
            NodeState::Alive(_) => alive += 1,
            NodeState::Dead(view) => {
                let _ = view.try_remove_stale_resources();
            }
            _ => {}
        }
        CallbackProgression::Continue
    })
    .map_err(iox("list nodes"))?;
    Ok(alive)
}

/// Removes the node files under `root` whose names start with `prefix`.
fn remove_node_files(root: &Path, prefix: &str) {
    let ours = |e: &std::fs::DirEntry| e.file_name().to_string_lossy().starts_with(prefix);
    for e in std::fs::read_dir(root.join("nodes"))
        .into_iter()
        .flatten()
        .flatten()
    {
        if e.path().is_dir() {
            for f in std::fs::read_dir(e.path()).into_iter().flatten().flatten() {
                if ours(&f) {
                    let _ = std::fs::remove_file(f.path());
                }
            }
            let _ = std::fs::remove_dir(e.path());
        } else if ours(&e) {
            let _ = std::fs::remove_file(e.path());
        }
    }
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
    /// The `agent` binary.
    pub agent_bin: PathBuf,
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
            ipc,
            step_timeout: Duration::from_secs(10),
            weights_dir: None,
            trivial_agents: false,
            window: None,
        }
    }
}
