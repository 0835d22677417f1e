//! `supervisor`: runs a shoal scenario. Argument parsing and process plumbing only; all the
//! work is in the `shoal` library (`shoal::runner`).

use std::path::PathBuf;
use std::process::ExitCode;
use std::time::Duration;

use clap::{Parser, ValueEnum};
use shoal::controller::Mode;
use shoal::faults::{DEFAULT_MAX_RESTARTS, DEFAULT_RESTART_WINDOW_S, Faults, Kill, RejoinObserver};
use shoal::lockstep::ipc::{IpcOptions, MultiProcess, run_multi_process};
use shoal::runner::{Plan, RunError, run_in_process};
use shoal::scenario::{PAPER_SOURCE, Scenario};
use shoal::topology::Topology;

#[derive(Debug, Clone, Copy, ValueEnum)]
enum ModeArg {
    /// The DDL learning law (eqs. ddlfeedback, robustlaw); writes W̄ to OUT/weights/.
    Learn,
    /// The constant-W̄ law of eq. (42) with W̄ loaded from --weights.
    Recall,
}

/// Simulate N AUVs following a virtual leader in formation (two-layer cooperative
/// estimator + deterministic-learning controller).
#[derive(Debug, Parser)]
#[command(version, about, long_about = None)]
struct Cli {
    /// Run every agent inside this process (the reference lockstep runner) instead of one
    /// `agent` process per vehicle.
    #[arg(long)]
    in_process: bool,
    /// The `agent` binary (default: the one beside this executable).
    #[arg(long, value_name = "FILE")]
    agent_bin: Option<PathBuf>,
    /// Names the run's iceoryx2 services shoal/<run-id>/... (default: <topology>-<pid>).
    #[arg(long)]
    run_id: Option<String>,
    /// iceoryx2 shared-memory prefix, to isolate runs (default: iceoryx2's).
    #[arg(long)]
    iox_prefix: Option<String>,
    /// iceoryx2 root path, to isolate runs (default: iceoryx2's).
    #[arg(long, value_name = "DIR")]
    iox_root: Option<PathBuf>,
    /// An agent that does not finish a step within this many seconds stops the run.
    #[arg(long, value_name = "S", default_value = "10")]
    step_timeout_s: f64,
    /// Communication graph (TOML): node 0 is the leader, edge j->i means i hears j.
    #[arg(long, value_name = "FILE")]
    topology: PathBuf,
    /// Scenario (TOML). Default: the built-in paper scenario (scenarios/paper.toml).
    #[arg(long, value_name = "FILE")]
    scenario: Option<PathBuf>,
    /// Override the scenario's duration_s (simulated seconds).
    #[arg(long, value_name = "T")]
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
    /// How a restarted agent's observer starts: from zero, or from the mean of its
    /// in-neighbours' current estimates.
    #[arg(long, value_name = "HOW", default_value = "neighbours")]
    rejoin_observer: RejoinObserver,
    /// Unplanned restarts (crashed agents) allowed within --restart-window-s; one more stops
    /// the run (exit status 4). Planned kills do not count.
    #[arg(long, value_name = "N", default_value_t = DEFAULT_MAX_RESTARTS)]
    max_restarts: u32,
    /// The restart budget's window, wall-clock seconds.
    #[arg(long, value_name = "S", default_value_t = DEFAULT_RESTART_WINDOW_S)]
    restart_window_s: f64,
    /// Output directory. Default: runs/<topology name>-<mode>. A new run replaces the
    /// previous run's files there.
    #[arg(long, value_name = "DIR")]
    out: Option<PathBuf>,
    /// Print nothing but errors.
    #[arg(long)]
    quiet: bool,
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    // iceoryx2 logs warnings (e.g. while it cleans up after a dead process) to stderr;
    // shoal reports what matters itself. IOX2_LOG_LEVEL overrides.
    iceoryx2::prelude::set_log_level_from_env_or(iceoryx2::prelude::LogLevel::Error);
    match run(&cli) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("supervisor: error: {e}");
            let code = e.downcast_ref::<RunError>().map_or(1, RunError::exit_code);
            ExitCode::from(code as u8)
        }
    }
}

fn run(cli: &Cli) -> anyhow::Result<()> {
    let mode = match cli.mode {
        ModeArg::Learn => Mode::Learn,
        ModeArg::Recall => Mode::Recall,
    };
    let topology_source = cli.topology.display().to_string();
    let topology = Topology::load(&cli.topology).map_err(RunError::from)?;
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
    let plan = Plan::new(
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
    for w in &plan.warnings {
        eprintln!("supervisor: warning: {w}");
    }
    let stem = cli
        .topology
        .file_stem()
        .map_or_else(|| "run".into(), |s| s.to_string_lossy().into_owned());
    let out = cli
        .out
        .clone()
        .unwrap_or_else(|| PathBuf::from("runs").join(format!("{stem}-{}", mode.as_str())));
    let multi = if cli.in_process {
        None
    } else {
        if !(cli.step_timeout_s > 0.0 && cli.step_timeout_s.is_finite()) {
            return Err(RunError::Usage(format!(
                "--step-timeout-s must be > 0 (got {})",
                cli.step_timeout_s
            ))
            .into());
        }
        let agent_bin = match &cli.agent_bin {
            Some(p) => p.clone(),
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
        let run_id = cli
            .run_id
            .clone()
            .unwrap_or_else(|| format!("{stem}-{}", std::process::id()));
        Some(MultiProcess {
            agent_bin,
            ipc: IpcOptions {
                run_id,
                prefix: cli.iox_prefix.clone(),
                root: cli.iox_root.clone(),
            },
            step_timeout: Duration::from_secs_f64(cli.step_timeout_s),
            weights_dir: cli.weights.clone(),
            trivial_agents: false,
        })
    };
    if !cli.quiet {
        let how = match &multi {
            None => "in-process".to_string(),
            Some(m) => format!("multi-process, run id {}", m.ipc.run_id),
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
    }
    let summary = match &multi {
        None => run_in_process(&plan, &out)?,
        Some(m) => run_multi_process(&plan, &out, m)?,
    };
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
        println!(
            "wall {:.2} s for {} simulated s ({:.1} ms per simulated s); final_state_sha256 {}",
            summary.wall_s,
            summary.duration_s,
            1e3 * summary.wall_s / summary.duration_s,
            summary.final_state_sha256
        );
        println!("outputs in {}", out.display());
    }
    Ok(())
}
