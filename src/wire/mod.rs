//! The wire contract of the multi-process lockstep, in one place: the `#[repr(C)]` payloads
//! (sent zero-copy over iceoryx2: loaned from shared memory and written in place), their
//! conversions to and from the simulation's types, the names of the services both the
//! creating and the opening side use, and the `agent` command line ([`AgentCommand`]),
//! written by the supervisor and parsed by the agent with the same code. What crosses a network
//! is [`net`]: explicit little-endian encodings of the same messages, never these layouts.
//! What ROS 2 nodes read and send is [`ros2`] (message definitions, CDR, rmw_zenoh's layout).
//!
//! Each payload has a stable `#[type_name]`, so any process that declares the same layout
//! (an outside client, e.g. the iceoryx2 Python package of the same version) can open the
//! services. Services of a run `R` (all names start with `shoal/R/`, [`ServiceNames`]):
//!
//! | service | type | publisher | subscribers |
//! |---|---|---|---|
//! | `node/<j>/estimate` | [`EstimateMsg`] | node j (0: the supervisor) | j's out-neighbours |
//! | `agent/<i>/replay` | [`EstimateMsg`] | supervisor | agent i |
//! | `control` | [`Control`] | supervisor | every agent |
//! | `agent/<i>/wake` (event) | — | i's in-neighbours, supervisor | agent i |
//! | `done` (event) | — | every agent | supervisor |
//! | `agent/<i>/record` | [`Record`] | agent i | supervisor |
//! | `agent/<i>/telemetry` | [`Telemetry`] | agent i | outside tools (live telemetry) |
//! | `agent/<i>/final` | `[f64]` (the final-state vector) | agent i | supervisor |

#[cfg(feature = "hosts")]
pub mod host;
pub mod net;
pub mod ros2;
#[cfg(feature = "hosts")]
pub mod sealed;

use std::ffi::OsString;
use std::path::PathBuf;

use iceoryx2::prelude::ZeroCopySend;

use crate::model::agent::Message;
use crate::model::agent::{StepReport, WEIGHT_SAMPLE_LEN};
use crate::model::controller::Mode;
use crate::model::observer::Estimate;
use crate::{Mat6, Vec3, Vec6};

/// What node j sends at t_k ([`crate::model::agent::Message`]): its observer estimate
/// (χ̂(t_k), Â(t_k)) and its true position, which only the receiver's channel model reads.
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[repr(C)]
#[type_name("shoal::Estimate")]
pub struct EstimateMsg {
    /// k: the estimate is at t_k.
    pub step: u64,
    /// The node j (0 = the leader).
    pub node: u32,
    /// Which process of node j computed it: 0 for the first, one more for every restart.
    /// Of two estimates for the same step, a receiver keeps the later incarnation's.
    pub incarnation: u32,
    /// 1 if its modem sent it ([`Message::sent`]), else 0.
    pub sent: u32,
    /// Zero.
    pub _pad: u32,
    /// χ̂ = (x, y, ψ, u, v, r).
    pub chi: [f64; 6],
    /// Â, column-major.
    pub a: [f64; 36],
    /// The sender's true (x, y) at t_k, m (node 0: the leader's).
    pub position: [f64; 2],
}

impl EstimateMsg {
    /// Node `node`'s message `m` at step `step`, from its process `incarnation`.
    pub fn new(step: u64, node: u32, incarnation: u32, m: &Message) -> Self {
        let mut a = [0.0; 36];
        a.copy_from_slice(m.estimate.a.as_slice());
        Self {
            step,
            node,
            incarnation,
            sent: u32::from(m.sent),
            _pad: 0,
            chi: m.estimate.chi.into(),
            a,
            position: m.position,
        }
    }

    /// The estimate it carries.
    pub fn estimate(&self) -> Estimate {
        Estimate {
            chi: Vec6::from(self.chi),
            a: Mat6::from_column_slice(&self.a),
        }
    }

    /// The message it carries.
    pub fn message(&self) -> Message {
        Message {
            estimate: self.estimate(),
            position: self.position,
            sent: self.sent != 0,
        }
    }
}

