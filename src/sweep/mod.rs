//! Many runs: `supervisor sweep SWEEP.toml` runs a scenario over a set of axes and seeds and
//! tabulates the KPIs of every run.
//!
//! **The sweep file** (TOML, unknown keys refused; paths relative to the file):
//! ```toml
//! name = "smoke"                        # default: the file's stem
//! scenario = "../scenarios/paper.toml"  # default (or "paper"): the built-in paper scenario
//! topology = "../topologies/ring.toml"  # a file or a generated graph ("ring:N", …); default "ring:5"
//! mode = "learn"                        # or "recall" (then `weights`, a W̄ directory)
//! seeds = 2                             # seeds 0, 1; or a list [3, 7]; default: the scenario's seed
//! [set]                                 # keys set in every run
//! duration_s = 5.0
//! [axes]                                # each a list of values; axes are crossed
//! "controller.gamma" = [5.0, 10.0]
//! [[zip]]                               # keys that vary together (lists of one length)
//! "channel.delay_s" = [0.0, 0.5]
//! "channel.loss" = [0.0, 0.1]
//! ```
//! A key is any scenario key by its path (`controller.k1`, `lattice.points_per_axis`,
//! `channel.loss`, `fleet.formation`, `vehicles[2].mass_kg`), `topology` (a file or a
//! generated graph, [`crate::world::topology::Generated`]; in a sweep N may be written `N`, taken from
//! `agents`, and a random graph's SEED `*`, the run's seed), `agents` (N of such a topology,
//! and so of the scenario's `[fleet]`), or `topology.<path>` (a key of the topology file, e.g.
//! `topology.edges[0].loss`); and per point `scenario` (the base scenario, `"paper"` or a file),
//! `mode`, `weights` (a W̄ directory) and `label` (a name that sets nothing), relative paths
//! starting at the sweep file. Integers are taken for float keys. Every value of every axis is
//! checked against the base before anything runs, and then every run is planned
//! ([`crate::config::plan::Plan::new`]): an unknown key, a value of the wrong type, a value out of range
//! or a combination that does not fit is refused, naming the axis or the run, and nothing is
//! written.
//!
//! **Runs** ([`Sweep::points`]): the groups (each axis of `[axes]` alone, each `[[zip]]`) are
//! crossed, the first varying slowest, and every point runs with every seed; run i goes to
//! `DIR/runs/<i, 4 digits>/` with `resolved.toml`, `summary.json` and `result.json` (its
//! parameters, status, reason, wall time and KPIs; written last). Telemetry, W̄ and the run's
//! figures only with `--keep`. In-process by default, `jobs` at once (threads; each run is
//! one), or with agent processes. A run that diverges or fails is a result (`status`,
//! `reason`), and the sweep goes on. `sweep.csv` is rewritten (atomically) after every
//! finished run, so SIGINT leaves the finished runs and their rows; `--resume` skips every
//! run whose `result.json` matches its point (and, if it completed, whose summary parses) and
//! reruns the rest; `DIR/sweep.toml` keeps the sweep file, and resuming with another refuses.
//!
//! **Parts** ([`select`], issue 25, decision B23): `--shard I/N` (or `env:N`) and `--runs 3,5-9` run a part of
//! the sweep into a `DIR` that other parts share, on this machine or others: each part plans every run,
//! claims or compares `DIR/sweep.toml`, skips the runs complete there, writes each run beside its directory
//! and renames it complete, and writes no shared file; [`collect`] (`--collect`) then writes the outputs
//! below from the runs' results and names the missing ones ([`SweepError::Incomplete`]). An outside
//! executor runs the same way: [`pending`] in the caller, [`run_point`] per run on a worker, [`collect`].
//! [`listing`] (`--list`) prints the planned runs.
//!
//! **Outputs**: `DIR/sweep.csv` ([`table`]: `index`, one column per axis, `seed`, `status`,
//! `reason`, `wall_s`, `agents`, the KPIs aggregated over agents, `final_state_sha256`;
//! `inf` where an agent never converged, empty where a run did not complete),
//! `DIR/figures/` ([`figures`]) and `DIR/report.md` ([`report`]); with a `[benchmark]` table,
//! `DIR/benchmark.md`, tables of the KPIs with confidence intervals and figures of the error
//! over time ([`benchmark`], `docs/benchmark.md`), or with `[benchmark.least]` the smallest
//! value of an axis from which on each row meets bounds ([`least`], `docs/acoustic-study.md`).

pub mod benchmark;
pub mod columns;
pub mod error;
pub mod figures;
pub mod least;
pub mod progress;
pub mod report;
pub mod rows;
pub mod runner;
pub mod select;
pub mod spec;
pub mod table;

pub use error::SweepError;
pub use progress::{Console, Progress, Silent};
pub use runner::{
    AgentProcesses, Collected, Finished, Keep, Options, collect, pending, plan_all, run, run_dir,
    run_point,
};
pub use select::{RunList, Selection, ShardSpec};
pub use spec::{Axis, Point, Sweep};
pub use table::{Kpi, ListFormat, RunResult, Status, listing};
