//! The contract between the run's evaluation and its outputs: the [`Sink`] trait, what it is
//! fed ([`Row`], [`End`], [`FinalAgent`]) and [`OutputError`].

use std::path::PathBuf;

use crate::model::agent::StepReport;
use crate::model::weights::{Knowledge, WeightsError};
use crate::output::figures::FigureError;
use crate::output::metrics::{RestartRecord, Summary};
use crate::world::channel::Monitor;

/// One agent at the end of a run, as the outputs need it.
#[derive(Debug, Clone, PartialEq)]
pub struct FinalAgent {
    /// [`crate::model::agent::Agent::final_state`].
    pub state: Vec<f64>,
    /// The W̄ the approximation error is taken with: the learned mean (learning) or the
    /// loaded one (recall).
    pub wbar: Vec<f64>,
}

/// Why an output could not be produced.
#[derive(Debug, thiserror::Error)]
pub enum OutputError {
    /// Writing a file failed.
    #[error("{file}: {source}", file = file.display())]
    Write {
        /// The file.
        file: PathBuf,
        /// The I/O error.
        source: std::io::Error,
    },
    /// Saving W̄ failed.
    #[error(transparent)]
    Weights(#[from] WeightsError),
    /// The MCAP log could not be created or written ([`crate::output::viewer`]).
    #[error("{file}: {source}", file = file.display())]
    Mcap {
        /// The file.
        file: PathBuf,
        /// What failed.
        source: foxglove::FoxgloveError,
    },
    /// The live server could not listen on the address.
    #[error("--foxglove {addr}: cannot serve there ({source})")]
    Serve {
        /// The address.
        addr: std::net::SocketAddr,
        /// What failed.
        source: foxglove::FoxgloveError,
    },
    /// The zenoh router of `--ros2` could not be reached (or configured).
    #[error(
        "--ros2: no zenoh router reachable at {router} ({detail}); start one (`ros2 run rmw_zenoh_cpp rmw_zenohd`, or `zenohd`) or name it with --ros2-router"
    )]
    Ros2Router {
        /// The router's endpoint.
        router: String,
        /// What zenoh said.
        detail: String,
    },
    /// A ROS 2 topic could not be declared or published.
    #[error("ROS 2 over zenoh: cannot {what}: {detail}")]
    Ros2 {
        /// What failed.
        what: String,
        /// What zenoh said.
        detail: String,
    },
    /// Drawing the figures or the report failed.
    #[error(transparent)]
    Figures(#[from] FigureError),
    /// Outputs that this build or this combination cannot produce (the message names the
    /// option and what it needs).
    #[error("{0}")]
    Unsupported(String),
}

impl OutputError {
    /// Whether the error is the caller's (a bad or busy live address, an output this build
    /// lacks), not the run's.
    pub fn is_bad_input(&self) -> bool {
        matches!(
            self,
            OutputError::Serve { .. }
                | OutputError::Unsupported(_)
                | OutputError::Ros2Router { .. }
        )
    }

    /// The exit status ([`crate::exit`]): bad input for the caller's errors (and figures
    /// whose run directory lacks a file, [`FigureError::exit_status`]), else failure.
    pub fn exit_status(&self) -> u8 {
        match self {
            OutputError::Figures(f) => f.exit_status(),
            e if e.is_bad_input() => crate::exit::BAD_INPUT,
            _ => crate::exit::FAILURE,
        }
    }
}

/// An `OutputError::Write` maker for `map_err`.
pub(crate) fn write_err(file: &std::path::Path) -> impl FnOnce(std::io::Error) -> OutputError + '_ {
    move |source| OutputError::Write {
        file: file.to_path_buf(),
        source,
    }
}

/// One telemetry row: agent `id`'s evaluated report of step `step` (t_k = `t_s`), `values`
/// the row's columns after `agent` in [`crate::output::columns::TELEMETRY_COLUMNS`] order
/// (then the run's optional columns, [`crate::output::columns::telemetry_header`]).
#[derive(Debug, Clone, Copy)]
pub struct Row<'a> {
    /// k.
    pub step: u64,
    /// t_k, s.
    pub t_s: f64,
    /// The agent.
    pub id: u32,
    /// The columns after `agent`.
    pub values: &'a [f64],
    /// The report the row was made from.
    pub report: &'a StepReport,
    /// ‖Âᵢ(t_k) − A₀‖_F, the estimate of the leader's matrix against the true one.
    pub a_hat_error: f64,
    /// The leader's χ₀(t_k).
    pub leader: &'a crate::Vec6,
}

