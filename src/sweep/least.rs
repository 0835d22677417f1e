//! The least value that works (issue 35, `sweeps/acoustic-medium.toml`,
//! `docs/acoustic-study.md`): a `[benchmark]` table with `[benchmark.least]` makes the
//! benchmark document ([`super::benchmark`]) a search over one numeric axis instead of a
//! table of KPIs per row: per table and row, the smallest value of `axis` **from which on**
//! (at it and at every larger value of the grid) every run of the row completed and met every
//! bound, with the bounded KPIs and those of `show` there.
//!
//! ```toml
//! [benchmark]
//! tables = "label"
//! rows = ["channel.mac", "channel.encoding", "channel.event_threshold"]
//! [benchmark.least]
//! axis = "channel.bitrate_bps"         # a numeric axis, neither tables nor a row
//! show = ["messages_sent"]             # optional: KPI columns shown at that value
//! [benchmark.least.below]              # KPI column = the largest value that meets it
//! tracking_rms_m_max = 0.1
//! observer_error_final_max = 0.1
//! ```
//!
//! "From which on" rather than "the smallest that meets": a row that meets the bounds at one
//! low value by luck and fails above it has not found its threshold. A row that meets them
//! nowhere reads "over the grid" (with its largest value), one that meets them everywhere
//! "≤" its smallest. Cells are the mean over the runs at that value ± the 95 % half-width
//! ([`super::rows::mean_ci`]). Each table's figure: a panel per bounded KPI against the
//! axis (log scales where the values span more than a decade), a line per row (the mean over
//! its runs, a whisker from min to max), the bound dashed.

use std::fmt::Write as _;

use plotters::prelude::*;

use super::figures::{Labels, Scale, panel_chart, range, stem};
use super::rows::{Table, cell};
use super::spec::{BenchmarkSpec, LeastSpec, Sweep};
use super::table::{KPI_COLUMNS, RunResult, Status};
use crate::output::figures::chart::PALETTE;
use crate::output::figures::draw::{Drawable, draw_legend};
use crate::output::figures::ticks::{log_tick, tick};

/// Row i's colour in a figure: the figures' ten (tab10), then black and navy; a thirteenth
/// row takes the first again.
fn colour(i: usize) -> RGBColor {
    match i % 12 {
        10 => RGBColor(0, 0, 0),
        11 => RGBColor(0, 0, 128),
        k => PALETTE[k],
    }
}

/// The column of KPI `name` in [`KPI_COLUMNS`] (checked when the sweep was read).
fn column(name: &str) -> usize {
    KPI_COLUMNS
        .iter()
        .position(|c| c.0 == name)
        .expect("checked: a KPI column")
}

/// KPI `c` of a completed run, if it has one.
fn kpi(o: &RunResult, c: usize) -> Option<f64> {
    (o.status == Status::Ok)
        .then_some(())
        .and(o.kpi.as_ref())
        .map(|k| k.all()[c])
}

/// A row's runs by value of the axis, in increasing order.
pub(super) struct ByValue<'a> {
    /// (value, its text in the parameters, the runs there).
    pub(super) at: Vec<(f64, String, Vec<&'a RunResult>)>,
}