/// The supervisor's broadcast: how far agents may run, and the phase of the run. A state,
/// not a command: re-sending it changes nothing, so a restarted agent is simply sent it again.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ZeroCopySend)]
#[repr(C)]
#[type_name("shoal::Control")]
pub struct Control {
    /// Increases with every change (the latest wins).
    pub seq: u64,
    /// Agents may do the steps k < `frontier`.
    pub frontier: u64,
    /// One of [`phase`].
    pub phase: u32,
    /// Padding (0).
    pub _pad: u32,
}

/// [`Control::phase`] values.
pub mod phase {
    /// Stepping.
    pub const RUN: u32 = 0;
    /// Every step is recorded: publish the final state (and save W̄ when learning).
    pub const FINISH: u32 = 1;
    /// The supervisor has every final state: exit (an agent keeps its final-state sample
    /// alive until then).
    pub const EXIT: u32 = 2;
    /// The run is aborted: exit now.
    pub const ABORT: u32 = 3;
}

/// [`Record::kind`] values: what an agent tells the supervisor.
pub mod record_kind {
    /// Its ports are open (a process starts with this record). `step` = the boundary it
    /// starts at.
    pub const READY: u32 = 0;
    /// Its report for step `step`, with its vehicle and estimate at t_{k+1}.
    pub const STEP: u32 = 1;
    /// It has stopped at boundary `step` for a planned kill, without publishing its
    /// estimate for it.
    pub const PARKED: u32 = 2;
    /// Its final state is published (at the end of the run).
    pub const FINISHED: u32 = 3;
}

/// What an agent process tells the supervisor: that it is ready, its report of a step with
/// everything a restart needs (its vehicle and estimate after the step), that it parked, or
/// that it finished. `shoal/<run-id>/agent/<i>/record`, type name `shoal::Record`.
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[repr(C)]
#[type_name("shoal::Record")]
pub struct Record {
    /// One of [`record_kind`].
    pub kind: u32,
    /// The sending process's incarnation ([`EstimateMsg::incarnation`]).
    pub incarnation: u32,
    /// k.
    pub step: u64,
    /// t_k, s.
    pub t_s: f64,
    /// η(t_k).
    pub eta: [f64; 3],
    /// ν(t_k).
    pub nu: [f64; 3],
    /// χ̂(t_k).
    pub chi_hat: [f64; 6],
    /// η̂_d(t_k).
    pub eta_ref: [f64; 3],
    /// α(t_k).
    pub alpha: [f64; 3],
    /// τ(t_k).
    pub tau: [f64; 3],
    /// The network output at t_k.
    pub nn: [f64; 3],
    /// Σ|Ŵₖ| at t_k.
    pub w_abs_sum: [f64; 3],
    /// [`crate::model::agent::StepReport::w_sample`].
    pub w_sample: [f64; WEIGHT_SAMPLE_LEN],
    /// [`crate::model::agent::StepReport::law_s`].
    pub law_s: f64,
    /// η(t_{k+1}): the vehicle after the step, kept by the supervisor for a restart.
    pub eta_end: [f64; 3],
    /// ν(t_{k+1}).
    pub nu_end: [f64; 3],
    /// χ̂(t_{k+1}): the estimate the agent publishes after the step.
    pub est_chi: [f64; 6],
    /// Â(t_{k+1}), column-major.
    pub est_a: [f64; 36],
    /// 1 if the t_k message went out ([`crate::model::agent::StepReport::sent`]), else 0.
    pub sent: u32,
    /// 1 if the t_{k+1} message goes out, else 0.
    pub sent_end: u32,
}

impl Record {
    /// A record of `kind` for `step` without a report ([`record_kind::READY`],
    /// [`record_kind::PARKED`], [`record_kind::FINISHED`]).
    pub fn signal(kind: u32, incarnation: u32, step: u64) -> Self {
        let z3 = [0.0; 3];
        Self {
            kind,
            incarnation,
            step,
            t_s: 0.0,
            eta: z3,
            nu: z3,
            chi_hat: [0.0; 6],
            eta_ref: z3,
            alpha: z3,
            tau: z3,
            nn: z3,
            w_abs_sum: z3,
            w_sample: [0.0; WEIGHT_SAMPLE_LEN],
            law_s: 0.0,
            eta_end: z3,
            nu_end: z3,
            est_chi: [0.0; 6],
            est_a: [0.0; 36],
            sent: 0,
            sent_end: 0,
        }
    }

