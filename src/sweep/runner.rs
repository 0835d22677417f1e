//! Running a sweep: every run planned first, then `jobs` at once, each into its own
//! directory, a result file per finished run and `sweep.csv` rewritten after each, so an
//! interrupted sweep leaves every finished run usable and `--resume` reruns only the rest.

use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU64, AtomicUsize, Ordering};
use std::sync::mpsc;
use std::time::{Duration, Instant};

use super::error::SweepError;
use super::progress::Progress;
use super::select::{Selection, ranges};
use super::spec::{Point, Sweep};
use super::table::{Kpi, RunResult, Status, csv, params};
use crate::config::plan::Plan;
use crate::model::weights::write_atomic;
use crate::output::Outputs;
use crate::output::metrics::Summary;
use crate::run::error::RunError;
use crate::run::ipc::service::Existing;
use crate::run::ipc::{IpcOptions, MultiProcess};
use crate::run::signals::Watch;
use crate::run::{Backend, Run};

/// What each run keeps besides `summary.json` and `resolved.toml` (`--keep`).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct Keep {
    /// `telemetry.csv`, `weights_sample.csv`, `links.csv`.
    pub telemetry: bool,
    /// `weights/` (learning runs).
    pub weights: bool,
    /// The run's figures and report.md (implies the telemetry they are drawn from).
    pub figures: bool,
    /// `run.mcap` ([`crate::output::viewer`]).
    pub mcap: bool,
}

impl std::str::FromStr for Keep {
    type Err = String;
    /// A comma-separated list of `telemetry`, `weights`, `figures`, `mcap`.
    fn from_str(s: &str) -> Result<Self, String> {
        let mut k = Keep::default();
        for part in s.split(',').map(str::trim).filter(|p| !p.is_empty()) {
            match part {
                "telemetry" => k.telemetry = true,
                "weights" => k.weights = true,
                "figures" => k.figures = true,
                "mcap" => k.mcap = true,
                other => {
                    return Err(format!(
                        "{other:?} is not an output a run can keep (telemetry, weights, figures, mcap)"
                    ));
                }
            }
        }
        Ok(k)
    }
}

/// How the runs of a multi-process sweep start their agents.
#[derive(Debug, Clone)]
pub struct AgentProcesses {
    /// The `agent` binary.
    pub agent_bin: PathBuf,
    /// Arguments before the agent's own ([`crate::run::ipc::MultiProcess::agent_args`]).
    pub agent_args: Vec<std::ffi::OsString>,
    /// iceoryx2 prefix (each run also gets its own run id).
    pub prefix: Option<String>,
    /// iceoryx2 root path.
    pub root: Option<PathBuf>,
    /// The step timeout of every run.
    pub step_timeout: Duration,
}

/// How to run a sweep.
#[derive(Debug, Clone)]
pub struct Options {
    /// The output directory.
    pub out: PathBuf,
    /// Runs at once (≥ 1).
    pub jobs: usize,
    /// Finish the sweep in `out`: skip every run whose result is complete.
    pub resume: bool,
    /// Replace a sweep already in `out`.
    pub fresh: bool,
    /// One process per agent (default: every run in-process).
    pub multi_process: Option<AgentProcesses>,
    /// What each run keeps besides summary.json and resolved.toml.
    pub keep: Keep,
    /// Where the runs learn that they should stop (default: SIGINT and SIGTERM).
    pub watch: Watch,
    /// Which runs this process runs (default: all of them; [`super::select`]). A part
    /// (a shard, a list of runs) finishes what is not complete in `out`, as `resume` does,
    /// and writes only its runs' directories: `--collect` ([`collect`]) writes the rest.
    pub select: Selection,
}

/// What a sweep did.
#[derive(Debug, Clone)]
pub struct Finished {
    /// The outcome of every run selected, by index.
    pub outcomes: Vec<RunResult>,
    /// Which runs were selected (the files below are written only for all of them).
    pub selection: Selection,
    /// How many were found complete and not run again (`--resume`).
    pub skipped: usize,
    /// Wall time of this invocation, s.
    pub wall_s: f64,
    /// The files of `figures/` and `report.md`.
    pub files: Vec<PathBuf>,
}

