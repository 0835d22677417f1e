//! Why a run did not complete, in layers: a plan that cannot run is a
//! [`crate::config::plan::PlanError`] (bad input, nothing written); an output that cannot be
//! written, an [`crate::output::OutputError`]; a backend that fails, a [`BackendError`] (the
//! one error type of the backends: the coordinator, the iceoryx2 machinery and the multi-host
//! transport alike); a signal, [`Interrupted`]; a vehicle that diverges, an
//! [`AgentError`]. [`RunError`] is any of them, and maps to the exit status of
//! [`crate::exit`] by its variant, never by its text.

use std::path::PathBuf;

use crate::config::plan::PlanError;
use crate::exit::{self, AgentExit};
use crate::model::agent::AgentError;
use crate::output::OutputError;
use crate::run::signals::Signal;

/// Errors of the backends that run agents in processes of their own: iceoryx2, the agent
/// processes, the coordinator's protocol and (with the `hosts` feature) the multi-host
/// transport.
#[derive(Debug, thiserror::Error)]
pub enum BackendError {
    /// An iceoryx2 call failed.
    #[error("iceoryx2: {what}: {detail}")]
    Iceoryx {
        /// What was being done.
        what: String,
        /// iceoryx2's error.
        detail: String,
    },
    /// The agent binary could not be started.
    #[error(
        "cannot start the agent binary {bin}: {source} (build it with `cargo build --release`, or give --agent-bin)"
    )]
    Spawn {
        /// The binary.
        bin: PathBuf,
        /// The OS error.
        source: std::io::Error,
    },
    /// The backend's work directory (its agents' `resolved.toml` and staged W̄) failed.
    #[error("{file}: {source}", file = file.display())]
    WorkDir {
        /// The file or directory.
        file: PathBuf,
        /// The I/O error.
        source: std::io::Error,
    },
    /// A W̄ an agent saved could not be read back.
    #[error(transparent)]
    Learned(#[from] crate::model::weights::WeightsError),
    /// An agent process ended in a way that stops the run.
    #[error("agent {agent}, step {step}: {exit}{why}")]
    AgentExited {
        /// The agent.
        agent: u32,
        /// The step it was at (its next step).
        step: u64,
        /// How it ended.
        exit: AgentExit,
        /// Why that stops the run (empty if the exit says it all).
        why: String,
    },
    /// Agents stopped making progress.
    #[error("agent {agent}, step {step}: {reason}")]
    Stalled {
        /// The first agent holding the run up.
        agent: u32,
        /// Its next step.
        step: u64,
        /// What happened.
        reason: String,
    },
    /// Crashes exceeded the restart budget.
    #[error(
        "agent {agent} went down at step {step} once more than the restart budget allows (--max-restarts {max} within --restart-window-s {window_s}); the run was stopped and the outputs so far kept"
    )]
    RestartBudget {
        /// The agent that would have been restarted.
        agent: u32,
        /// The step boundary.
        step: u64,
        /// `--max-restarts`.
        max: u32,
        /// `--restart-window-s`.
        window_s: f64,
    },
    /// A vehicle driven from outside got no command for a step in time
    /// ([`crate::run::external`]).
    #[error(
        "vehicle {vehicle}: no command on {topic} stamped t = {t_s} s (step {step}) within {timeout_s} s (--step-timeout-s){ignored}"
    )]
    NoCommand {
        /// The vehicle.
        vehicle: u32,
        /// Where its commands come from (`/auv_2/cmd_wrench`).
        topic: String,
        /// The step.
        step: u64,
        /// t_k, s.
        t_s: f64,
        /// How long the step waited, s.
        timeout_s: f64,
        /// What was received and ignored, if anything (`; N commands ignored, …`).
        ignored: String,
    },
    /// The driver of vehicles driven from outside failed (it says how).
    #[error("{0}")]
    Driver(String),
    /// The multi-host machinery failed ([`crate::run::hosts`]).
    #[cfg(feature = "hosts")]
    #[error(transparent)]
    Hosts(Box<crate::run::hosts::error::HostsError>),
}

