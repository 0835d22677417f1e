//! The `links` figure (not one of the paper's): from `links.csv`, written when the channel is
//! not ideal (B13), the age of what each agent holds of its in-neighbours and the messages
//! lost.

use plotters::style::RGBColor;

use super::chart::{Figure, Series, agent_color, decimate, line, panel, time_figure};
use super::csv::CsvTable;

/// The `links` figure from `links.csv`: one panel per receiving agent, a line per
/// in-neighbour j (the age of the estimate held from j; gaps while none had arrived), a dot
/// where a message from j was lost.
pub(super) fn figure(l: &CsvTable) -> Figure {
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
