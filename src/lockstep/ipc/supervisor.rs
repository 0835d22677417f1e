//! The supervisor's side of a multi-process run on one machine: the agents as the
//! [`Coordinator`] reaches them here ([`LocalAgents`]): the iceoryx2 services the supervisor
//! creates (node 0, the control state, the replays, the wake and `done` events, the records
//! and final states) and the agent processes it starts ([`Children`]). The protocol: the
//! [`super`] module docs; what is decided, [`crate::lockstep::coordinator`].

use std::path::{Path, PathBuf};
use std::time::Duration;

use super::children::Children;
use super::ports::{Nodes, Sizes, SupervisorPorts, send};
use super::{IpcError, MultiProcess, iox};
use crate::lockstep::coordinator::{AgentStart, Agents, Coordinator, CoordinatorOptions, Gone};
use crate::plan::Plan;
use crate::wire::{AgentCommand, Control, EstimateMsg, Record};

/// The multi-process backend (docs: [`super`]).
pub type Supervisor<'p> = Coordinator<'p, LocalAgents>;

/// Creates the run's services, starts every agent and waits until all are ready
/// ([`Coordinator::start`]).
pub fn start<'p>(
    plan: &'p Plan,
    out: &Path,
    mp: &MultiProcess,
) -> Result<Supervisor<'p>, IpcError> {
    let window = mp
        .window
        .unwrap_or_else(|| super::default_window(plan.scenario.substeps))
        .max(2);
    let io = LocalAgents::create(plan, out, mp, window)?;
    let options = CoordinatorOptions {
        step_timeout: mp.step_timeout,
        window,
        trivial_agents: mp.trivial_agents,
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
}

impl LocalAgents {
    /// Sweeps what dead processes of an earlier run with this prefix left, then creates
    /// every service of `plan`'s run, sized for `window`; starts no process yet.
    pub fn create(
        plan: &Plan,
        out: &Path,
        mp: &MultiProcess,
        window: u64,
    ) -> Result<Self, IpcError> {
        let n = plan.topology.agents();
        let mut children = Children::new(
            mp.agent_bin.clone(),
            n as usize,
            mp.ipc.config()?,
            mp.ipc.wake_config()?,
        );
        // (A killed supervisor's services would block creating this run's.)
        children.sweep_dead_nodes();
        let nodes = Nodes::create(&mp.ipc, "shoal-supervisor", true)?;
        let ports = SupervisorPorts::create(&nodes, &mp.ipc, &plan.topology, Sizes::new(window))?;
        let o = &mp.ipc;
        let command = AgentCommand {
            id: 0,
            resolved: out.join("resolved.toml"),
            out: PathBuf::from(out),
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
        })
    }
}

impl Agents for LocalAgents {
    fn spawn(&mut self, start: &AgentStart) -> Result<(), IpcError> {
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

    fn control(&mut self, c: Control) -> Result<(), IpcError> {
        send(&self.ports.control, c, "control")?;
        for w in &self.ports.wake {
            w.notify().map_err(iox("wake an agent"))?;
        }
        Ok(())
    }

    fn leader(&mut self, m: EstimateMsg) -> Result<(), IpcError> {
        send(&self.ports.leader, m, "leader estimate")
    }

    fn replay(&mut self, to: u32, m: EstimateMsg) -> Result<(), IpcError> {
        send(&self.ports.replay[to as usize - 1], m, "replayed estimate")
    }

    fn wake(&mut self, id: u32) -> Result<(), IpcError> {
        self.ports.wake[id as usize - 1]
            .notify()
            .map_err(iox("wake an agent"))?;
        Ok(())
    }

    fn record(&mut self, id: u32) -> Result<Option<Record>, IpcError> {
        Ok(self.ports.records[id as usize - 1]
            .receive()
            .map_err(iox("receive a record"))?
            .map(|s| *s))
    }

    fn final_state(&mut self, id: u32) -> Result<Option<Vec<f64>>, IpcError> {
        let mut state = None;
        while let Some(f) = self.ports.finals[id as usize - 1]
            .receive()
            .map_err(iox("receive a final state"))?
        {
            state = Some(f.payload().to_vec());
        }
        Ok(state)
    }

    fn flush(&mut self, _agents: &[u32]) -> Result<(), IpcError> {
        // A record is in its subscriber before the estimate it precedes is published.
        Ok(())
    }

    fn wait(&mut self, slice: Duration) -> Result<(), IpcError> {
        self.ports
            .done
            .timed_wait(|_| {}, slice)
            .map_err(iox("wait for the agents"))?;
        Ok(())
    }
}
