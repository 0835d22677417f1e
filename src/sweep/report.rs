//! The sweep's `report.md`: what was swept, how the runs ended, the KPIs per point (mean
//! over its seeds) and the figures.

use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use super::error::SweepError;
use super::figures::draw_all;
use super::progress::clock;
use super::spec::{Sweep, show};
use super::table::{KPI_COLUMNS, RunResult, Status};
use crate::model::weights::write_atomic;

/// The KPIs in the report's table (indices into [`KPI_COLUMNS`]).
const TABLE: [usize; 5] = [1, 2, 4, 6, 7];

fn num(v: f64) -> String {
    if v.is_infinite() {
        "∞".into()
    } else if v.is_nan() {
        "–".into()
    } else {
        format!("{v:.3e}")
    }
}

/// The mean of `vals`, and their range when they differ: `1.2e-3 (1.1e-3–1.4e-3)`.
fn cell(vals: &[f64]) -> String {
    if vals.is_empty() {
        return "–".into();
    }
    let mean = vals.iter().sum::<f64>() / vals.len() as f64;
    let lo = vals.iter().copied().fold(f64::INFINITY, f64::min);
    let hi = vals.iter().copied().fold(f64::NEG_INFINITY, f64::max);
    if lo == hi {
        num(mean)
    } else {
        format!("{} ({}–{})", num(mean), num(lo), num(hi))
    }
}

/// Draws the figures and writes `report.md` into `out`; returns the files.
pub fn write(
    sweep: &Sweep,
    out: &Path,
    outcomes: &[RunResult],
    wall_s: f64,
    missing: &[usize],
) -> Result<Vec<PathBuf>, SweepError> {
    let fig_dir = out.join("figures");
    let mut files = draw_all(sweep, &fig_dir, outcomes)?;
    let mut r = String::new();
    overview(&mut r, sweep, outcomes, wall_s);
    axes(&mut r, sweep);
    kpis(&mut r, sweep, outcomes);
    incomplete(&mut r, outcomes);
    if !missing.is_empty() {
        let _ = writeln!(
            r,
            "\n## Runs still missing\n\n{} runs have no result yet: {} (`supervisor sweep FILE --out DIR --runs {}` runs them; then `--collect` again).",
            missing.len(),
            super::select::ranges(missing),
            super::select::ranges(missing)
        );
    }
    let _ = writeln!(r, "\n## Figures\n");
    let pngs: Vec<&PathBuf> = files
        .iter()
        .filter(|f| f.extension().is_some_and(|e| e == "png"))
        .collect();
    if pngs.is_empty() {
        let _ = writeln!(r, "None (no axis has two values).");
    }
    for f in pngs {
        let name = f.file_name().expect("a file").to_string_lossy();
        let _ = writeln!(r, "![{name}](figures/{name})\n");
    }
    let _ = writeln!(
        r,
        "\n## Columns of sweep.csv\n\n`index`, one column per axis, `seed`, `status` (ok, diverged, failed), `reason`, `wall_s`, `agents`, then:\n"
    );
    for (c, what) in KPI_COLUMNS {
        let _ = writeln!(r, "- `{c}`: {what}");
    }
    let _ = writeln!(r, "- `final_state_sha256`: the run's");
    let path = out.join("report.md");
    write_atomic(&path, r.as_bytes()).map_err(|source| SweepError::Output {
        file: path.clone(),
        source,
    })?;
    files.push(path);
    if let Some(spec) = &sweep.benchmark {
        files.extend(super::benchmark::write(
            sweep, spec, out, outcomes, missing,
        )?);
    }
    Ok(files)
}

