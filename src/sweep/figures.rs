//! The sweep's figures (`DIR/figures/`): for every numeric axis, each KPI against it (mean
//! over the runs of a point, a min–max band), one line per combination of the other axes'
//! values (pooled into one line beyond [`MAX_LINES`]); for every other axis (a topology, a
//! hold), box plots of each KPI per value. Only completed runs and finite values count.

use std::path::{Path, PathBuf};

use plotters::coord::types::RangedCoordf64;
use plotters::prelude::*;

use super::spec::{Sweep, show};
use super::table::{KPI_COLUMNS, RunResult, Status};
use crate::output::figures::FigureError;
use crate::output::figures::chart::agent_color;
use crate::output::figures::draw::{Drawable, draw_legend};
use crate::output::figures::image::render_files;
use crate::output::figures::ticks::{log_tick, tick};

/// Lines per panel before the other axes are pooled.
pub const MAX_LINES: usize = 8;

/// The KPIs drawn: (index in [`KPI_COLUMNS`], log scale).
const DRAWN: [(usize, bool); 6] = [
    (1, true),
    (2, true),
    (4, false),
    (6, true),
    (7, false),
    (8, false),
];

/// A file-name stem for an axis key.
pub fn stem(key: &str) -> String {
    key.chars()
        .map(|c| if c.is_ascii_alphanumeric() { c } else { '_' })
        .collect()
}

struct Line {
    label: Option<String>,
    /// (x, mean, min, max).
    points: Vec<(f64, f64, f64, f64)>,
}

struct Boxed {
    /// min, q1, median, q3, max.
    q: [f64; 5],
    n: usize,
}

enum Panel {
    Lines(Vec<Line>),
    Boxes(Vec<String>, Vec<Option<Boxed>>),
}

fn kpi_of(o: &RunResult, c: usize) -> Option<f64> {
    let v = o.kpi.as_ref()?.all()[c];
    v.is_finite().then_some(v)
}

pub(super) fn quantile(sorted: &[f64], q: f64) -> f64 {
    let pos = q * (sorted.len() - 1) as f64;
    let (lo, hi) = (pos.floor() as usize, pos.ceil() as usize);
    sorted[lo] + (sorted[hi] - sorted[lo]) * (pos - lo as f64)
}

/// Draws every figure of the sweep into `dir`; returns the files.
pub fn draw_all(
    sweep: &Sweep,
    dir: &Path,
    outcomes: &[RunResult],
) -> Result<Vec<PathBuf>, FigureError> {
    let ok: Vec<&RunResult> = outcomes.iter().filter(|o| o.status == Status::Ok).collect();
    let mut files = Vec::new();
    for (a, axis) in sweep.axes.iter().enumerate() {
        if axis.values.len() < 2 {
            continue;
        }
        let shown: Vec<String> = axis.values.iter().map(show).collect();
        let mut panels = Vec::new();
        for &(c, _) in &DRAWN {
            if axis.is_numeric() {
                panels.push(Panel::Lines(lines(sweep, a, &ok, c)));
            } else {
                let boxes = shown
                    .iter()
                    .map(|v| {
                        let mut xs: Vec<f64> = ok
                            .iter()
                            .filter(|o| &o.params[a] == v)
                            .filter_map(|o| kpi_of(o, c))
                            .collect();
                        xs.sort_by(f64::total_cmp);
                        (!xs.is_empty()).then(|| Boxed {
                            q: [
                                xs[0],
                                quantile(&xs, 0.25),
                                quantile(&xs, 0.5),
                                quantile(&xs, 0.75),
                                xs[xs.len() - 1],
                            ],
                            n: xs.len(),
                        })
                    })
                    .collect();
                panels.push(Panel::Boxes(shown.clone(), boxes));
            }
        }
        let name = stem(&axis.key);
        let title = format!(
            "sweep {}: KPIs against {} ({} of {} runs completed)",
            sweep.name,
            axis.key,
            ok.len(),
            outcomes.len()
        );
        let left_out: Vec<(usize, usize)> = DRAWN
            .iter()
            .map(|&(c, _)| {
                (
                    ok.iter().filter(|o| kpi_of(o, c).is_none()).count(),
                    ok.len(),
                )
            })
            .collect();
        let drawing = Drawing {
            title: &title,
            x_label: &axis.key,
            panels: &panels,
            left_out: &left_out,
        };
        files.extend(render_files(&drawing, &name, SIZE_PX, dir)?);
    }
    Ok(files)
}

