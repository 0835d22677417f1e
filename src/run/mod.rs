//! Running a run: [`Run`], the one entry point every front calls (the `supervisor` binary,
//! `supervisor sweep`, the Python package, any other program). It takes a validated
//! [`Plan`], a [`Backend`] and the [`Outputs`] wanted, runs the one run loop
//! ([`lockstep::drive`]) on that backend, and returns the [`Outcome`]: the summary (with
//! `final_state_sha256`), every agent's final state and W̄, the in-memory telemetry if asked
//! for, the files written. The choice of backend exists here and nowhere else.
//!
//! ```
//! use shoal::config::plan::Plan;
//! use shoal::config::scenario::{PAPER_SOURCE, Scenario};
//! use shoal::model::controller::Mode;
//! use shoal::output::Outputs;
//! use shoal::run::{Backend, Run};
//! use shoal::world::topology::Topology;
//!
//! let mut scenario = Scenario::paper();
//! scenario.duration_s = 10.0;
//! let topology = Topology::from_arg("ring:5").unwrap();
//! let plan = Plan::new(scenario, PAPER_SOURCE, topology, "ring:5", Mode::Learn, None).unwrap();
//! let run = Run::new(plan, Backend::InProcess, Outputs::memory()).unwrap();
//! let outcome = run.execute(&mut |_step| {}).unwrap();
//! println!("{}", outcome.summary.final_state_sha256);
//! let telemetry = &outcome.memory.unwrap().telemetry; // (K, N, C) in memory
//! # let _ = telemetry;
//! ```
//!
//! The modules: [`lockstep`] (the loop and the [`lockstep::Stepper`] trait), the backends
//! ([`in_process`], [`ipc`] with the [`coordinator`] it shares with [`hosts`]), [`external`]
//! (vehicles driven from outside: the stepping [`stepping::Sim`] and `--ros2-external`),
//! [`signals`] (SIGINT/SIGTERM as a stop request at the next step) and [`error`].

pub mod batch;
pub mod coordinator;
pub mod error;
pub mod external;
#[cfg(feature = "hosts")]
pub mod hosts;
pub mod in_process;
pub mod ipc;
pub mod lockstep;
pub mod progress;
pub mod signals;
pub mod stepping;

use std::path::PathBuf;

use crate::config::plan::Plan;
use crate::output::memory::Memory;
use crate::output::metrics::Summary;
use crate::output::recorder::Recorder;
use crate::output::{FinalAgent, OutputError, Outputs};
use error::{RunError, StepError};
use lockstep::{Completed, DriveError, Loop};
use signals::Watch;

/// Where a run's agents run.
#[derive(Debug, Clone)]
pub enum Backend {
    /// Every agent inside this process: the reference, one step for all agents at a time
    /// ([`in_process`]).
    InProcess,
    /// One `agent` process per vehicle on this machine, over iceoryx2 ([`ipc`]).
    MultiProcess(ipc::MultiProcess),
    /// The agents on the host daemons (`shoal-host`) of several machines, over zenoh
    /// ([`hosts`]; the `hosts` feature).
    #[cfg(feature = "hosts")]
    MultiHost(Box<hosts::MultiHost>),
}

impl Backend {
    /// `in-process`, `multi-process` or `multi-host`.
    pub fn name(&self) -> &'static str {
        match self {
            Backend::InProcess => "in-process",
            Backend::MultiProcess(_) => "multi-process",
            #[cfg(feature = "hosts")]
            Backend::MultiHost(_) => "multi-host",
        }
    }
}

/// What a completed run returns.
#[derive(Debug)]
pub struct Outcome {
    /// The summary (also `summary.json` when the run writes files), with
    /// `final_state_sha256`.
    pub summary: Summary,
    /// Every agent at the end, in id order: its final state and the W̄ it is measured with.
    pub finals: Vec<FinalAgent>,
    /// The telemetry and W̄ in memory ([`Outputs::memory`]).
    pub memory: Option<Memory>,
    /// The figure files and `report.md` drawn ([`Outputs::figures`]).
    pub files: Vec<PathBuf>,
}

/// One run, ready to go (module docs).
#[derive(Debug)]
pub struct Run {
    plan: std::sync::Arc<Plan>,
    watch: Watch,
    backend: Backend,
    outputs: Outputs,
    /// The vehicles driven from ROS 2 (`--ros2-external`), checked against the plan.
    external: Option<external::External>,
    /// Where each host's agents are (multi-host runs).
    #[cfg(feature = "hosts")]
    parts: Option<crate::world::topology::partition::Partition>,
}

