//! The paper's figures, drawn from a run directory (`OUT/`): every run writes them to
//! `OUT/figures/`, and `supervisor plot RUN_DIR` draws them again from the files alone.
//!
//! A run directory is one with `resolved.toml` and `telemetry.csv` ([`Run::load`]);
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
//! Long series are reduced to at most [`MAX_POINTS`] points by keeping each bucket's
//! minimum and maximum, so peaks survive.

pub mod animation;
pub mod transient;

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use plotters::coord::Shift;
use plotters::prelude::*;

use crate::Vec3;
use crate::config::plan::Resolved;
use crate::model::controller::Mode;
use crate::model::rbf::Lattice;
use crate::model::weights::{Knowledge, WeightsError};
use crate::output::metrics::Summary;

/// Points kept per plotted series.
pub const MAX_POINTS: usize = 2000;

/// DejaVu Sans (Bitstream Vera licence, `assets/fonts/LICENSE-DejaVu`).
static FONT: &[u8] = include_bytes!("../../../assets/fonts/DejaVuSans.ttf");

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

/// CSV columns grouped by agent.
#[derive(Debug, Clone, Default)]
pub struct Columns {
    names: Vec<String>,
    by_agent: BTreeMap<u32, Vec<Vec<f64>>>,
}

impl Columns {
    /// Parses a shoal CSV (`t_s`, `agent`, numbers…).
    pub fn parse(text: &str, file: &Path) -> Result<Self, FigureError> {
        let bad = |why: String| FigureError::Parse {
            file: file.to_path_buf(),
            why,
        };
        let mut lines = text.lines();
        let header = lines.next().ok_or_else(|| bad("empty file".into()))?;
        let names: Vec<String> = header.split(',').map(str::to_string).collect();
        if names.len() < 2 || names[0] != "t_s" || names[1] != "agent" {
            return Err(bad(format!(
                "header {header:?} does not start with t_s,agent"
            )));
        }
        let mut by_agent: BTreeMap<u32, Vec<Vec<f64>>> = BTreeMap::new();
        for (i, line) in lines.enumerate() {
            let mut f = line.split(',');
            let mut values = Vec::with_capacity(names.len());
            for v in f.by_ref() {
                values.push(
                    v.parse::<f64>()
                        .map_err(|_| bad(format!("line {}: {v:?} is not a number", i + 2)))?,
                );
            }
            if values.len() != names.len() {
                // A run stopped mid-row leaves a partial last line: ignore only that one.
                if text.lines().count() == i + 2 {
                    break;
                }
                return Err(bad(format!(
                    "line {}: {} values for {} columns",
                    i + 2,
                    values.len(),
                    names.len()
                )));
            }
            let agent = values[1] as u32;
            let cols = by_agent
                .entry(agent)
                .or_insert_with(|| vec![Vec::new(); names.len()]);
            for (c, v) in cols.iter_mut().zip(values) {
                c.push(v);
            }
        }
        Ok(Self { names, by_agent })
    }

    /// Column `name` of agent `agent` (empty if absent).
    pub fn col(&self, agent: u32, name: &str) -> &[f64] {
        let Some(c) = self.names.iter().position(|n| n == name) else {
            return &[];
        };
        self.by_agent.get(&agent).map_or(&[], |cols| &cols[c])
    }

    /// The column names.
    pub fn names(&self) -> &[String] {
        &self.names
    }

    /// The agents present.
    pub fn agents(&self) -> Vec<u32> {
        self.by_agent.keys().copied().collect()
    }
}

/// A run directory, loaded.
#[derive(Debug, Clone)]
pub struct Run {
    /// The directory.
    pub dir: PathBuf,
    /// Its `resolved.toml`.
    pub resolved: Resolved,
    /// Its `summary.json`, if the run completed.
    pub summary: Option<Summary>,
    /// `telemetry.csv`.
    pub telemetry: Columns,
    /// `weights_sample.csv`, if present.
    pub weights_sample: Option<Columns>,
    /// `links.csv`, if present (a channel that is not ideal).
    pub links: Option<Columns>,
}

fn read(file: &Path) -> Result<String, FigureError> {
    std::fs::read_to_string(file).map_err(|source| FigureError::Read {
        file: file.to_path_buf(),
        source,
    })
}