/// Whether axis `b` makes lines of their own in a figure against axis `a`: every other
/// group, and in `a`'s zip the keys that are not numbers (a MAC zipped with its bit rates is
/// a line per MAC; the numbers zipped with `a` move with it).
fn splits(sweep: &Sweep, a: usize, b: usize) -> bool {
    let (x, y) = (&sweep.axes[a], &sweep.axes[b]);
    b != a && (y.group != x.group || !y.is_numeric())
}

/// The lines of KPI `c` against axis `a`.
fn lines(sweep: &Sweep, a: usize, ok: &[&RunResult], c: usize) -> Vec<Line> {
    // Each value once (a zipped axis repeats its values), in increasing order.
    let mut xs: Vec<(String, f64)> = Vec::new();
    for v in &sweep.axes[a].values {
        let shown = show(v);
        if xs.iter().all(|(s, _)| *s != shown) {
            let x = v
                .as_float()
                .or(v.as_integer().map(|i| i as f64))
                .unwrap_or(f64::NAN);
            xs.push((shown, x));
        }
    }
    xs.sort_by(|p, q| p.1.total_cmp(&q.1));
    // The other axes' combinations, in order of first appearance.
    let others = |o: &RunResult| -> Vec<String> {
        o.params
            .iter()
            .enumerate()
            .filter(|(b, _)| splits(sweep, a, *b))
            .map(|(_, p)| p.clone())
            .collect()
    };
    let mut combos: Vec<Vec<String>> = Vec::new();
    for o in ok {
        let k = others(o);
        if !combos.contains(&k) {
            combos.push(k);
        }
    }
    let names: Vec<&str> = (0..sweep.axes.len())
        .filter(|&b| splits(sweep, a, b))
        .map(|b| sweep.axes[b].key.as_str())
        .collect();
    let pooled = combos.len() > MAX_LINES;
    let groups: Vec<Option<Vec<String>>> = if pooled || combos.len() <= 1 {
        vec![None]
    } else {
        combos.iter().cloned().map(Some).collect()
    };
    groups
        .into_iter()
        .map(|g| {
            let points = xs
                .iter()
                .filter_map(|(shown, x)| {
                    let vals: Vec<f64> = ok
                        .iter()
                        .filter(|o| &o.params[a] == shown)
                        .filter(|o| g.as_ref().is_none_or(|g| &others(o) == g))
                        .filter_map(|o| kpi_of(o, c))
                        .collect();
                    if vals.is_empty() {
                        return None;
                    }
                    let mean = vals.iter().sum::<f64>() / vals.len() as f64;
                    let lo = vals.iter().copied().fold(f64::INFINITY, f64::min);
                    let hi = vals.iter().copied().fold(f64::NEG_INFINITY, f64::max);
                    Some((*x, mean, lo, hi))
                })
                .collect();
            let label = match &g {
                Some(g) => Some(
                    names
                        .iter()
                        .zip(g)
                        .map(|(n, v)| format!("{n} = {v}"))
                        .collect::<Vec<_>>()
                        .join(", "),
                ),
                None if pooled => Some(format!(
                    "pooled over {} combinations of the other axes",
                    combos.len()
                )),
                None => None,
            };
            Line { label, points }
        })
        .collect()
}

/// One sweep figure: a KPI per panel over an axis.
struct Drawing<'a> {
    title: &'a str,
    x_label: &'a str,
    panels: &'a [Panel],
    /// Per panel: (runs whose KPI is not finite, completed runs).
    left_out: &'a [(usize, usize)],
}