impl Options {
    /// The options of a sweep of `sweep` into `out` (default `runs/sweep-<name>`) with `jobs`
    /// runs at once (default: one per core); not resumed, not replaced, in-process, keeping
    /// nothing but summaries.
    pub fn new(sweep: &Sweep, out: Option<PathBuf>, jobs: Option<usize>) -> Self {
        Self {
            out: out.unwrap_or_else(|| PathBuf::from("runs").join(format!("sweep-{}", sweep.name))),
            jobs: jobs.unwrap_or_else(|| {
                std::thread::available_parallelism().map_or(1, std::num::NonZeroUsize::get)
            }),
            resume: false,
            fresh: false,
            multi_process: None,
            keep: Keep::default(),
            watch: Watch::Signals,
            select: Selection::All,
        }
    }

    /// What the sweep does, in one line: `sweep smoke of 8 runs (2 axes, 2 seeds), 2 at once,
    /// in-process -> runs/sweep-smoke`.
    pub fn describe(&self, sweep: &Sweep) -> String {
        format!(
            "sweep {} of {} runs ({} axes{}){}, {} at once{} -> {}",
            sweep.name,
            sweep.points().len(),
            sweep.axes.len(),
            if sweep.seeds.is_empty() {
                String::new()
            } else {
                format!(", {} seeds", sweep.seeds.len())
            },
            if self.select.is_part() {
                format!(": {}", self.select)
            } else {
                String::new()
            },
            self.jobs,
            if self.multi_process.is_some() {
                ", agent processes"
            } else {
                ", in-process"
            },
            self.out.display()
        )
    }
}

impl Finished {
    /// What the sweep did, in two lines: the runs by status and the wall time, then where
    /// the outputs are.
    pub fn describe(&self, out: &Path) -> String {
        let runs = format!(
            "{} runs: {} ({} were complete already); wall {:.1} s",
            self.outcomes.len(),
            tally(&self.outcomes),
            self.skipped,
            self.wall_s,
        );
        if self.selection.is_part() {
            format!(
                "{}: {runs}\nruns in {}/runs; once every part is done, --collect writes sweep.csv, figures and report.md",
                self.selection,
                out.display()
            )
        } else {
            format!(
                "{runs}\noutputs in {}: sweep.csv, report.md, {} figure files",
                out.display(),
                self.files.len().saturating_sub(1)
            )
        }
    }
}

/// `3 completed, 1 diverged, 0 failed`.
fn tally(outcomes: &[RunResult]) -> String {
    let count = |s: Status| outcomes.iter().filter(|o| o.status == s).count();
    format!(
        "{} completed, {} diverged, {} failed",
        count(Status::Ok),
        count(Status::Diverged),
        count(Status::Failed)
    )
}

/// The directory of run `index`.
pub fn run_dir(out: &Path, index: usize) -> PathBuf {
    out.join("runs").join(format!("{index:04}"))
}

const RESULT: &str = "result.json";

fn out_err(file: &Path) -> impl FnOnce(std::io::Error) -> SweepError + '_ {
    move |source| SweepError::Output {
        file: file.to_path_buf(),
        source,
    }
}

/// The outcome recorded in `dir`, if it is complete and is `point`'s.
fn recorded(dir: &Path, point: &Point) -> Option<RunResult> {
    let o: RunResult =
        serde_json::from_str(&std::fs::read_to_string(dir.join(RESULT)).ok()?).ok()?;
    let summary_ok = || {
        std::fs::read_to_string(dir.join("summary.json"))
            .ok()
            .and_then(|t| serde_json::from_str::<Summary>(&t).ok())
            .is_some()
    };
    (o.index == point.index
        && o.params == params(point)
        && o.seed == point.seed
        && (o.status != Status::Ok || summary_ok()))
    .then_some(o)
}