impl BackendError {
    /// The exit status ([`crate::exit`]).
    pub fn exit_status(&self) -> u8 {
        match self {
            BackendError::AgentExited {
                exit: AgentExit::Diverged,
                ..
            } => exit::DIVERGED,
            BackendError::RestartBudget { .. } => exit::RESTART_BUDGET,
            #[cfg(feature = "hosts")]
            BackendError::Hosts(h) if h.is_bad_input() => exit::BAD_INPUT,
            _ => exit::FAILURE,
        }
    }
}

#[cfg(feature = "hosts")]
impl From<crate::run::hosts::error::HostsError> for BackendError {
    fn from(e: crate::run::hosts::error::HostsError) -> Self {
        BackendError::Hosts(Box::new(e))
    }
}

/// SIGINT or SIGTERM stopped the run at a step boundary ([`crate::run::signals`]); the
/// outputs so far were kept.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
#[error("stopped by {signal} at step {step}; the outputs so far were kept")]
pub struct Interrupted {
    /// The step that was not started (or not finished).
    pub step: u64,
    /// Which signal.
    pub signal: Signal,
}

impl Interrupted {
    /// 130 for SIGINT, 143 for SIGTERM.
    pub fn exit_status(&self) -> u8 {
        match self.signal {
            Signal::Int => exit::SIGINT,
            Signal::Term => exit::SIGTERM,
        }
    }
}

/// Why a backend stopped stepping ([`crate::run::lockstep::Stepper`]).
#[derive(Debug, thiserror::Error)]
pub enum StepError {
    /// An agent diverged (its report of what and when).
    #[error(transparent)]
    Diverged(AgentError),
    /// A signal.
    #[error(transparent)]
    Interrupted(#[from] Interrupted),
    /// The backend failed.
    #[error(transparent)]
    Backend(#[from] BackendError),
}

/// Why a run did not complete.
#[derive(Debug, thiserror::Error)]
pub enum RunError {
    /// The run cannot be planned (bad input; nothing was written).
    #[error(transparent)]
    Plan(#[from] PlanError),
    /// An agent diverged; the outputs written so far are kept.
    #[error("{source}{}", out.as_ref().map(|o| format!(" (telemetry up to this point is in {})", o.display())).unwrap_or_default())]
    Diverged {
        /// What diverged.
        source: AgentError,
        /// The output directory, if the run wrote one.
        out: Option<PathBuf>,
        /// The in-memory outputs up to the divergence ([`crate::output::Outputs::memory`]).
        so_far: Option<Box<crate::output::memory::Memory>>,
    },
    /// The backend failed (an agent died, timed out, iceoryx2 or the network failed); the
    /// outputs written so far are kept.
    #[error(transparent)]
    Backend(#[from] BackendError),
    /// SIGINT or SIGTERM stopped the run at a step boundary; the outputs so far are kept.
    #[error(transparent)]
    Interrupted(#[from] Interrupted),
    /// An output could not be written (or the live view could not serve).
    #[error(transparent)]
    Output(#[from] OutputError),
}

impl RunError {
    /// The process exit status for this error ([`crate::exit`]): bad input (nothing was
    /// written), divergence, crashes beyond the restart budget, SIGINT/SIGTERM, or any other
    /// failure.
    pub fn exit_status(&self) -> u8 {
        match self {
            RunError::Plan(_) => exit::BAD_INPUT,
            RunError::Diverged { .. } => exit::DIVERGED,
            RunError::Backend(e) => e.exit_status(),
            RunError::Interrupted(i) => i.exit_status(),
            RunError::Output(e) => e.exit_status(),
        }
    }

    /// [`RunError::exit_status`] as an `i32`.
    pub fn exit_code(&self) -> i32 {
        i32::from(self.exit_status())
    }

    /// The error of a plan that cannot run, for options found wrong outside
    /// [`crate::config::plan::Plan`] (e.g. a backend's).
    pub fn usage(message: impl Into<String>) -> Self {
        RunError::Plan(PlanError::Usage(message.into()))
    }
}
