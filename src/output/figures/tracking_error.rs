//! The tracking error ‖(x, y) − (x₀, y₀) − d‖ on a log scale, with the restarts as vertical
//! lines: of one run (`tracking_error`, every agent in one panel), and of a learning and a
//! recall run overlaid per agent (`compare_tracking_error`, Fig. 10).

use plotters::style::BLACK;

use super::chart::{Figure, Panel, Series, agent_color, agent_line, line};
use super::run_dir::RunDir;

/// Tracking error on a log scale for one run (one panel, every agent) or several
/// (`(run, dashed)`, a panel per agent), with every run's restarts as vertical lines.
pub(super) fn figure(name: &str, title: &str, runs: &[(&RunDir, bool)]) -> Figure {
    let agents = runs[0].0.agents();
    let error = |run: &RunDir, i: u32| -> Vec<f64> {
        let e = run.telemetry.col(i, "tracking_error_m");
        e.iter().map(|v| v.max(1e-6)).collect()
    };
    let restarts = |run: &RunDir| -> Vec<f64> {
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
            .map(|&i| agent_line(i, run.telemetry.col(i, "t_s"), &error(run, i)))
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
