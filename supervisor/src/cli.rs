//! `supervisor`'s command line: every option, its help and the rule of its value. What the
//! options mean is the library's (`shoal::run::Run`, `shoal::sweep`); this only parses.

use std::path::PathBuf;
use std::time::Duration;

use clap::{Parser, ValueEnum};
use shoal::config::faults::{DEFAULT_MAX_RESTARTS, DEFAULT_RESTART_WINDOW_S, Kill, RejoinObserver};
use shoal::run::error::RunError;
use shoal::run::ipc::agent_binary;
use shoal::sweep::AgentProcesses;

/// A `--kill-host NAME@T`: parsed and checked by the multi-host backend when this build has
/// it, else kept as given (and refused with the command that builds it).
#[cfg(feature = "hosts")]
pub type HostKillArg = shoal::run::hosts::failover::HostKill;
/// A `--kill-host NAME@T`: parsed and checked by the multi-host backend when this build has
/// it, else kept as given (and refused with the command that builds it).
#[cfg(not(feature = "hosts"))]
pub type HostKillArg = String;

#[derive(Debug, Clone, Copy, ValueEnum)]
pub enum ModeArg {
    /// The DDL learning law (eqs. ddlfeedback, robustlaw); writes W̄ to OUT/weights/.
    Learn,
    /// The constant-W̄ law of eq. (42) with W̄ loaded from --weights.
    Recall,
}

/// Simulate N AUVs following a virtual leader in formation (two-layer cooperative
/// estimator + deterministic-learning controller). Every run writes the paper's figures to
/// OUT/figures/ and a report to OUT/report.md.
#[derive(Debug, Parser)]
#[command(version, about, long_about = None, subcommand_negates_reqs = true)]
pub struct Cli {
    #[command(subcommand)]
    pub cmd: Option<Cmd>,
    #[command(flatten)]
    pub run: RunArgs,
}

#[derive(Debug, clap::Subcommand)]
pub enum Cmd {
    /// Draw the figures (OUT/figures/) and report.md of a run directory again.
    Plot {
        /// A run's output directory (with resolved.toml and telemetry.csv).
        run_dir: PathBuf,
        /// The agent of the weight-trajectory and function-approximation figures.
        #[arg(long, default_value_t = 1, allow_negative_numbers = true, value_parser = agent_id)]
        agent: u32,
    },
    /// Overlay the tracking errors of a learning and a recall run (Fig. 10) and print both
    /// runs' metrics side by side.
    Compare {
        /// The learning run's directory.
        learn_dir: PathBuf,
        /// The recall run's directory.
        recall_dir: PathBuf,
        /// Where the figure goes. Default: RECALL_DIR/figures/.
        #[arg(long, value_name = "DIR")]
        out: Option<PathBuf>,
    },
    /// Run a scenario over axes of keys and seeds (SWEEP.toml, see the README), in parallel;
    /// writes DIR/sweep.csv (a row per run: parameters, status, KPIs), DIR/figures/ and
    /// DIR/report.md (and DIR/benchmark.md with a [benchmark] table).
    Sweep(SweepArgs),
}