/// A name no other process, thread or machine sharing `out` uses: the host, the process and
/// a count within it (for temporary files and directories beside what they become).
fn unique_tag() -> String {
    static COUNT: AtomicUsize = AtomicUsize::new(0);
    let host = std::fs::read_to_string("/proc/sys/kernel/hostname")
        .map(|h| h.trim().replace(['/', '.'], "_"))
        .unwrap_or_else(|_| "host".into());
    format!(
        "{host}-{}-{}",
        std::process::id(),
        COUNT.fetch_add(1, Ordering::Relaxed)
    )
}

/// Writes `text` as `path` unless it exists (atomic on NFS as well: a hard link of a
/// complete temporary file), then checks that `path` holds `text`: the first of several
/// processes to start a sweep in a directory keeps its sweep file there, the others compare.
fn claim(path: &Path, text: &str, sweep: &Sweep, out: &Path) -> Result<(), SweepError> {
    if !path.exists() {
        let name = path.file_name().expect("a file name").to_string_lossy();
        let tmp = path.with_file_name(format!(".{name}.{}", unique_tag()));
        write_atomic(&tmp, text.as_bytes()).map_err(out_err(&tmp))?;
        let linked = std::fs::hard_link(&tmp, path);
        let _ = std::fs::remove_file(&tmp);
        match linked {
            Ok(()) => return Ok(()),
            Err(e) if e.kind() == std::io::ErrorKind::AlreadyExists => {}
            Err(e) => return Err(out_err(path)(e)),
        }
    }
    let before = std::fs::read_to_string(path).map_err(out_err(path))?;
    if before != text {
        return Err(SweepError::Changed {
            dir: out.to_path_buf(),
            file: sweep.file.clone(),
        });
    }
    Ok(())
}

/// Prepares `out`: refuses to mix two sweeps, keeps the sweep file's text beside the runs.
/// A part of a sweep ([`Selection::is_part`]) expects other parts there: it finishes what
/// is not complete and never removes anything.
fn prepare_out(sweep: &Sweep, opts: &Options) -> Result<(), SweepError> {
    let out = &opts.out;
    let copy = out.join("sweep.toml");
    if opts.fresh && opts.select.is_part() {
        return Err(SweepError::Conflict(format!(
            "--fresh with {}: replacing {} would remove what the other parts ran; run --fresh once without a part, or start in an empty --out",
            opts.select,
            out.display()
        )));
    }
    if copy.exists() {
        if opts.fresh {
            for name in ["runs", "figures"] {
                let p = out.join(name);
                if p.is_dir() {
                    std::fs::remove_dir_all(&p).map_err(out_err(&p))?;
                }
            }
            for name in ["sweep.csv", "report.md", "sweep.toml"] {
                let p = out.join(name);
                if p.exists() {
                    std::fs::remove_file(&p).map_err(out_err(&p))?;
                }
            }
        } else if !opts.resume && !opts.select.is_part() {
            return Err(SweepError::Exists { dir: out.clone() });
        }
    }
    std::fs::create_dir_all(out.join("runs")).map_err(out_err(out))?;
    claim(&copy, &sweep.text, sweep, out)
}

/// Plans every run of `sweep` (what a sweep checks before anything runs): any that cannot
/// be planned is refused, naming the run and why, all of them in one error; runs refused for
/// the same reason are named once, together (`runs 0-239 (240 runs; the first: …)`).
pub fn plan_all(sweep: &Sweep) -> Result<Vec<Plan>, SweepError> {
    // (why, the runs, the first run's parameters), in order of first appearance.
    let mut refused: Vec<(String, Vec<usize>, String)> = Vec::new();
    let mut plans = Vec::new();
    for p in &sweep.points() {
        match sweep.plan(p) {
            Ok(plan) => plans.push(plan),
            Err(e) => {
                let why = e.to_string();
                match refused.iter_mut().find(|(w, _, _)| *w == why) {
                    Some((_, runs, _)) => runs.push(p.index),
                    None => refused.push((why, vec![p.index], describe(sweep, p))),
                }
            }
        }
    }
    if !refused.is_empty() {
        let problems = refused
            .into_iter()
            .map(|(why, runs, first)| match runs.len() {
                1 => format!("run {} ({first}): {why}", runs[0]),
                n => format!(
                    "runs {} ({n} runs; the first: {first}): {why}",
                    super::select::ranges(&runs)
                ),
            })
            .collect();
        return Err(SweepError::Invalid {
            file: sweep.file.display().to_string(),
            problems,
        });
    }
    Ok(plans)
}

