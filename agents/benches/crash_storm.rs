//! A crash storm: `--kills` SIGKILLs of random agents at random moments (a seeded schedule,
//! `--delay-ms` apart in wall time) from outside, in one multi-process recall run of the
//! paper's five agents on the ring (W̄ from a 1 s learning run, the neighbours' rejoin),
//! against the same run without faults in-process. Prints what survived: restarts and
//! attempts per agent against the kills (an agent that exited without being killed is a
//! bystander), restart times, telemetry rows lost or duplicated, the tracking metrics'
//! largest difference from the fault-free run, and whether the final state kept its bits
//! (model-decisions B12: it need not). Exits non-zero if a kill took a bystander down or a
//! row was lost.
//!
//! `cargo bench -p shoal-agent --bench crash_storm -- --kills 100`

use std::path::Path;
use std::time::{Duration, Instant};

use clap::Parser;
use shoal::config::faults::{Faults, Reason, RejoinObserver};
use shoal::config::plan::Plan;
use shoal::model::controller::Mode;
use shoal::output::metrics::Summary;
use shoal_test_support::{
    Iox, chaos, learn_weights, paper_ring_plan, run_in_process, telemetry_steps,
};

#[derive(Debug, Parser)]
struct Args {
    /// Kills to make.
    #[arg(long, default_value_t = 100)]
    kills: usize,
    /// Simulated seconds of the recall run; kills fall between 30 s (consensus) and 2 s
    /// before the end.
    #[arg(long, default_value_t = 200.0)]
    duration_s: f64,
    /// Seed of the schedule (which agent, how long after the last kill).
    #[arg(long, default_value_t = 0x5eed_0100)]
    seed: u64,
    /// Wall time between kills, uniform in LO,HI ms.
    #[arg(long, value_delimiter = ',', default_value = "2,40")]
    delay_ms: Vec<u64>,
    /// Passed by `cargo bench`; ignored.
    #[arg(long, hide = true)]
    bench: bool,
}

const AGENTS: u32 = 5;

fn median(v: &mut [f64]) -> f64 {
    v.sort_by(f64::total_cmp);
    v.get(v.len() / 2).copied().unwrap_or(f64::NAN)
}

/// The step timeout of the storm's run, s: a replacement's first step includes its start.
const STEP_TIMEOUT_S: u64 = 60;

fn main() {
    let args = Args::parse();
    let [lo, hi] = args.delay_ms[..] else {
        panic!("--delay-ms takes LO,HI (got {:?})", args.delay_ms);
    };
    assert!(
        args.duration_s > 40.0,
        "--duration-s must be > 40 (kills start at 30 s)"
    );
    let dir = tempfile::tempdir().unwrap();
    let w = learn_weights(dir.path(), 1.0);
    let p = paper_ring_plan(Mode::Recall, args.duration_s, Some(&w))
        .with_faults(Faults {
            max_restarts: 100_000,
            rejoin_observer: RejoinObserver::Neighbours,
            ..Faults::default()
        })
        .unwrap();
    let reference = run_in_process(&p, &dir.path().join("ref")).unwrap();

    let iox = Iox::new("storm");
    let mut mp = iox.mp();
    mp.weights_dir = Some(w.clone());
    mp.step_timeout = Duration::from_secs(STEP_TIMEOUT_S);
    let out = dir.path().join("multi");
    let started = Instant::now();
    let (summary, kills) = chaos::run_with_storm(
        &p,
        &out,
        &mp,
        (args.seed, args.kills, (lo, hi)),
        (30.0, args.duration_s - 2.0),
    );
    let wall_s = started.elapsed().as_secs_f64();
    let summary = summary.unwrap();

    println!(
        "crash storm: {} s recall run, paper ring, {} kills asked ({lo}–{hi} ms apart, seed {:#x}), {} made, run {wall_s:.1} s wall",
        args.duration_s,
        args.kills,
        args.seed,
        kills.len()
    );
    let bystanders = print_agents(&kills, &summary);
    let not_crashed = summary
        .restarts
        .iter()
        .filter(|r| r.reason != Reason::Crashed)
        .count();
    print_restart_times(&summary);
    let bad_rows = print_telemetry(&out, &p);
    print_against_reference(&summary, &reference);
    println!(
        "bystanders (exits without a kill): {bystanders}; restarts not for a crash: {not_crashed}"
    );
    let left = iox.leftovers();
    println!("left in /dev/shm and the iceoryx2 root: {left:?}");
    if bystanders > 0 || not_crashed > 0 || !bad_rows.is_empty() || !left.is_empty() {
        std::process::exit(1);
    }
}