#[derive(Debug, clap::Args)]
pub struct SweepArgs {
    /// The sweep file.
    pub sweep: PathBuf,
    /// Output directory. Default: runs/sweep-<name>.
    #[arg(long, value_name = "DIR")]
    pub out: Option<PathBuf>,
    /// Runs at once. Default: the number of cores.
    #[arg(short = 'j', long, value_name = "N", allow_negative_numbers = true, value_parser = jobs)]
    pub jobs: Option<usize>,
    /// Finish the sweep in DIR: skip the runs that are complete, run the rest.
    #[arg(long)]
    pub resume: bool,
    /// Replace a sweep that DIR holds already.
    #[arg(long, conflicts_with = "resume")]
    pub fresh: bool,
    /// Run every run's agents as `agent` processes (default: in-process).
    #[arg(long)]
    pub multi_process: bool,
    /// What each run keeps besides summary.json and resolved.toml: a comma-separated list of
    /// telemetry, weights, figures, mcap (figures imply telemetry).
    #[arg(long, value_name = "LIST", default_value = "")]
    pub keep: shoal::sweep::Keep,
    /// Agent processes (with --multi-process).
    #[command(flatten)]
    pub agents: AgentArgs,
    /// Run only shard I of N (the runs whose index ≡ I mod N), as one of many processes on
    /// one machine or many sharing DIR; `env:N` takes I from SHOAL_SHARD,
    /// SLURM_ARRAY_TASK_ID or JOB_COMPLETION_INDEX, the first set. Finishes what is not
    /// complete in DIR and writes only its runs: --collect writes sweep.csv and the report.
    #[arg(long, value_name = "I/N", conflicts_with_all = ["runs", "fresh"])]
    pub shard: Option<shoal::sweep::ShardSpec>,
    /// Run only these runs (e.g. 3,5-9), as a shard does.
    #[arg(long, value_name = "LIST", conflicts_with = "fresh")]
    pub runs: Option<shoal::sweep::RunList>,
    /// Run nothing: write sweep.csv, the figures and report.md in DIR from the results its
    /// runs have (after shards ran); exit status 5 if runs are missing, naming them.
    #[arg(long, conflicts_with_all = ["shard", "runs", "fresh", "resume", "list"])]
    pub collect: bool,
    /// Run nothing: print the planned runs (index, every axis value, seed) after checking
    /// every one, as a sweep would.
    #[arg(long, conflicts_with_all = ["shard", "runs", "fresh", "resume"])]
    pub list: bool,
    /// The format of --list: csv or json.
    #[arg(long, value_name = "FORMAT", default_value = "csv", requires = "list")]
    pub format: shoal::sweep::ListFormat,
    /// Print nothing but errors.
    #[arg(long)]
    pub quiet: bool,
}

/// How agent processes are started and isolated (multi-process runs).
#[derive(Debug, clap::Args)]
pub struct AgentArgs {
    /// The `agent` binary (default: the one beside this executable).
    #[arg(long, value_name = "FILE")]
    pub agent_bin: Option<PathBuf>,
    /// iceoryx2 shared-memory prefix, to isolate runs (default: $SHOAL_IOX_PREFIX, else
    /// iceoryx2's).
    #[arg(long, env = "SHOAL_IOX_PREFIX")]
    pub iox_prefix: Option<String>,
    /// iceoryx2 root path, to isolate runs (default: $SHOAL_IOX_ROOT, else iceoryx2's). A
    /// run removes only what it made there.
    #[arg(long, value_name = "DIR", env = "SHOAL_IOX_ROOT")]
    pub iox_root: Option<PathBuf>,
    /// An agent that does not finish a step within this many seconds stops the run.
    #[arg(long, value_name = "S", default_value = "10", allow_negative_numbers = true, value_parser = positive)]
    pub step_timeout_s: f64,
}

impl AgentArgs {
    /// The options, with the `agent` binary found (and checked to exist).
    pub fn processes(&self) -> Result<AgentProcesses, RunError> {
        Ok(AgentProcesses {
            agent_bin: agent_binary(self.agent_bin.as_deref())?,
            agent_args: Vec::new(),
            prefix: self.iox_prefix.clone(),
            root: self.iox_root.clone(),
            step_timeout: Duration::from_secs_f64(self.step_timeout_s),
        })
    }
}