/// The plan of one point, or the problem naming the run and why.
fn plan_point(sweep: &Sweep, p: &Point) -> Result<Plan, String> {
    sweep
        .plan(p)
        .map_err(|e| format!("run {} ({}): {e}", p.index, describe(sweep, p)))
}

/// What every way of running a sweep does first ([`Begun`]): checks the selection, plans
/// every run, prepares `out` and reads the outcomes of the selected runs already complete
/// there (with `resume`, or for a part).
fn begin(sweep: &Sweep, opts: &Options) -> Result<Begun, SweepError> {
    let points = sweep.points();
    opts.select
        .check(points.len())
        .map_err(SweepError::Conflict)?;
    let plans = plan_all(sweep)?;
    prepare_out(sweep, opts)?;
    let outcomes: Vec<Option<RunResult>> = points
        .iter()
        .map(|p| {
            if (opts.resume || opts.select.is_part()) && opts.select.has(p.index) {
                recorded(&run_dir(&opts.out, p.index), p)
            } else {
                None
            }
        })
        .collect();
    let todo = (0..points.len())
        .filter(|&i| opts.select.has(i) && outcomes[i].is_none())
        .collect();
    Ok(Begun {
        plans,
        outcomes,
        todo,
    })
}

/// A sweep ready to run ([`begin`]).
struct Begun {
    /// Every run's plan, by index.
    plans: Vec<Plan>,
    /// The outcome of every selected run complete already, by index.
    outcomes: Vec<Option<RunResult>>,
    /// The selected runs to run.
    todo: Vec<usize>,
}

/// Prepares a sweep that an outside executor runs point by point ([`run_point`], then
/// [`collect`]): everything [`run`] checks and writes before its first run; returns the
/// selected runs that are not complete in `opts.out`.
pub fn pending(sweep: &Sweep, opts: &Options) -> Result<Vec<usize>, SweepError> {
    Ok(begin(sweep, opts)?.todo)
}

/// The work of one step of a run of `plan`, for the progress: agents × neurons (P³).
fn work(plan: &Plan) -> u64 {
    let p = u64::from(plan.scenario.lattice.points_per_axis);
    u64::from(plan.topology.agents()) * p * p * p
}

/// How often [`Progress::tick`] hears of the work done while the runs go on, ms.
const PROGRESS_TICK_MS: u64 = 250;

/// The runs one invocation of a sweep runs ([`run`]).
struct Runs<'a> {
    sweep: &'a Sweep,
    opts: &'a Options,
    /// Every run's plan and point, by index.
    plans: &'a [Plan],
    points: &'a [Point],
    /// The runs to run, in order.
    todo: &'a [usize],
}