impl Run {
    /// Loads `dir`: `resolved.toml` and `telemetry.csv` are required.
    pub fn load(dir: &Path) -> Result<Self, FigureError> {
        let not_a_run = |why: &str| FigureError::NotARun {
            dir: dir.to_path_buf(),
            why: why.into(),
        };
        if !dir.is_dir() {
            return Err(not_a_run("no such directory"));
        }
        for f in ["resolved.toml", "telemetry.csv"] {
            if !dir.join(f).is_file() {
                return Err(not_a_run(&format!("it has no {f}")));
            }
        }
        let (resolved, _) =
            Resolved::load(&dir.join("resolved.toml")).map_err(|e| FigureError::Parse {
                file: dir.join("resolved.toml"),
                why: e.to_string(),
            })?;
        let tfile = dir.join("telemetry.csv");
        let telemetry = Columns::parse(&read(&tfile)?, &tfile)?;
        if telemetry.agents().is_empty() {
            return Err(not_a_run("telemetry.csv holds no rows"));
        }
        let summary = match dir.join("summary.json") {
            f if f.is_file() => {
                Some(
                    serde_json::from_str(&read(&f)?).map_err(|e| FigureError::Parse {
                        file: f.clone(),
                        why: e.to_string(),
                    })?,
                )
            }
            _ => None,
        };
        let wfile = dir.join("weights_sample.csv");
        let weights_sample = match wfile.is_file() {
            true => Some(Columns::parse(&read(&wfile)?, &wfile)?),
            false => None,
        };
        let lfile = dir.join("links.csv");
        let links = match lfile.is_file() {
            true => Some(Columns::parse(&read(&lfile)?, &lfile)?),
            false => None,
        };
        Ok(Self {
            dir: dir.to_path_buf(),
            resolved,
            summary,
            telemetry,
            weights_sample,
            links,
        })
    }

    fn agents(&self) -> Vec<u32> {
        self.telemetry.agents()
    }
}

/// One line of a panel.
#[derive(Debug, Clone)]
pub struct Series {
    /// Legend entry (`None`: not in the legend).
    pub label: Option<String>,
    /// Colour.
    pub color: RGBColor,
    /// Dashed instead of solid.
    pub dashed: bool,
    /// Dots at the points instead of a line.
    pub marker: bool,
    /// (x, y) points.
    pub points: Vec<(f64, f64)>,
}

/// One chart.
#[derive(Debug, Clone)]
pub struct Panel {
    /// Title above the chart.
    pub title: String,
    /// x-axis label with unit.
    pub x_label: String,
    /// y-axis label with unit.
    pub y_label: String,
    /// Logarithmic y axis.
    pub log_y: bool,
    /// The lines.
    pub series: Vec<Series>,
    /// Vertical marker lines at these x.
    pub vlines: Vec<f64>,
}

/// A figure: panels in a grid.
#[derive(Debug, Clone)]
pub struct Figure {
    /// File stem.
    pub name: String,
    /// Overall title.
    pub title: String,
    /// The panels, row by row.
    pub panels: Vec<Panel>,
    /// Panels per row.
    pub cols: usize,
    /// Size of one panel in pixels.
    pub panel_px: (u32, u32),
}

/// Colour of agent i (i ≥ 1); the leader is black.
pub fn agent_color(i: u32) -> RGBColor {
    const C: [RGBColor; 10] = [
        RGBColor(31, 119, 180),
        RGBColor(255, 127, 14),
        RGBColor(44, 160, 44),
        RGBColor(214, 39, 40),
        RGBColor(148, 103, 189),
        RGBColor(140, 86, 75),
        RGBColor(227, 119, 194),
        RGBColor(127, 127, 127),
        RGBColor(188, 189, 34),
        RGBColor(23, 190, 207),
    ];
    C[(i as usize + 9) % C.len()]
}

/// At most [`MAX_POINTS`] points of (x, y), keeping each bucket's min and max of y.
pub fn decimate(x: &[f64], y: &[f64]) -> Vec<(f64, f64)> {
    let n = x.len().min(y.len());
    if n <= MAX_POINTS {
        return x.iter().copied().zip(y.iter().copied()).take(n).collect();
    }
    let buckets = MAX_POINTS / 2;
    let mut out = Vec::with_capacity(MAX_POINTS);
    for b in 0..buckets {
        let (lo, hi) = (
            b * n / buckets,
            ((b + 1) * n / buckets).max(b * n / buckets + 1),
        );
        let (mut imin, mut imax) = (lo, lo);
        for i in lo..hi {
            if y[i] < y[imin] {
                imin = i;
            }
            if y[i] > y[imax] {
                imax = i;
            }
        }
        let (a, c) = if imin <= imax {
            (imin, imax)
        } else {
            (imax, imin)
        };
        out.push((x[a], y[a]));
        if c != a {
            out.push((x[c], y[c]));
        }
    }
    out
}

/// At most [`MAX_POINTS`] points of a path in the plane, evenly spaced in time.
pub fn decimate_path(x: &[f64], y: &[f64]) -> Vec<(f64, f64)> {
    let n = x.len().min(y.len());
    let stride = n.div_ceil(MAX_POINTS).max(1);
    let mut out: Vec<(f64, f64)> = (0..n).step_by(stride).map(|i| (x[i], y[i])).collect();
    if n > 0 && !(n - 1).is_multiple_of(stride) {
        out.push((x[n - 1], y[n - 1]));
    }
    out
}

fn line(label: Option<String>, color: RGBColor, dashed: bool, x: &[f64], y: &[f64]) -> Series {
    Series {
        label,
        color,
        dashed,
        marker: false,
        points: decimate(x, y),
    }
}

fn panel(title: &str, y_label: &str, series: Vec<Series>) -> Panel {
    Panel {
        title: title.into(),
        x_label: "t (s)".into(),
        y_label: y_label.into(),
        log_y: false,
        series,
        vlines: Vec::new(),
    }
}

