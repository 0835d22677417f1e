//! The wire types: the `#[repr(C)]` payloads of the multi-process lockstep, sent zero-copy
//! over iceoryx2 (loaned from shared memory and written in place). Each has a stable
//! `#[type_name]`, so any process (or an outside client, e.g. the iceoryx2 Python package of
//! the same version) that declares the same layout can open the services.
//!
//! Services of a run `R` (all names start with `shoal/R/`):
//!
//! | service | type | publisher | subscribers |
//! |---|---|---|---|
//! | `node/<j>/estimate` | [`EstimateMsg`] | node j (0: the supervisor) | j's out-neighbours |
//! | `tick` | [`Tick`] | supervisor | every agent |
//! | `wake` (event) | — | supervisor | every agent |
//! | `done` (event, id = agent) | — | every agent | supervisor |
//! | `agent/<i>/telemetry` | [`Telemetry`] | agent i | supervisor, outside tools |
//! | `agent/<i>/record` | [`Record`] | agent i | supervisor |
//! | `agent/<i>/final` | `[f64]` (the final-state vector) | agent i | supervisor |

use iceoryx2::prelude::ZeroCopySend;

/// A node's observer estimate at the start of step `step`: (χ̂(t_k), Â(t_k)).
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[repr(C)]
#[type_name("shoal::Estimate")]
pub struct EstimateMsg {
    /// k: the estimate is at t_k.
    pub step: u64,
    /// The node j (0 = the leader).
    pub node: u32,
    /// Padding (0).
    pub _pad: u32,
    /// χ̂ = (x, y, ψ, u, v, r).
    pub chi: [f64; 6],
    /// Â, column-major.
    pub a: [f64; 36],
}

/// What the supervisor asks the agents to do next.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ZeroCopySend)]
#[repr(C)]
#[type_name("shoal::Tick")]
pub struct Tick {
    /// Increases by one with every tick (tells a new tick from a spurious wakeup).
    pub seq: u64,
    /// The step it concerns.
    pub step: u64,
    /// One of [`command`].
    pub command: u32,
    /// Padding (0).
    pub _pad: u32,
}

/// [`Tick::command`] values.
pub mod command {
    /// Publish (again) your estimate for step `step`, then acknowledge (control id). Sent at
    /// start-up and around a rejoin; an agent restarted and not yet joined publishes nothing.
    pub const PUBLISH: u32 = 0;
    /// Do step `step`, publish the estimate at t_{k+1}, telemetry and record, acknowledge.
    pub const STEP: u32 = 1;
    /// The run is over: publish the final state (and write W̄ when learning), acknowledge.
    pub const FINISH: u32 = 2;
    /// The run is aborted: exit now.
    pub const ABORT: u32 = 3;
    /// The supervisor has everything: exit (after FINISH; a publisher that exits takes its
    /// unread samples with it, so agents wait for this).
    pub const EXIT: u32 = 4;
    /// A restarted agent not yet joined takes its in-neighbours' estimates for `step` that
    /// have arrived (its observer's restart value); every agent acknowledges (control id).
    pub const JOIN: u32 = 5;
}

/// The `done` event id an agent acknowledges control ticks (ready, PUBLISH, JOIN) with:
/// `agents + id`, apart from the step acknowledgements (`id`).
pub fn control_ack(agents: u32, id: u32) -> usize {
    (agents + id) as usize
}

/// Per-step telemetry of one agent: `shoal/<run-id>/agent/<i>/telemetry`, type name
/// `shoal::Telemetry`. A public interface (README, "Live telemetry"); keep the layout.
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[repr(C)]
#[type_name("shoal::Telemetry")]
pub struct Telemetry {
    /// k.
    pub step: u64,
    /// t_k, s.
    pub t_s: f64,
    /// The agent i.
    pub agent: u32,
    /// 0 learning, 1 recall.
    pub mode: u32,
    /// η(t_k) = (x m, y m, ψ rad).
    pub eta: [f64; 3],
    /// ν(t_k) = (u m/s, v m/s, r rad/s).
    pub nu: [f64; 3],
    /// η̂_d,i(t_k), the tracked reference.
    pub eta_ref: [f64; 3],
    /// τ(t_k) (N, N, N·m).
    pub tau: [f64; 3],
    /// Σ|Ŵₖ| per output.
    pub w_abs_sum: [f64; 3],
}

/// The rest of an agent's step report, for the supervisor's outputs.
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[repr(C)]
#[type_name("shoal::Record")]
pub struct Record {
    /// k.
    pub step: u64,
    /// χ̂(t_k).
    pub chi_hat: [f64; 6],
    /// α(t_k).
    pub alpha: [f64; 3],
    /// The network output at t_k.
    pub nn: [f64; 3],
    /// η(t_{k+1}): the vehicle after the step, kept by the supervisor for a restart.
    pub eta_end: [f64; 3],
    /// ν(t_{k+1}).
    pub nu_end: [f64; 3],
    /// [`crate::agent::StepReport::w_sample`].
    pub w_sample: [f64; crate::agent::WEIGHT_SAMPLE_LEN],
}