impl Runs<'_> {
    /// Runs every run of `todo`, `opts.jobs` at once, each on a thread taking the next until
    /// none is left or a stop is asked; each finished run's outcome into `outcomes` (and
    /// `sweep.csv` rewritten, unless this is a part of the sweep) as it comes. The first
    /// error of a run that is not an interruption is returned once every thread is done.
    fn run(
        &self,
        outcomes: &mut [Option<RunResult>],
        progress: &mut dyn Progress,
    ) -> Result<(), SweepError> {
        let Runs {
            sweep,
            opts,
            plans,
            points,
            todo,
        } = *self;
        let part = opts.select.is_part();
        let next = AtomicUsize::new(0);
        let done_work = AtomicU64::new(0);
        let (tx, rx) = mpsc::channel::<(usize, Result<RunResult, SweepError>)>();
        let pid = std::process::id();
        std::thread::scope(|scope| -> Result<(), SweepError> {
            for _ in 0..opts.jobs.max(1).min(todo.len().max(1)) {
                let tx = tx.clone();
                let (next, done_work) = (&next, &done_work);
                scope.spawn(move || {
                    loop {
                        if opts.watch.requested().is_some() {
                            break;
                        }
                        let t = next.fetch_add(1, Ordering::SeqCst);
                        let Some(&i) = todo.get(t) else { break };
                        let unit = work(&plans[i]);
                        let mut tick = |_k: u64| {
                            done_work.fetch_add(unit, Ordering::Relaxed);
                        };
                        let r = execute(
                            &plans[i],
                            &points[i],
                            &opts.out,
                            opts,
                            sweep.weights_of(&points[i]).as_deref(),
                            pid,
                            &mut tick,
                        );
                        let stop = matches!(r, Err(SweepError::Interrupted { .. }));
                        if tx.send((i, r)).is_err() || stop {
                            break;
                        }
                    }
                });
            }
            drop(tx);
            let mut first_error = None;
            loop {
                match rx.recv_timeout(Duration::from_millis(PROGRESS_TICK_MS)) {
                    Ok((i, Ok(o))) => {
                        progress.finished(&o, &describe(sweep, &points[i]));
                        outcomes[i] = Some(o);
                        if !part {
                            write_csv(sweep, &opts.out, outcomes)?;
                        }
                    }
                    Ok((_, Err(SweepError::Interrupted { .. }))) => {}
                    Ok((_, Err(e))) => {
                        first_error.get_or_insert(e);
                    }
                    Err(mpsc::RecvTimeoutError::Timeout) => {
                        progress.tick(done_work.load(Ordering::Relaxed));
                    }
                    Err(mpsc::RecvTimeoutError::Disconnected) => break,
                }
            }
            first_error.map_or(Ok(()), Err)
        })
    }
}

/// Runs `sweep` (module docs of [`crate::sweep`]): plans every run (any that cannot be
/// planned stops the sweep before anything is written, naming the run and why), then runs
/// what is selected and not complete, `opts.jobs` at once. SIGINT and SIGTERM stop it after
/// writing `sweep.csv` of the finished runs ([`SweepError::Interrupted`]). A part of a sweep
/// ([`Options::select`]) writes only its runs' directories.
pub fn run(
    sweep: &Sweep,
    opts: &Options,
    progress: &mut dyn Progress,
) -> Result<Finished, SweepError> {
    let started = Instant::now();
    let Begun {
        plans,
        mut outcomes,
        todo,
    } = begin(sweep, opts)?;
    let part = opts.select.is_part();
    // From here on SIGINT/SIGTERM stop the runs at their next step.
    opts.watch.arm();
    let selected = (0..outcomes.len()).filter(|&i| opts.select.has(i)).count();
    let skipped = outcomes.iter().filter(|o| o.is_some()).count();
    let total_work: u64 = todo
        .iter()
        .map(|&i| work(&plans[i]) * plans[i].scenario.steps())
        .sum();
    progress.started(selected, skipped, total_work);
    if !part {
        write_csv(sweep, &opts.out, &outcomes)?;
    }
    let shared = shared_ipc(opts);
    let points = sweep.points();
    let runs = Runs {
        sweep,
        opts,
        plans: &plans,
        points: &points,
        todo: &todo,
    };
    let ran = runs.run(&mut outcomes, progress);
    if let Some((ipc, before)) = shared {
        // Each run cleaned up after its own agents (and said what it could not); a run
        // keeps the folders that were there when it started, which a run beside it may have
        // made: the sweep removes those it made.
        let _ = ipc.remove_isolated_leftovers(before);
    }
    ran?;
    progress.done();
    let finished = outcomes.iter().filter(|o| o.is_some()).count();
    if let Some(signal) = opts.watch.requested() {
        return Err(SweepError::Interrupted {
            signal,
            finished,
            total: selected,
            dir: opts.out.clone(),
        });
    }
    let outcomes: Vec<RunResult> = outcomes
        .into_iter()
        .enumerate()
        .filter(|(i, _)| opts.select.has(*i))
        .map(|(_, o)| o.expect("every selected run finished"))
        .collect();
    let files = if part {
        Vec::new()
    } else {
        super::report::write(
            sweep,
            &opts.out,
            &outcomes,
            started.elapsed().as_secs_f64(),
            &[],
        )?
    };
    Ok(Finished {
        outcomes,
        selection: opts.select.clone(),
        skipped,
        wall_s: started.elapsed().as_secs_f64(),
        files,
    })
}

