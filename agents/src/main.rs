//! `agent`: one AUV's onboard computer (its observer and controller). Argument parsing and
//! process plumbing only; the agent itself is `shoal::agent::Agent`.
//!
//! In this build the supervisor runs agents in-process (`supervisor --in-process`); this
//! binary checks an agent's configuration and prints what it would run: its vehicle, its
//! law and the nodes it hears.

use std::path::PathBuf;
use std::process::ExitCode;

use clap::Parser;
use shoal::controller::Mode;
use shoal::runner::{Plan, RunError};
use shoal::scenario::{PAPER_SOURCE, Scenario};
use shoal::topology::Topology;

/// One AUV agent of a shoal run.
#[derive(Debug, Parser)]
#[command(version, about, long_about = None)]
struct Cli {
    /// This agent's id (1..=N).
    #[arg(long)]
    id: u32,
    /// Communication graph (TOML).
    #[arg(long, value_name = "FILE")]
    topology: PathBuf,
    /// Scenario (TOML). Default: the built-in paper scenario.
    #[arg(long, value_name = "FILE")]
    scenario: Option<PathBuf>,
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    match run(&cli) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("agent: error: {e}");
            ExitCode::from(e.exit_code() as u8)
        }
    }
}

fn run(cli: &Cli) -> Result<(), RunError> {
    let topology_source = cli.topology.display().to_string();
    let topology = Topology::load(&cli.topology)?;
    let (scenario, source) = match &cli.scenario {
        Some(p) => (Scenario::load(p)?, p.display().to_string()),
        None => (Scenario::paper(), PAPER_SOURCE.to_string()),
    };
    let plan = Plan::new(
        scenario,
        &source,
        topology,
        &topology_source,
        Mode::Learn,
        None,
    )?;
    if cli.id == 0 || cli.id > plan.topology.agents() {
        return Err(RunError::Usage(format!(
            "--id {} is not an agent of {topology_source} (agents are 1..={})",
            cli.id,
            plan.topology.agents()
        )));
    }
    let v = plan.scenario.vehicle(cli.id).expect("validated");
    let hears: Vec<String> = plan
        .topology
        .in_neighbours(cli.id)
        .iter()
        .map(|(j, w)| {
            if *j == 0 {
                format!("leader (a={w})")
            } else {
                format!("agent {j} (a={w})")
            }
        })
        .collect();
    println!(
        "agent {}: m = {} kg, delta = {:?}, eta0 = {:?}, offset = {:?}; hears {}",
        cli.id,
        v.mass_kg,
        v.delta,
        v.eta0,
        v.offset,
        hears.join(", ")
    );
    Ok(())
}
