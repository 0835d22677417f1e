//! The paper's figures, drawn from a run directory (`OUT/`): every run writes them to
//! `OUT/figures/`, and `supervisor plot RUN_DIR` draws them again from the files alone.
//!
//! A run directory is one with `resolved.toml` and `telemetry.csv` ([`run_dir::RunDir::load`]);
//! `summary.json` (restarts), `weights_sample.csv` (Fig. 8) and `weights/` (W̄ for Fig. 9)
//! are used when present. Each figure is written as PNG and SVG with the bundled DejaVu Sans
//! font (`assets/fonts/`), so text renders on any machine:
//!
//! | file | paper | what |
//! |---|---|---|
//! | `estimator` | Fig. 4 | x̂ᵢ, ŷᵢ, ψ̂ᵢ (deg) of every agent against the leader's x₀, y₀, ψ₀; right: the transient ([`transient`]) |
//! | `tracking` | Fig. 5 | xᵢ, yᵢ, ψᵢ against their references η₀ + dᵢ (dashed); right: the transient |
//! | `formation` | Fig. 6 | the paths in the plane, the leader's, and the formation at five instants |
//! | `formation.gif` | – | the vehicles moving in the plane, GIF only ([`animation`]: its frame rule) |
//! | `weights_norm` | Fig. 7 | Σ\|Ŵₖ\| over time, k = 1..3, every agent |
//! | `weights_agent<i>` | Fig. 8 | eight individual weights per output of agent i (the neurons around Z = 0) |
//! | `approximation_agent<i>` | Fig. 9 | fₖ(Z), ŴₖᵀS(Z) and W̄ₖᵀS(Z) over the last part of the run |
//! | `tracking_error` | – | ‖(x, y) − (x₀, y₀) − d‖ per agent, log scale, restarts as vertical lines |
//! | `links` | – | per agent, the age of its freshest estimate from each in-neighbour, losses as dots (runs with `links.csv`: a channel that is not ideal) |
//! | `compare_tracking_error` | Fig. 10 | learning vs recall ([`compare_figure`]) |
//!
//! Figs. 4 and 5 have two columns: the whole run on the left and, on the right, the same
//! signals over the transient: from the start until every agent stays within 2 % of the
//! leader's range, or the first 10 % of the run ([`transient`] defines it).
//!
//! Long series are reduced to at most [`chart::MAX_POINTS`] points by keeping each bucket's
//! minimum and maximum, so peaks survive.
//!
//! The modules: [`csv`] reads the run's CSV files and [`run_dir`] the whole directory;
//! [`chart`] is what a figure is (panels of series), [`paper`] the paper's figures of a run
//! (Figs. 4–9), [`tracking_error`] the tracking error and the comparison of two runs
//! (Fig. 10), [`links`] the ages of the links' estimates; [`draw`] draws any figure on a
//! plotters backend with [`ticks`]' axis labels, [`image`] writes it as PNG and SVG;
//! [`animation`] is the GIF of the formation. The entry points are here: [`paper_figures`],
//! [`compare_figure`], [`render`] (and [`animation::animate`]).

pub mod animation;
pub mod chart;
pub mod csv;
pub mod draw;
pub mod image;
pub mod links;
pub mod paper;
pub mod run_dir;
pub mod ticks;
pub mod tracking_error;
pub mod transient;

use std::path::{Path, PathBuf};

use crate::model::weights::WeightsError;
use chart::Figure;
use run_dir::RunDir;

/// Errors of loading a run or drawing its figures.
#[derive(Debug, thiserror::Error)]
pub enum FigureError {
    /// Not a run directory.
    #[error("{dir}: not a shoal run directory ({why})", dir = dir.display())]
    NotARun {
        /// The directory.
        dir: PathBuf,
        /// What is missing.
        why: String,
    },
    /// A file could not be read.
    #[error("{file}: {source}", file = file.display())]
    Read {
        /// The file.
        file: PathBuf,
        /// The I/O error.
        source: std::io::Error,
    },
    /// A file could not be parsed.
    #[error("{file}: {why}", file = file.display())]
    Parse {
        /// The file.
        file: PathBuf,
        /// What is wrong (with the line number where there is one).
        why: String,
    },
    /// A weights file is unusable.
    #[error(transparent)]
    Weights(#[from] WeightsError),
    /// Drawing or writing a figure failed.
    #[error("{file}: {why}", file = file.display())]
    Draw {
        /// The figure file.
        file: PathBuf,
        /// plotters' error.
        why: String,
    },
    /// Bad arguments.
    #[error("{0}")]
    Usage(String),
}

impl FigureError {
    /// The process exit status ([`crate::exit`]): bad input for a directory that is not a
    /// run, unreadable or bad input; failure when drawing or writing fails.
    pub fn exit_status(&self) -> u8 {
        match self {
            FigureError::Draw { .. } => crate::exit::FAILURE,
            FigureError::Read { source, .. } if source.kind() != std::io::ErrorKind::NotFound => {
                crate::exit::FAILURE
            }
            _ => crate::exit::BAD_INPUT,
        }
    }
}

/// Figs. 4–9 and the tracking-error figure for `run`, Figs. 8 and 9 for agent `agent` (Figs.
/// 7–9 only under the DDL law).
pub fn paper_figures(run: &RunDir, agent: u32) -> Result<Vec<Figure>, FigureError> {
    let agents = run.agents();
    if !agents.contains(&agent) {
        return Err(FigureError::Usage(format!(
            "--agent {agent} is not an agent of {} (agents: {agents:?})",
            run.dir.display()
        )));
    }
    let v = paper::View::new(run);
    let mut figs = vec![v.estimator(), v.tracking(), v.formation()];
    // Figs. 7–9 are the network's: a law other than the DDL's has none.
    if run.resolved.learns() {
        figs.push(v.weights_norm());
        figs.extend(v.weights(agent));
        // Fig. 9: function approximation over the last part of the run.
        figs.push(paper::approximation(run, agent)?);
    }
    // Tracking error, log scale, restarts marked.
    figs.push(tracking_error::figure(
        "tracking_error",
        "Tracking error ‖(x, y) − (x₀, y₀) − d‖ on a log scale; restarts as vertical dashed lines",
        &[(run, false)],
    ));
    if let Some(l) = &run.links {
        figs.push(links::figure(l));
    }
    Ok(figs)
}

/// Fig. 10: the tracking errors of a learning and a recall run, overlaid per agent.
pub fn compare_figure(learn: &RunDir, recall: &RunDir) -> Figure {
    tracking_error::figure(
        "compare_tracking_error",
        &format!(
            "Learning ({}, colour) vs recall ({}, black dashed): tracking error (Fig. 10)",
            learn.dir.display(),
            recall.dir.display()
        ),
        &[(learn, false), (recall, true)],
    )
}

/// Draws `fig` as `dir/<name>.png` and `dir/<name>.svg`.
pub fn render(fig: &Figure, dir: &Path) -> Result<[PathBuf; 2], FigureError> {
    let rows = fig.panels.len().div_ceil(fig.cols) as u32;
    let size = (fig.panel_px.0 * fig.cols as u32, fig.panel_px.1 * rows + 40);
    image::render_files(fig, &fig.name, size, dir)
}