/// The iceoryx2 prefix and root the runs of a multi-process sweep share, and which of the
/// root's folders were there before the sweep.
fn shared_ipc(opts: &Options) -> Option<(IpcOptions, Existing)> {
    let a = opts.multi_process.as_ref()?;
    let ipc = IpcOptions {
        run_id: "sweep".into(),
        prefix: a.prefix.clone(),
        root: a.root.clone(),
    };
    let before = ipc.existing();
    Some((ipc, before))
}

/// Runs point `index` of `sweep` into `opts.out` as a part of the sweep does (the unit of
/// work of an outside executor: `shoal.sweep(..., executor=...)`): `out` must be the
/// sweep's or empty; a run whose result is complete is not run again and its outcome is
/// returned. Only this point is planned.
pub fn run_point(sweep: &Sweep, index: usize, opts: &Options) -> Result<RunResult, SweepError> {
    let points = sweep.points();
    let Some(point) = points.get(index) else {
        return Err(SweepError::Conflict(format!(
            "run {index} is not a run of {} (runs 0..={})",
            sweep.file.display(),
            points.len().saturating_sub(1)
        )));
    };
    let plan = plan_point(sweep, point).map_err(|e| SweepError::Invalid {
        file: sweep.file.display().to_string(),
        problems: vec![e],
    })?;
    let opts = Options {
        select: Selection::Runs(vec![index]),
        ..opts.clone()
    };
    prepare_out(sweep, &opts)?;
    if let Some(o) = recorded(&run_dir(&opts.out, index), point) {
        return Ok(o);
    }
    opts.watch.arm();
    execute(
        &plan,
        point,
        &opts.out,
        &opts,
        sweep.weights_of(point).as_deref(),
        std::process::id(),
        &mut |_| {},
    )
}

/// What `--collect` found and wrote.
#[derive(Debug, Clone)]
pub struct Collected {
    /// The outcome of every run whose result is complete, by index.
    pub outcomes: Vec<RunResult>,
    /// The runs without one (sorted).
    pub missing: Vec<usize>,
    /// The runs in all.
    pub total: usize,
    /// The files of `figures/` and report.md (as [`Finished::files`]).
    pub files: Vec<PathBuf>,
    /// The time the collection took, s.
    pub wall_s: f64,
}

impl Collected {
    /// Two lines: the runs found by status, the missing ones, where the outputs are.
    pub fn describe(&self, out: &Path) -> String {
        let missing = if self.missing.is_empty() {
            "none missing".to_string()
        } else {
            format!(
                "{} missing: {} (--runs {} runs them)",
                self.missing.len(),
                ranges(&self.missing),
                ranges(&self.missing)
            )
        };
        format!(
            "collected {} of {} runs: {}; {missing}; {:.1} s\noutputs in {}: sweep.csv, report.md, {} figure files",
            self.outcomes.len(),
            self.total,
            tally(&self.outcomes),
            self.wall_s,
            out.display(),
            self.files.len().saturating_sub(1)
        )
    }

    /// The error a collection with missing runs ends with ([`SweepError::Incomplete`]):
    /// its outputs are written all the same.
    pub fn incomplete(&self, out: &Path) -> Option<SweepError> {
        (!self.missing.is_empty()).then(|| SweepError::Incomplete {
            missing: ranges(&self.missing),
            count: self.missing.len(),
            total: self.total,
            dir: out.to_path_buf(),
        })
    }
}