    /// The report `r` of a step, with the vehicle `(eta_end, nu_end)` and the message
    /// `end` it sends after it (at t_{k+1}: its estimate as the receivers decode it).
    pub fn step(
        incarnation: u32,
        r: &StepReport,
        (eta_end, nu_end): (Vec3, Vec3),
        end: &Message,
    ) -> Self {
        let est_end = &end.estimate;
        let mut est_a = [0.0; 36];
        est_a.copy_from_slice(est_end.a.as_slice());
        Self {
            kind: record_kind::STEP,
            incarnation,
            step: r.step,
            t_s: r.t_s,
            eta: r.eta.into(),
            nu: r.nu.into(),
            chi_hat: r.chi_hat.into(),
            eta_ref: r.eta_ref.into(),
            alpha: r.alpha.into(),
            tau: r.tau.into(),
            nn: r.nn.into(),
            w_abs_sum: r.w_abs_sum.into(),
            w_sample: r.w_sample,
            law_s: r.law_s,
            eta_end: eta_end.into(),
            nu_end: nu_end.into(),
            est_chi: est_end.chi.into(),
            est_a,
            sent: u32::from(r.sent),
            sent_end: u32::from(end.sent),
        }
    }

    /// The step report it carries (a [`record_kind::STEP`] record), but for Â(t_k), which
    /// is the estimate the agent published for t_k and is left zero here.
    pub fn report(&self) -> StepReport {
        StepReport {
            step: self.step,
            t_s: self.t_s,
            eta: Vec3::from(self.eta),
            nu: Vec3::from(self.nu),
            chi_hat: Vec6::from(self.chi_hat),
            // Not in the record: the agent published it as its estimate at t_k, and the
            // receiver holds that ([`crate::run::coordinator`] fills it in).
            a_hat: Mat6::zeros(),
            eta_ref: Vec3::from(self.eta_ref),
            alpha: Vec3::from(self.alpha),
            tau: Vec3::from(self.tau),
            nn: Vec3::from(self.nn),
            w_abs_sum: Vec3::from(self.w_abs_sum),
            w_sample: self.w_sample,
            law_s: self.law_s,
            sent: self.sent != 0,
        }
    }

    /// The estimate after the step (at t_{k+1}).
    pub fn estimate_end(&self) -> Estimate {
        Estimate {
            chi: Vec6::from(self.est_chi),
            a: Mat6::from_column_slice(&self.est_a),
        }
    }

    /// What the agent sends at t_{k+1}: that estimate, from its position then.
    pub fn message_end(&self) -> Message {
        Message {
            estimate: self.estimate_end(),
            position: [self.eta_end[0], self.eta_end[1]],
            sent: self.sent_end != 0,
        }
    }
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

impl Telemetry {
    /// Agent `agent`'s telemetry of report `r`, running in `mode`.
    pub fn of(agent: u32, mode: Mode, r: &StepReport) -> Self {
        Self {
            step: r.step,
            t_s: r.t_s,
            agent,
            mode: match mode {
                Mode::Learn => 0,
                Mode::Recall => 1,
            },
            eta: r.eta.into(),
            nu: r.nu.into(),
            eta_ref: r.eta_ref.into(),
            tau: r.tau.into(),
            w_abs_sum: r.w_abs_sum.into(),
        }
    }
}

/// One message of the shared medium to one agent (decision B29):
/// `shoal/<run-id>/agent/<i>/medium`, type name `shoal::Fate`. After the loop has taken step
/// k, the supervisor sends agent i the fate of every message it decided for i then (kind
/// [`fate_kind::FATE`]), then the end of round k ([`fate_kind::END`]) with the last step the
/// agent may take before it needs another round (in `arrival`: at least k + 1, and more when
/// nothing it hears can arrive sooner, [`crate::world::medium::Ocean::horizon`]). A round
/// waits for every agent's record of step k; to an agent whose record it lacks the supervisor
/// sends [`fate_kind::NOTICE`]: notify `done` once that step's record is out (an agent notifies
/// only when it needs something, and the one that holds a round up needs nothing).
#[derive(Debug, Clone, Copy, PartialEq, Eq, ZeroCopySend)]
#[repr(C)]
#[type_name("shoal::Fate")]
pub struct FateMsg {
    /// k: the step after which it was decided.
    pub round: u64,
    /// The message's send step.
    pub step: u64,
    /// The step it is used from, or [`FateMsg::LOST`]; of an end, the last step the agent
    /// may take.
    pub arrival: u64,
    /// The sender.
    pub from: u32,
    /// One of [`fate_kind`].
    pub kind: u32,
}

/// [`FateMsg::kind`].
pub mod fate_kind {
    /// The end of a round: every fate of it has been sent.
    pub const END: u32 = 0;
    /// A message's fate.
    pub const FATE: u32 = 1;
    /// Notify the supervisor once the record of step `arrival` is sent.
    pub const NOTICE: u32 = 2;
}

impl FateMsg {
    /// [`FateMsg::arrival`] of a lost message.
    pub const LOST: u64 = u64::MAX;