/// The size of a sweep figure (three rows of two panels and the title), pixels.
const SIZE_PX: (u32, u32) = (1300, 3 * 360 + 40);

/// A chart of one panel, y in log10 units on a log scale.
type Chart<'a, DB> = ChartContext<'a, DB, Cartesian2d<RangedCoordf64, RangedCoordf64>>;

/// plotters' errors as text.
fn text(x: impl std::fmt::Display) -> String {
    x.to_string()
}

impl Drawable for Drawing<'_> {
    fn draw_on<DB: DrawingBackend>(
        &self,
        root: DrawingArea<DB, plotters::coord::Shift>,
    ) -> Result<(), String>
    where
        DB::ErrorType: 'static,
    {
        root.fill(&WHITE).map_err(text)?;
        let root = root.titled(self.title, ("sans-serif", 22)).map_err(text)?;
        let areas = root.split_evenly((3, 2));
        for (((panel, area), &(c, log)), &(out, of)) in self
            .panels
            .iter()
            .zip(&areas)
            .zip(&DRAWN)
            .zip(self.left_out)
        {
            let (kpi, _) = KPI_COLUMNS[c];
            let caption = caption(panel, kpi, out, of);
            let labels = Labels {
                caption: &caption,
                x: self.x_label,
                y: kpi,
            };
            match panel {
                Panel::Lines(lines) => draw_lines(area, &labels, lines, log)?,
                Panel::Boxes(names, boxes) => draw_boxes(area, &labels, names, boxes, log)?,
            }
        }
        root.present().map_err(text)
    }
}

/// A panel's caption: KPI `kpi`, `out` of `of` runs left out (not finite).
fn caption(panel: &Panel, kpi: &str, out: usize, of: usize) -> String {
    let empty = match panel {
        Panel::Lines(lines) => lines.iter().all(|l| l.points.is_empty()),
        Panel::Boxes(_, boxes) => boxes.iter().all(Option::is_none),
    };
    if empty {
        format!("{kpi}: no finite value (never converged, or no run completed)")
    } else if out > 0 {
        format!("{kpi} ({out} of {of} runs not finite, e.g. never converged: left out)")
    } else {
        kpi.to_string()
    }
}

/// A panel's caption and axis labels.
pub(super) struct Labels<'a> {
    pub(super) caption: &'a str,
    pub(super) x: &'a str,
    pub(super) y: &'a str,
}

/// The y axis of a panel: log10 units on a log scale, asked for (`log`) and used only where
/// the values from `lo` to `hi` span more than a decade.
#[derive(Debug, Clone, Copy)]
pub(super) struct Scale {
    log: bool,
}

impl Scale {
    /// The scale of values from `lo` to `hi` (`log`: a log scale asked for).
    pub(super) fn of(log: bool, lo: f64, hi: f64) -> Self {
        Self {
            log: log && lo > 0.0 && hi > 10.0 * lo,
        }
    }

    /// Whether it is a log scale.
    pub(super) fn is_log(self) -> bool {
        self.log
    }

    /// A value in the chart's y units.
    pub(super) fn y(self, v: f64) -> f64 {
        if self.log { libm::log10(v) } else { v }
    }
}

/// A panel of lines: per line a band from min to max, a whisker and a dot (the mean) at each
/// x, the means joined.
fn draw_lines<DB: DrawingBackend>(
    area: &DrawingArea<DB, plotters::coord::Shift>,
    labels: &Labels,
    lines: &[Line],
    log: bool,
) -> Result<(), String>
where
    DB::ErrorType: 'static,
{
    let all: Vec<(f64, f64, f64, f64)> = lines.iter().flat_map(|l| l.points.clone()).collect();
    let (lo, hi) = all.iter().fold((f64::INFINITY, 0.0f64), |(a, b), p| {
        (a.min(p.2), b.max(p.3))
    });
    let scale = Scale::of(log, lo, hi);
    let ty = |v: f64| scale.y(v);
    let xs: Vec<f64> = all.iter().map(|p| p.0).collect();
    let (x0, x1) = range(&xs, 0.04);
    let ys: Vec<f64> = all.iter().flat_map(|p| [ty(p.2), ty(p.3)]).collect();
    let (y0, y1) = range(&ys, 0.08);
    let x_fmt = |v: &f64| tick(*v);
    let mut chart = panel_chart(area, labels, (x0..x1, y0..y1), 0, &x_fmt, scale)?;
    let mut labelled = false;
    for (i, l) in lines.iter().enumerate() {
        labelled |= draw_line(&mut chart, l, agent_color(i as u32 + 1), scale)?;
    }
    if labelled {
        draw_legend(&mut chart, 12)?;
    }
    Ok(())
}