/// Writes sweep.csv, the figures and report.md of the sweep in `out` from its runs' results
/// (after parts of it ran, on one machine or many): `out` must hold this sweep
/// (`out/sweep.toml` the same file); the runs without a complete result are named in the
/// report and in [`Collected::missing`]. Nothing is run and no run's directory is touched.
pub fn collect(sweep: &Sweep, out: &Path) -> Result<Collected, SweepError> {
    let started = Instant::now();
    let copy = out.join("sweep.toml");
    match std::fs::read_to_string(&copy) {
        Ok(text) if text == sweep.text => {}
        Ok(_) => {
            return Err(SweepError::Changed {
                dir: out.to_path_buf(),
                file: sweep.file.clone(),
            });
        }
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => {
            return Err(SweepError::NoSweep {
                dir: out.to_path_buf(),
            });
        }
        Err(e) => return Err(out_err(&copy)(e)),
    }
    let points = sweep.points();
    let found: Vec<Option<RunResult>> = points
        .iter()
        .map(|p| recorded(&run_dir(out, p.index), p))
        .collect();
    let missing: Vec<usize> = (0..points.len()).filter(|&i| found[i].is_none()).collect();
    write_csv(sweep, out, &found)?;
    let outcomes: Vec<RunResult> = found.into_iter().flatten().collect();
    let files = super::report::write(
        sweep,
        out,
        &outcomes,
        started.elapsed().as_secs_f64(),
        &missing,
    )?;
    Ok(Collected {
        outcomes,
        missing,
        total: points.len(),
        files,
        wall_s: started.elapsed().as_secs_f64(),
    })
}

/// `key = value, …, seed = s` of a point.
pub fn describe(sweep: &Sweep, p: &Point) -> String {
    let mut parts: Vec<String> = sweep
        .axes
        .iter()
        .zip(params(p))
        .map(|(a, v)| format!("{} = {v}", a.key))
        .collect();
    if let Some(s) = p.seed {
        parts.push(format!("seed = {s}"));
    }
    if parts.is_empty() {
        "the base scenario".into()
    } else {
        parts.join(", ")
    }
}

fn write_csv(sweep: &Sweep, out: &Path, outcomes: &[Option<RunResult>]) -> Result<(), SweepError> {
    let done: Vec<RunResult> = outcomes.iter().flatten().cloned().collect();
    let path = out.join("sweep.csv");
    write_atomic(&path, csv(sweep, &done).as_bytes()).map_err(out_err(&path))
}

