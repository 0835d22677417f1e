//! The supervisor's side of a multi-process run on one machine: the agents as the
//! [`Coordinator`] reaches them here ([`LocalAgents`]): the iceoryx2 services the supervisor
//! creates (node 0, the control state, the replays, the wake and `done` events, the records
//! and final states) and the agent processes it starts ([`Children`]). The protocol: the
//! [`super`] module docs; what is decided, [`crate::run::coordinator`].

use std::time::Duration;

use super::MultiProcess;
use super::children::Children;
use super::ports::{Nodes, Sizes, SupervisorPorts, send};
use super::service::iox;
use crate::config::plan::{Plan, Resolved};
use crate::model::rbf::LatticeSpec;
use crate::model::weights::{Knowledge, STAGING_DIR, write_atomic};
use crate::run::coordinator::{AgentStart, Agents, Coordinator, CoordinatorOptions, Gone};
use crate::run::error::{BackendError, StepError};
use crate::run::signals::Watch;
use crate::wire::{AgentCommand, Control, EstimateMsg, FateMsg, Record};

/// The multi-process backend (docs: [`super`]).
pub type Supervisor<'p> = Coordinator<'p, LocalAgents>;

/// Creates the run's services and work directory, starts every agent and waits until all
/// are ready ([`Coordinator::start`]).
pub fn start<'p>(
    plan: &'p Plan,
    mp: &MultiProcess,
    watch: Watch,
) -> Result<Supervisor<'p>, StepError> {
    let window = super::window(mp.window, plan.scenario.substeps);
    let io = LocalAgents::create(plan, mp, window)?;
    let options = CoordinatorOptions {
        step_timeout: mp.step_timeout,
        window,
        trivial_agents: mp.trivial_agents,
        watch,
    };
    Coordinator::start(plan, options, io)
}

/// The agents of a run on this machine: iceoryx2 services and child processes.
pub struct LocalAgents {
    ports: SupervisorPorts,
    children: Children,
    /// The supervisor's iceoryx2 nodes (they own the services). Dropped after the ports.
    _nodes: Nodes,
    /// What every agent's command line has in common (`id`, `incarnation`, `rejoin` aside).
    command: AgentCommand,
    /// The run's work directory: the agents' `resolved.toml`, and the W̄ they save at the
    /// end. Removed with the backend.
    work: tempfile::TempDir,
}

impl LocalAgents {
    /// Sweeps what dead processes of an earlier run with this prefix left, then creates
    /// every service of `plan`'s run, sized for `window`, and the work directory with the
    /// agents' `resolved.toml` (from the plan); starts no process yet.
    pub fn create(plan: &Plan, mp: &MultiProcess, window: u64) -> Result<Self, BackendError> {
        let work = tempfile::Builder::new()
            .prefix("shoal-agents-")
            .tempdir()
            .map_err(|source| BackendError::WorkDir {
                file: std::env::temp_dir(),
                source,
            })?;
        let resolved = work.path().join("resolved.toml");
        let text = toml::to_string(&Resolved::of(plan)).expect("the resolved run serialises");
        write_atomic(&resolved, text.as_bytes()).map_err(|source| BackendError::WorkDir {
            file: resolved.clone(),
            source,
        })?;
        let n = plan.topology.agents();
        let mut children = Children::new(
            mp.agent_bin.clone(),
            mp.agent_args.clone(),
            n as usize,
            mp.ipc.config()?,
            mp.ipc.wake_config()?,
        );
        // (A killed supervisor's services would block creating this run's.)
        children.sweep_dead_nodes();
        let nodes = Nodes::create(&mp.ipc, "shoal-supervisor", true)?;
        let ports = SupervisorPorts::create(
            &nodes,
            &mp.ipc,
            &plan.topology,
            Sizes::new(window),
            plan.modems.shared.is_some(),
        )?;
        let o = &mp.ipc;
        let command = AgentCommand {
            id: 0,
            resolved,
            out: work.path().to_path_buf(),
            weights: mp.weights_dir.clone(),
            run_id: o.run_id.clone(),
            iox_prefix: o.prefix.clone(),
            iox_root: o.root.clone(),
            trivial: mp.trivial_agents,
            incarnation: 0,
            window,
            rejoin: None,
        };
        Ok(Self {
            ports,
            children,
            _nodes: nodes,
            command,
            work,
        })
    }
}

impl Agents for LocalAgents {
    fn spawn(&mut self, start: &AgentStart) -> Result<(), BackendError> {
        let cmd = AgentCommand {
            id: start.id,
            incarnation: start.incarnation,
            rejoin: start.rejoin,
            ..self.command.clone()
        };
        self.children.spawn(&cmd)
    }

    fn kill(&mut self, id: u32) {
        self.children.kill(id);
    }

    fn exited(&mut self) -> Vec<Gone> {
        self.children.exited()
    }

    fn any_alive(&self) -> bool {
        self.children.any()
    }

    fn sweep(&mut self) {
        self.children.sweep_if_any_went();
    }

    fn peak_rss_kib(&self, id: u32) -> Option<u64> {
        self.children.peak_rss_kib(id)
    }

    fn stop_all(&mut self, grace: Duration) {
        self.children.stop_all(grace);
    }

    fn control(&mut self, c: Control) -> Result<(), BackendError> {
        send(&self.ports.control, c, "control")?;
        for w in &self.ports.wake {
            w.notify().map_err(iox("wake an agent"))?;
        }
        Ok(())
    }

    fn leader(&mut self, m: EstimateMsg) -> Result<(), BackendError> {
        send(&self.ports.leader, m, "leader estimate")
    }

    fn replay(&mut self, to: u32, m: EstimateMsg) -> Result<(), BackendError> {
        send(&self.ports.replay[to as usize - 1], m, "replayed estimate")
    }

    fn medium(&mut self, to: u32, f: FateMsg) -> Result<(), BackendError> {
        send(&self.ports.medium[to as usize - 1], f, "medium fate")
    }

    fn wake(&mut self, id: u32) -> Result<(), BackendError> {
        self.ports.wake[id as usize - 1]
            .notify()
            .map_err(iox("wake an agent"))?;
        Ok(())
    }

    fn record(&mut self, id: u32) -> Result<Option<Record>, BackendError> {
        Ok(self.ports.records[id as usize - 1]
            .receive()
            .map_err(iox("receive a record"))?
            .map(|s| *s))
    }

    fn final_state(&mut self, id: u32) -> Result<Option<Vec<f64>>, BackendError> {
        let mut state = None;
        while let Some(f) = self.ports.finals[id as usize - 1]
            .receive()
            .map_err(iox("receive a final state"))?
        {
            state = Some(f.payload().to_vec());
        }
        Ok(state)
    }

    fn learned(&mut self, id: u32, lattice: &LatticeSpec) -> Result<Knowledge, BackendError> {
        Ok(Knowledge::load(
            &self.work.path().join(STAGING_DIR),
            id,
            lattice,
        )?)
    }

    fn flush(&mut self, _agents: &[u32]) -> Result<(), BackendError> {
        // A record is in its subscriber before the estimate it precedes is published.
        Ok(())
    }

    fn wait(&mut self, slice: Duration) -> Result<(), BackendError> {
        self.ports
            .done
            .timed_wait(|_| {}, slice)
            .map_err(iox("wait for the agents"))?;
        Ok(())
    }
}