    /// The fate `d` of round k.
    pub fn of(k: u64, d: &crate::world::medium::Decision) -> Self {
        Self {
            round: k,
            step: d.step,
            arrival: d.fate.arrival().unwrap_or(Self::LOST),
            from: d.from,
            kind: fate_kind::FATE,
        }
    }

    /// The end of round k: the agent may take the steps up to `horizon`.
    pub fn end(k: u64, horizon: u64) -> Self {
        Self {
            round: k,
            step: 0,
            arrival: horizon,
            from: 0,
            kind: fate_kind::END,
        }
    }

    /// Asks for a notice once the record of step k is sent ([`fate_kind::NOTICE`]).
    pub fn notice(k: u64) -> Self {
        Self {
            round: k,
            step: k,
            arrival: k,
            from: 0,
            kind: fate_kind::NOTICE,
        }
    }

    /// The step it arrives at (`None`: lost).
    pub fn arrival(&self) -> Option<u64> {
        (self.arrival != Self::LOST).then_some(self.arrival)
    }
}

/// The service names of run `run_id`, the same for the side that creates a service and
/// the side that opens it.
#[derive(Debug, Clone, Copy)]
pub struct ServiceNames<'a> {
    /// The run id.
    pub run_id: &'a str,
}

impl ServiceNames<'_> {
    /// `shoal/<run-id>/node/<j>/estimate`.
    pub fn estimate(&self, node: u32) -> String {
        format!("shoal/{}/node/{node}/estimate", self.run_id)
    }

    /// `shoal/<run-id>/agent/<i>/replay`.
    pub fn replay(&self, agent: u32) -> String {
        format!("shoal/{}/agent/{agent}/replay", self.run_id)
    }

    /// `shoal/<run-id>/control`.
    pub fn control(&self) -> String {
        format!("shoal/{}/control", self.run_id)
    }

    /// `shoal/<run-id>/agent/<i>/wake`.
    pub fn wake(&self, agent: u32) -> String {
        format!("shoal/{}/agent/{agent}/wake", self.run_id)
    }

    /// `shoal/<run-id>/done`.
    pub fn done(&self) -> String {
        format!("shoal/{}/done", self.run_id)
    }

    /// `shoal/<run-id>/agent/<i>/record`.
    pub fn record(&self, agent: u32) -> String {
        format!("shoal/{}/agent/{agent}/record", self.run_id)
    }

    /// `shoal/<run-id>/agent/<i>/medium`.
    pub fn medium(&self, agent: u32) -> String {
        format!("shoal/{}/agent/{agent}/medium", self.run_id)
    }

    /// `shoal/<run-id>/agent/<i>/telemetry`.
    pub fn telemetry(&self, agent: u32) -> String {
        format!("shoal/{}/agent/{agent}/telemetry", self.run_id)
    }

    /// `shoal/<run-id>/agent/<i>/final`.
    pub fn final_state(&self, agent: u32) -> String {
        format!("shoal/{}/agent/{agent}/final", self.run_id)
    }
}