/// Runs one point into its directory and records its outcome there; a run that a signal
/// stopped records nothing ([`SweepError::Interrupted`]).
fn execute(
    plan: &Plan,
    point: &Point,
    out: &Path,
    opts: &Options,
    weights: Option<&Path>,
    pid: u32,
    tick: &mut dyn FnMut(u64),
) -> Result<RunResult, SweepError> {
    let dir = run_dir(out, point.index);
    // The run is written into a directory of its own beside its final one, which it becomes
    // in one rename once result.json is in it: a run's directory is there complete or not at
    // all. What an earlier try of this run left (a process killed) is removed first.
    remove_partials(out, point.index)?;
    let partial = out
        .join("runs")
        .join(format!("{}{}", partial_prefix(point.index), unique_tag()));
    std::fs::create_dir_all(&partial).map_err(out_err(&partial))?;
    let result_file = partial.join(RESULT);
    let t0 = Instant::now();
    let backend = match &opts.multi_process {
        None => Backend::InProcess,
        Some(a) => {
            let mut mp = MultiProcess::new(
                a.agent_bin.clone(),
                IpcOptions {
                    run_id: format!("sweep{pid}-{}", point.index),
                    prefix: a.prefix.clone(),
                    root: a.root.clone(),
                },
            );
            mp.agent_args = a.agent_args.clone();
            mp.step_timeout = a.step_timeout;
            mp.weights_dir = weights.map(Path::to_path_buf);
            Backend::MultiProcess(mp)
        }
    };
    let outputs = Outputs {
        telemetry: opts.keep.telemetry || opts.keep.figures,
        weights: opts.keep.weights,
        mcap: opts.keep.mcap,
        ..Outputs::summary_only(&partial)
    };
    let ran = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| {
        Run::new(plan.clone(), backend, outputs)
            .and_then(|r| r.watched_by(opts.watch.clone()).execute(tick))
    }));
    let wall_s = t0.elapsed().as_secs_f64();
    let (status, reason, kpi, wall_s) = match ran {
        Ok(Ok(outcome)) => {
            let summary = outcome.summary;
            let mut reason = String::new();
            if opts.keep.figures
                && let Err(e) = crate::output::report::figures_and_report(&partial, 1)
            {
                reason = format!("figures: {e}");
            }
            (Status::Ok, reason, Some(Kpi::of(&summary)), summary.wall_s)
        }
        Ok(Err(RunError::Interrupted(i))) => {
            let signal = i.signal;
            let _ = std::fs::remove_dir_all(&partial);
            return Err(SweepError::Interrupted {
                signal,
                finished: 0,
                total: 0,
                dir: out.to_path_buf(),
            });
        }
        // The run's directory is renamed complete below: its reason names where it will be.
        Ok(Err(e @ RunError::Diverged { .. })) => (
            Status::Diverged,
            e.to_string()
                .replace(&partial.display().to_string(), &dir.display().to_string()),
            None,
            wall_s,
        ),
        Ok(Err(e)) => (Status::Failed, e.to_string(), None, wall_s),
        Err(panic) => {
            let what = panic
                .downcast_ref::<String>()
                .cloned()
                .or_else(|| panic.downcast_ref::<&str>().map(|s| s.to_string()))
                .unwrap_or_else(|| "unknown".into());
            (Status::Failed, format!("panicked: {what}"), None, wall_s)
        }
    };
    let o = RunResult {
        index: point.index,
        params: params(point),
        seed: point.seed,
        status,
        reason,
        wall_s,
        kpi,
    };
    let json = serde_json::to_string_pretty(&o).expect("an outcome serialises");
    write_atomic(&result_file, format!("{json}\n").as_bytes()).map_err(out_err(&result_file))?;
    publish(&partial, &dir, point).map(|theirs| theirs.unwrap_or(o))
}

/// The start of the name of run `index`'s directories in the making (`runs/.0007.partial-…`).
fn partial_prefix(index: usize) -> String {
    format!(".{index:04}.partial-")
}

/// Removes what earlier tries of run `index` left in `out/runs` (directories in the making;
/// a run's parts are disjoint, so none of them is in use).
fn remove_partials(out: &Path, index: usize) -> Result<(), SweepError> {
    let runs = out.join("runs");
    let prefix = partial_prefix(index);
    let entries = match std::fs::read_dir(&runs) {
        Ok(e) => e,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(()),
        Err(e) => return Err(out_err(&runs)(e)),
    };
    for e in entries.flatten() {
        if e.file_name().to_string_lossy().starts_with(&prefix) {
            let p = e.path();
            std::fs::remove_dir_all(&p).map_err(out_err(&p))?;
        }
    }
    Ok(())
}

/// Makes the complete run in `partial` the run's directory `dir`: a half-written `dir` (no
/// complete result: a process killed before this scheme, or by hand) is replaced; if another
/// process completed the same run first, its result stands and is returned.
fn publish(partial: &Path, dir: &Path, point: &Point) -> Result<Option<RunResult>, SweepError> {
    if dir.exists() {
        if let Some(theirs) = recorded(dir, point) {
            let _ = std::fs::remove_dir_all(partial);
            return Ok(Some(theirs));
        }
        std::fs::remove_dir_all(dir).map_err(out_err(dir))?;
    }
    match std::fs::rename(partial, dir) {
        Ok(()) => {}
        Err(e) => match recorded(dir, point) {
            Some(theirs) => {
                let _ = std::fs::remove_dir_all(partial);
                return Ok(Some(theirs));
            }
            None => return Err(out_err(dir)(e)),
        },
    }
    if let Some(parent) = dir.parent()
        && let Ok(d) = std::fs::File::open(parent)
    {
        d.sync_all().map_err(out_err(parent))?;
    }
    Ok(None)
}
