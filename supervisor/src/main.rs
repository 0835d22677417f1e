//! `supervisor`: runs a shoal scenario. Argument parsing, progress display and exit statuses
//! only; all the work is in the `shoal` library (`shoal::plan`, `shoal::lockstep`).

use std::io::IsTerminal;
use std::path::{Path, PathBuf};
use std::process::ExitCode;
use std::time::{Duration, Instant};

use clap::{Parser, ValueEnum};
use shoal::controller::Mode;
use shoal::error::RunError;
use shoal::exit;
use shoal::faults::{DEFAULT_MAX_RESTARTS, DEFAULT_RESTART_WINDOW_S, Faults, Kill, RejoinObserver};
use shoal::figures::{FigureError, Run, compare_figure, render};
use shoal::lockstep::hosts::failover::{HostKill, schedule};
use shoal::lockstep::hosts::remote::{assign, run_multi_host_with};
use shoal::lockstep::hosts::{HostsError, HostsFile, MultiHost};
use shoal::lockstep::ipc::{IpcOptions, MultiProcess, run_multi_process_with};
use shoal::lockstep::run_in_process_with;
use shoal::plan::Plan;
use shoal::report::figures_and_report;
use shoal::scenario::{PAPER_SOURCE, Scenario};
use shoal::sweep::{AgentProcesses, Console, Options, Silent, Sweep, SweepError};
use shoal::topology::Topology;