#[derive(Debug, clap::Args)]
pub struct RunArgs {
    /// Run every agent inside this process (the reference lockstep runner) instead of one
    /// `agent` process per vehicle.
    #[arg(long)]
    pub in_process: bool,
    /// Agent processes.
    #[command(flatten)]
    pub agents: AgentArgs,
    /// Run the agents on the host daemons (`shoal-host`) of this file over zenoh:
    /// [[hosts]] tables with `name`, `endpoint` ("tcp/127.0.0.1:7501") and optionally
    /// `agents = [1, 2]` (the rest are spread with few edges between hosts, printed).
    /// This process runs no agents then.
    #[arg(long, value_name = "FILE", conflicts_with = "in_process")]
    pub hosts: Option<PathBuf>,
    /// Seal the run's plans and every message of the run with the key in this file (as
    /// every host's --key-file): forged, altered or replayed messages are dropped and
    /// counted (summary.json's rejected_messages), and zenoh links are authenticated.
    #[arg(long, value_name = "FILE")]
    #[cfg_attr(feature = "hosts", arg(requires = "hosts"))]
    pub key_file: Option<PathBuf>,
    /// With --key-file: encrypt the plans and every message of the run under its key
    /// (XChaCha20-Poly1305), so that nobody without the key reads them even over TCP.
    #[arg(long)]
    #[cfg_attr(feature = "hosts", arg(requires = "key_file"))]
    pub encrypt: bool,
    /// With --key-file: do not authenticate zenoh's links with the key (the hosts must be
    /// started with --no-link-auth too); every message is still sealed.
    #[arg(long)]
    #[cfg_attr(feature = "hosts", arg(requires = "key_file"))]
    pub no_link_auth: bool,
    /// A zenoh configuration file the supervisor's session starts from (QUIC's TLS certificates, say).
    #[arg(long, value_name = "FILE")]
    #[cfg_attr(feature = "hosts", arg(requires = "hosts"))]
    pub zenoh_config: Option<PathBuf>,
    /// End host NAME (of --hosts) at the first step boundary at or after T simulated
    /// seconds, once its agents have parked there, and restart them on the other hosts
    /// with W̄ from --weights (a planned host failover: the same bits on every rerun).
    /// Repeatable, one host per boundary.
    #[arg(long, value_name = "NAME@T")]
    #[cfg_attr(feature = "hosts", arg(requires = "hosts"))]
    pub kill_host: Vec<HostKillArg>,
    /// Names the run's iceoryx2 services shoal/<run-id>/... (default: <topology>-<pid>).
    #[arg(long)]
    pub run_id: Option<String>,
    /// Communication graph (TOML): node 0 is the leader, edge j->i means i hears j; [[edges]] for one graph or [[epochs]] for a switching one, each edge optionally with its own [channel] keys. Or a generated graph: ring:N, chain:N, star:N, complete:N, random:N:P:SEED.
    #[arg(long, value_name = "FILE|GRAPH", required = true)]
    pub topology: Option<PathBuf>,
    /// Scenario (TOML). Default: the built-in paper scenario (scenarios/paper.toml).
    #[arg(long, value_name = "FILE")]
    pub scenario: Option<PathBuf>,
    /// Override the scenario's duration_s (simulated seconds).
    #[arg(long, value_name = "T", allow_negative_numbers = true, value_parser = positive)]
    pub duration_s: Option<f64>,
    /// Override the scenario's seed: every random draw (channel losses, noise, a fleet's
    /// spread) is keyed by it.
    #[arg(long, value_name = "N", allow_negative_numbers = true, value_parser = seed)]
    pub seed: Option<u64>,
    /// Set one scenario key, as a sweep's [set] and Python's set= do: KEY a key path
    /// (channel.loss, vehicles[2].mass_kg, controller.k1), VALUE a TOML value (0.3, true,
    /// [1, 2, 3], "text"; a bare word is a string). Repeatable; applied in order, before
    /// --duration-s and --seed.
    #[arg(long = "set", value_name = "KEY=VALUE", value_parser = assignment)]
    pub set: Vec<(String, toml::Value)>,
    /// Layer 2's law, overriding the scenario's controller.kind: ddl (the paper's), pid, smc,
    /// adaptive or mpc (the baselines; their gains in [controller.KIND], docs/controllers.md),
    /// or policy (a trained policy: --set controller.policy.file=FILE, docs/learning.md).
    #[arg(long, value_name = "KIND", value_parser = controller_kind)]
    pub controller: Option<shoal::model::controller::Kind>,
    /// Learning (DDL) or recall (constant W̄, eq. 42).
    #[arg(long, value_enum, default_value = "learn")]
    pub mode: ModeArg,
    /// Directory holding agent-<i>.wbar files, e.g. runs/ring-learn/weights: what recall
    /// runs on, and what an agent that restarts reloads (either mode).
    #[arg(long, value_name = "DIR")]
    pub weights: Option<PathBuf>,
    /// Kill agent AGENT's process (SIGKILL) at the first step boundary at or after T
    /// simulated seconds, and restart it with W̄ from --weights. Repeatable. In-process
    /// runs replace the agent at that boundary the same way.
    #[arg(long, value_name = "AGENT@T")]
    pub kill: Vec<Kill>,
    /// How a restarted agent's observer starts: from zero, or from the mean of the
    /// estimates its in-neighbours published for its restart boundary.
    #[arg(long, value_name = "HOW", default_value = "neighbours")]
    pub rejoin_observer: RejoinObserver,
    /// Unplanned restarts (crashed agents) allowed within --restart-window-s; one more stops
    /// the run (exit status 4). Planned kills do not count.
    #[arg(long, value_name = "N", default_value_t = DEFAULT_MAX_RESTARTS, allow_negative_numbers = true, value_parser = whole_number)]
    pub max_restarts: u32,
    /// The restart budget's window, wall-clock seconds.
    #[arg(long, value_name = "S", default_value_t = DEFAULT_RESTART_WINDOW_S, allow_negative_numbers = true, value_parser = positive)]
    pub restart_window_s: f64,
    /// Output directory. Default: runs/<topology name>-<mode>. A new run replaces the
    /// previous run's files there.
    #[arg(long, value_name = "DIR")]
    pub out: Option<PathBuf>,
    /// The agent of the weight-trajectory and function-approximation figures.
    #[arg(long, default_value_t = 1, allow_negative_numbers = true, value_parser = agent_id)]
    pub agent: u32,
    /// Print nothing but errors (no progress either).
    #[arg(long)]
    pub quiet: bool,
    /// When stderr is not a terminal, a progress line every this many seconds.
    #[arg(long, value_name = "S", default_value_t = 5.0, allow_negative_numbers = true, value_parser = non_negative)]
    pub progress_interval_s: f64,
    /// Serve the run live over the Foxglove WebSocket protocol (the channels of run.mcap) on
    /// ADDR, host:port; without ADDR on 127.0.0.1:8765 (loopback: name another address to
    /// serve beyond this machine). In Foxglove: Open connection, ws://ADDR.
    #[arg(long, value_name = "ADDR", num_args = 0..=1, default_missing_value = shoal::output::viewer::DEFAULT_LIVE_ADDR)]
    pub foxglove: Option<std::net::SocketAddr>,
    /// Write the run as a ROS 2 bag in OUT/rosbag/ (rosbag2: metadata.yaml and an MCAP
    /// file of CDR messages; `ros2 bag info` / `ros2 bag play` read it), as the scenario's
    /// output.ros2_bag = true.
    #[arg(long)]
    pub ros2_bag: bool,
    /// Publish the run's ROS 2 topics live over zenoh as rmw_zenoh does (ROS 2 Jazzy+), in
    /// ROS domain DOMAIN (default: $ROS_DOMAIN_ID, else 0), through the zenoh router of
    /// --ros2-router (the `ros2` feature). No router there: exit status 2.
    #[arg(long, value_name = "DOMAIN", num_args = 0..=1, default_missing_value = "env", value_parser = ros2_domain)]
    pub ros2: Option<Ros2Domain>,
    /// The zenoh router of --ros2 (rmw_zenohd's default).
    #[arg(long, value_name = "ENDPOINT", default_value = shoal::wire::ros2::rmw::DEFAULT_ROUTER)]
    pub ros2_router: String,
    /// Vehicle I takes its τ from the ROS 2 topic /auv_I/cmd_wrench
    /// (geometry_msgs/msg/WrenchStamped): before each step k its pose, odometry, reference and
    /// /clock are published at t_k, and the step waits (up to --step-timeout-s) for the command
    /// stamped t_k. Repeatable; implies --ros2 and runs in-process.
    #[arg(long, value_name = "I", value_parser = agent_id, conflicts_with = "hosts")]
    pub ros2_external: Vec<u32>,
}