/// One line of a panel of lines, in `color`; whether it has a legend entry.
fn draw_line<DB: DrawingBackend>(
    chart: &mut Chart<'_, DB>,
    l: &Line,
    color: RGBColor,
    scale: Scale,
) -> Result<bool, String>
where
    DB::ErrorType: 'static,
{
    let ty = |v: f64| scale.y(v);
    if l.points.len() > 1 {
        let mut band: Vec<(f64, f64)> = l.points.iter().map(|p| (p.0, ty(p.3))).collect();
        band.extend(l.points.iter().rev().map(|p| (p.0, ty(p.2))));
        chart
            .draw_series(std::iter::once(Polygon::new(
                band,
                color.mix(0.15).filled(),
            )))
            .map_err(text)?;
    }
    for p in &l.points {
        chart
            .draw_series(std::iter::once(PathElement::new(
                vec![(p.0, ty(p.2)), (p.0, ty(p.3))],
                color.mix(0.6).stroke_width(1),
            )))
            .map_err(text)?;
    }
    chart
        .draw_series(
            l.points
                .iter()
                .map(|p| Circle::new((p.0, ty(p.1)), 4, color.filled())),
        )
        .map_err(text)?;
    let drawn = chart
        .draw_series(LineSeries::new(
            l.points.iter().map(|p| (p.0, ty(p.1))),
            color.stroke_width(2),
        ))
        .map_err(text)?;
    let Some(label) = &l.label else {
        return Ok(false);
    };
    drawn
        .label(label.as_str())
        .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], color.stroke_width(2)));
    Ok(true)
}

/// A panel of box plots, one per value `names` of the axis (a text where a value has none).
fn draw_boxes<DB: DrawingBackend>(
    area: &DrawingArea<DB, plotters::coord::Shift>,
    labels: &Labels,
    names: &[String],
    boxes: &[Option<Boxed>],
    log: bool,
) -> Result<(), String>
where
    DB::ErrorType: 'static,
{
    let present: Vec<&Boxed> = boxes.iter().flatten().collect();
    let (lo, hi) = present.iter().fold((f64::INFINITY, 0.0f64), |(a, b), x| {
        (a.min(x.q[0]), b.max(x.q[4]))
    });
    let scale = Scale::of(log, lo, hi);
    let ys: Vec<f64> = present
        .iter()
        .flat_map(|b| [scale.y(b.q[0]), scale.y(b.q[4])])
        .collect();
    let (y0, y1) = range(&ys, 0.08);
    let n = names.len() as f64;
    let x_fmt = |v: &f64| {
        let i = v.round();
        if (v - i).abs() < 1e-6 && i >= 0.0 && (i as usize) < names.len() {
            names[i as usize].clone()
        } else {
            String::new()
        }
    };
    let ticks = names.len().max(2) * 2 + 1;
    let mut chart = panel_chart(area, labels, (-0.6..n - 0.4, y0..y1), ticks, &x_fmt, scale)?;
    for (i, b) in boxes.iter().enumerate() {
        let (x, color) = (i as f64, agent_color(i as u32 + 1));
        match b {
            Some(b) => draw_box(&mut chart, x, color, b, scale)?,
            None => {
                chart
                    .draw_series(std::iter::once(Text::new(
                        "no finite value",
                        (x - 0.25, 0.5 * (y0 + y1)),
                        ("sans-serif", 13).into_font(),
                    )))
                    .map_err(text)?;
            }
        }
    }
    Ok(())
}