#[derive(Debug, Clone, Copy, ValueEnum)]
enum ModeArg {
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
struct Cli {
    #[command(subcommand)]
    cmd: Option<Cmd>,
    #[command(flatten)]
    run: RunArgs,
}

#[derive(Debug, clap::Subcommand)]
enum Cmd {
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
    /// DIR/report.md.
    Sweep(SweepArgs),
}

#[derive(Debug, clap::Args)]
struct SweepArgs {
    /// The sweep file.
    sweep: PathBuf,
    /// Output directory. Default: runs/sweep-<name>.
    #[arg(long, value_name = "DIR")]
    out: Option<PathBuf>,
    /// Runs at once. Default: the number of cores.
    #[arg(short = 'j', long, value_name = "N", allow_negative_numbers = true, value_parser = jobs)]
    jobs: Option<usize>,
    /// Finish the sweep in DIR: skip the runs that are complete, run the rest.
    #[arg(long)]
    resume: bool,
    /// Replace a sweep that DIR holds already.
    #[arg(long, conflicts_with = "resume")]
    fresh: bool,
    /// Run every run's agents as `agent` processes (default: in-process).
    #[arg(long)]
    multi_process: bool,
    /// What each run keeps besides summary.json and resolved.toml: a comma-separated list of
    /// telemetry, weights, figures, mcap (figures imply telemetry).
    #[arg(long, value_name = "LIST", default_value = "")]
    keep: shoal::sweep::Keep,
    /// Agent processes (with --multi-process).
    #[command(flatten)]
    agents: AgentArgs,
    /// Print nothing but errors.
    #[arg(long)]
    quiet: bool,
}

/// How agent processes are started and isolated (multi-process runs).
#[derive(Debug, clap::Args)]
struct AgentArgs {
    /// The `agent` binary (default: the one beside this executable).
    #[arg(long, value_name = "FILE")]
    agent_bin: Option<PathBuf>,
    /// iceoryx2 shared-memory prefix, to isolate runs (default: iceoryx2's).
    #[arg(long)]
    iox_prefix: Option<String>,
    /// iceoryx2 root path, to isolate runs (default: iceoryx2's).
    #[arg(long, value_name = "DIR")]
    iox_root: Option<PathBuf>,
    /// An agent that does not finish a step within this many seconds stops the run.
    #[arg(long, value_name = "S", default_value = "10", allow_negative_numbers = true, value_parser = positive)]
    step_timeout_s: f64,
}

impl AgentArgs {
    /// The options, with the `agent` binary found (and checked to exist).
    fn processes(&self) -> anyhow::Result<AgentProcesses> {
        Ok(AgentProcesses {
            agent_bin: agent_binary(self.agent_bin.as_deref())?,
            prefix: self.iox_prefix.clone(),
            root: self.iox_root.clone(),
            step_timeout: Duration::from_secs_f64(self.step_timeout_s),
        })
    }
}

#[derive(Debug, clap::Args)]
struct RunArgs {
    /// Run every agent inside this process (the reference lockstep runner) instead of one
    /// `agent` process per vehicle.
    #[arg(long)]
    in_process: bool,
    /// Agent processes.
    #[command(flatten)]
    agents: AgentArgs,
    /// Run the agents on the host daemons (`shoal-host`) of this file over zenoh:
    /// [[hosts]] tables with `name`, `endpoint` ("tcp/127.0.0.1:7501") and optionally
    /// `agents = [1, 2]` (the rest are spread with few edges between hosts, printed).
    /// This process runs no agents then.
    #[arg(long, value_name = "FILE", conflicts_with = "in_process")]
    hosts: Option<PathBuf>,
    /// Sign the run's plans with the key in this file (as every host's --key-file).
    #[arg(long, value_name = "FILE", requires = "hosts")]
    key_file: Option<PathBuf>,
    /// A zenoh configuration file the supervisor's session starts from (QUIC's TLS certificates, say).
    #[arg(long, value_name = "FILE", requires = "hosts")]
    zenoh_config: Option<PathBuf>,
    /// End host NAME (of --hosts) at the first step boundary at or after T simulated
    /// seconds, once its agents have parked there, and restart them on the other hosts
    /// with W̄ from --weights (a planned host failover: the same bits on every rerun).
    /// Repeatable, one host per boundary.
    #[arg(long, value_name = "NAME@T", requires = "hosts")]
    kill_host: Vec<HostKill>,
    /// Names the run's iceoryx2 services shoal/<run-id>/... (default: <topology>-<pid>).
    #[arg(long)]
    run_id: Option<String>,
    /// Communication graph (TOML): node 0 is the leader, edge j->i means i hears j; [[edges]] for one graph or [[epochs]] for a switching one, each edge optionally with its own [channel] keys. Or a generated graph: ring:N, chain:N, star:N, complete:N, random:N:P:SEED.
    #[arg(long, value_name = "FILE|GRAPH", required = true)]
    topology: Option<PathBuf>,
    /// Scenario (TOML). Default: the built-in paper scenario (scenarios/paper.toml).
    #[arg(long, value_name = "FILE")]
    scenario: Option<PathBuf>,
    /// Override the scenario's duration_s (simulated seconds).
    #[arg(long, value_name = "T", allow_negative_numbers = true, value_parser = positive)]
    duration_s: Option<f64>,
    /// Learning (DDL) or recall (constant W̄, eq. 42).
    #[arg(long, value_enum, default_value = "learn")]
    mode: ModeArg,
    /// Directory holding agent-<i>.wbar files, e.g. runs/ring-learn/weights: what recall
    /// runs on, and what an agent that restarts reloads (either mode).
    #[arg(long, value_name = "DIR")]
    weights: Option<PathBuf>,
    /// Kill agent AGENT's process (SIGKILL) at the first step boundary at or after T
    /// simulated seconds, and restart it with W̄ from --weights. Repeatable. In-process
    /// runs replace the agent at that boundary the same way.
    #[arg(long, value_name = "AGENT@T")]
    kill: Vec<Kill>,
    /// How a restarted agent's observer starts: from zero, or from the mean of the
    /// estimates its in-neighbours published for its restart boundary.
    #[arg(long, value_name = "HOW", default_value = "neighbours")]
    rejoin_observer: RejoinObserver,
    /// Unplanned restarts (crashed agents) allowed within --restart-window-s; one more stops
    /// the run (exit status 4). Planned kills do not count.
    #[arg(long, value_name = "N", default_value_t = DEFAULT_MAX_RESTARTS, allow_negative_numbers = true, value_parser = whole_number)]
    max_restarts: u32,
    /// The restart budget's window, wall-clock seconds.
    #[arg(long, value_name = "S", default_value_t = DEFAULT_RESTART_WINDOW_S, allow_negative_numbers = true, value_parser = positive)]
    restart_window_s: f64,
    /// Output directory. Default: runs/<topology name>-<mode>. A new run replaces the
    /// previous run's files there.
    #[arg(long, value_name = "DIR")]
    out: Option<PathBuf>,
    /// The agent of the weight-trajectory and function-approximation figures.
    #[arg(long, default_value_t = 1, allow_negative_numbers = true, value_parser = agent_id)]
    agent: u32,
    /// Print nothing but errors (no progress either).
    #[arg(long)]
    quiet: bool,
    /// When stderr is not a terminal, a progress line every this many seconds.
    #[arg(long, value_name = "S", default_value_t = 5.0, allow_negative_numbers = true, value_parser = non_negative)]
    progress_interval_s: f64,
    /// Serve the run live over the Foxglove WebSocket protocol (the channels of run.mcap) on
    /// ADDR, host:port; without ADDR on 127.0.0.1:8765 (loopback: name another address to
    /// serve beyond this machine). In Foxglove: Open connection, ws://ADDR.
    #[arg(long, value_name = "ADDR", num_args = 0..=1, default_missing_value = shoal::viewer::DEFAULT_LIVE_ADDR)]
    foxglove: Option<std::net::SocketAddr>,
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

fn main() -> ExitCode {
    let cli = Cli::parse();
    let result = match &cli.cmd {
        None => run(&cli.run),
        Some(Cmd::Plot { run_dir, agent }) => plot(run_dir, *agent),
        Some(Cmd::Compare {
            learn_dir,
            recall_dir,
            out,
        }) => compare(learn_dir, recall_dir, out.as_deref()),
        Some(Cmd::Sweep(args)) => sweep(args),
    };
    match result {
        Ok(()) => ExitCode::from(exit::SUCCESS),
        Err(e) => {
            eprintln!("supervisor: error: {e}");
            ExitCode::from(
                match (
                    e.downcast_ref::<RunError>(),
                    e.downcast_ref::<FigureError>(),
                    e.downcast_ref::<SweepError>(),
                ) {
                    (Some(r), _, _) => r.exit_status(),
                    (_, Some(f), _) => f.exit_status(),
                    (_, _, Some(s)) => s.exit_status(),
                    _ => exit::FAILURE,
                },
            )
        }
    }
}

fn run(cli: &RunArgs) -> anyhow::Result<()> {
    // iceoryx2 logs warnings (e.g. while it cleans up after a dead process) to stderr;
    // shoal reports what matters itself. IOX2_LOG_LEVEL overrides.
    iceoryx2::prelude::set_log_level_from_env_or(iceoryx2::prelude::LogLevel::Error);
    let topology_path = cli.topology.as_ref().expect("clap requires --topology");
    // From here on SIGINT/SIGTERM stop the run at its next step, in order (every agent
    // process, the outputs so far and run.mcap finished; exit 130/143).
    shoal::lockstep::signals::catch_termination_signals();
    let mode = match cli.mode {
        ModeArg::Learn => Mode::Learn,
        ModeArg::Recall => Mode::Recall,
    };
    let topology_source = topology_path.display().to_string();
    let topology = Topology::from_arg(&topology_source).map_err(RunError::from)?;
    let (mut scenario, scenario_source) = match &cli.scenario {
        Some(p) => (
            Scenario::load(p).map_err(RunError::from)?,
            p.display().to_string(),
        ),
        None => (Scenario::paper(), PAPER_SOURCE.to_string()),
    };
    if let Some(t) = cli.duration_s {
        scenario.duration_s = t;
    }
    let mut plan = Plan::new(
        scenario,
        &scenario_source,
        topology,
        &topology_source,
        mode,
        cli.weights.as_deref(),
    )?
    .with_faults(Faults {
        kills: cli.kill.clone(),
        rejoin_observer: cli.rejoin_observer,
        max_restarts: cli.max_restarts,
        restart_window_s: cli.restart_window_s,
    })?;
    plan.outputs.live = cli.foxglove;
    if !(1..=plan.topology.agents()).contains(&cli.agent) {
        return Err(RunError::Usage(format!(
            "--agent {} is not an agent of {} (agents are 1..={})",
            cli.agent,
            plan.topology_source,
            plan.topology.agents()
        ))
        .into());
    }
    for w in &plan.warnings {
        eprintln!("supervisor: warning: {w}");
    }
    // A generated topology (ring:10) names its run ring-10.
    let stem = if shoal::topology::Generated::parse(&topology_source).is_some() {
        topology_source.replace([':', '.'], "-")
    } else {
        topology_path
            .file_stem()
            .map_or_else(|| "run".into(), |s| s.to_string_lossy().into_owned())
    };
    let out = cli
        .out
        .clone()
        .unwrap_or_else(|| PathBuf::from("runs").join(format!("{stem}-{}", mode.as_str())));
    let run_id = cli
        .run_id
        .clone()
        .unwrap_or_else(|| format!("{stem}-{}", std::process::id()));
    let hosts = match &cli.hosts {
        None => None,
        Some(file) => {
            let source = file.display().to_string();
            let h = HostsFile::load(file).map_err(hosts_input)?;
            let mut mh = MultiHost::new(h, &source, run_id.clone());
            mh.key_file = cli.key_file.clone();
            mh.zenoh_config = cli.zenoh_config.clone();
            mh.step_timeout = Duration::from_secs_f64(cli.agents.step_timeout_s);
            mh.weights_dir = cli.weights.clone();
            if let Some(k) = &mh.key_file {
                shoal::wire::signed::Key::load(k).map_err(|e| hosts_input(e.into()))?;
            }
            let parts = assign(&plan, &mh).map_err(hosts_input)?;
            mh.quiet = cli.quiet;
            if let Some(k) = cli.kill_host.first() {
                if cli.weights.is_none() {
                    return Err(RunError::Usage(format!(
                        "--kill-host {k} needs --weights DIR: the host's agents restart elsewhere and reload their W-bar from there"
                    ))
                    .into());
                }
                let host_of: Vec<usize> = (1..=plan.topology.agents())
                    .map(|i| parts.host_of(i).expect("every agent has a host"))
                    .collect();
                let names: Vec<String> = mh.hosts.hosts.iter().map(|h| h.name.clone()).collect();
                let s = &plan.scenario;
                let (losses, kills) = schedule(
                    &plan.topology,
                    &host_of,
                    &names,
                    &cli.kill_host,
                    s.steps(),
                    s.dt_s,
                )
                .map_err(|e| RunError::Usage(e.to_string()))?;
                let mut faults = plan.faults.clone();
                faults.kills.extend(kills);
                plan = plan.with_faults(faults)?;
                mh.losses = losses;
            }
            Some((mh, parts))
        }
    };
    let multi = if cli.in_process || hosts.is_some() {
        None
    } else {
        let p = cli.agents.processes()?;
        let run_id = run_id.clone();
        let mut mp = MultiProcess::new(
            p.agent_bin,
            IpcOptions {
                run_id,
                prefix: p.prefix,
                root: p.root,
            },
        );
        mp.step_timeout = p.step_timeout;
        mp.weights_dir = cli.weights.clone();
        Some(mp)
    };
    if !cli.quiet {
        let how = match (&multi, &hosts) {
            (_, Some((mh, _))) => format!(
                "multi-host ({} hosts of {}), run id {}",
                mh.hosts.hosts.len(),
                mh.hosts_source,
                mh.run_id
            ),
            (None, None) => "in-process".to_string(),
            (Some(m), None) => format!("multi-process, run id {}", m.ipc.run_id),
        };
        eprintln!(
            "supervisor: {how} {} run of {} on {} ({} agents, {} s, h = {} s x {} substeps) -> {}",
            mode.as_str(),
            plan.scenario_source,
            plan.topology_source,
            plan.topology.agents(),
            plan.scenario.duration_s,
            plan.scenario.dt_s,
            plan.scenario.substeps,
            out.display()
        );
        if let Some((mh, parts)) = &hosts {
            let names: Vec<&str> = mh.hosts.hosts.iter().map(|h| h.name.as_str()).collect();
            eprintln!("{}", parts.describe(&plan.topology, &names));
        }
        if let Some(addr) = cli.foxglove {
            eprintln!("supervisor: live on ws://{addr} (Foxglove WebSocket protocol)");
        }
    }
    let mut progress = Progress::new(&plan, cli.quiet, cli.progress_interval_s);
    let mut tick = |k: u64| progress.step(k);
    let summary = match (&multi, &hosts) {
        (_, Some((mh, parts))) => run_multi_host_with(&plan, &out, mh, parts, &mut tick)?,
        (None, None) => run_in_process_with(&plan, &out, &mut tick)?,
        (Some(m), None) => run_multi_process_with(&plan, &out, m, &mut tick)?,
    };
    progress.finish();
    let files = figures_and_report(&out, cli.agent)?;
    if !cli.quiet {
        println!(
            "{:>5} {:>14} {:>14} {:>15} {:>14}  approx_rel_rms",
            "agent", "tracking_rms_m", "tracking_max_m", "heading_rms_rad", "observer_err"
        );
        for a in &summary.agents {
            println!(
                "{:>5} {:>14.3e} {:>14.3e} {:>15.3e} {:>14.3e}  [{:.3}, {:.3}, {:.3}]",
                a.id,
                a.tracking_rms_m,
                a.tracking_max_m,
                a.heading_rms_rad,
                a.observer_error_final,
                a.approx_rel_rms[0],
                a.approx_rel_rms[1],
                a.approx_rel_rms[2]
            );
        }
        for r in &summary.restarts {
            let own = &r.effects[r.agent as usize - 1];
            println!(
                "restart: agent {} at t = {:.3} s ({}, {} attempt(s), down {:.0} ms wall): peak error {:.3} m, recovered {}",
                r.agent,
                r.t_s,
                if r.reason == shoal::faults::Reason::Scheduled {
                    "scheduled"
                } else {
                    "crashed"
                },
                r.attempts,
                r.downtime_wall_ms,
                own.peak_error_m,
                own.recovery_s
                    .map_or("not within the span".to_string(), |t| format!(
                        "after {t:.3} s"
                    )),
            );
        }
        println!("final_state_sha256 {}", summary.final_state_sha256);
        println!(
            "outputs in {} ({} figure files, report.md)",
            out.display(),
            files.len() - 1
        );
        eprintln!(
            "supervisor: wall {:.2} s for {} simulated s ({:.1} ms per simulated s, {:.1}x real time)",
            summary.wall_s,
            summary.duration_s,
            1e3 * summary.wall_s / summary.duration_s,
            summary.duration_s / summary.wall_s
        );
    }
    Ok(())
}

/// `supervisor plot RUN_DIR`.
fn plot(dir: &Path, agent: u32) -> anyhow::Result<()> {
    let files = figures_and_report(dir, agent)?;
    for f in &files {
        println!("{}", f.display());
    }
    Ok(())
}

/// `supervisor compare LEARN_DIR RECALL_DIR`.
fn compare(learn: &Path, recall: &Path, out: Option<&Path>) -> anyhow::Result<()> {
    let (l, r) = (Run::load(learn)?, Run::load(recall)?);
    let (Some(ls), Some(rs)) = (&l.summary, &r.summary) else {
        anyhow::bail!(
            "{}: compare needs two completed runs (with summary.json)",
            if l.summary.is_none() { learn } else { recall }.display()
        );
    };
    if l.telemetry.agents() != r.telemetry.agents() {
        anyhow::bail!(
            "{} and {} have different agents",
            learn.display(),
            recall.display()
        );
    }
    let dir = out.map_or_else(|| recall.join("figures"), Path::to_path_buf);
    let files = render(&compare_figure(&l, &r), &dir)?;
    println!(
        "{:>5}  {:>23}  {:>23}  {:>23}  {:>31}",
        "agent",
        "tracking_rms_m L / R",
        "tracking_max_m L / R",
        "observer_err L / R",
        "approx_rel_rms (mean of 3) L / R"
    );
    let mean = |a: &[f64; 3]| (a[0] + a[1] + a[2]) / 3.0;
    for (a, b) in ls.agents.iter().zip(&rs.agents) {
        println!(
            "{:>5}  {:>11.3e} {:>11.3e}  {:>11.3e} {:>11.3e}  {:>11.3e} {:>11.3e}  {:>15.4} {:>15.4}",
            a.id,
            a.tracking_rms_m,
            b.tracking_rms_m,
            a.tracking_max_m,
            b.tracking_max_m,
            a.observer_error_final,
            b.observer_error_final,
            mean(&a.approx_rel_rms),
            mean(&b.approx_rel_rms)
        );
    }
    println!(
        "L = {} ({}), R = {} ({})",
        learn.display(),
        ls.mode,
        recall.display(),
        rs.mode
    );
    for f in &files {
        println!("{}", f.display());
    }
    Ok(())
}

/// Progress on stderr: a bar on a terminal, a plain line every 5 s otherwise, nothing
/// with --quiet.
struct Progress {
    bar: Option<indicatif::ProgressBar>,
    plain: bool,
    steps: u64,
    dt: f64,
    started: Instant,
    last_line: Instant,
    every: Duration,
}

impl Progress {
    fn new(plan: &Plan, quiet: bool, every_s: f64) -> Self {
        let steps = plan.scenario.steps();
        let terminal = std::io::stderr().is_terminal();
        let bar = (!quiet && terminal).then(|| {
            let b = indicatif::ProgressBar::new(steps);
            b.set_style(
                indicatif::ProgressStyle::with_template(
                    "{bar:30.cyan/blue} {msg}, {per_sec}, ETA {eta}",
                )
                .expect("a valid template")
                .progress_chars("=> "),
            );
            b
        });
        Self {
            bar,
            plain: !quiet && !terminal,
            steps,
            dt: plan.scenario.dt_s,
            started: Instant::now(),
            last_line: Instant::now(),
            every: Duration::from_secs_f64(every_s.max(0.0)),
        }
    }