fn time_figure(name: &str, title: &str, panels: Vec<Panel>) -> Figure {
    Figure {
        name: name.into(),
        title: title.into(),
        panels,
        cols: 1,
        panel_px: (1100, 330),
    }
}

/// Figs. 4 and 5: the whole run (left) and the transient (right), row by row.
fn transient_figure(name: &str, title: &str, panels: Vec<Panel>) -> Figure {
    Figure {
        name: name.into(),
        title: title.into(),
        panels,
        cols: 2,
        panel_px: (800, 330),
    }
}

/// A row of Figs. 4 and 5: `series(end, legend)` over the whole run (left, with the legend)
/// and up to the end of the transient `window` (right).
fn whole_and_transient(
    panels: &mut Vec<Panel>,
    title: &str,
    (sym, unit): (&str, &str),
    window: &transient::Window,
    series: impl Fn(f64, bool) -> Vec<Series>,
) {
    panels.push(panel(title, unit, series(f64::INFINITY, true)));
    panels.push(panel(
        &format!("{sym}, {}", window.title()),
        unit,
        series(window.end, false),
    ));
}

const DEG: f64 = 180.0 / std::f64::consts::PI;

fn scaled(v: &[f64], s: f64) -> Vec<f64> {
    v.iter().map(|x| x * s).collect()
}

/// Figs. 4–9 and the tracking-error figure for `run`, Figs. 8 and 9 for agent `agent`.
pub fn paper_figures(run: &Run, agent: u32) -> Result<Vec<Figure>, FigureError> {
    let agents = run.agents();
    if !agents.contains(&agent) {
        return Err(FigureError::Usage(format!(
            "--agent {agent} is not an agent of {} (agents: {agents:?})",
            run.dir.display()
        )));
    }
    let v = View::new(run);
    let mut figs = vec![v.estimator(), v.tracking(), v.formation(), v.weights_norm()];
    figs.extend(v.weights(agent));
    // Fig. 9: function approximation over the last part of the run.
    figs.push(approximation(run, agent)?);
    // Tracking error, log scale, restarts marked.
    figs.push(tracking_error_figure(
        "tracking_error",
        "Tracking error ‖(x, y) − (x₀, y₀) − d‖ on a log scale; restarts as vertical dashed lines",
        &[(run, false)],
    ));
    if let Some(l) = &run.links {
        figs.push(links_figure(l));
    }
    Ok(figs)
}

/// A component of Figs. 4 and 5: its symbol, unit, scale and the columns of the estimate,
/// the leader and the agent.
type Axis = (
    &'static str,
    &'static str,
    f64,
    &'static str,
    &'static str,
    &'static str,
);

/// The components x, y, ψ of Figs. 4 and 5.
const AXES: [Axis; 3] = [
    ("x", "x (m)", 1.0, "est_x_m", "leader_x_m", "x_m"),
    ("y", "y (m)", 1.0, "est_y_m", "leader_y_m", "y_m"),
    (
        "ψ",
        "ψ (deg)",
        DEG,
        "est_psi_rad",
        "leader_psi_rad",
        "psi_rad",
    ),
];

/// A run as the paper's figures read it: its telemetry by agent, the first agent's time
/// (which the leader's columns share), the agents' offsets.
struct View<'a> {
    run: &'a Run,
    t: &'a Columns,
    agents: Vec<u32>,
    first: u32,
}

impl<'a> View<'a> {
    fn new(run: &'a Run) -> Self {
        let agents = run.agents();
        Self {
            run,
            t: &run.telemetry,
            first: agents[0],
            agents,
        }
    }