/// `--ros2 [DOMAIN]`: a domain id, or `env` ($ROS_DOMAIN_ID, else 0).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Ros2Domain {
    /// From the environment.
    Env,
    /// This one.
    Id(u32),
}

/// A ROS domain id: 0..=232 (DDS's range; rmw_zenoh takes any whole number, ROS tools this).
fn ros2_domain(s: &str) -> Result<Ros2Domain, String> {
    if s == "env" {
        return Ok(Ros2Domain::Env);
    }
    match s.trim().parse::<u32>() {
        Ok(v) if v <= 232 => Ok(Ros2Domain::Id(v)),
        _ => Err(format!(
            "must be a ROS domain id, a whole number 0..=232 (got {s:?})"
        )),
    }
}

impl Ros2Domain {
    /// The domain: this one, or $ROS_DOMAIN_ID (an error naming a bad value), else 0.
    pub fn resolve(self) -> Result<u32, RunError> {
        match self {
            Ros2Domain::Id(d) => Ok(d),
            Ros2Domain::Env => match std::env::var("ROS_DOMAIN_ID") {
                Err(_) => Ok(0),
                Ok(v) if v.trim().is_empty() => Ok(0),
                Ok(v) => match ros2_domain(&v) {
                    Ok(Ros2Domain::Id(d)) => Ok(d),
                    _ => Err(RunError::usage(format!(
                        "--ros2: ROS_DOMAIN_ID={v:?} is not a ROS domain id (a whole number 0..=232)"
                    ))),
                },
            },
        }
    }
}

