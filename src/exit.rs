//! Exit statuses of shoal's binaries, as named constants: `supervisor` maps a run's error to
//! one ([`crate::run::error::RunError::exit_status`]), `agent` exits with one, and the supervisor
//! reads an agent's status back through the same constants ([`AgentExit`]), never by
//! matching an error's text.

/// The run completed.
pub const SUCCESS: u8 = 0;
/// Any other failure: an agent that timed out or could not be restarted, iceoryx2, writing.
pub const FAILURE: u8 = 1;
/// Bad input: an error names the file, key or option and value; nothing was written.
pub const BAD_INPUT: u8 = 2;
/// A vehicle diverged; the telemetry so far is kept.
pub const DIVERGED: u8 = 3;
/// Agent crashes beyond the restart budget; the telemetry so far is kept.
pub const RESTART_BUDGET: u8 = 4;
/// `supervisor sweep --collect` found runs without a result: the sweep's outputs were
/// written from the others and the missing runs are named.
pub const INCOMPLETE: u8 = 5;
/// Stopped by SIGINT (128 + 2).
pub const SIGINT: u8 = 130;
/// Stopped by SIGTERM (128 + 15).
pub const SIGTERM: u8 = 143;

/// How an agent process ended, read from its exit status.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum AgentExit {
    /// It exited with [`SUCCESS`] or [`FAILURE`] (e.g. told to abort), or another status.
    Status(i32),
    /// [`BAD_INPUT`]: its configuration or weights file was unusable; a restart would only
    /// repeat it.
    BadInput,
    /// [`DIVERGED`]: its vehicle diverged; a restart would only repeat it.
    Diverged,
    /// It was killed by a signal (a crash, or `kill -9` from outside).
    Killed(Option<i32>),
}

impl AgentExit {
    /// The end of a process, from its `ExitStatus`.
    pub fn of(status: std::process::ExitStatus) -> Self {
        use std::os::unix::process::ExitStatusExt;
        match status.code() {
            Some(c) if c == i32::from(BAD_INPUT) => AgentExit::BadInput,
            Some(c) if c == i32::from(DIVERGED) => AgentExit::Diverged,
            Some(c) => AgentExit::Status(c),
            None => AgentExit::Killed(status.signal()),
        }
    }

    /// Whether the supervisor restarts an agent that ended so: everything but bad input and
    /// divergence, which would only repeat.
    pub fn restartable(self) -> bool {
        !matches!(self, AgentExit::BadInput | AgentExit::Diverged)
    }
}

impl std::fmt::Display for AgentExit {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            AgentExit::BadInput => write!(
                f,
                "exited with status {BAD_INPUT} (bad input, its message is above)"
            ),
            AgentExit::Diverged => {
                write!(f, "diverged (exit status {DIVERGED}; its message is above)")
            }
            AgentExit::Status(c) => write!(f, "exited with status {c}"),
            AgentExit::Killed(Some(s)) => write!(f, "was killed (signal {s})"),
            AgentExit::Killed(None) => write!(f, "was killed"),
        }
    }
}
