//! `OUT/report.md`: a run at a glance. Its configuration in one table, the metrics of
//! `summary.json` per agent, the restarts, the figures inlined, and the model decisions
//! (docs/model-decisions.md) that apply to it.

use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use crate::model::controller::Mode;
use crate::output::figures::FigureError;
use crate::output::figures::run_dir::RunDir;

fn fmt_f(v: f64) -> String {
    if v.is_nan() {
        "–".into()
    } else if v == 0.0 || (1e-3..1e5).contains(&v.abs()) {
        format!("{v:.4}")
            .trim_end_matches('0')
            .trim_end_matches('.')
            .to_string()
    } else {
        format!("{v:.3e}")
    }
}

fn opt(v: Option<f64>) -> String {
    v.map_or("–".into(), fmt_f)
}

/// The text of `report.md` for `run`, with `figures` (paths inside `run.dir`).
/// A link's keys in words (`ideal` when none is set).
fn describe_link(l: &crate::world::channel::LinkParams) -> String {
    let mut parts = Vec::new();
    if let Some(m) = l.model {
        parts.push(format!(
            "model {}",
            match m {
                crate::world::channel::LinkModel::Fixed => "fixed",
                crate::world::channel::LinkModel::Acoustic => "acoustic",
            }
        ));
    }
    let mut num = |name: &str, v: Option<f64>, unit: &str| {
        if let Some(v) = v {
            parts.push(format!("{name} {}{unit}", fmt_f(v)));
        }
    };
    num("delay", l.delay_s, " s");
    num("c", l.sound_speed_m_s, " m/s");
    num("bitrate", l.bitrate_bps, " bit/s");
    num("period", l.period_s, " s");
    num("loss", l.loss, "");
    num("50 % range loss at", l.loss_range_m, " m");
    num("width", l.loss_range_width_m, " m");
    if parts.is_empty() {
        "ideal (no delay, every step, no loss)".into()
    } else {
        parts.join(", ")
    }
}

/// The environment in words, `None` for still water, exact sensors and no thrust limits.
fn describe_environment(s: &crate::config::scenario::Scenario) -> Option<String> {
    let e = &s.environment;
    let mut parts = Vec::new();
    if e.current_m_s != [0.0; 2] || e.current_amplitude_m_s != [0.0; 2] {
        parts.push(format!(
            "current {:?} m/s + {:?} m/s · sin(2πt/{} s + {})",
            e.current_m_s,
            e.current_amplitude_m_s,
            fmt_f(e.current_period_s),
            fmt_f(e.current_phase_rad)
        ));
    }
    if e.eta_noise_std != [0.0; 3] || e.nu_noise_std != [0.0; 3] {
        parts.push(format!(
            "noise σ_η {:?} (m, m, rad), σ_ν {:?} (m/s, m/s, rad/s)",
            e.eta_noise_std, e.nu_noise_std
        ));
    }
    let limited: Vec<String> = s
        .vehicles
        .iter()
        .filter_map(|v| v.tau_limit.map(|l| format!("{}: {:?}", v.id, l)))
        .collect();
    if !limited.is_empty() {
        parts.push(format!("thrust limits (N, N, N·m) {}", limited.join("; ")));
    }
    (!parts.is_empty()).then(|| parts.join("; "))
}