    fn step(&mut self, k: u64) {
        if !k.is_multiple_of(64) && k + 1 != self.steps {
            return;
        }
        let done = k + 1;
        let sim = done as f64 * self.dt;
        let wall = self.started.elapsed().as_secs_f64();
        let rtf = sim / wall.max(1e-9);
        if let Some(b) = &self.bar {
            b.set_position(done);
            b.set_message(format!(
                "t = {sim:.1}/{:.0} s, {rtf:.1}x real time",
                self.steps as f64 * self.dt
            ));
        } else if self.plain && self.last_line.elapsed() >= self.every {
            self.last_line = Instant::now();
            let eta = (self.steps - done) as f64 * self.dt / rtf;
            eprintln!(
                "supervisor: t = {sim:.1}/{:.0} s ({:.0} %), {:.0} steps/s, {rtf:.1}x real time, ETA {eta:.0} s",
                self.steps as f64 * self.dt,
                100.0 * done as f64 / self.steps as f64,
                done as f64 / wall.max(1e-9),
            );
        }
    }

    fn finish(&self) {
        if let Some(b) = &self.bar {
            b.finish_and_clear();
        }
    }
}

/// A hosts.toml or key problem as the run's bad input (exit status 2).
fn hosts_input(e: HostsError) -> RunError {
    RunError::Ipc(shoal::lockstep::ipc::IpcError::Hosts(Box::new(e)))
}

/// The `agent` binary: `given`, or the one beside this executable.
fn agent_binary(given: Option<&Path>) -> anyhow::Result<PathBuf> {
    let agent_bin = match given {
        Some(p) => p.to_path_buf(),
        None => std::env::current_exe()?
            .parent()
            .map(|d| d.join("agent"))
            .unwrap_or_else(|| PathBuf::from("agent")),
    };
    if !agent_bin.is_file() {
        return Err(RunError::Usage(format!(
            "the agent binary {} does not exist: build it with `cargo build --release` (it is placed beside the supervisor), or give --agent-bin",
            agent_bin.display()
        ))
        .into());
    }
    Ok(agent_bin)
}

/// `supervisor sweep SWEEP.toml`.
fn sweep(args: &SweepArgs) -> anyhow::Result<()> {
    iceoryx2::prelude::set_log_level_from_env_or(iceoryx2::prelude::LogLevel::Error);
    let sweep = Sweep::load(&args.sweep)?;
    let multi_process = if args.multi_process {
        Some(args.agents.processes()?)
    } else {
        None
    };
    let opts = Options {
        out: args
            .out
            .clone()
            .unwrap_or_else(|| PathBuf::from("runs").join(format!("sweep-{}", sweep.name))),
        jobs: args.jobs.unwrap_or_else(|| {
            std::thread::available_parallelism().map_or(1, std::num::NonZeroUsize::get)
        }),
        resume: args.resume,
        fresh: args.fresh,
        multi_process,
        keep: args.keep,
    };
    let runs = sweep.points().len();
    if !args.quiet {
        eprintln!(
            "supervisor: sweep {} of {} runs ({} axes{}), {} at once{} -> {}",
            sweep.name,
            runs,
            sweep.axes.len(),
            if sweep.seeds.is_empty() {
                String::new()
            } else {
                format!(", {} seeds", sweep.seeds.len())
            },
            opts.jobs,
            if args.multi_process {
                ", agent processes"
            } else {
                ", in-process"
            },
            opts.out.display()
        );
    }
    let finished = if args.quiet {
        shoal::sweep::run(&sweep, &opts, &mut Silent)?
    } else {
        shoal::sweep::run(&sweep, &opts, &mut Console::new())?
    };
    if !args.quiet {
        let count =
            |s: shoal::sweep::Status| finished.outcomes.iter().filter(|o| o.status == s).count();
        println!(
            "{} runs: {} completed, {} diverged, {} failed ({} were complete already); wall {:.1} s",
            finished.outcomes.len(),
            count(shoal::sweep::Status::Ok),
            count(shoal::sweep::Status::Diverged),
            count(shoal::sweep::Status::Failed),
            finished.skipped,
            finished.wall_s
        );
        println!(
            "outputs in {}: sweep.csv, report.md, {} figure files",
            opts.out.display(),
            finished.files.len().saturating_sub(1)
        );
    }
    Ok(())
}
