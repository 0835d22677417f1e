//! `shoal-host`: the host daemon of a multi-host run. It serves one run after another
//! until SIGINT or SIGTERM: the supervisor (`supervisor --hosts hosts.toml`) sends it each
//! run's plan over zenoh, and it runs its agents there ([`shoal::run::hosts::daemon`]).

use std::path::PathBuf;
use std::process::ExitCode;

use clap::Parser;
use shoal::exit;
use shoal::run::hosts::daemon::{DaemonOptions, serve};
use shoal::run::hosts::{DEFAULT_LEASE, HostsError, lease_from_secs};
use shoal::wire::sealed::Key;

/// The host daemon of a multi-host shoal run: runs the agents the supervisor assigns to this
/// machine, one run after another, until stopped.
#[derive(Debug, Parser)]
#[command(name = "shoal-host", version, long_about = None)]
struct Cli {
    /// Where to listen for the supervisor and the other hosts, a zenoh TCP endpoint, or a
    /// QUIC one (`quic/ADDR:PORT`: TLS 1.3, certificates in --zenoh-config); loopback unless
    /// you name another address.
    #[arg(
        long,
        value_name = "tcp/ADDR:PORT",
        default_value = "tcp/127.0.0.1:7501"
    )]
    listen: String,
    /// Run only plans sealed with the key in this file (private: mode 0600 or stricter;
    /// at least 16 bytes), and seal every message of a run under it (a key of the run's
    /// own); zenoh links are authenticated with it too. The supervisor's --key-file must
    /// hold the same key.
    #[arg(long, value_name = "FILE")]
    key_file: Option<PathBuf>,
    /// With --key-file: accept zenoh links that are not authenticated with the key (its
    /// messages are still sealed). The supervisor must be given it too.
    #[arg(long, requires = "key_file")]
    no_link_auth: bool,
    /// iceoryx2 shared-memory prefix of the runs' services on this machine.
    #[arg(long, value_name = "P")]
    iox_prefix: Option<String>,
    /// iceoryx2 root directory of the runs' services on this machine.
    #[arg(long, value_name = "DIR")]
    iox_root: Option<PathBuf>,
    /// A zenoh configuration file to start from (QUIC's TLS or mTLS certificates, say); --listen, the lease
    /// and multicast scouting (off) are set over it.
    #[arg(long, value_name = "FILE")]
    zenoh_config: Option<PathBuf>,
    /// The lease of this host's zenoh links, s: the supervisor notices within it that this
    /// host fell silent.
    #[arg(long, value_name = "S", default_value_t = DEFAULT_LEASE.as_secs_f64())]
    lease_s: f64,
    /// The `agent` binary (default: the one beside this binary).
    #[arg(long, value_name = "FILE")]
    agent_bin: Option<PathBuf>,
    /// Where the runs' directories go (default: a directory of this process under the
    /// system's temporary directory, removed at the end).
    #[arg(long, value_name = "DIR")]
    work_dir: Option<PathBuf>,
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    match run(&cli) {
        Ok(()) => ExitCode::from(exit::SUCCESS),
        Err(e) => {
            eprintln!("shoal-host: error: {e}");
            let bad = e
                .downcast_ref::<HostsError>()
                .is_some_and(HostsError::is_bad_input);
            ExitCode::from(if bad { exit::BAD_INPUT } else { exit::FAILURE })
        }
    }
}

fn run(cli: &Cli) -> anyhow::Result<()> {
    iceoryx2::prelude::set_log_level_from_env_or(iceoryx2::prelude::LogLevel::Error);
    let lease = lease_from_secs(cli.lease_s).map_err(|message| HostsError::Option {
        option: "--lease-s",
        value: cli.lease_s.to_string(),
        message,
    })?;
    let key = cli
        .key_file
        .as_deref()
        .map(Key::load)
        .transpose()
        .map_err(HostsError::from)?;
    let agent_bin = match &cli.agent_bin {
        Some(b) => b.clone(),
        None => std::env::current_exe()?
            .parent()
            .map(|d| d.join("agent"))
            .unwrap_or_else(|| PathBuf::from("agent")),
    };
    let (work_dir, own) = match &cli.work_dir {
        Some(d) => (d.clone(), false),
        None => (
            std::env::temp_dir().join(format!("shoal-host-{}", std::process::id())),
            true,
        ),
    };
    let o = DaemonOptions {
        listen: cli.listen.clone(),
        key,
        link_auth: !cli.no_link_auth,
        iox_prefix: cli.iox_prefix.clone(),
        iox_root: cli.iox_root.clone(),
        agent_bin,
        zenoh_config: cli.zenoh_config.clone(),
        lease,
        work_dir: work_dir.clone(),
    };
    let served = serve(&o);
    if own {
        let _ = std::fs::remove_dir_all(&work_dir);
    }
    Ok(served?)
}
