//! The benchmark report (issue 34, `sweeps/benchmark.toml`, `docs/benchmark.md`): a sweep
//! file's `[benchmark]` table makes the sweep write, beside `report.md`, one document with a
//! table per value of one axis (`tables`, e.g. the scenario's `label`) and in it a row per
//! combination of others (`rows`, e.g. `controller.kind` and `mode`):
//!
//! ```toml
//! [benchmark]
//! tables = "label"                      # optional, an axis: one table (and figure) per value
//! rows = ["controller.kind", "mode"]    # axes: a row per combination, in order of appearance
//! intro = "benchmark-intro.md"          # optional: Markdown put first (relative to the file)
//! file = "../docs/benchmark.md"         # optional: also written here, once every run is done
//! tuned = true                          # optional: name each table's tuned row (below)
//! ```
//!
//! Without `tables` there is one table, named after the sweep. With `tuned` each table names
//! its **tuned** row: the lowest mean IAE among the rows whose every run completed (the
//! fair-tuning rule of `docs/benchmark.md`, whose tuning sweeps give every vehicle the same
//! thrusters).
//!
//! Each cell is the mean over the row's completed runs (its seeds) ± the half-width of the
//! 95 % confidence interval of that mean, t₀.₉₇₅,ₙ₋₁·s/√n (Student's t, s the sample
//! standard deviation; [`t975`]); values that are not finite (a run that never settled) are
//! counted beside it and left out. Each table's figure is the fleet's mean tracking error
//! over time ([`crate::output::metrics::ErrorSeries`]), per row the median over the seeds and
//! the band from their 10th to 90th percentile. The document goes to `DIR/benchmark.md`
//! (figures in `DIR/benchmark/`) and, with `file`, to that file (figures in the folder of its
//! stem beside it), written atomically.

use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use plotters::prelude::*;

use super::error::SweepError;
use super::figures::{Labels, Scale, panel_chart, range, stem};
use super::rows::{Table, cell, sig, tables};
pub use super::rows::{mean_ci, t975};
use super::spec::{BenchmarkSpec, Sweep};
use super::table::{RunResult, Status};
use crate::model::weights::write_atomic;
use crate::output::figures::FigureError;
use crate::output::figures::chart::agent_color;
use crate::output::figures::draw::{Drawable, draw_legend};
use crate::output::figures::image::render_files;

/// A KPI column of the tables: its header and how it is read from a run.
struct Column {
    header: &'static str,
    value: fn(&super::table::Kpi) -> f64,
    /// Shown as "–" when it is 0 in every run (a KPI only some laws have).
    only_some: bool,
}

const COLUMNS: [Column; 11] = [
    Column {
        header: "IAE (m·s)",
        value: |k| k.iae_m_s_mean,
        only_some: false,
    },
    Column {
        header: "ITAE (m·s²)",
        value: |k| k.itae_m_s2_mean,
        only_some: false,
    },
    Column {
        header: "∫‖τ‖² dt (N²·s)",
        value: |k| k.effort_n2_s_mean,
        only_some: false,
    },
    Column {
        header: "peak τ_u (N)",
        value: |k| k.tau_peak[0],
        only_some: false,
    },
    Column {
        header: "peak τ_v (N)",
        value: |k| k.tau_peak[1],
        only_some: false,
    },
    Column {
        header: "peak τ_r (N·m)",
        value: |k| k.tau_peak[2],
        only_some: false,
    },
    Column {
        header: "settling (s)",
        value: |k| k.convergence_s_mean,
        only_some: false,
    },
    Column {
        header: "settled RMS (m)",
        value: |k| k.settled_rms_m_max,
        only_some: false,
    },
    Column {
        header: "RMS, last 20 % (m)",
        value: |k| k.tracking_rms_m_mean,
        only_some: false,
    },
    Column {
        header: "observer error",
        value: |k| k.observer_error_final_mean,
        only_some: false,
    },
    Column {
        header: "QP solve, median (ms)",
        value: |k| k.solve_time_median_s_max * 1e3,
        only_some: true,
    },
];