impl Run {
    /// A run of `plan` on `backend` producing `outputs`, checked before anything starts: the
    /// outputs fit each other and this build, and a multi-host run's agents are assigned to
    /// its hosts with its planned host losses (`--kill-host`) turned into planned kills at
    /// their boundaries (in the plan's faults).
    pub fn new(plan: Plan, backend: Backend, outputs: Outputs) -> Result<Self, RunError> {
        if let Some(agent) = outputs.figures {
            if outputs.dir.is_none() || !outputs.telemetry {
                return Err(OutputError::Unsupported(
                    "the figures are drawn from a run directory's telemetry: they need a directory and the telemetry"
                        .into(),
                )
                .into());
            }
            if !(1..=plan.topology.agents()).contains(&agent) {
                return Err(RunError::usage(format!(
                    "--agent {agent} is not an agent of {} (agents are 1..={})",
                    plan.topology_source,
                    plan.topology.agents()
                )));
            }
        }
        if let Backend::MultiProcess(mp) = &backend {
            mp.ipc.check().map_err(RunError::usage)?;
        }
        if let Some(law) = plan
            .law
            .as_ref()
            .filter(|_| !matches!(backend, Backend::InProcess))
        {
            return Err(RunError::usage(format!(
                "the law {:?} is the caller's own (Plan::with_law): it runs in-process only (the agent processes run the built-in kinds: [controller] kind)",
                law.name()
            )));
        }
        if outputs.live.is_some() && !crate::features::LIVE {
            return Err(
                OutputError::Unsupported(crate::features::missing("--foxglove", "live")).into(),
            );
        }
        if let Some(r) = &outputs.ros2 {
            if !crate::features::ROS2 {
                return Err(
                    OutputError::Unsupported(crate::features::missing("--ros2", "ros2")).into(),
                );
            }
            if !r.external.is_empty() && !matches!(backend, Backend::InProcess) {
                return Err(RunError::usage(format!(
                    "--ros2-external: vehicles driven from outside run in-process, not {}",
                    backend.name()
                )));
            }
        }
        let external = match outputs.ros2.as_ref().filter(|r| !r.external.is_empty()) {
            Some(r) => Some(external::External::new(&plan, &r.external, false)?),
            None => None,
        };
        #[cfg(feature = "hosts")]
        let mut backend = backend;
        #[cfg(feature = "hosts")]
        let (plan, parts) = match &mut backend {
            Backend::MultiHost(mh) => {
                let (plan, parts) = hosts::prepare(plan, mh)?;
                (plan, Some(parts))
            }
            _ => (plan, None),
        };
        Ok(Self {
            plan: std::sync::Arc::new(plan),
            watch: Watch::Signals,
            backend,
            outputs,
            external,
            #[cfg(feature = "hosts")]
            parts,
        })
    }

    /// The plan (with any planned kills a host loss added).
    pub fn plan(&self) -> &Plan {
        &self.plan
    }

    /// The outputs.
    pub fn outputs(&self) -> &Outputs {
        &self.outputs
    }

    /// What the run is, in one line (and, for a multi-host run, a line per host with its
    /// agents): `multi-process, run id ring-4711 learn run of <built-in paper scenario> on
    /// topologies/ring.toml (5 agents, 300 s, h = 0.02 s x 20 substeps; avx2 kernels) ->
    /// runs/ring-learn` (the instructions this process's kernels use, `model::kernels::isa`).
    pub fn describe(&self) -> String {
        let name = self.backend.name();
        let how = match &self.backend {
            Backend::InProcess => name.to_string(),
            Backend::MultiProcess(m) => format!("{name}, run id {}", m.ipc.run_id),
            #[cfg(feature = "hosts")]
            Backend::MultiHost(mh) => format!(
                "{name} ({} hosts of {}), run id {}",
                mh.hosts.hosts.len(),
                mh.hosts_source,
                mh.run_id
            ),
        };
        let p = &self.plan;
        let s = &p.scenario;
        let to = match (&self.outputs.dir, self.outputs.memory) {
            (Some(d), _) => d.display().to_string(),
            (None, true) => "memory".to_string(),
            (None, false) => "nowhere".to_string(),
        };
        #[allow(unused_mut)]
        let mut text = format!(
            "{how} {} run of {} on {} ({} agents, {} s, h = {} s x {} substeps; {} kernels) -> {to}",
            p.mode.as_str(),
            p.scenario_source,
            p.topology_source,
            p.topology.agents(),
            s.duration_s,
            s.dt_s,
            s.substeps,
            crate::model::kernels::isa().name(),
        );
        #[cfg(feature = "hosts")]
        if let (Backend::MultiHost(mh), Some(parts)) = (&self.backend, &self.parts) {
            let names: Vec<&str> = mh.hosts.hosts.iter().map(|h| h.name.as_str()).collect();
            text.push('\n');
            text.push_str(parts.describe(&p.topology, &names).trim_end());
        }
        text
    }

    /// Stops the run when `watch` says so instead of on the process's SIGINT and SIGTERM
    /// (the default, [`Watch::Signals`]): a front that keeps its own signal handlers (the
    /// Python package) passes a [`signals::StopFlag`] it raises on Ctrl-C.
    pub fn watched_by(mut self, watch: Watch) -> Self {
        self.watch = watch;
        self
    }

