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
//! `topology.edges[0].loss`). Integers are taken for float keys. Every value of every axis is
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
//! **Outputs**: `DIR/sweep.csv` ([`table`]: `index`, one column per axis, `seed`, `status`,
//! `reason`, `wall_s`, `agents`, the KPIs aggregated over agents, `final_state_sha256`;
//! `inf` where an agent never converged, empty where a run did not complete),
//! `DIR/figures/` ([`figures`]) and `DIR/report.md` ([`report`]).

pub mod figures;
pub mod progress;
pub mod report;
pub mod runner;
pub mod spec;
pub mod table;

use std::path::PathBuf;

pub use progress::{Console, Progress, Silent};
pub use runner::{AgentProcesses, Finished, Options, run, run_dir};
pub use spec::{Axis, Point, Sweep};
pub use table::{Kpi, Outcome, Status};

use crate::output::figures::FigureError;
use crate::run::signals::Signal;

/// What each run keeps besides `summary.json` and `resolved.toml` (`--keep`).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct Keep {
    /// `telemetry.csv`, `weights_sample.csv`, `links.csv`.
    pub telemetry: bool,
    /// `weights/` (learning runs).
    pub weights: bool,
    /// The run's figures and report.md (implies the telemetry they are drawn from).
    pub figures: bool,
    /// `run.mcap` ([`crate::output::viewer`]).
    pub mcap: bool,
}

impl std::str::FromStr for Keep {
    type Err = String;
    /// A comma-separated list of `telemetry`, `weights`, `figures`, `mcap`.
    fn from_str(s: &str) -> Result<Self, String> {
        let mut k = Keep::default();
        for part in s.split(',').map(str::trim).filter(|p| !p.is_empty()) {
            match part {
                "telemetry" => k.telemetry = true,
                "weights" => k.weights = true,
                "figures" => k.figures = true,
                "mcap" => k.mcap = true,
                other => {
                    return Err(format!(
                        "{other:?} is not an output a run can keep (telemetry, weights, figures, mcap)"
                    ));
                }
            }
        }
        Ok(k)
    }
}

/// Why a sweep did not complete.
#[derive(Debug, thiserror::Error)]
pub enum SweepError {
    /// The sweep file could not be read.
    #[error("{file}: cannot read the sweep: {source}")]
    Read {
        /// The file.
        file: String,
        /// The I/O error.
        source: std::io::Error,
    },
    /// Not TOML, or not the schema.
    #[error("{file}: {message}")]
    Parse {
        /// The file.
        file: String,
        /// The parser's message.
        message: String,
    },
    /// Keys, values or runs that cannot be run; nothing was written.
    #[error("{file}: invalid sweep:{}", crate::check::bullet_list(problems))]
    Invalid {
        /// The file.
        file: String,
        /// One line per problem, naming the axis or the run.
        problems: Vec<String>,
    },
    /// The output directory holds a sweep already.
    #[error("{dir} holds a sweep already: --resume to finish it, --fresh to replace it, or another --out", dir = dir.display())]
    Exists {
        /// The directory.
        dir: PathBuf,
    },
    /// `--resume` with another sweep file than the one the directory was started with.
    #[error("{dir} was started with another sweep file than {file} (its copy is {dir}/sweep.toml): resume with that one, or --fresh", dir = dir.display(), file = file.display())]
    Changed {
        /// The directory.
        dir: PathBuf,
        /// The sweep file given.
        file: PathBuf,
    },
    /// Writing an output failed.
    #[error("{file}: {source}", file = file.display())]
    Output {
        /// The file.
        file: PathBuf,
        /// The I/O error.
        source: std::io::Error,
    },
    /// Drawing the figures failed.
    #[error(transparent)]
    Figure(#[from] FigureError),
    /// SIGINT or SIGTERM stopped the sweep; the finished runs and their rows are kept.
    #[error("stopped by {signal}: {finished} of {total} runs finished (sweep.csv has their rows); `--resume` runs the rest into {dir}", dir = dir.display())]
    Interrupted {
        /// Which signal.
        signal: Signal,
        /// Runs finished.
        finished: usize,
        /// Runs in all.
        total: usize,
        /// The output directory.
        dir: PathBuf,
    },
}

impl SweepError {
    /// The process exit status ([`crate::exit`]).
    pub fn exit_status(&self) -> u8 {
        use crate::exit;
        match self {
            SweepError::Read { .. }
            | SweepError::Parse { .. }
            | SweepError::Invalid { .. }
            | SweepError::Exists { .. }
            | SweepError::Changed { .. } => exit::BAD_INPUT,
            SweepError::Output { .. } => exit::FAILURE,
            SweepError::Figure(f) => f.exit_status(),
            SweepError::Interrupted {
                signal: Signal::Int,
                ..
            } => exit::SIGINT,
            SweepError::Interrupted { .. } => exit::SIGTERM,
        }
    }
}