    fn time(&self, i: u32) -> &'a [f64] {
        self.t.col(i, "t_s")
    }

    fn offset(&self, i: u32) -> [f64; 3] {
        self.run
            .resolved
            .scenario
            .vehicle(i)
            .map_or([0.0; 3], |v| v.offset)
    }

    /// The rows of agent i up to time `end`.
    fn upto(&self, i: u32, end: f64) -> usize {
        self.time(i).partition_point(|&s| s <= end)
    }

    /// The transient window of every agent's `signal` column against the leader's, per
    /// component (plus the agent's offset dᵢ when `offsets`).
    fn window(&self, signal: fn(&Axis) -> &'static str, offsets: bool) -> transient::Window {
        let t = self.t;
        let deviations: Vec<transient::Deviation> = AXES
            .iter()
            .enumerate()
            .flat_map(|(c, axis)| {
                let (own, lead) = (signal(axis), axis.4);
                let tolerance = transient::tolerance_of(t.col(self.first, lead));
                self.agents.iter().map(move |&i| {
                    let d = if offsets { self.offset(i)[c] } else { 0.0 };
                    transient::Deviation {
                        t: self.time(i),
                        error: t
                            .col(i, own)
                            .iter()
                            .zip(t.col(i, lead))
                            .map(|(a, b)| a - (b + d))
                            .collect(),
                        tolerance,
                    }
                })
            })
            .collect();
        transient::window(self.time(self.first), &deviations)
    }

    /// Fig. 4: the cooperative estimator; the transient of x̂ᵢ − x₀, ŷᵢ − y₀, ψ̂ᵢ − ψ₀.
    fn estimator(&self) -> Figure {
        let (t, first) = (self.t, self.first);
        let window = self.window(|a| a.3, false);
        let mut panels = Vec::new();
        for (sym, unit, k, est, lead, _) in AXES {
            let series = |end: f64, legend: bool| {
                let mut series: Vec<Series> = self
                    .agents
                    .iter()
                    .map(|&i| {
                        let n = self.upto(i, end);
                        line(
                            legend.then(|| format!("agent {i}")),
                            agent_color(i),
                            false,
                            &self.time(i)[..n],
                            &scaled(&t.col(i, est)[..n], k),
                        )
                    })
                    .collect();
                let n = self.upto(first, end);
                series.push(line(
                    legend.then(|| "leader".into()),
                    BLACK,
                    true,
                    &self.time(first)[..n],
                    &scaled(&t.col(first, lead)[..n], k),
                ));
                series
            };
            whole_and_transient(
                &mut panels,
                &format!("every agent's estimate of the leader's {sym}₀, and {sym}₀ (dashed)"),
                (sym, unit),
                &window,
                series,
            );
        }
        transient_figure(
            "estimator",
            "Cooperative estimator (Fig. 4); right: its transient",
            panels,
        )
    }

    /// Fig. 5: tracking of η₀ + dᵢ; the transient of ηᵢ − (η₀ + dᵢ).
    fn tracking(&self) -> Figure {
        let t = self.t;
        let window = self.window(|a| a.5, true);
        let mut panels = Vec::new();
        for (c, (sym, unit, k, _, lead, own)) in AXES.into_iter().enumerate() {
            let series = |end: f64, legend: bool| {
                let mut series = Vec::new();
                for &i in &self.agents {
                    let n = self.upto(i, end);
                    series.push(line(
                        legend.then(|| format!("agent {i}")),
                        agent_color(i),
                        false,
                        &self.time(i)[..n],
                        &scaled(&t.col(i, own)[..n], k),
                    ));
                    let d = self.offset(i)[c];
                    let reference: Vec<f64> =
                        t.col(i, lead)[..n].iter().map(|v| (v + d) * k).collect();
                    series.push(line(
                        None,
                        agent_color(i),
                        true,
                        &self.time(i)[..n],
                        &reference,
                    ));
                }
                series
            };
            whole_and_transient(
                &mut panels,
                &format!("{sym}ᵢ (solid) and its reference {sym}₀ + dᵢ (dashed)"),
                (sym, unit),
                &window,
                series,
            );
        }
        transient_figure(
            "tracking",
            "Formation tracking (Fig. 5); right: its transient",
            panels,
        )
    }

    /// Fig. 6: the formation in the plane: the paths, and at five instants spokes from the
    /// leader to every vehicle, and dots.
    fn formation(&self) -> Figure {
        let (t, first) = (self.t, self.first);
        let path = |label: String, color: RGBColor, x: &[f64], y: &[f64]| Series {
            label: Some(label),
            color,
            dashed: false,
            marker: false,
            points: decimate_path(x, y),
        };
        let mut series = Vec::new();
        for &i in &self.agents {
            series.push(path(
                format!("agent {i}"),
                agent_color(i),
                t.col(i, "x_m"),
                t.col(i, "y_m"),
            ));
        }
        series.push(path(
            "leader".into(),
            BLACK,
            t.col(first, "leader_x_m"),
            t.col(first, "leader_y_m"),
        ));
        let rows = self.time(first).len();
        for frac in [0.0, 0.25, 0.5, 0.75, 1.0] {
            let r = ((rows - 1) as f64 * frac) as usize;
            let at = |i: u32, c: &str| t.col(i, c).get(r).copied();
            let (Some(lx), Some(ly)) = (at(first, "leader_x_m"), at(first, "leader_y_m")) else {
                continue;
            };
            for &i in &self.agents {
                let (Some(x), Some(y)) = (at(i, "x_m"), at(i, "y_m")) else {
                    continue;
                };
                series.push(Series {
                    label: None,
                    color: RGBColor(110, 110, 110),
                    dashed: false,
                    marker: false,
                    points: vec![(lx, ly), (x, y)],
                });
                series.push(Series {
                    label: None,
                    color: agent_color(i),
                    dashed: false,
                    marker: true,
                    points: vec![(x, y)],
                });
            }
            series.push(Series {
                label: None,
                color: BLACK,
                dashed: false,
                marker: true,
                points: vec![(lx, ly)],
            });
        }
        Figure {
            name: "formation".into(),
            title: "Formation in the plane (Fig. 6): paths, the leader's (black), the formation at 0, ¼, ½, ¾, end"
                .into(),
            panels: vec![Panel {
                title: "paths".into(),
                x_label: "x (m)".into(),
                y_label: "y (m)".into(),
                log_y: false,
                series,
                vlines: Vec::new(),
            }],
            cols: 1,
            panel_px: (1100, 1000),
        }
    }

    /// Fig. 7: Σ|Ŵₖ|.
    fn weights_norm(&self) -> Figure {
        let panels = (1..=3)
            .map(|k| {
                let series = self
                    .agents
                    .iter()
                    .map(|&i| {
                        line(
                            Some(format!("agent {i}")),
                            agent_color(i),
                            false,
                            self.time(i),
                            self.t.col(i, &format!("w_abs_sum_{k}")),
                        )
                    })
                    .collect();
                panel(&format!("Σ|Ŵ{k}|"), "Σ|W| (1)", series)
            })
            .collect();
        time_figure(
            "weights_norm",
            "Convergence of the weights: Σ|Ŵₖ| (Fig. 7)",
            panels,
        )
    }

    /// Fig. 8: individual weights of one agent (with `weights_sample.csv`).
    fn weights(&self, agent: u32) -> Option<Figure> {
        let w = self.run.weights_sample.as_ref()?;
        let names = w.names();
        let tw = w.col(agent, "t_s");
        let panels = (1..=3)
            .map(|k| {
                let prefix = format!("w{k}_n");
                let series = names
                    .iter()
                    .filter(|n| n.starts_with(&prefix))
                    .enumerate()
                    .map(|(m, n)| {
                        line(
                            Some(format!("neuron {}", &n[prefix.len()..])),
                            agent_color(m as u32 + 1),
                            false,
                            tw,
                            w.col(agent, n),
                        )
                    })
                    .collect();
                panel(
                    &format!("Ŵ{k} of agent {agent} at the eight neurons around Z = 0"),
                    "weight (1)",
                    series,
                )
            })
            .collect();
        Some(time_figure(
            &format!("weights_agent{agent}"),
            &format!("Weight trajectories of agent {agent} (Fig. 8)"),
            panels,
        ))
    }
}