/// How a run ended, as its sinks are told.
#[derive(Debug, Clone, Copy)]
pub enum End<'a> {
    /// Every step ran: the state after step `step − 1`.
    Completed {
        /// The number of steps.
        step: u64,
        /// The summary (metrics, restarts, links, `final_state_sha256`).
        summary: &'a Summary,
        /// Every agent at the end, in id order.
        finals: &'a [FinalAgent],
        /// The W̄ learned (learning agents that were never restarted).
        learned: &'a [Knowledge],
    },
    /// The run stopped early at step `step`.
    Stopped {
        /// The last step recorded.
        step: u64,
        /// `diverged`, `interrupted` or `failed`.
        status: &'static str,
        /// Why, as the error says it.
        text: &'a str,
    },
}

/// An output fed by the [`crate::output::recorder::Recorder`], step by step, in order: for step k the
/// restarts at boundary k, the links, then every agent's report and the telemetry rows that
/// became due; at the end [`Sink::finish`] once, however the run ended.
pub trait Sink: Send {
    /// Agents that rejoined at boundary k, before step k's reports.
    fn restarted(&mut self, _k: u64, _restarts: &[RestartRecord]) {}
    /// Step k's links as the agents see them (`monitor`), and every node's position at t_k
    /// (index = node, 0 the leader).
    fn links(
        &mut self,
        _k: u64,
        _positions: &[[f64; 2]],
        _monitor: &Monitor,
    ) -> Result<(), OutputError> {
        Ok(())
    }
    /// Step k on the shared medium: every node's true (x, y) at t_k (index = node, 0 the
    /// leader), the transmissions that started in it and the fates decided after it
    /// ([`crate::world::medium`]).
    fn medium(
        &mut self,
        _k: u64,
        _positions: &[[f64; 2]],
        _transmissions: &[crate::world::medium::Transmission],
        _decisions: &[crate::world::medium::Decision],
    ) -> Result<(), OutputError> {
        Ok(())
    }
    /// Agent `id`'s report of step k.
    fn report(&mut self, _id: u32, _report: &StepReport) -> Result<(), OutputError> {
        Ok(())
    }
    /// A telemetry row (every `output.telemetry_interval_s`).
    fn row(&mut self, _row: &Row<'_>) -> Result<(), OutputError> {
        Ok(())
    }
    /// The run ended.
    fn finish(&mut self, end: &End<'_>) -> Result<(), OutputError>;
}

/// h in whole nanoseconds, as the logs stamp step k (k · h): `run.mcap`, the ROS 2 topics.
pub fn dt_ns(dt_s: f64) -> u64 {
    (dt_s * 1e9).round() as u64
}

/// Which telemetry rows an output that samples them logs (`run.mcap`, the ROS 2 bag and
/// topics): those of every `every`-th step, and each agent's last row however it falls
/// (held until [`Cadence::held`] hands it over at the end).
#[derive(Debug, Clone)]
pub struct Cadence {
    every: u64,
    /// Per agent, its latest row not logged (step, t, values).
    held: Vec<Option<(u64, f64, Vec<f64>)>>,
}

impl Cadence {
    /// Every `every`-th step of `agents` agents.
    pub fn new(every: u64, agents: usize) -> Self {
        Self {
            every: every.max(1),
            held: vec![None; agents],
        }
    }

    /// Steps between logged steps.
    pub fn every(&self) -> u64 {
        self.every
    }

    /// Whether step k is logged.
    pub fn due(&self, k: u64) -> bool {
        k.is_multiple_of(self.every)
    }

    /// Agent `id`'s row of step k: true if it is to be logged now; otherwise it is held.
    pub fn take(&mut self, k: u64, t_s: f64, id: u32, values: &[f64]) -> bool {
        let due = self.due(k);
        let h = &mut self.held[id as usize - 1];
        if due {
            *h = None;
            return true;
        }
        match h {
            Some((hk, ht, hv)) => {
                (*hk, *ht) = (k, t_s);
                hv.clear();
                hv.extend_from_slice(values);
            }
            None => *h = Some((k, t_s, values.to_vec())),
        }
        false
    }

    /// At the end: agent index `idx`'s held row, if its last row was not logged.
    pub fn held(&mut self, idx: usize) -> Option<(u64, f64, Vec<f64>)> {
        self.held[idx].take()
    }
}