impl<'a> ByValue<'a> {
    /// The runs `runs` by the value of axis `a`.
    pub(super) fn of(runs: &[&'a RunResult], a: usize) -> Self {
        let mut at: Vec<(f64, String, Vec<&RunResult>)> = Vec::new();
        for &o in runs {
            let text = &o.params[a];
            match at.iter_mut().find(|(_, t, _)| t == text) {
                Some((_, _, v)) => v.push(o),
                None => at.push((text.parse().unwrap_or(f64::NAN), text.clone(), vec![o])),
            }
        }
        at.sort_by(|x, y| x.0.total_cmp(&y.0));
        Self { at }
    }

    /// Whether every run at index i completed and meets every bound.
    fn meets(&self, i: usize, below: &[(usize, f64)]) -> bool {
        let runs = &self.at[i].2;
        runs.iter().all(|o| {
            below
                .iter()
                .all(|&(c, b)| kpi(o, c).is_some_and(|v| v <= b))
        })
    }

    /// The index from which on every value meets the bounds (none: the largest fails).
    pub(super) fn least(&self, below: &[(usize, f64)]) -> Option<usize> {
        let mut from = None;
        for i in (0..self.at.len()).rev() {
            if !self.meets(i, below) {
                break;
            }
            from = Some(i);
        }
        from
    }
}

/// The bounds of `spec` as (KPI column, bound).
fn bounds(spec: &LeastSpec) -> Vec<(usize, f64)> {
    spec.below.iter().map(|(k, &b)| (column(k), b)).collect()
}

/// The document's tables and figure links after the intro, for `[benchmark.least]`.
pub(super) fn document(
    doc: &mut String,
    sweep: &Sweep,
    spec: &BenchmarkSpec,
    least: &LeastSpec,
    tables: &[Table],
    folder: &str,
) {
    let a = axis(sweep, least);
    let below = bounds(least);
    let bounded: Vec<String> = least
        .below
        .iter()
        .map(|(k, b)| format!("`{k}` ≤ {b}"))
        .collect();
    let _ = writeln!(
        doc,
        "Per row (`{}`): the smallest `{}` from which on, at it and at every larger value of the grid, \
         every run completed and met {}; the cells are the mean over the runs there ± the half-width \
         of its 95 % confidence interval (Student's t).\n",
        spec.rows.join("`, `"),
        least.axis,
        bounded.join(" and ")
    );
    let shown: Vec<&str> = least
        .below
        .keys()
        .map(String::as_str)
        .chain(least.show.iter().map(String::as_str))
        .collect();
    for t in tables {
        let _ = writeln!(doc, "## {}\n", t.name);
        let mut header = vec!["row".to_string(), format!("least `{}`", least.axis)];
        header.extend(shown.iter().map(|k| format!("`{k}`")));
        let _ = writeln!(doc, "| {} |", header.join(" | "));
        let _ = writeln!(doc, "|{}", "---|".repeat(header.len()));
        for (row, runs) in &t.rows {
            let by = ByValue::of(runs, a);
            let (text, at) = match by.least(&below) {
                Some(0) => (format!("≤ {}", by.at[0].1), Some(0)),
                Some(i) => (by.at[i].1.clone(), Some(i)),
                None => (
                    format!(
                        "over the grid (> {})",
                        by.at.last().map_or("–", |x| x.1.as_str())
                    ),
                    None,
                ),
            };
            let mut cells = vec![format!("`{row}`"), text];
            for k in &shown {
                let c = column(k);
                cells.push(match at {
                    Some(i) => {
                        let vals: Vec<f64> = by.at[i].2.iter().filter_map(|o| kpi(o, c)).collect();
                        cell(&vals)
                    }
                    None => "–".into(),
                });
            }
            let _ = writeln!(doc, "| {} |", cells.join(" | "));
        }
        let _ = writeln!(
            doc,
            "\n![{}: the bounded KPIs against {}](./{folder}/{}.png)\n",
            t.name,
            least.axis,
            stem(&t.name)
        );
    }
}

/// The index of the searched axis.
fn axis(sweep: &Sweep, least: &LeastSpec) -> usize {
    sweep
        .axes
        .iter()
        .position(|x| x.key == least.axis)
        .expect("checked: an axis")
}

/// One line of a panel: (x, mean, min, max) at every value with a finite KPI.
type Points = Vec<(f64, f64, f64, f64)>;

/// A panel: the KPI, its bound, and per row its name and points.
type Panel = (String, f64, Vec<(String, Points)>);

/// A table's figure: a panel per bounded KPI against the axis, a line per row.
pub(super) struct LeastFigure {
    title: String,
    x: String,
    panels: Vec<Panel>,
}

impl LeastFigure {
    /// The figure of table `t`.
    pub(super) fn of(sweep: &Sweep, least: &LeastSpec, t: &Table) -> Self {
        let a = axis(sweep, least);
        let panels = least
            .below
            .iter()
            .map(|(k, &b)| {
                let c = column(k);
                let rows = t
                    .rows
                    .iter()
                    .map(|(row, runs)| {
                        let by = ByValue::of(runs, a);
                        let points = by
                            .at
                            .iter()
                            .filter_map(|(x, _, runs)| {
                                let v: Vec<f64> = runs
                                    .iter()
                                    .filter_map(|o| kpi(o, c))
                                    .filter(|v| v.is_finite())
                                    .collect();
                                (!v.is_empty() && x.is_finite()).then(|| {
                                    let mean = v.iter().sum::<f64>() / v.len() as f64;
                                    let lo = v.iter().copied().fold(f64::INFINITY, f64::min);
                                    let hi = v.iter().copied().fold(f64::NEG_INFINITY, f64::max);
                                    (*x, mean, lo, hi)
                                })
                            })
                            .collect();
                        (row.clone(), points)
                    })
                    .collect();
                (k.clone(), b, rows)
            })
            .collect();
        Self {
            title: format!("{}: against {}", t.name, least.axis),
            x: least.axis.clone(),
            panels,
        }
    }