/// The text of `report.md` for `run`, with its `figures` inlined: the status, the
/// configuration, the metrics and restarts, the figures, and the model decisions that apply.
pub fn report(run: &RunDir, figures: &[PathBuf]) -> String {
    let r = &run.resolved;
    let mut md = String::new();
    let _ = writeln!(
        md,
        "# shoal run: {} on {}\n",
        r.mode.as_str(),
        r.topology_source
    );
    let status = match &run.summary {
        Some(x) => format!(
            "Completed: {} s simulated in {:.2} s wall ({:.1}x real time); `final_state_sha256` `{}`.",
            x.duration_s,
            x.wall_s,
            x.duration_s / x.wall_s,
            x.final_state_sha256
        ),
        None => {
            "The run did not complete (no `summary.json`): the figures show the telemetry it wrote."
                .into()
        }
    };
    let _ = writeln!(md, "{status}\n\n## Configuration\n");
    configuration(&mut md, r);
    if let Some(x) = &run.summary {
        metrics(&mut md, x);
    }
    md.push_str("\n## Figures\n\n");
    for f in figures
        .iter()
        .filter(|f| f.extension().is_some_and(|e| e == "png" || e == "gif"))
    {
        let rel = f.strip_prefix(&run.dir).unwrap_or(f);
        let name = f
            .file_stem()
            .map_or_else(String::new, |n| n.to_string_lossy().into_owned());
        let name = match f.extension().is_some_and(|e| e == "gif") {
            true => format!("{name} (animation)"),
            false => name,
        };
        let _ = writeln!(md, "![{name}]({})\n", rel.display());
    }
    md.push_str("## Model decisions that apply (docs/model-decisions.md)\n\n");
    for line in decisions(run) {
        let _ = writeln!(md, "- {line}");
    }
    md
}

/// `[a, b] s`.
fn window(w: [f64; 2]) -> String {
    format!("[{}, {}] s", fmt_f(w[0]), fmt_f(w[1]))
}
/// The configuration rows of layer 2: the law and its gains.
fn controller_rows(c: &crate::model::controller::ControllerConfig) -> Vec<(&'static str, String)> {
    use crate::model::controller::Kind;
    let mut rows = vec![("controller", c.kind.as_str().to_string())];
    match c.kind {
        Kind::Ddl => rows.extend([
            ("K₁, K₂", format!("{:?}, {:?}", c.k1, c.k2)),
            ("Γ, σ", format!("{}, {}", c.gamma, c.sigma)),
            (
                "virtual-control guard",
                format!("{} (units of ν)", c.virtual_control_limit),
            ),
        ]),
        Kind::Pid => {
            let g = c.pid.unwrap_or_default();
            rows.extend([
                (
                    "K_p, K_i, K_d",
                    format!("{:?}, {:?}, {:?}", g.kp, g.ki, g.kd),
                ),
                (
                    "integral and error guards",
                    format!("{:?}, {:?}", g.integral_limit, g.error_limit),
                ),
            ]);
        }
        Kind::Smc => {
            let g = c.smc.unwrap_or_default();
            rows.extend([
                ("Λ, K_d", format!("{:?}, {:?}", g.lambda, g.kd)),
                (
                    "switching gain, boundary layer",
                    format!("{:?}, {:?}", g.k_switch, g.boundary_layer),
                ),
                ("error guard", format!("{:?}", g.error_limit)),
            ]);
        }
        Kind::Adaptive => {
            let g = c.adaptive.unwrap_or_default();
            rows.extend([
                ("K₁, K₂", format!("{:?}, {:?}", g.k1, g.k2)),
                (
                    "Γ (mass, damping)",
                    format!("{}, {}", g.gamma_mass, g.gamma_damping),
                ),
                (
                    "projection box (mass, damping)",
                    format!("±{}, ±{}", g.mass_bound, g.damping_bound),
                ),
                ("error guard", format!("{:?}", g.error_limit)),
            ]);
        }
        Kind::Policy => {
            if let Some(n) = c.trained_policy() {
                rows.push((
                    "policy",
                    format!(
                        "MLP, hidden {:?}, {} parameters, τ scale {:?}, {}",
                        n.hidden,
                        n.params.len(),
                        n.action_scale,
                        if n.residual {
                            "a residual on the DDL law"
                        } else {
                            "replacing the DDL law"
                        }
                    ),
                ));
            }
        }
        Kind::Mpc => {
            let g = c.mpc.unwrap_or_default();
            rows.extend([
                ("horizon", format!("{} steps", g.horizon)),
                (
                    "Q (position, velocity), R",
                    format!("{:?}, {:?}, {:?}", g.q_position, g.q_velocity, g.r),
                ),
                (
                    "nominal model",
                    format!(
                        "mass × {}, damping × {}, no Δ",
                        g.mass_scale, g.damping_scale
                    ),
                ),
                (
                    "τ limit without the vehicle's",
                    g.tau_limit
                        .map_or_else(|| "none".to_string(), |l| format!("{l:?}")),
                ),
            ]);
        }
    }
    rows
}