/// Writes the benchmark document of `outcomes` into `out` (and to the spec's `file` when no
/// run is `missing`); returns the files written.
pub fn write(
    sweep: &Sweep,
    spec: &BenchmarkSpec,
    out: &Path,
    outcomes: &[RunResult],
    missing: &[usize],
) -> Result<Vec<PathBuf>, SweepError> {
    let dir = sweep.file.parent().unwrap_or(Path::new(""));
    let intro = match &spec.intro {
        Some(i) => {
            let path = dir.join(i);
            std::fs::read_to_string(&path).map_err(|source| SweepError::Read {
                file: path.display().to_string(),
                source,
            })?
        }
        None => String::new(),
    };
    let mut files = Vec::new();
    let mut targets = vec![out.join("benchmark.md")];
    if let Some(f) = &spec.file
        && missing.is_empty()
    {
        targets.push(dir.join(f));
    }
    let tables = tables(sweep, spec, outcomes);
    for md in targets {
        let stem_dir = md.with_extension("");
        let folder = stem_dir
            .file_name()
            .map_or("benchmark".into(), |s| s.to_string_lossy().into_owned());
        let mut doc = intro.clone();
        if !doc.is_empty() && !doc.ends_with("\n\n") {
            doc.push('\n');
        }
        document(&mut doc, sweep, spec, &tables, missing, &folder);
        for t in &tables {
            let drawn = match &spec.least {
                Some(least) => {
                    let figure = super::least::LeastFigure::of(sweep, least, t);
                    render_files(&figure, &stem(&t.name), figure.size_px(), &stem_dir)
                }
                None => render_files(&ErrorFigure::of(t), &stem(&t.name), (1100, 620), &stem_dir),
            };
            files.extend(drawn.map_err(|e| figure_error(e, &stem_dir))?);
        }
        write_atomic(&md, doc.as_bytes()).map_err(|source| SweepError::Output {
            file: md.clone(),
            source,
        })?;
        files.push(md);
    }
    Ok(files)
}

fn figure_error(e: FigureError, dir: &Path) -> SweepError {
    SweepError::Output {
        file: dir.to_path_buf(),
        source: std::io::Error::other(e.to_string()),
    }
}

/// The document after the intro: per table the KPIs and the figure.
fn document(
    doc: &mut String,
    sweep: &Sweep,
    spec: &BenchmarkSpec,
    tables: &[Table],
    missing: &[usize],
    folder: &str,
) {
    let _ = writeln!(
        doc,
        "<!-- Written by `supervisor sweep {}`: edit the sweep file or its intro, not this. -->\n",
        sweep.file.display()
    );
    if !missing.is_empty() {
        let _ = writeln!(
            doc,
            "**Incomplete**: {} runs have no result yet ({}).\n",
            missing.len(),
            super::select::ranges(missing)
        );
    }
    if let Some(least) = &spec.least {
        super::least::document(doc, sweep, spec, least, tables, folder);
        return;
    }
    let _ = writeln!(
        doc,
        "Each cell: the mean over the row's completed runs (one per seed) ± the half-width of its 95 % \
         confidence interval (Student's t); \"(k ∞)\": k runs never settled, left out of that cell. \
         Rows are `{}`.\n",
        spec.rows.join("`, `")
    );
    for t in tables {
        let _ = writeln!(doc, "## {}\n", t.name);
        let mut header = vec!["row".to_string(), "completed".to_string()];
        header.extend(COLUMNS.iter().map(|c| c.header.to_string()));
        let _ = writeln!(doc, "| {} |", header.join(" | "));
        let _ = writeln!(doc, "|{}", "---|".repeat(header.len()));
        for (row, runs) in &t.rows {
            let ok: Vec<&super::table::Kpi> = runs
                .iter()
                .filter(|o| o.status == Status::Ok)
                .filter_map(|o| o.kpi.as_ref())
                .collect();
            let mut cells = vec![format!("`{row}`"), format!("{}/{}", ok.len(), runs.len())];
            for c in &COLUMNS {
                let vals: Vec<f64> = ok.iter().map(|k| (c.value)(k)).collect();
                if c.only_some && vals.iter().all(|v| *v == 0.0) {
                    cells.push("–".into());
                } else {
                    cells.push(cell(&vals));
                }
            }
            let _ = writeln!(doc, "| {} |", cells.join(" | "));
        }
        if spec.tuned {
            let _ = writeln!(doc, "\n{}", tuned(t));
        }
        let bad: Vec<String> = t
            .rows
            .iter()
            .flat_map(|(row, runs)| {
                runs.iter()
                    .filter(|o| o.status != Status::Ok)
                    .map(move |o| {
                        format!(
                            "`{row}` seed {}: {}",
                            o.seed.map_or("–".into(), |s| s.to_string()),
                            o.status.as_str()
                        )
                    })
            })
            .collect();
        if !bad.is_empty() {
            let _ = writeln!(doc, "\nNot completed: {}.", bad.join("; "));
        }
        let _ = writeln!(
            doc,
            "\n![The fleet's mean tracking error over time, {}](./{folder}/{}.png)\n",
            t.name,
            stem(&t.name)
        );
    }
}

/// The sentence naming the tuned row of `t` (module docs).
fn tuned(t: &Table) -> String {
    let completed = |runs: &[&RunResult]| {
        runs.iter()
            .all(|o| o.status == Status::Ok && o.kpi.is_some())
    };
    let best = t
        .rows
        .iter()
        .filter(|(_, runs)| completed(runs))
        .map(|(row, runs)| {
            let iae: Vec<f64> = runs
                .iter()
                .filter_map(|o| o.kpi.as_ref().map(|k| k.iae_m_s_mean))
                .collect();
            (row, iae.iter().sum::<f64>() / iae.len() as f64)
        })
        .min_by(|a, b| a.1.total_cmp(&b.1));
    match best {
        Some((row, iae)) => format!(
            "**Tuned**: `{row}`, the lowest mean IAE ({}) of the rows whose every run completed.",
            sig(iae)
        ),
        None => "**Tuned**: none: no row had every run complete.".to_string(),
    }
}