/// Where and how a restarted agent process joins (`agent --rejoin-step …`; semantics in
/// [`crate::config::faults`]).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Rejoin {
    /// The step boundary k it joins at.
    pub step: u64,
    /// η(t_k) of its vehicle.
    pub eta: [f64; 3],
    /// ν(t_k).
    pub nu: [f64; 3],
    /// Its observer's restart value, (χ̂, Â) at t_k (the supervisor's
    /// [`crate::config::faults::rejoin_estimate`]).
    pub estimate: Estimate,
}

/// The `agent` command line: what the supervisor starts an agent process with. Written by
/// [`AgentCommand::to_args`] and parsed by [`AgentCommand::parse_from`] (`agent --help`).
#[derive(Debug, Clone, PartialEq)]
pub struct AgentCommand {
    /// This agent's id (1..=N).
    pub id: u32,
    /// The run's `resolved.toml`.
    pub resolved: PathBuf,
    /// The run's work directory (a learned W̄ goes to `weights.partial/` there).
    pub out: PathBuf,
    /// Where W̄ is loaded from (recall, or a restart).
    pub weights: Option<PathBuf>,
    /// Names the run's services.
    pub run_id: String,
    /// iceoryx2 shared-memory prefix (default: iceoryx2's).
    pub iox_prefix: Option<String>,
    /// iceoryx2 root path (default: iceoryx2's).
    pub iox_root: Option<PathBuf>,
    /// Benchmarks only: take part in the protocol without the dynamics (zero reports).
    pub trivial: bool,
    /// Which process of this agent it is (0: the first).
    pub incarnation: u32,
    /// The run's window (steps agents may run ahead; the buffers are sized from it).
    pub window: u64,
    /// A restart: where and how it joins.
    pub rejoin: Option<Rejoin>,
}

/// The clap form of [`AgentCommand`] (one AUV agent of a shoal run, started by the
/// supervisor).
#[derive(Debug, clap::Parser)]
#[command(name = "agent", version, about = "One AUV agent of a shoal run (started by the supervisor).", long_about = None)]
struct AgentCli {
    /// This agent's id (1..=N).
    #[arg(long)]
    id: u32,
    /// The run's resolved.toml (scenario, topology and mode), written by the supervisor.
    #[arg(long, value_name = "FILE")]
    resolved: PathBuf,
    /// The run's work directory (learned W̄ goes to weights.partial/ there).
    #[arg(long, value_name = "DIR")]
    out: PathBuf,
    /// Directory with agent-<i>.wbar (recall mode, and restarts).
    #[arg(long, value_name = "DIR")]
    weights: Option<PathBuf>,
    /// The run id: services are named shoal/<run-id>/...
    #[arg(long)]
    run_id: String,
    /// iceoryx2 shared-memory prefix (default: iceoryx2's).
    #[arg(long)]
    iox_prefix: Option<String>,
    /// iceoryx2 root path (default: iceoryx2's).
    #[arg(long, value_name = "DIR")]
    iox_root: Option<PathBuf>,
    /// Benchmarks only: take part in the protocol without the dynamics.
    #[arg(long, hide = true)]
    trivial: bool,
    /// Which process of this agent this is (0: the first; one more for every restart).
    #[arg(long, default_value_t = 0)]
    incarnation: u32,
    /// The run's window: how many steps agents may run ahead of the supervisor.
    #[arg(long, value_name = "STEPS")]
    window: u64,
    /// A restart: join the lockstep at this step boundary k, with the constant-W̄ law and
    /// W̄ from --weights.
    #[arg(long, value_name = "K", requires_all = ["rejoin_state", "rejoin_estimate"])]
    rejoin_step: Option<u64>,
    /// The vehicle's x,y,psi,u,v,r at t_k (with --rejoin-step).
    #[arg(long, value_name = "X,Y,PSI,U,V,R", value_parser = parse_numbers::<6>, requires = "rejoin_step")]
    rejoin_state: Option<[f64; 6]>,
    /// The observer's restart value at t_k: chi (6) then A column-major (36), comma-separated
    /// (with --rejoin-step).
    #[arg(long, value_name = "CHI,A", value_parser = parse_numbers::<42>, requires = "rejoin_step")]
    rejoin_estimate: Option<[f64; 42]>,
}

