//! `supervisor`: runs a shoal scenario. Argument parsing and process plumbing only; all the
//! work is in the `shoal` library (`shoal::runner`).

use std::path::PathBuf;
use std::process::ExitCode;

use clap::{Parser, ValueEnum};
use shoal::controller::Mode;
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
    /// Run every agent inside this process (the reference lockstep runner).
    #[arg(long)]
    in_process: bool,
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
    /// Directory holding agent-<i>.wbar files (recall mode), e.g. runs/ring-learn/weights.
    #[arg(long, value_name = "DIR")]
    weights: Option<PathBuf>,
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
    )?;
    for w in &plan.warnings {
        eprintln!("supervisor: warning: {w}");
    }
    if !cli.in_process {
        return Err(RunError::Usage(
            "multi-process runs are not in this build yet: add --in-process to run every agent in this process".into(),
        )
        .into());
    }
    let out = cli.out.clone().unwrap_or_else(|| {
        let stem = cli
            .topology
            .file_stem()
            .map_or_else(|| "run".into(), |s| s.to_string_lossy().into_owned());
        PathBuf::from("runs").join(format!("{stem}-{}", mode.as_str()))
    });
    if !cli.quiet {
        eprintln!(
            "supervisor: {} run of {} on {} ({} agents, {} s, h = {} s x {} substeps) -> {}",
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
    let summary = run_in_process(&plan, &out)?;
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