    /// The figure's size, pixels: panels side by side.
    pub(super) fn size_px(&self) -> (u32, u32) {
        (720 * self.panels.len().max(1) as u32, 620)
    }
}

/// Errors below this are drawn at it on a log scale (which has no 0).
const FLOOR: f64 = 1e-9;

impl Drawable for LeastFigure {
    fn draw_on<DB: DrawingBackend>(
        &self,
        root: DrawingArea<DB, plotters::coord::Shift>,
    ) -> Result<(), String>
    where
        DB::ErrorType: 'static,
    {
        let text = |e: &dyn std::fmt::Display| e.to_string();
        root.fill(&WHITE).map_err(|e| text(&e))?;
        let root = root
            .titled(&self.title, ("sans-serif", 20))
            .map_err(|e| text(&e))?;
        let areas = root.split_evenly((1, self.panels.len().max(1)));
        for ((kpi, bound, rows), area) in self.panels.iter().zip(&areas) {
            let xs: Vec<f64> = rows.iter().flat_map(|r| r.1.iter().map(|p| p.0)).collect();
            let x_lo = xs.iter().copied().fold(f64::INFINITY, f64::min);
            let x_hi = xs.iter().copied().fold(0.0f64, f64::max);
            let xscale = Scale::of(true, x_lo, x_hi);
            let vals: Vec<f64> = rows
                .iter()
                .flat_map(|r| r.1.iter().flat_map(|p| [p.2, p.3]))
                .chain([*bound])
                .map(|v| v.max(FLOOR))
                .collect();
            let lo = vals.iter().copied().fold(f64::INFINITY, f64::min);
            let hi = vals.iter().copied().fold(0.0f64, f64::max);
            let scale = Scale::of(true, lo, hi);
            let ty = |v: f64| scale.y(v.max(FLOOR));
            let tx = |v: f64| xscale.y(v);
            let (x0, x1) = range(&xs.iter().map(|&x| tx(x)).collect::<Vec<_>>(), 0.04);
            let (y0, y1) = range(&vals.iter().map(|&v| ty(v)).collect::<Vec<_>>(), 0.06);
            let x_fmt = |v: &f64| {
                if xscale.is_log() {
                    log_tick(*v)
                } else {
                    tick(*v)
                }
            };
            let x_label = if xscale.is_log() {
                format!("{} (log scale)", self.x)
            } else {
                self.x.clone()
            };
            let caption = format!("{kpi} (bound {bound}, dashed)");
            let labels = Labels {
                caption: &caption,
                x: &x_label,
                y: kpi,
            };
            let mut chart = panel_chart(area, &labels, (x0..x1, y0..y1), 0, &x_fmt, scale)?;
            let dashed = DashedLineSeries::new(
                [(x0, ty(*bound)), (x1, ty(*bound))],
                8,
                5,
                BLACK.stroke_width(1),
            );
            chart.draw_series(dashed).map_err(|e| text(&e))?;
            for (i, (name, points)) in rows.iter().enumerate() {
                let color = colour(i);
                for p in points {
                    chart
                        .draw_series(std::iter::once(PathElement::new(
                            vec![(tx(p.0), ty(p.2)), (tx(p.0), ty(p.3))],
                            color.mix(0.5).stroke_width(1),
                        )))
                        .map_err(|e| text(&e))?;
                }
                chart
                    .draw_series(
                        points
                            .iter()
                            .map(|p| Circle::new((tx(p.0), ty(p.1)), 3, color.filled())),
                    )
                    .map_err(|e| text(&e))?;
                chart
                    .draw_series(LineSeries::new(
                        points.iter().map(|p| (tx(p.0), ty(p.1))),
                        color.stroke_width(2),
                    ))
                    .map_err(|e| text(&e))?
                    .label(name.as_str())
                    .legend(move |(x, y)| {
                        PathElement::new(vec![(x, y), (x + 20, y)], color.stroke_width(2))
                    });
            }
            draw_legend(&mut chart, 11)?;
        }
        root.present().map_err(|e| text(&e))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::sweep::table::Kpi;

    fn run(x: &str, rms: f64) -> RunResult {
        RunResult {
            index: 0,
            params: vec![x.into()],
            seed: None,
            status: Status::Ok,
            reason: String::new(),
            wall_s: 0.0,
            kpi: Some(Kpi {
                tracking_rms_m_max: rms,
                ..Kpi::default()
            }),
        }
    }

    #[test]
    fn the_least_value_is_the_one_from_which_on_every_run_meets_the_bounds() {
        let c = column("tracking_rms_m_max");
        let below = [(c, 0.1)];
        // 100 meets by luck, 200 fails on one seed, 500 and 1000 meet on both.
        let runs = [
            run("1000.0", 0.05),
            run("100.0", 0.09),
            run("200.0", 0.08),
            run("200.0", 0.3),
            run("500.0", 0.1),
            run("500.0", 0.02),
            run("1000.0", 0.04),
        ];
        let refs: Vec<&RunResult> = runs.iter().collect();
        let by = ByValue::of(&refs, 0);
        let xs: Vec<f64> = by.at.iter().map(|a| a.0).collect();
        assert_eq!(xs, [100.0, 200.0, 500.0, 1000.0]);
        assert_eq!(by.least(&below).map(|i| by.at[i].0), Some(500.0));
        // The largest failing: none; a NaN (a run that did not finish its KPI) fails.
        assert_eq!(by.least(&[(c, 0.01)]), None);
        let nan = [run("100.0", f64::NAN), run("200.0", 0.01)];
        let refs: Vec<&RunResult> = nan.iter().collect();
        let by = ByValue::of(&refs, 0);
        assert_eq!(by.least(&below), Some(1));
        // A run that did not complete fails its value.
        let mut failed = run("200.0", 0.01);
        failed.status = Status::Diverged;
        let more = [run("100.0", 0.01), failed];
        let refs: Vec<&RunResult> = more.iter().collect();
        assert_eq!(ByValue::of(&refs, 0).least(&below), None);
    }
}
