//! The paper's figures of one run, Figs. 4–9 (the module docs of [`crate::output::figures`]
//! list them): Fig. 4, the cooperative estimator, and Fig. 5, formation tracking, each with
//! its transient ([`super::transient`]) on the right; Fig. 6, the formation in the plane;
//! Fig. 7, Σ|Ŵₖ|; Fig. 8, individual weights (from `weights_sample.csv`); Fig. 9, function
//! approximation over the last part of the run (with W̄ from `weights/` when learning).

use plotters::style::{BLACK, RGBColor};

use super::FigureError;
use super::chart::{
    Figure, Panel, Series, agent_color, agent_line, decimate_path, line, panel, time_figure,
};
use super::csv::CsvTable;
use super::run_dir::RunDir;
use super::transient;
use crate::Vec3;
use crate::model::controller::Mode;
use crate::model::rbf::Lattice;
use crate::model::weights::Knowledge;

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
pub(super) struct View<'a> {
    run: &'a RunDir,
    t: &'a CsvTable,
    agents: Vec<u32>,
    first: u32,
}

impl<'a> View<'a> {
    pub(super) fn new(run: &'a RunDir) -> Self {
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
    pub(super) fn estimator(&self) -> Figure {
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
    pub(super) fn tracking(&self) -> Figure {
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
    pub(super) fn formation(&self) -> Figure {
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
    pub(super) fn weights_norm(&self) -> Figure {
        let panels = (1..=3)
            .map(|k| {
                let series = self
                    .agents
                    .iter()
                    .map(|&i| agent_line(i, self.time(i), self.t.col(i, &format!("w_abs_sum_{k}"))))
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
    pub(super) fn weights(&self, agent: u32) -> Option<Figure> {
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

/// Fig. 9 for agent `agent`: the last 10 % of the run, at most 10 s.
pub(super) fn approximation(run: &RunDir, agent: u32) -> Result<Figure, FigureError> {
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