/// The `links` figure from `links.csv`: one panel per receiving agent, a line per
/// in-neighbour j (the age of the estimate held from j; gaps while none had arrived), a dot
/// where a message from j was lost.
fn links_figure(l: &Columns) -> Figure {
    let mut panels = Vec::new();
    for i in l.agents() {
        let (t, from, age, lost) = (
            l.col(i, "t_s"),
            l.col(i, "from"),
            l.col(i, "age_s"),
            l.col(i, "lost"),
        );
        let mut senders: Vec<u32> = from.iter().map(|&j| j as u32).collect();
        senders.sort_unstable();
        senders.dedup();
        let mut series = Vec::new();
        for &j in &senders {
            let rows: Vec<usize> = (0..t.len()).filter(|&r| from[r] as u32 == j).collect();
            let (mut x, mut y) = (Vec::new(), Vec::new());
            let mut dots = Vec::new();
            let mut before = 0.0;
            for &r in &rows {
                if age[r].is_finite() {
                    x.push(t[r]);
                    y.push(age[r]);
                }
                if lost[r] > before {
                    dots.push((t[r], if age[r].is_finite() { age[r] } else { 0.0 }));
                }
                before = lost[r];
            }
            let (name, color) = if j == 0 {
                ("leader".to_string(), RGBColor(0, 0, 0))
            } else {
                (format!("agent {j}"), agent_color(j))
            };
            series.push(line(Some(format!("from {name}")), color, false, &x, &y));
            if !dots.is_empty() {
                let (dx, dy): (Vec<f64>, Vec<f64>) = dots.into_iter().unzip();
                series.push(Series {
                    label: None,
                    color,
                    dashed: false,
                    marker: true,
                    points: decimate(&dx, &dy),
                });
            }
        }
        panels.push(panel(
            &format!(
                "agent {i}: age of the freshest estimate from each in-neighbour (dots: losses)"
            ),
            "age (s)",
            series,
        ));
    }
    time_figure(
        "links",
        "Age of what each agent holds of its in-neighbours over the acoustic channel",
        panels,
    )
}

