//! `agent`: one AUV's onboard computer (its observer and controller) in a multi-process run.
//! Started by `supervisor`; argument parsing and process plumbing only, the agent itself is
//! `shoal::agent::Agent` and its protocol `shoal::lockstep::ipc`.

use std::path::PathBuf;
use std::process::ExitCode;

use clap::Parser;
use shoal::lockstep::ipc::{AgentProcess, AgentProcessError, IpcOptions, run_agent_process};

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
    /// The run's output directory (learned W̄ goes to OUT/weights/).
    #[arg(long, value_name = "DIR")]
    out: PathBuf,
    /// Directory with agent-<i>.wbar (recall mode).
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