/// `N` comma-separated finite numbers.
fn parse_numbers<const N: usize>(s: &str) -> Result<[f64; N], String> {
    let v: Vec<f64> = s
        .split(',')
        .map(|x| {
            x.trim()
                .parse::<f64>()
                .map_err(|_| format!("{x:?} is not a number"))
        })
        .collect::<Result<_, _>>()?;
    if v.len() != N || v.iter().any(|x| !x.is_finite()) {
        return Err(format!("expected {N} finite numbers, comma-separated"));
    }
    let mut a = [0.0; N];
    a.copy_from_slice(&v);
    Ok(a)
}

/// Numbers printed so that they parse back to the same bits.
fn join_numbers<'a>(v: impl IntoIterator<Item = &'a f64>) -> String {
    v.into_iter()
        .map(|x| format!("{x:?}"))
        .collect::<Vec<_>>()
        .join(",")
}

impl AgentCommand {
    /// The arguments (after the program name) that start this agent. Paths are passed as
    /// they are, bytes that are not UTF-8 included ([`AgentCommand::parse_from`] gives
    /// the same command back).
    pub fn to_args(&self) -> Vec<OsString> {
        let mut a: Vec<OsString> = vec![
            "--id".into(),
            self.id.to_string().into(),
            "--resolved".into(),
            self.resolved.clone().into(),
            "--out".into(),
            self.out.clone().into(),
            "--run-id".into(),
            self.run_id.clone().into(),
            "--incarnation".into(),
            self.incarnation.to_string().into(),
            "--window".into(),
            self.window.to_string().into(),
        ];
        if let Some(w) = &self.weights {
            a.extend(["--weights".into(), w.clone().into()]);
        }
        if let Some(p) = &self.iox_prefix {
            a.extend(["--iox-prefix".into(), p.into()]);
        }
        if let Some(r) = &self.iox_root {
            a.extend(["--iox-root".into(), r.clone().into()]);
        }
        if self.trivial {
            a.push("--trivial".into());
        }
        if let Some(r) = &self.rejoin {
            a.extend(["--rejoin-step".into(), r.step.to_string().into()]);
            // `=`: the first number may be negative.
            a.push(format!("--rejoin-state={}", join_numbers(r.eta.iter().chain(&r.nu))).into());
            a.push(
                format!(
                    "--rejoin-estimate={}",
                    join_numbers(r.estimate.chi.iter().chain(r.estimate.a.as_slice()))
                )
                .into(),
            );
        }
        a
    }