/// Fig. 9 for agent `agent`: the last 10 % of the run, at most 10 s.
fn approximation(run: &Run, agent: u32) -> Result<Figure, FigureError> {
    let t = &run.telemetry;
    let time = t.col(agent, "t_s");
    let end = time.last().copied().unwrap_or(0.0);
    let from = end - (0.1 * end).min(10.0);
    let first = time.iter().position(|&x| x >= from).unwrap_or(0);
    let s = &run.resolved.scenario;
    let spec = s.lattice;
    let restarted = run
        .summary
        .as_ref()
        .is_some_and(|x| x.restarts.iter().any(|r| r.agent == agent));
    // W̄ᵀS along the run: learning runs have W̄ in weights/; in recall the network output is
    // W̄ᵀS already.
    let wbar = match run.resolved.mode {
        Mode::Learn if !restarted && run.dir.join("weights").is_dir() => {
            Some(Knowledge::load(&run.dir.join("weights"), agent, &spec)?)
        }
        _ => None,
    };
    let lattice = Lattice::new(spec);
    let mut act = lattice.activation();
    let (u, v, r) = (
        t.col(agent, "u_m_s"),
        t.col(agent, "v_m_s"),
        t.col(agent, "r_rad_s"),
    );
    let units = ["N", "N", "N m"];
    let mut panels = Vec::new();
    for k in 1..=3usize {
        let x = &time[first..];
        let f = &t.col(agent, &format!("f_{k}"))[first..];
        let nn = &t.col(agent, &format!("nn_{k}"))[first..];
        let mut series = vec![line(Some(format!("f{k}(Z), true")), BLACK, false, x, f)];
        match (&wbar, run.resolved.mode) {
            (Some(kn), _) => {
                series.push(line(
                    Some(format!("Ŵ{k}ᵀS(Z), online")),
                    agent_color(1),
                    false,
                    x,
                    nn,
                ));
                let n = lattice.neurons();
                let w = &kn.weights[(k - 1) * n..k * n];
                let y: Vec<f64> = (first..time.len())
                    .map(|i| {
                        lattice.activate(&Vec3::new(u[i], v[i], r[i]), &mut act);
                        act.dot(w)
                    })
                    .collect();
                series.push(line(
                    Some(format!("W-bar{k}ᵀS(Z), stored")),
                    agent_color(4),
                    true,
                    x,
                    &y,
                ));
            }
            (None, Mode::Learn) => series.push(line(
                Some(format!("Ŵ{k}ᵀS(Z), online")),
                agent_color(1),
                false,
                x,
                nn,
            )),
            (None, Mode::Recall) => series.push(line(
                Some(format!("W-bar{k}ᵀS(Z), recalled")),
                agent_color(4),
                true,
                x,
                nn,
            )),
        }
        panels.push(panel(
            &format!("output {k}"),
            &format!("f{k} ({})", units[k - 1]),
            series,
        ));
    }
    Ok(time_figure(
        &format!("approximation_agent{agent}"),
        &format!("Function approximation, agent {agent}, t ≥ {from:.1} s (Fig. 9)"),
        panels,
    ))
}

/// Tracking error on a log scale for one run (one panel, every agent) or several
/// (`(run, dashed)`, a panel per agent), with every run's restarts as vertical lines.
fn tracking_error_figure(name: &str, title: &str, runs: &[(&Run, bool)]) -> Figure {
    let agents = runs[0].0.agents();
    let error = |run: &Run, i: u32| -> Vec<f64> {
        let e = run.telemetry.col(i, "tracking_error_m");
        e.iter().map(|v| v.max(1e-6)).collect()
    };
    let restarts = |run: &Run| -> Vec<f64> {
        run.summary
            .as_ref()
            .map_or(Vec::new(), |s| s.restarts.iter().map(|r| r.t_s).collect())
    };
    let panel = |title: String, series: Vec<Series>, vlines: Vec<f64>| Panel {
        title,
        x_label: "t (s)".into(),
        y_label: "error (m)".into(),
        log_y: true,
        series,
        vlines,
    };
    if let [(run, _)] = runs {
        let series = agents
            .iter()
            .map(|&i| {
                line(
                    Some(format!("agent {i}")),
                    agent_color(i),
                    false,
                    run.telemetry.col(i, "t_s"),
                    &error(run, i),
                )
            })
            .collect();
        return Figure {
            name: name.into(),
            title: title.into(),
            panels: vec![panel("every agent".into(), series, restarts(run))],
            cols: 1,
            panel_px: (1100, 500),
        };
    }
    let panels = agents
        .iter()
        .map(|&i| {
            let series = runs
                .iter()
                .map(|(run, dashed)| {
                    let label = format!("agent {i}, {}", run.resolved.mode.as_str());
                    line(
                        Some(label),
                        if *dashed { BLACK } else { agent_color(i) },
                        *dashed,
                        run.telemetry.col(i, "t_s"),
                        &error(run, i),
                    )
                })
                .collect();
            let vlines = runs.iter().flat_map(|(r, _)| restarts(r)).collect();
            panel(format!("agent {i}"), series, vlines)
        })
        .collect();
    Figure {
        name: name.into(),
        title: title.into(),
        panels,
        cols: if agents.len() > 6 { 2 } else { 1 },
        panel_px: (1100, 260),
    }
}

/// Fig. 10: the tracking errors of a learning and a recall run, overlaid per agent.
pub fn compare_figure(learn: &Run, recall: &Run) -> Figure {
    tracking_error_figure(
        "compare_tracking_error",
        &format!(
            "Learning ({}, colour) vs recall ({}, black dashed): tracking error (Fig. 10)",
            learn.dir.display(),
            recall.dir.display()
        ),
        &[(learn, false), (recall, true)],
    )
}

pub(crate) fn install_font() {
    static ONCE: std::sync::Once = std::sync::Once::new();
    ONCE.call_once(|| {
        plotters::style::register_font("sans-serif", FontStyle::Normal, FONT)
            .unwrap_or_else(|_| panic!("the bundled font is a valid TrueType font"));
    });
}