/// The configuration table: the fixed rows, then the edges with link keys of their own.
fn configuration(md: &mut String, r: &crate::config::plan::Resolved) {
    let s = &r.scenario;
    let c = &s.controller;
    let l = &s.lattice;
    let mut rows: Vec<(&str, String)> = vec![
        ("mode", r.mode.as_str().into()),
        ("scenario", r.scenario_source.clone()),
        ("topology", r.topology_source.clone()),
        ("agents", s.vehicles.len().to_string()),
        ("duration", format!("{} s", s.duration_s)),
        ("step h, substeps", format!("{} s, {}", s.dt_s, s.substeps)),
        ("leader χ₀(0)", format!("{:?}", s.leader.chi0)),
        (
            "observer β₁, β₂",
            format!("{}, {} 1/s", s.observer.beta1, s.observer.beta2),
        ),
    ];
    match &r.law {
        Some(name) => rows.push(("controller", format!("{name} (the program's own law)"))),
        None => rows.extend(controller_rows(c)),
    }
    rows.extend([
        (
            "RBF lattice",
            format!(
                "{p}³ = {} neurons per output on {:?}..{:?}, width γ = {}",
                l.points_per_axis.pow(3),
                l.lower,
                l.upper,
                l.width,
                p = l.points_per_axis
            ),
        ),
        ("W̄ window", window(s.learning_window_s())),
        ("metrics window", window(s.metrics_window_s())),
        ("seed", s.seed.to_string()),
        ("channel (every edge)", describe_link(&s.channel.link)),
    ]);
    let t = &r.topology;
    let all_edges: Vec<&crate::world::topology::Edge> = t
        .edges
        .iter()
        .chain(t.epochs.iter().flat_map(|e| e.edges.iter()))
        .collect();
    // Edges with their own link keys, listed after the table's fixed rows.
    let edge_rows: Vec<(String, String)> = all_edges
        .iter()
        .filter(|e| e.link != crate::world::channel::LinkParams::default())
        .map(|e| {
            (
                format!("edge {} → {}", e.from, e.to),
                describe_link(&e.link),
            )
        })
        .collect();
    if !t.epochs.is_empty() {
        let starts: Vec<String> = t.epochs.iter().map(|e| fmt_f(e.from_s)).collect();
        rows.push((
            "switching graph",
            format!(
                "{} epochs from t = {} s{}",
                t.epochs.len(),
                starts.join(", "),
                t.jointly_connected_dwell_s
                    .map_or(String::new(), |d| format!(
                        "; jointly connected over {} s",
                        fmt_f(d)
                    ))
            ),
        ));
    }
    rows.push((
        "environment",
        describe_environment(s)
            .unwrap_or_else(|| "still water, exact sensors, no thrust limits".into()),
    ));
    let f = &r.faults;
    if !f.kills.is_empty() {
        let kills: Vec<String> = f.kills.iter().map(ToString::to_string).collect();
        rows.push(("kills", kills.join(", ")));
    }
    rows.push((
        "restarts",
        format!(
            "rejoin observer {}, budget {} in {} s",
            f.rejoin_observer.as_str(),
            f.max_restarts,
            f.restart_window_s
        ),
    ));
    md.push_str("| setting | value |\n|---|---|\n");
    for (k, v) in rows
        .into_iter()
        .map(|(k, v)| (k.to_string(), v))
        .chain(edge_rows)
    {
        let _ = writeln!(md, "| {k} | {} |", v.replace('|', "\\|"));
    }
}

