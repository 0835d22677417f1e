//! Drawing on a plotters backend: the [`Drawable`] trait of every figure, and the paper's
//! [`Figure`]s drawn panel by panel (axis limits from the finite points, a log y axis where
//! asked, legends, dashed marker lines).

use plotters::coord::Shift;
use plotters::prelude::*;

use super::chart::{Figure, Panel};
use super::ticks::tick;

/// The axis limits ((x0, x1), (y0, y1)) of `p`: its finite points (positive ones on a log
/// scale) with a margin on y; fixed ranges when it has none.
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
            draw_legend(&mut chart, 13)?;
        }
    }};
}

/// The legend of `chart`'s labelled series: upper right, on white, its text `font_px` high.
pub(crate) fn draw_legend<'a, DB, CT>(
    chart: &mut ChartContext<'a, DB, CT>,
    font_px: u32,
) -> Result<(), String>
where
    DB: DrawingBackend + 'a,
    DB::ErrorType: 'static,
    CT: CoordTranslate,
{
    chart
        .configure_series_labels()
        .background_style(WHITE.mix(0.85))
        .border_style(RGBColor(160, 160, 160))
        .label_font(("sans-serif", font_px))
        .position(SeriesLabelPosition::UpperRight)
        .draw()
        .map_err(|e| e.to_string())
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
/// sweep's ([`crate::sweep::figures`]). [`super::image::render_files`] makes its PNG and SVG.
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