fn bounds(p: &Panel) -> ((f64, f64), (f64, f64)) {
    let (mut x0, mut x1, mut y0, mut y1) = (
        f64::INFINITY,
        f64::NEG_INFINITY,
        f64::INFINITY,
        f64::NEG_INFINITY,
    );
    for s in &p.series {
        for &(x, y) in &s.points {
            if x.is_finite() && y.is_finite() && (!p.log_y || y > 0.0) {
                x0 = x0.min(x);
                x1 = x1.max(x);
                y0 = y0.min(y);
                y1 = y1.max(y);
            }
        }
    }
    if !x0.is_finite() {
        return ((0.0, 1.0), if p.log_y { (1e-3, 1.0) } else { (0.0, 1.0) });
    }
    if x1 <= x0 {
        x1 = x0 + 1.0;
    }
    if p.log_y {
        ((x0, x1), (y0 / 1.5, (y1 * 1.5).max(y0 * 10.0)))
    } else {
        let pad = ((y1 - y0) * 0.05).max(1e-9 * y1.abs().max(1.0));
        ((x0, x1), (y0 - pad, y1 + pad))
    }
}

/// An axis tick: plain for moderate values, else scientific.
pub(crate) fn tick(v: f64) -> String {
    let a = v.abs();
    if v == 0.0 {
        "0".into()
    } else if !(1e-3..1e5).contains(&a) {
        format!("{v:.1e}")
    } else {
        let s = format!("{v:.3}");
        s.trim_end_matches('0').trim_end_matches('.').to_string()
    }
}

macro_rules! draw_panel {
    ($area:expr, $p:expr, $xr:expr, $yr:expr, $ylo:expr, $yhi:expr) => {{
        let mut chart = ChartBuilder::on($area)
            .caption(&$p.title, ("sans-serif", 18))
            .margin(8)
            .x_label_area_size(40)
            .y_label_area_size(80)
            .build_cartesian_2d($xr, $yr)
            .map_err(|e| e.to_string())?;
        chart
            .configure_mesh()
            .x_label_formatter(&|v| tick(*v))
            .y_label_formatter(&|v| tick(*v))
            .x_desc($p.x_label.as_str())
            .y_desc($p.y_label.as_str())
            .label_style(("sans-serif", 14))
            .axis_desc_style(("sans-serif", 15))
            .light_line_style(RGBColor(235, 235, 235))
            .draw()
            .map_err(|e| e.to_string())?;
        let mut labelled = false;
        for s in &$p.series {
            // Dense series are drawn 1 px wide: the bitmap backend's wide-line rasteriser
            // draws spikes on steep short segments (the SVG is unaffected).
            let width = if s.points.len() > 200 { 1 } else { 2 };
            let style = ShapeStyle::from(&s.color).stroke_width(width);
            let drawn = if s.marker {
                chart.draw_series(
                    s.points
                        .iter()
                        .map(|&p| Circle::new(p, 4, ShapeStyle::from(&s.color).filled())),
                )
            } else if s.dashed {
                chart.draw_series(DashedLineSeries::new(s.points.iter().copied(), 8, 5, style))
            } else {
                chart.draw_series(LineSeries::new(s.points.iter().copied(), style))
            }
            .map_err(|e| e.to_string())?;
            if let Some(l) = &s.label {
                labelled = true;
                let c = s.color;
                // A dashed series shows a gap in its legend line.
                let (a, b) = if s.dashed { (7, 13) } else { (10, 10) };
                drawn.label(l.as_str()).legend(move |(x, y)| {
                    EmptyElement::at((x, y))
                        + PathElement::new(vec![(0, 0), (a, 0)], c.stroke_width(2))
                        + PathElement::new(vec![(b, 0), (20, 0)], c.stroke_width(2))
                });
            }
        }
        for &x in &$p.vlines {
            chart
                .draw_series(DashedLineSeries::new(
                    [(x, $ylo), (x, $yhi)],
                    4,
                    4,
                    ShapeStyle::from(&RGBColor(120, 120, 120)).stroke_width(1),
                ))
                .map_err(|e| e.to_string())?;
        }
        if labelled {
            chart
                .configure_series_labels()
                .background_style(WHITE.mix(0.85))
                .border_style(RGBColor(160, 160, 160))
                .label_font(("sans-serif", 13))
                .position(SeriesLabelPosition::UpperRight)
                .draw()
                .map_err(|e| e.to_string())?;
        }
    }};
}

fn draw<DB: DrawingBackend>(root: DrawingArea<DB, Shift>, fig: &Figure) -> Result<(), String>
where
    DB::ErrorType: 'static,
{
    root.fill(&WHITE).map_err(|e| e.to_string())?;
    let root = root
        .titled(&fig.title, ("sans-serif", 22))
        .map_err(|e| e.to_string())?;
    let rows = fig.panels.len().div_ceil(fig.cols);
    let areas = root.split_evenly((rows, fig.cols));
    for (p, area) in fig.panels.iter().zip(&areas) {
        let ((x0, x1), (y0, y1)) = bounds(p);
        if p.log_y {
            draw_panel!(area, p, x0..x1, (y0..y1).log_scale(), y0, y1);
        } else {
            draw_panel!(area, p, x0..x1, y0..y1, y0, y1);
        }
    }
    root.present().map_err(|e| e.to_string())
}