    /// Runs it, calling `progress(k)` after every step k the outputs have taken (a
    /// progress display; the run reads no clock). Outputs are kept however the run ends:
    /// the telemetry so far is flushed and `run.mcap` finished on divergence, a failure or
    /// a stop request (SIGINT/SIGTERM, caught from here on, or the caller's flag: the run
    /// stops at its next step, in order).
    pub fn execute(&self, progress: &mut dyn FnMut(u64)) -> Result<Outcome, RunError> {
        self.watch.arm();
        let plan = &*self.plan;
        let recorder = Recorder::create(plan, &self.outputs)?;
        let ros2 = recorder.ros2().cloned();
        let mut lp = Loop::new(plan, recorder, self.watch.clone());
        let driven: Result<Completed, DriveError> = match &self.backend {
            Backend::InProcess => {
                let mut b = in_process::InProcess::new(self.plan.clone());
                match &self.external {
                    None => lockstep::drive(plan, &mut b, &mut lp, progress),
                    Some(ext) => {
                        self.driven_from_ros2(ext, ros2.as_ref(), &mut b, &mut lp, progress)
                    }
                }
            }
            Backend::MultiProcess(mp) => {
                let before = mp.ipc.existing();
                let driven = match ipc::supervisor::start(plan, mp, self.watch.clone()) {
                    Ok(mut b) => lockstep::drive(plan, &mut b, &mut lp, progress),
                    Err(e) => Err(e.into()),
                };
                // The agents are gone (the backend dropped): clean up after them.
                match (driven, mp.ipc.remove_isolated_leftovers(before)) {
                    (Ok(_), Err(e)) => Err(StepError::from(e).into()),
                    (d, _) => d,
                }
            }
            #[cfg(feature = "hosts")]
            Backend::MultiHost(mh) => {
                let parts = self.parts.as_ref().expect("assigned by Run::new");
                match hosts::remote::start(plan, mh, parts, self.watch.clone()) {
                    Ok(mut b) => lockstep::drive(plan, &mut b, &mut lp, progress),
                    Err(e) => Err(e.into()),
                }
            }
        };
        let completed = match driven {
            Ok(c) => c,
            Err(e) => return Err(stopped(lp.take_recorder(), e, self.outputs.dir.clone())),
        };
        let files = match (self.outputs.figures, &self.outputs.dir) {
            (Some(agent), Some(dir)) => {
                crate::output::report::figures_and_report(dir, agent).map_err(OutputError::from)?
            }
            _ => Vec::new(),
        };
        Ok(Outcome {
            summary: completed.summary,
            finals: completed.finals,
            memory: completed.memory,
            files,
        })
    }
}

impl Run {
    /// The in-process run with vehicles `ext` driven from ROS 2 over the run's session
    /// ([`external::ros2`]).
    #[cfg(feature = "ros2")]
    fn driven_from_ros2(
        &self,
        ext: &external::External,
        session: Option<&crate::output::ros2::Session>,
        b: &mut in_process::InProcess,
        lp: &mut Loop,
        progress: &mut dyn FnMut(u64),
    ) -> Result<Completed, DriveError> {
        let plan = &*self.plan;
        let r = self
            .outputs
            .ros2
            .as_ref()
            .expect("vehicles driven from ROS 2");
        let participant = session.expect("opened with the outputs").participant();
        let mut source = external::ros2::Ros2Commands::new(
            participant,
            plan,
            ext.ids(),
            r.step_timeout,
            self.watch.clone(),
        )?;
        let mut d = external::Driven::new(b, ext, &mut source);
        lockstep::drive(plan, &mut d, lp, progress)
    }

    /// Without the `ros2` feature no run has ROS 2 outputs ([`Run::new`] refuses them).
    #[cfg(not(feature = "ros2"))]
    fn driven_from_ros2(
        &self,
        _ext: &external::External,
        _session: Option<&crate::output::ros2::Session>,
        _b: &mut in_process::InProcess,
        _lp: &mut Loop,
        _progress: &mut dyn FnMut(u64),
    ) -> Result<Completed, DriveError> {
        unreachable!("refused by Run::new")
    }
}

/// The run stopped on `e`: the outputs keep what they have, and the error says why (an
/// output that fails to close replaces it); a divergence carries the in-memory telemetry
/// so far.
pub(crate) fn stopped(recorder: Option<Recorder>, e: DriveError, out: Option<PathBuf>) -> RunError {
    let (status, text) = match &e {
        DriveError::Step(StepError::Diverged(source)) => ("diverged", source.to_string()),
        DriveError::Step(StepError::Interrupted(i)) => ("interrupted", i.to_string()),
        DriveError::Step(StepError::Backend(b)) => ("failed", b.to_string()),
        DriveError::Output(o) => ("failed", o.to_string()),
    };
    let so_far = match recorder.map(|r| r.stopped(status, &text)) {
        Some(Err(closing)) => return closing.into(),
        Some(Ok(memory)) => memory,
        None => None,
    };
    match e {
        DriveError::Step(StepError::Diverged(source)) => RunError::Diverged {
            source,
            out,
            so_far: so_far.map(Box::new),
        },
        DriveError::Step(StepError::Interrupted(i)) => i.into(),
        DriveError::Step(StepError::Backend(b)) => b.into(),
        DriveError::Output(o) => o.into(),
    }
}