/// The metrics per agent and the restarts of a completed run.
fn metrics(md: &mut String, x: &crate::output::metrics::Summary) {
    let _ = writeln!(
        md,
        "\n## Metrics (`summary.json`, window {})\n",
        window(x.metrics_window_s)
    );
    md.push_str("| agent | tracking RMS (m) | tracking max (m) | heading RMS (rad) | observer error | approx. rel. RMS k = 1, 2, 3 | restarts | recovery (s) | peak after rejoin (m) |\n|---|---|---|---|---|---|---|---|---|\n");
    for a in &x.agents {
        let _ = writeln!(
            md,
            "| {} | {} | {} | {} | {} | {}, {}, {} | {} | {} | {} |",
            a.id,
            fmt_f(a.tracking_rms_m),
            fmt_f(a.tracking_max_m),
            fmt_f(a.heading_rms_rad),
            fmt_f(a.observer_error_final),
            fmt_f(a.approx_rel_rms[0]),
            fmt_f(a.approx_rel_rms[1]),
            fmt_f(a.approx_rel_rms[2]),
            a.restarts,
            opt(a.recovery_s),
            opt(a.peak_error_after_rejoin_m)
        );
    }
    if !x.restarts.is_empty() {
        let _ = writeln!(
            md,
            "\n## Restarts (recovered: back under {} m)\n",
            fmt_f(x.recovery_threshold_m)
        );
        md.push_str("| agent | t (s) | reason | attempts | down (wall ms) | own peak error (m) | own recovery (s) |\n|---|---|---|---|---|---|---|\n");
        for rs in &x.restarts {
            let own = &rs.effects[rs.agent as usize - 1];
            let _ = writeln!(
                md,
                "| {} | {} | {} | {} | {:.1} | {} | {} |",
                rs.agent,
                fmt_f(rs.t_s),
                rs.reason.as_str(),
                rs.attempts,
                rs.downtime_wall_ms,
                fmt_f(own.peak_error_m),
                opt(own.recovery_s)
            );
        }
    }
}

/// The model decisions (docs/model-decisions.md) that apply to `run`.
fn decisions(run: &RunDir) -> Vec<String> {
    let r = &run.resolved;
    let s = &r.scenario;
    let c = &s.controller;
    let mut d: Vec<String> = vec![
        "§1–§3, §10–§11: the Fossen 3-DOF plant with the sign fixes, Z = ν, s(Z) = exp(−‖Z − μ‖²/γ²).".into(),
        match s.neighbour_hold {
            crate::model::observer::NeighbourHold::Zoh => "§16–§17, B1: estimates are held over each step (zero-order hold); on the ring this lag is most of the true-reference tracking error.".into(),
            crate::model::observer::NeighbourHold::Model => "§16–§17, B11: each held estimate is propagated with its sender's own Â (model hold), which is exact at consensus: the held estimates do not lag.".into(),
        },
        "B4: tracking is measured against the *true* reference η₀ + dᵢ; F for the approximation error uses central differences of α.".into(),
    ];
    let a = s.leader.chi0[5];
    d.push(if (a - 80f64.to_radians()).abs() < 1e-12 {
        "§5a, B8: the leader's heading amplitude is read in degrees (80° = 1.396 rad).".into()
    } else {
        format!(
            "§5a, B8: the leader's heading amplitude χ₀(0)[5] is {} rad, not the degrees reading (80° = 1.396 rad).",
            fmt_f(a)
        )
    });
    d.push(if c.virtual_control_limit.is_finite() {
        format!(
            "§13–§14: the printed scenario diverges; α is clamped to ±{} (shoal's one guard).",
            c.virtual_control_limit
        )
    } else {
        "§13, B2: no guard (`virtual_control_limit = inf`): the printed scenario, which diverges."
            .into()
    });
    match r.mode {
        Mode::Learn => {
            d.push("§12, B5: W̄ is the discrete mean of Ŵ(t_k) over the W̄ window.".into())
        }
        Mode::Recall => {
            d.push("eq. (42): the constant-W̄ law with W̄ loaded from the knowledge files.".into())
        }
    }
    if run.links.is_some() {
        d.push("B13: estimates travel over links that delay, space and lose them; arrival is quantised to step boundaries, a neighbour never heard from contributes nothing (`links.csv`, figure `links`).".into());
    }
    if describe_environment(s).is_some() {
        d.push("B14: the current enters through the relative velocity (Fossen), the controller sees noisy η, ν held over each step, the thrusters clamp τ.".into());
    }
    if run.summary.as_ref().is_some_and(|x| !x.restarts.is_empty()) {
        d.push("B9–B10: restarts at a step boundary from the vehicle's state and W̄; recovery against `metrics.recovery_threshold_m`.".into());
    }
    d
}

