//! `agent`: one AUV's onboard computer (its observer and controller) in a multi-process run.
//! Started by `supervisor`; argument parsing and process plumbing only, the agent itself is
//! `shoal::agent::Agent` and its protocol `shoal::lockstep::ipc`.

use std::path::PathBuf;
use std::process::ExitCode;

use clap::Parser;
use shoal::faults::RejoinObserver;
use shoal::lockstep::ipc::{
    AgentProcess, AgentProcessError, IpcOptions, Rejoin, run_agent_process,
};

/// One AUV agent of a shoal run (started by the supervisor).
#[derive(Debug, Parser)]
#[command(version, about, long_about = None)]
struct Cli {
    /// This agent's id (1..=N).
    #[arg(long)]
    id: u32,
    /// The run's resolved.toml (scenario, topology and mode), written by the supervisor.
    #[arg(long, value_name = "FILE")]
    resolved: PathBuf,
    /// The run's output directory (learned W̄ goes to OUT/weights.partial/).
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
    /// A restart (given by the supervisor): join the lockstep at this step boundary k,
    /// with the constant-W̄ law and W̄ from --weights.
    #[arg(long, value_name = "K", requires_all = ["rejoin_state", "rejoin_observer"])]
    rejoin_step: Option<u64>,
    /// The vehicle's x,y,psi,u,v,r at t_k (with --rejoin-step).
    #[arg(long, value_name = "X,Y,PSI,U,V,R", value_parser = Rejoin::parse_state, requires = "rejoin_step")]
    rejoin_state: Option<([f64; 3], [f64; 3])>,
    /// How the observer restarts: zero, or the mean of the in-neighbours' estimates (with
    /// --rejoin-step).
    #[arg(long, value_name = "HOW", requires = "rejoin_step")]
    rejoin_observer: Option<RejoinObserver>,
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    // iceoryx2 logs warnings (e.g. while it cleans up after a dead process) to stderr;
    // shoal reports what matters itself. IOX2_LOG_LEVEL overrides.
    iceoryx2::prelude::set_log_level_from_env_or(iceoryx2::prelude::LogLevel::Error);
    let a = AgentProcess {
        id: cli.id,
        resolved: cli.resolved,
        out: cli.out,
        weights_dir: cli.weights,
        ipc: IpcOptions {
            run_id: cli.run_id,
            prefix: cli.iox_prefix,
            root: cli.iox_root,
        },
        trivial: cli.trivial,
        rejoin: match (cli.rejoin_step, cli.rejoin_state, cli.rejoin_observer) {
            (Some(step), Some((eta, nu)), Some(observer)) => Some(Rejoin {
                step,
                eta,
                nu,
                observer,
            }),
            _ => None,
        },
    };
    match run_agent_process(&a) {
        Ok(()) => ExitCode::SUCCESS,
        Err(AgentProcessError::Aborted) => ExitCode::from(1),
        Err(e) => {
            eprintln!("agent {}: error: {e}", a.id);
            let code = match &e {
                AgentProcessError::Diverged(_) => 3,
                AgentProcessError::Run(r) => r.exit_code(),
                _ => 1,
            };
            ExitCode::from(code as u8)
        }
    }
}
