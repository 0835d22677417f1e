//! What a chart is: a [`Figure`] is [`Panel`]s in a grid, a panel is [`Series`] over two
//! axes; what every figure shares: the agents' colours ([`agent_color`], also the viewers'
//! and the sweep's) and the reduction of long series to at most [`MAX_POINTS`] points
//! ([`decimate`] keeps each bucket's minimum and maximum, so peaks survive).

use plotters::style::RGBColor;

/// Points kept per plotted series.
pub const MAX_POINTS: usize = 2000;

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
    PALETTE[(i as usize + 9) % PALETTE.len()]
}

/// The figures' colours (matplotlib's tab10), agent 1's first.
pub const PALETTE: [RGBColor; 10] = [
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

/// A line through (x, y), decimated ([`decimate`]).
pub(super) fn line(
    label: Option<String>,
    color: RGBColor,
    dashed: bool,
    x: &[f64],
    y: &[f64],
) -> Series {
    Series {
        label,
        color,
        dashed,
        marker: false,
        points: decimate(x, y),
    }
}

/// Agent i's line through (x, y) in its colour, labelled `agent i`.
pub(super) fn agent_line(i: u32, x: &[f64], y: &[f64]) -> Series {
    line(Some(format!("agent {i}")), agent_color(i), false, x, y)
}

/// A panel over time (x: t in s) without a log scale or marker lines.
pub(super) fn panel(title: &str, y_label: &str, series: Vec<Series>) -> Panel {
    Panel {
        title: title.into(),
        x_label: "t (s)".into(),
        y_label: y_label.into(),
        log_y: false,
        series,
        vlines: Vec::new(),
    }
}

/// A figure of panels over time, one a row.
pub(super) fn time_figure(name: &str, title: &str, panels: Vec<Panel>) -> Figure {
    Figure {
        name: name.into(),
        title: title.into(),
        panels,
        cols: 1,
        panel_px: (1100, 330),
    }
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
}