/// Writes `run.dir/report.md` (atomically); returns its path.
pub fn write_report(run: &RunDir, figures: &[PathBuf]) -> Result<PathBuf, FigureError> {
    let path = run.dir.join("report.md");
    crate::model::weights::write_atomic(&path, report(run, figures).as_bytes()).map_err(
        |source| FigureError::Read {
            file: path.clone(),
            source,
        },
    )?;
    Ok(path)
}

/// Draws the figures of the run in `dir` and writes its report; returns the files. The
/// animation is drawn on a thread of its own beside the other figures.
pub fn figures_and_report(dir: &Path, agent: u32) -> Result<Vec<PathBuf>, FigureError> {
    let run = RunDir::load(dir)?;
    let out = dir.join("figures");
    let mut files = Vec::new();
    let gif = std::thread::scope(|s| {
        let gif = s.spawn(|| crate::output::figures::animation::animate(&run, &out));
        let figures = (|| {
            for fig in crate::output::figures::paper_figures(&run, agent)? {
                files.extend(crate::output::figures::render(&fig, &out)?);
            }
            Ok::<(), FigureError>(())
        })();
        let gif = gif.join().unwrap_or_else(|_| {
            Err(FigureError::Draw {
                file: out.join("formation.gif"),
                why: "the animation's thread panicked".into(),
            })
        });
        figures.and(gif)
    })?;
    files.push(gif);
    let report = write_report(&run, &files)?;
    files.push(report);
    Ok(files)
}

