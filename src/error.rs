//! Why a run did not complete ([`RunError`]), and the exit status each reason maps to
//! ([`crate::exit`]).

use std::path::PathBuf;

use crate::agent::AgentError;
use crate::exit;
use crate::faults::FaultError;
use crate::lockstep::ipc::IpcError;
use crate::scenario::ScenarioError;
use crate::topology::TopologyError;
use crate::weights::WeightsError;

/// Why a run did not complete.
#[derive(Debug, thiserror::Error)]
pub enum RunError {
    /// Bad scenario.
    #[error(transparent)]
    Scenario(#[from] ScenarioError),
    /// Bad topology.
    #[error(transparent)]
    Topology(#[from] TopologyError),
    /// Scenario and topology do not fit together.
    #[error(
        "{scenario} does not fit {topology}:{}",
        crate::scenario::bullet_list(problems)
    )]
    Mismatch {
        /// The scenario source.
        scenario: String,
        /// The topology source.
        topology: String,
        /// What does not fit.
        problems: Vec<String>,
    },
    /// A weights file is missing or unusable.
    #[error(transparent)]
    Weights(#[from] WeightsError),
    /// Inconsistent options.
    #[error("{0}")]
    Usage(String),
    /// Bad fault options.
    #[error(transparent)]
    Faults(#[from] FaultError),
    /// An agent diverged; the outputs written so far are kept.
    #[error("{source} (telemetry up to this point is in {out})", out = out.display())]
    Diverged {
        /// What diverged.
        source: AgentError,
        /// The output directory.
        out: PathBuf,
    },
    /// The multi-process machinery failed (an agent died, timed out, or iceoryx2 failed);
    /// the outputs written so far are kept.
    #[error(transparent)]
    Ipc(#[from] IpcError),
    /// SIGINT or SIGTERM stopped the run at a step boundary
    /// ([`crate::lockstep::signals`]); the outputs written so far are kept.
    #[error("stopped by {signal} at step {step}; the outputs so far were kept")]
    Interrupted {
        /// The step that was not started.
        step: u64,
        /// Which signal.
        signal: crate::lockstep::signals::Signal,
    },
    /// The MCAP log or the live server failed ([`crate::viewer`]).
    #[error(transparent)]
    Viewer(#[from] crate::viewer::ViewerError),
    /// Writing an output failed.
    #[error("{file}: {source}", file = file.display())]
    Output {
        /// The file.
        file: PathBuf,
        /// The I/O error.
        source: std::io::Error,
    },
}

impl RunError {
    /// The process exit status for this error ([`crate::exit`]): bad input (nothing was
    /// written), divergence, crashes beyond the restart budget, SIGINT/SIGTERM, or any other
    /// failure.
    pub fn exit_status(&self) -> u8 {
        match self {
            RunError::Scenario(_)
            | RunError::Topology(_)
            | RunError::Mismatch { .. }
            | RunError::Weights(_)
            | RunError::Usage(_)
            | RunError::Faults(_) => exit::BAD_INPUT,
            RunError::Diverged { .. } => exit::DIVERGED,
            RunError::Ipc(e) => e.exit_status(),
            RunError::Interrupted {
                signal: crate::lockstep::signals::Signal::Int,
                ..
            } => exit::SIGINT,
            RunError::Interrupted { .. } => exit::SIGTERM,
            RunError::Viewer(e) if e.is_bad_input() => exit::BAD_INPUT,
            RunError::Viewer(_) | RunError::Output { .. } => exit::FAILURE,
        }
    }

    /// [`RunError::exit_status`] as an `i32`.
    pub fn exit_code(&self) -> i32 {
        i32::from(self.exit_status())
    }
}

/// The error for a W̄ window that holds no step.
pub fn no_window_step(s: &crate::scenario::Scenario) -> RunError {
    RunError::Usage(format!(
        "learning.window_s {:?} contains no step of this run",
        s.learning_window_s()
    ))
}