/// Prints each agent's kills, restarts and attempts; returns the bystanders (attempts
/// beyond the kills: exits without one).
fn print_agents(kills: &[chaos::Kill], summary: &Summary) -> u32 {
    println!(
        "{:>5} {:>6} {:>9} {:>9} {:>10}",
        "agent", "kills", "restarts", "attempts", "bystander"
    );
    let mut bystanders = 0;
    for id in 1..=AGENTS {
        let (killed, attempts) = chaos::kills_and_attempts(kills, summary, id);
        let restarts = summary.restarts.iter().filter(|r| r.agent == id).count();
        let extra = attempts.saturating_sub(killed);
        bystanders += extra;
        println!("{id:>5} {killed:>6} {restarts:>9} {attempts:>9} {extra:>10}");
    }
    bystanders
}

/// Prints the restarts' times from kill to rejoined.
fn print_restart_times(summary: &Summary) {
    let mut ms: Vec<f64> = summary
        .restarts
        .iter()
        .map(|r| r.downtime_wall_ms)
        .collect();
    let max_ms = ms.iter().copied().fold(0.0, f64::max);
    let med_ms = median(&mut ms);
    let p90_ms = ms.get(ms.len() * 9 / 10).copied().unwrap_or(f64::NAN);
    println!("restart (kill to rejoined) ms: median {med_ms:.1}, p90 {p90_ms:.1}, max {max_ms:.1}");
    // A kill of a replacement before it rejoined is another attempt, after a back-off.
    let mut first: Vec<f64> = summary
        .restarts
        .iter()
        .filter(|r| r.attempts == 1)
        .map(|r| r.downtime_wall_ms)
        .collect();
    println!(
        "  of the {} restarts at the first attempt: median {:.1} ms; {} took more attempts",
        first.len(),
        median(&mut first),
        summary.restarts.len() - first.len()
    );
}

/// Prints whether every step of every agent is in `out`'s telemetry once; returns the
/// agents whose rows were lost or duplicated.
fn print_telemetry(out: &Path, p: &Plan) -> Vec<usize> {
    let steps = p.scenario.steps();
    let want: Vec<u64> = (0..steps).collect();
    let bad_rows: Vec<usize> = telemetry_steps(out, p.scenario.dt_s, AGENTS as usize)
        .iter()
        .enumerate()
        .filter(|(_, s)| **s != want)
        .map(|(i, _)| i + 1)
        .collect();
    println!(
        "telemetry: {}",
        if bad_rows.is_empty() {
            format!("every step of every agent once ({steps} steps)")
        } else {
            format!("rows lost or duplicated for agents {bad_rows:?}")
        }
    );
    bad_rows
}

/// Prints the tracking metrics' largest difference from the fault-free run, and whether the
/// final state kept its bits.
fn print_against_reference(summary: &Summary, reference: &Summary) {
    let (mut d_rms, mut d_max) = (0.0f64, 0.0f64);
    for (a, b) in summary.agents.iter().zip(&reference.agents) {
        d_rms = d_rms.max((a.tracking_rms_m - b.tracking_rms_m).abs());
        d_max = d_max.max((a.tracking_max_m - b.tracking_max_m).abs());
    }
    println!(
        "largest difference from the fault-free run: tracking rms {d_rms:.3e} m, max {d_max:.3e} m"
    );
    println!(
        "final_state_sha256 {} the fault-free run's",
        if summary.final_state_sha256 == reference.final_state_sha256 {
            "equals"
        } else {
            "differs from"
        }
    );
}