/// One table's figure: per row the median over its runs of the fleet's mean error at each
/// time, and the 10–90 % band.
struct ErrorFigure {
    title: String,
    /// Per row: its name and its quantiles over time.
    lines: Vec<(String, Vec<Quantiles>)>,
}

/// (t, 10th percentile, median, 90th percentile) of the runs' errors at t.
type Quantiles = (f64, f64, f64, f64);

impl ErrorFigure {
    fn of(t: &Table) -> Self {
        let lines = t
            .rows
            .iter()
            .map(|(row, runs)| {
                let series: Vec<&crate::output::metrics::ErrorSeries> = runs
                    .iter()
                    .filter(|o| o.status == Status::Ok)
                    .filter_map(|o| o.kpi.as_ref())
                    .map(|k| &k.error_series)
                    .filter(|s| !s.is_empty())
                    .collect();
                let Some(first) = series.first() else {
                    return (row.clone(), Vec::new());
                };
                // Runs of one table share their grid (one scenario); others are left out.
                let same: Vec<_> = series.iter().filter(|s| s.t_s == first.t_s).collect();
                let points = first
                    .t_s
                    .iter()
                    .enumerate()
                    .map(|(i, &t)| {
                        let mut v: Vec<f64> = same
                            .iter()
                            .map(|s| s.mean_m[i])
                            .filter(|x| x.is_finite())
                            .collect();
                        v.sort_by(f64::total_cmp);
                        if v.is_empty() {
                            return (t, f64::NAN, f64::NAN, f64::NAN);
                        }
                        let q = |p: f64| super::figures::quantile(&v, p);
                        (t, q(0.1), q(0.5), q(0.9))
                    })
                    .collect();
                (format!("{row} ({} runs)", same.len()), points)
            })
            .collect();
        Self {
            title: format!(
                "{}: the fleet's mean tracking error, median over seeds and 10-90 % band",
                t.name
            ),
            lines,
        }
    }
}

impl Drawable for ErrorFigure {
    fn draw_on<DB: DrawingBackend>(
        &self,
        root: DrawingArea<DB, plotters::coord::Shift>,
    ) -> Result<(), String>
    where
        DB::ErrorType: 'static,
    {
        let text = |e: &dyn std::fmt::Display| e.to_string();
        root.fill(&WHITE).map_err(|e| text(&e))?;
        // Errors below 1e-6 m are drawn at 1e-6 (a log scale has no 0).
        const FLOOR_M: f64 = 1e-6;
        let all: Vec<f64> = self
            .lines
            .iter()
            .flat_map(|(_, p)| p.iter().flat_map(|q| [q.1, q.3]))
            .filter(|v| v.is_finite())
            .map(|v| v.max(FLOOR_M))
            .collect();
        let (lo, hi) = all
            .iter()
            .fold((f64::INFINITY, 0.0f64), |(a, b), &v| (a.min(v), b.max(v)));
        let scale = Scale::of(true, lo, hi);
        let ty = |v: f64| scale.y(v.max(FLOOR_M));
        let ts: Vec<f64> = self
            .lines
            .iter()
            .flat_map(|(_, p)| p.iter().map(|q| q.0))
            .collect();
        let (x0, x1) = range(&ts, 0.01);
        let ys: Vec<f64> = all.iter().map(|&v| scale.y(v)).collect();
        let (y0, y1) = range(&ys, 0.05);
        let labels = Labels {
            caption: &self.title,
            x: "t (s)",
            y: "mean planar error (m)",
        };
        let x_fmt = |v: &f64| crate::output::figures::ticks::tick(*v);
        let mut chart = panel_chart(&root, &labels, (x0..x1, y0..y1), 0, &x_fmt, scale)?;
        for (i, (name, points)) in self.lines.iter().enumerate() {
            let color = agent_color(i as u32 + 1);
            let finite: Vec<&Quantiles> = points.iter().filter(|p| p.2.is_finite()).collect();
            if finite.is_empty() {
                continue;
            }
            let mut band: Vec<(f64, f64)> = finite.iter().map(|p| (p.0, ty(p.3))).collect();
            band.extend(finite.iter().rev().map(|p| (p.0, ty(p.1))));
            chart
                .draw_series(std::iter::once(Polygon::new(
                    band,
                    color.mix(0.15).filled(),
                )))
                .map_err(|e| text(&e))?;
            chart
                .draw_series(LineSeries::new(
                    finite.iter().map(|p| (p.0, ty(p.2))),
                    color.stroke_width(2),
                ))
                .map_err(|e| text(&e))?
                .label(name.as_str())
                .legend(move |(x, y)| {
                    PathElement::new(vec![(x, y), (x + 20, y)], color.stroke_width(2))
                });
        }
        draw_legend(&mut chart, 13)?;
        root.present().map_err(|e| text(&e))
    }
}
