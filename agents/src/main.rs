//! `agent`: one AUV's onboard computer (its observer and controller) in a multi-process run.
//! Started by `supervisor`; argument parsing and exit statuses only: the command line is
//! `shoal::wire::AgentCommand`, the agent `shoal::model::agent::Agent`, and its side of the
//! protocol `shoal::run::ipc::agent`.

use std::process::ExitCode;

use shoal::exit;
use shoal::run::ipc::agent::{AgentProcessError, run_agent_process};
use shoal::wire::AgentCommand;

fn main() -> ExitCode {
    let cmd = match AgentCommand::parse_from(std::env::args_os()) {
        Ok(c) => c,
        Err(e) => e.exit(),
    };
    // iceoryx2 logs warnings (e.g. while it cleans up after a dead process) to stderr;
    // shoal reports what matters itself. IOX2_LOG_LEVEL overrides.
    iceoryx2::prelude::set_log_level_from_env_or(iceoryx2::prelude::LogLevel::Error);
    match run_agent_process(&cmd) {
        Ok(()) => ExitCode::from(exit::SUCCESS),
        Err(AgentProcessError::Aborted) => ExitCode::from(exit::FAILURE),
        Err(e) => {
            eprintln!("agent {}: error: {e}", cmd.id);
            ExitCode::from(e.exit_status())
        }
    }
}