/// A figure that draws itself on any plotters backend: a [`Figure`] of the paper's, or a
/// sweep's ([`crate::sweep::figures`]). [`render_files`] makes its PNG and SVG.
pub trait Drawable {
    /// Draws on `root` (the whole canvas).
    fn draw_on<DB: DrawingBackend>(&self, root: DrawingArea<DB, Shift>) -> Result<(), String>
    where
        DB::ErrorType: 'static;
}

impl Drawable for Figure {
    fn draw_on<DB: DrawingBackend>(&self, root: DrawingArea<DB, Shift>) -> Result<(), String>
    where
        DB::ErrorType: 'static,
    {
        draw(root, self)
    }
}

/// Draws `fig` as `dir/<name>.png` and `dir/<name>.svg`.
pub fn render(fig: &Figure, dir: &Path) -> Result<[PathBuf; 2], FigureError> {
    let rows = fig.panels.len().div_ceil(fig.cols) as u32;
    let size = (fig.panel_px.0 * fig.cols as u32, fig.panel_px.1 * rows + 40);
    render_files(fig, &fig.name, size, dir)
}

/// Draws `what` at `size` pixels as `dir/<name>.png` (drawn in memory, encoded by the `png`
/// crate) and `dir/<name>.svg`, with the bundled font; makes `dir`.
pub fn render_files(
    what: &impl Drawable,
    name: &str,
    size: (u32, u32),
    dir: &Path,
) -> Result<[PathBuf; 2], FigureError> {
    install_font();
    std::fs::create_dir_all(dir).map_err(|source| FigureError::Read {
        file: dir.to_path_buf(),
        source,
    })?;
    let png = dir.join(format!("{name}.png"));
    let svg = dir.join(format!("{name}.svg"));
    let err = |file: &Path| {
        let file = file.to_path_buf();
        move |why: String| FigureError::Draw { file, why }
    };
    let mut rgb = vec![255u8; size.0 as usize * size.1 as usize * 3];
    what.draw_on(BitMapBackend::with_buffer(&mut rgb, size).into_drawing_area())
        .map_err(err(&png))?;
    write_png(&png, size, &rgb).map_err(err(&png))?;
    what.draw_on(SVGBackend::new(&svg, size).into_drawing_area())
        .map_err(err(&svg))?;
    Ok([png, svg])
}

/// `rgb` (8-bit RGB, row-major, `size` pixels) as a PNG file.
fn write_png(file: &Path, size: (u32, u32), rgb: &[u8]) -> Result<(), String> {
    let f = std::fs::File::create(file).map_err(|e| e.to_string())?;
    let mut e = png::Encoder::new(std::io::BufWriter::new(f), size.0, size.1);
    e.set_color(png::ColorType::Rgb);
    e.set_depth(png::BitDepth::Eight);
    e.set_adaptive_filter(png::AdaptiveFilterType::Adaptive);
    let mut w = e.write_header().map_err(|e| e.to_string())?;
    w.write_image_data(rgb).map_err(|e| e.to_string())?;
    w.finish().map_err(|e| e.to_string())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn decimation_keeps_every_extreme() {
        let x: Vec<f64> = (0..100_000).map(f64::from).collect();
        let mut y: Vec<f64> = x.iter().map(|t| libm::sin(t * 1e-3)).collect();
        y[31_337] = 50.0;
        y[77_777] = -40.0;
        let d = decimate(&x, &y);
        assert!(d.len() <= MAX_POINTS);
        assert!(d.contains(&(31_337.0, 50.0)) && d.contains(&(77_777.0, -40.0)));
        assert!(d.windows(2).all(|w| w[0].0 < w[1].0), "in time order");
        let p = decimate_path(&x, &y);
        assert!(p.len() <= MAX_POINTS + 1 && p.last() == Some(&(99_999.0, y[99_999])));
        assert_eq!(decimate(&x[..10], &y[..10]).len(), 10);
    }

    #[test]
    fn csv_errors_name_the_file_and_line() {
        let f = Path::new("run/telemetry.csv");
        let c = Columns::parse("t_s,agent,x\n0,1,2\n0,2,3\n0.1,1,4\n", f).unwrap();
        assert_eq!(c.agents(), vec![1, 2]);
        assert_eq!(c.col(1, "x"), &[2.0, 4.0]);
        assert!(c.col(1, "nope").is_empty());
        let e = Columns::parse("t_s,agent,x\n0,1,oops\n", f)
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("run/telemetry.csv") && e.contains("line 2"),
            "{e}"
        );
        let e = Columns::parse("a,b\n", f).unwrap_err().to_string();
        assert!(e.contains("t_s,agent"), "{e}");
        // A run stopped mid-row: the partial last line is ignored, a partial earlier one is not.
        assert_eq!(
            Columns::parse("t_s,agent,x\n0,1,2\n0.1,1", f)
                .unwrap()
                .col(1, "x"),
            &[2.0]
        );
        assert!(Columns::parse("t_s,agent,x\n0,1\n0.1,1,2\n", f).is_err());
    }
}