/// The title and the table of what was swept and how the runs ended.
fn overview(r: &mut String, sweep: &Sweep, outcomes: &[RunResult], wall_s: f64) {
    let count = |s: Status| outcomes.iter().filter(|o| o.status == s).count();
    let _ = writeln!(r, "# Sweep `{}`\n", sweep.name);
    let _ = writeln!(r, "| | |\n|---|---|");
    let _ = writeln!(
        r,
        "| sweep file | `{}` (copied to `sweep.toml`) |",
        sweep.file.display()
    );
    let _ = writeln!(r, "| base scenario | `{}` |", sweep.scenario_source);
    let _ = writeln!(r, "| mode | {} |", sweep.mode.as_str());
    let _ = writeln!(
        r,
        "| seeds | {} |",
        if sweep.seeds.is_empty() {
            "the scenario's".to_string()
        } else {
            sweep
                .seeds
                .iter()
                .map(u64::to_string)
                .collect::<Vec<_>>()
                .join(", ")
        }
    );
    let _ = writeln!(
        r,
        "| runs | {} ({} completed, {} diverged, {} failed) |",
        outcomes.len(),
        count(Status::Ok),
        count(Status::Diverged),
        count(Status::Failed)
    );
    let run_wall: f64 = outcomes.iter().map(|o| o.wall_s).sum();
    let _ = writeln!(
        r,
        "| wall time | {} for this invocation; the runs' own {} in all |\n",
        clock(wall_s),
        clock(run_wall)
    );
}

/// The axes: their values and which vary together.
fn axes(r: &mut String, sweep: &Sweep) {
    let _ = writeln!(r, "## Axes\n");
    if sweep.axes.is_empty() {
        let _ = writeln!(r, "None: every run is the base scenario (with its seed).\n");
    } else {
        let _ = writeln!(r, "| axis | values | varies with |\n|---|---|---|");
        for a in &sweep.axes {
            let with: Vec<&str> = sweep
                .axes
                .iter()
                .filter(|b| b.group == a.group && b.key != a.key)
                .map(|b| b.key.as_str())
                .collect();
            let _ = writeln!(
                r,
                "| `{}` | {} | {} |",
                a.key,
                a.values.iter().map(show).collect::<Vec<_>>().join(", "),
                if with.is_empty() {
                    "(crossed with the others)".into()
                } else {
                    with.join(", ")
                }
            );
        }
        r.push('\n');
    }
}

/// The KPIs per point: the mean over its completed runs, and their range.
fn kpis(r: &mut String, sweep: &Sweep, outcomes: &[RunResult]) {
    let _ = writeln!(
        r,
        "## KPIs per point\n\nThe mean over the point's completed runs (its seeds), and their range where they differ.\n"
    );
    let mut header: Vec<String> = sweep.axes.iter().map(|a| format!("`{}`", a.key)).collect();
    header.push("completed".into());
    header.extend(TABLE.iter().map(|&c| KPI_COLUMNS[c].0.to_string()));
    let _ = writeln!(r, "| {} |", header.join(" | "));
    let _ = writeln!(r, "|{}", "---|".repeat(header.len()));
    let mut points: Vec<&Vec<String>> = Vec::new();
    for o in outcomes {
        if !points.contains(&&o.params) {
            points.push(&o.params);
        }
    }
    for p in points {
        let runs: Vec<&RunResult> = outcomes.iter().filter(|o| &o.params == p).collect();
        let ok: Vec<&RunResult> = runs
            .iter()
            .copied()
            .filter(|o| o.status == Status::Ok)
            .collect();
        let mut row: Vec<String> = p.clone();
        row.push(format!("{}/{}", ok.len(), runs.len()));
        for &c in &TABLE {
            let vals: Vec<f64> = ok
                .iter()
                .filter_map(|o| o.kpi.as_ref().map(|k| k.all()[c]))
                .collect();
            row.push(cell(&vals));
        }
        let _ = writeln!(r, "| {} |", row.join(" | "));
    }
}

/// The runs that diverged or failed, with why.
fn incomplete(r: &mut String, outcomes: &[RunResult]) {
    let bad: Vec<&RunResult> = outcomes.iter().filter(|o| o.status != Status::Ok).collect();
    if !bad.is_empty() {
        let _ = writeln!(
            r,
            "\n## Runs that did not complete\n\n| run | seed | status | reason |\n|---|---|---|---|"
        );
        for o in bad {
            let _ = writeln!(
                r,
                "| {} | {} | {} | {} |",
                o.index,
                o.seed.map_or("–".into(), |s| s.to_string()),
                o.status.as_str(),
                o.reason.replace('|', "\\|").replace('\n', " ")
            );
        }
    }
}