    /// Parses an agent's command line (the program name first); on bad arguments the error
    /// prints the usage (`clap::Error::exit`).
    pub fn parse_from<I, T>(args: I) -> Result<Self, clap::Error>
    where
        I: IntoIterator<Item = T>,
        T: Into<std::ffi::OsString> + Clone,
    {
        use clap::Parser;
        let c = AgentCli::try_parse_from(args)?;
        let rejoin = match (c.rejoin_step, c.rejoin_state, c.rejoin_estimate) {
            (Some(step), Some(s), Some(e)) => Some(Rejoin {
                step,
                eta: [s[0], s[1], s[2]],
                nu: [s[3], s[4], s[5]],
                estimate: Estimate {
                    chi: Vec6::from_column_slice(&e[..6]),
                    a: Mat6::from_column_slice(&e[6..]),
                },
            }),
            _ => None,
        };
        Ok(Self {
            id: c.id,
            resolved: c.resolved,
            out: c.out,
            weights: c.weights,
            run_id: c.run_id,
            iox_prefix: c.iox_prefix,
            iox_root: c.iox_root,
            trivial: c.trivial,
            incarnation: c.incarnation,
            window: c.window,
            rejoin,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_agent_command_line_parses_back_to_the_same_bits() {
        let e = Estimate {
            chi: Vec6::new(
                -1.0 / 3.0,
                80.0,
                1e-300,
                -0.0,
                5e-324,
                1.396_263_401_595_463_6,
            ),
            a: Mat6::from_fn(|r, c| (r as f64 - 2.5) / (c as f64 + 7.0)),
        };
        let cmd = AgentCommand {
            id: 3,
            resolved: "/o/resolved.toml".into(),
            out: "/o".into(),
            weights: Some("/w".into()),
            run_id: "ring-1".into(),
            iox_prefix: Some("p_".into()),
            iox_root: Some("/r".into()),
            trivial: false,
            incarnation: 7,
            window: 32,
            rejoin: Some(Rejoin {
                step: 1234,
                eta: [-12.5, 0.1 + 0.2, -0.0],
                nu: [1.0 / 7.0, -3.0, 2.0e-17],
                estimate: e,
            }),
        };
        let mut args: Vec<OsString> = vec!["agent".into()];
        args.extend(cmd.to_args());
        let back = AgentCommand::parse_from(&args).unwrap();
        assert_eq!(back, cmd);
        let r = back.rejoin.unwrap();
        assert_eq!(r.eta[1].to_bits(), (0.1f64 + 0.2).to_bits());
        assert!(r.eta[2].is_sign_negative());
        let fresh = AgentCommand {
            rejoin: None,
            weights: None,
            iox_prefix: None,
            iox_root: None,
            trivial: true,
            ..cmd
        };
        let mut args: Vec<OsString> = vec!["agent".into()];
        args.extend(fresh.to_args());
        assert_eq!(AgentCommand::parse_from(&args).unwrap(), fresh);
    }

    /// Found by the fuzzer (issue 24): a path that is not UTF-8 came back from `to_args`
    /// with its bytes replaced.
    #[test]
    fn paths_that_are_not_utf8_reach_the_agent_as_they_are() {
        use std::os::unix::ffi::OsStrExt;
        let odd = PathBuf::from(std::ffi::OsStr::from_bytes(b"run/resolved.\xff\xfe.toml"));
        let cmd = AgentCommand {
            id: 3,
            resolved: odd.clone(),
            out: odd.clone(),
            weights: Some(odd.clone()),
            run_id: "r".into(),
            iox_prefix: None,
            iox_root: Some(odd),
            trivial: false,
            incarnation: 0,
            window: 4,
            rejoin: None,
        };
        let mut args: Vec<OsString> = vec!["agent".into()];
        args.extend(cmd.to_args());
        assert_eq!(AgentCommand::parse_from(&args).unwrap(), cmd);
    }

    #[test]
    fn a_rejoin_needs_all_its_parts_and_numbers() {
        let base = [
            "agent",
            "--id",
            "1",
            "--resolved",
            "r",
            "--out",
            "o",
            "--run-id",
            "x",
            "--window",
            "8",
        ];
        let with = |extra: &[&str]| {
            let mut a: Vec<&str> = base.to_vec();
            a.extend(extra);
            AgentCommand::parse_from(a)
        };
        assert!(with(&["--rejoin-step", "3"]).is_err());
        let e = with(&[
            "--rejoin-step",
            "3",
            "--rejoin-state=1,2,3",
            "--rejoin-estimate=0",
        ])
        .unwrap_err()
        .to_string();
        assert!(
            e.contains("--rejoin-state") && e.contains("6 finite numbers"),
            "{e}"
        );
    }

    #[test]
    fn records_carry_reports_and_estimates_exactly() {
        let mut r = StepReport::zero(9, 0.18);
        r.eta = Vec3::new(1.0, -2.0, 0.3);
        r.w_sample[5] = -7.25;
        let est = Estimate {
            chi: Vec6::repeat(0.5),
            a: Mat6::from_fn(|r, c| (10 * r + c) as f64),
        };
        let end = Message {
            estimate: est,
            position: [4.0, 5.0],
            sent: false,
        };
        let rec = Record::step(2, &r, (Vec3::new(4.0, 5.0, 6.0), Vec3::zeros()), &end);
        assert_eq!(rec.report(), r);
        assert_eq!(rec.estimate_end(), est);
        assert_eq!(
            (rec.kind, rec.incarnation, rec.step),
            (record_kind::STEP, 2, 9)
        );
        assert_eq!(rec.message_end(), end);
        let sent = Message {
            estimate: est,
            position: [7.5, -1.25],
            sent: true,
        };
        let m = EstimateMsg::new(4, 2, 1, &sent);
        assert_eq!(m.estimate(), est);
        assert_eq!(m.message(), sent);
    }
}