/// `supervisor compare LEARN RECALL`: both completed runs' tracking errors per agent in one
/// figure (Fig. 10) in `out` (default `RECALL/figures/`), and their metrics side by side as
/// a table. Returns the table and the figure files.
pub fn compare(
    learn: &Path,
    recall: &Path,
    out: Option<&Path>,
) -> Result<(String, Vec<PathBuf>), FigureError> {
    let (l, r) = (RunDir::load(learn)?, RunDir::load(recall)?);
    let (Some(ls), Some(rs)) = (&l.summary, &r.summary) else {
        return Err(FigureError::Usage(format!(
            "{}: compare needs two completed runs (with summary.json)",
            if l.summary.is_none() { learn } else { recall }.display()
        )));
    };
    if l.telemetry.agents() != r.telemetry.agents() {
        return Err(FigureError::Usage(format!(
            "{} and {} have different agents",
            learn.display(),
            recall.display()
        )));
    }
    let dir = out.map_or_else(|| recall.join("figures"), Path::to_path_buf);
    let files =
        crate::output::figures::render(&crate::output::figures::compare_figure(&l, &r), &dir)?;
    let mut table = format!(
        "{:>5}  {:>23}  {:>23}  {:>23}  {:>31}\n",
        "agent",
        "tracking_rms_m L / R",
        "tracking_max_m L / R",
        "observer_err L / R",
        "approx_rel_rms (mean of 3) L / R"
    );
    let mean = |a: &[f64; 3]| (a[0] + a[1] + a[2]) / 3.0;
    for (a, b) in ls.agents.iter().zip(&rs.agents) {
        let _ = writeln!(
            table,
            "{:>5}  {:>11.3e} {:>11.3e}  {:>11.3e} {:>11.3e}  {:>11.3e} {:>11.3e}  {:>15.4} {:>15.4}",
            a.id,
            a.tracking_rms_m,
            b.tracking_rms_m,
            a.tracking_max_m,
            b.tracking_max_m,
            a.observer_error_final,
            b.observer_error_final,
            mean(&a.approx_rel_rms),
            mean(&b.approx_rel_rms)
        );
    }
    let _ = write!(
        table,
        "L = {} ({}), R = {} ({})",
        learn.display(),
        ls.mode,
        recall.display(),
        rs.mode
    );
    Ok((table, files.to_vec()))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::faults::Faults;
    use crate::config::plan::Resolved;
    use crate::config::scenario::Scenario;
    use crate::model::observer::NeighbourHold;
    use crate::output::figures::csv::CsvTable;
    use crate::world::topology::Topology;

    fn report_of(scenario: Scenario) -> String {
        let run = RunDir {
            dir: PathBuf::from("run"),
            resolved: Resolved {
                mode: Mode::Learn,
                scenario_source: "test".into(),
                topology_source: "ring".into(),
                scenario,
                topology: Topology::ring(5).file().clone(),
                faults: Faults::default(),
                fleet: None,
                start: None,
                law: None,
            },
            summary: None,
            telemetry: CsvTable::default(),
            weights_sample: None,
            links: None,
        };
        report(&run, &[PathBuf::from("run/figures/formation.gif")])
    }

    /// The decisions section, and whether it names B1 (not B11, B13 …).
    fn decisions(md: &str) -> (&str, bool) {
        let d = &md[md.find("## Model decisions that apply").unwrap()..];
        let b1 = d
            .match_indices("B1")
            .any(|(i, _)| !d[i + 2..].starts_with(|c: char| c.is_ascii_digit()));
        (d, b1)
    }

    #[test]
    fn the_model_decisions_match_the_run() {
        // The default: model hold, the heading in degrees.
        let paper = Scenario::paper();
        assert_eq!(paper.neighbour_hold, NeighbourHold::Model);
        let md = report_of(paper.clone());
        let (d, b1) = decisions(&md);
        assert!(
            !b1 && !d.contains("zero-order") && !d.contains("lag is"),
            "{d}"
        );
        assert!(d.contains("B11") && d.contains("model hold"), "{d}");
        assert!(
            d.contains("heading amplitude is read in degrees (80° = 1.396 rad)"),
            "{d}"
        );
        assert!(!d.contains("rad/s"), "{d}");
        assert!(
            md.contains("![formation (animation)](figures/formation.gif)"),
            "{md}"
        );
        // The zero-order hold: B1's lag, not B11.
        let zoh = Scenario {
            neighbour_hold: NeighbourHold::Zoh,
            ..paper.clone()
        };
        let md = report_of(zoh);
        let (d, b1) = decisions(&md);
        assert!(
            b1 && d.contains("zero-order hold") && d.contains("lag"),
            "{d}"
        );
        assert!(!d.contains("B11"), "{d}");
        // The literal reading: a heading amplitude in rad.
        let mut radians = paper;
        radians.leader.chi0[5] = 80.0;
        let md = report_of(radians);
        let (d, _) = decisions(&md);
        assert!(
            d.contains("heading amplitude χ₀(0)[5] is 80 rad, not the degrees reading"),
            "{d}"
        );
        assert!(!d.contains("rad/s") && !d.contains("yaw rate"), "{d}");
    }
}