/// One box plot at `x` in `color`: the quartiles' box, the median, the whiskers to min and
/// max, and the number of runs.
fn draw_box<DB: DrawingBackend>(
    chart: &mut Chart<'_, DB>,
    x: f64,
    color: RGBColor,
    b: &Boxed,
    scale: Scale,
) -> Result<(), String>
where
    DB::ErrorType: 'static,
{
    let q = b.q.map(|v| scale.y(v));
    chart
        .draw_series([
            Rectangle::new([(x - 0.3, q[1]), (x + 0.3, q[3])], color.mix(0.3).filled()),
            Rectangle::new([(x - 0.3, q[1]), (x + 0.3, q[3])], color.stroke_width(1)),
        ])
        .map_err(text)?;
    chart
        .draw_series([
            PathElement::new(
                vec![(x - 0.3, q[2]), (x + 0.3, q[2])],
                color.stroke_width(3),
            ),
            PathElement::new(vec![(x, q[0]), (x, q[1])], color.stroke_width(1)),
            PathElement::new(vec![(x, q[3]), (x, q[4])], color.stroke_width(1)),
            PathElement::new(
                vec![(x - 0.15, q[0]), (x + 0.15, q[0])],
                color.stroke_width(1),
            ),
            PathElement::new(
                vec![(x - 0.15, q[4]), (x + 0.15, q[4])],
                color.stroke_width(1),
            ),
        ])
        .map_err(text)?;
    chart
        .draw_series(std::iter::once(Text::new(
            format!("n = {}", b.n),
            (x + 0.05, q[4]),
            ("sans-serif", 12).into_font(),
        )))
        .map_err(text)?;
    Ok(())
}

/// A panel's chart with its mesh drawn: `ranges` (y in `scale`'s units), `x_ticks` labels on
/// x (0: plotters' choice) formatted by `x_fmt`, `labels`.
pub(super) fn panel_chart<'a, DB: DrawingBackend>(
    area: &'a DrawingArea<DB, plotters::coord::Shift>,
    labels: &Labels,
    ranges: (std::ops::Range<f64>, std::ops::Range<f64>),
    x_ticks: usize,
    x_fmt: &dyn Fn(&f64) -> String,
    scale: Scale,
) -> Result<Chart<'a, DB>, String>
where
    DB::ErrorType: 'static,
{
    let log = scale.log;
    let mut chart = ChartBuilder::on(area)
        .caption(labels.caption, ("sans-serif", 17))
        .margin(8)
        .x_label_area_size(40)
        .y_label_area_size(80)
        .build_cartesian_2d(ranges.0, ranges.1)
        .map_err(text)?;
    let y_desc = if log {
        format!("{} (log scale)", labels.y)
    } else {
        labels.y.to_string()
    };
    let mut mesh = chart.configure_mesh();
    if x_ticks > 0 {
        mesh.x_labels(x_ticks);
    }
    mesh.x_label_formatter(x_fmt)
        .y_label_formatter(&|v| {
            if log { log_tick(*v) } else { tick(*v) }
        })
        .x_desc(labels.x)
        .y_desc(y_desc)
        .label_style(("sans-serif", 13))
        .axis_desc_style(("sans-serif", 14))
        .light_line_style(RGBColor(235, 235, 235))
        .draw()
        .map_err(text)?;
    Ok(chart)
}

/// [lo, hi] of the finite values with a margin (a unit range if there are none).
pub(super) fn range(v: &[f64], pad: f64) -> (f64, f64) {
    let (lo, hi) = v
        .iter()
        .filter(|x| x.is_finite())
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), &x| {
            (a.min(x), b.max(x))
        });
    if !lo.is_finite() {
        return (0.0, 1.0);
    }
    let span = (hi - lo).max(1e-9 * lo.abs().max(1.0));
    let span = if hi > lo {
        span
    } else {
        lo.abs().max(1.0) * 0.1
    };
    (lo - pad * span, hi + pad * span)
}