/// A controller kind: ddl, pid, smc, adaptive or mpc.
fn controller_kind(s: &str) -> Result<shoal::model::controller::Kind, String> {
    shoal::model::controller::Kind::parse(s)
}

/// A seed: a whole number 0..=2^64 − 1.
fn seed(s: &str) -> Result<u64, String> {
    s.trim()
        .parse::<u64>()
        .map_err(|_| format!("must be a whole number 0..=18446744073709551615 (got {s:?})"))
}

/// `KEY=VALUE` of --set ([`shoal::config::keys::assignment`]).
fn assignment(s: &str) -> Result<(String, toml::Value), String> {
    shoal::config::keys::assignment(s).map_err(|e| e.to_string())
}

/// A number of seconds that must be > 0.
fn positive(s: &str) -> Result<f64, String> {
    match s.trim().parse::<f64>() {
        Ok(v) if v > 0.0 && v.is_finite() => Ok(v),
        Ok(v) => Err(format!("must be > 0 and finite (got {v})")),
        Err(_) => Err(format!("must be a number > 0 (got {s:?})")),
    }
}

/// A number of seconds that must be >= 0.
fn non_negative(s: &str) -> Result<f64, String> {
    match s.trim().parse::<f64>() {
        Ok(v) if v >= 0.0 && v.is_finite() => Ok(v),
        Ok(v) => Err(format!("must be >= 0 and finite (got {v})")),
        Err(_) => Err(format!("must be a number >= 0 (got {s:?})")),
    }
}

/// A number of parallel runs: a whole number >= 1.
fn jobs(s: &str) -> Result<usize, String> {
    match s.trim().parse::<usize>() {
        Ok(v) if v >= 1 => Ok(v),
        _ => Err(format!("must be a whole number >= 1 (got {s:?})")),
    }
}

/// A whole number >= 0.
fn whole_number(s: &str) -> Result<u32, String> {
    s.trim()
        .parse::<u32>()
        .map_err(|_| format!("must be a whole number >= 0 (got {s:?})"))
}

/// An agent id: a whole number >= 1 (checked against the topology later).
fn agent_id(s: &str) -> Result<u32, String> {
    match s.trim().parse::<u32>() {
        Ok(v) if v >= 1 => Ok(v),
        _ => Err(format!(
            "must be an agent id, a whole number >= 1 (got {s:?})"
        )),
    }
}
