//! `run`, `load`, `sweep` and the agent process: each builds its inputs through the
//! library, runs in a thread of its own while the caller's thread waits for Python's
//! signals (`wait_interruptibly`), and hands back the outcome.

use std::ffi::OsString;
use std::path::PathBuf;
use std::sync::mpsc;
use std::time::Duration;

use pyo3::exceptions::PyRuntimeError;
use pyo3::prelude::*;
use pyo3::types::PyDict;

use shoal::config::plan::Plan;
use shoal::output::Outputs;
use shoal::output::memory::Memory;
use shoal::run::ipc::{IpcOptions, MultiProcess};
use shoal::run::signals::{Signal, StopFlag, Watch};
use shoal::run::{Backend, Run};
use shoal::sweep::{AgentProcesses, Options, Silent, Sweep};

use crate::convert::{memory_dict, outcome_dict, request};
use crate::errors::{run_error, sweep_error};
use crate::{InputError, SIGNAL_SLICE};

/// 50 ms; a `KeyboardInterrupt` raises `flag` and is handed back beside the result.
pub(crate) fn wait_interruptibly<T: Send + 'static>(
    py: Python<'_>,
    flag: &StopFlag,
    work: impl FnOnce() -> T + Send + 'static,
) -> PyResult<(T, Option<PyErr>)> {
    let (tx, rx) = mpsc::channel();
    let handle = std::thread::Builder::new()
        .name("shoal-run".into())
        .spawn(move || {
            let _ = tx.send(work());
        })
        .map_err(|e| PyRuntimeError::new_err(format!("cannot start the run's thread: {e}")))?;
    let mut interrupt = None;
    let mut rx = rx;
    let result = loop {
        let (got, back) = py.detach(move || (rx.recv_timeout(SIGNAL_SLICE), rx));
        rx = back;
        match got {
            Ok(r) => break r,
            Err(mpsc::RecvTimeoutError::Timeout) => {
                if interrupt.is_none()
                    && let Err(e) = py.check_signals()
                {
                    flag.request(Signal::Int);
                    interrupt = Some(e);
                }
            }
            Err(mpsc::RecvTimeoutError::Disconnected) => {
                let _ = handle.join();
                return Err(PyRuntimeError::new_err(
                    "the run's thread ended without a result (a panic: see stderr)",
                ));
            }
        }
    };
    let _ = handle.join();
    Ok((result, interrupt))
}

/// How multi-process agents start: the `agent` binary given, or this Python running the
/// library's agent (`python -m shoal._agent …`).
pub(crate) fn agent_program(
    py: Python<'_>,
    agent_bin: Option<PathBuf>,
) -> PyResult<(PathBuf, Vec<OsString>)> {
    match agent_bin {
        Some(bin) => {
            if !bin.is_file() {
                return Err(InputError::new_err(format!(
                    "agent_bin: {} does not exist",
                    bin.display()
                )));
            }
            Ok((bin, Vec::new()))
        }
        None => {
            let exe: PathBuf = py.import("sys")?.getattr("executable")?.extract()?;
            Ok((exe, vec!["-m".into(), "shoal._agent".into()]))
        }
    }
}

/// A run id unique in this process.
pub(crate) fn run_id(plan: &Plan) -> String {
    static NEXT: std::sync::atomic::AtomicU64 = std::sync::atomic::AtomicU64::new(0);
    let n = NEXT.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
    format!("{}-py{}-{n}", plan.name(), std::process::id())
}

/// The backend `backend` names, with its options.
#[allow(clippy::too_many_arguments)]
pub(crate) fn backend(
    py: Python<'_>,
    backend: &str,
    plan: &Plan,
    agent_bin: Option<PathBuf>,
    iox_prefix: Option<String>,
    iox_root: Option<PathBuf>,
    step_timeout_s: f64,
    weights: Option<PathBuf>,
    hosts: Option<PathBuf>,
    key_file: Option<PathBuf>,
    guard: Guarding,
) -> PyResult<Backend> {
    if !(step_timeout_s > 0.0 && step_timeout_s.is_finite()) {
        return Err(InputError::new_err(format!(
            "step_timeout_s must be a positive number of seconds (got {step_timeout_s})"
        )));
    }
    for (given, what) in [
        (hosts.is_some(), "hosts="),
        (key_file.is_some(), "key_file="),
        (guard.encrypt, "encrypt=True"),
        (!guard.link_auth, "link_auth=False"),
    ] {
        if given && backend != "multi-host" {
            return Err(InputError::new_err(format!(
                "{what} is for backend=\"multi-host\" (got backend={backend:?})"
            )));
        }
    }
    if key_file.is_none() {
        for (given, what, why) in [
            (
                guard.encrypt,
                "encrypt=True",
                "the run's messages are encrypted under its key",
            ),
            (
                !guard.link_auth,
                "link_auth=False",
                "without a key there is no link gate to turn off",
            ),
        ] {
            if given {
                return Err(InputError::new_err(format!(
                    "{what} needs key_file=: {why}"
                )));
            }
        }
    }
    match backend {
        "in-process" => Ok(Backend::InProcess),
        "multi-process" => {
            let (bin, args) = agent_program(py, agent_bin)?;
            let mut mp = MultiProcess::new(
                bin,
                IpcOptions {
                    run_id: run_id(plan),
                    prefix: iox_prefix,
                    root: iox_root,
                },
            );
            mp.agent_args = args;
            mp.step_timeout = Duration::from_secs_f64(step_timeout_s);
            mp.weights_dir = weights;
            Ok(Backend::MultiProcess(mp))
        }
        "multi-host" => multi_host(plan, hosts, key_file, guard, step_timeout_s, weights),
        other => Err(InputError::new_err(format!(
            "backend must be \"in-process\", \"multi-process\" or \"multi-host\" (got {other:?})"
        ))),
    }
}

/// A keyed multi-host run's options beyond the key (`--encrypt`, `--no-link-auth`).
#[derive(Debug, Clone, Copy)]
pub(crate) struct Guarding {
    /// Encrypt every message under the run key.
    pub encrypt: bool,
    /// zenoh's link authentication (off: `--no-link-auth`).
    pub link_auth: bool,
}

#[cfg(feature = "hosts")]
pub(crate) fn multi_host(
    plan: &Plan,
    hosts: Option<PathBuf>,
    key_file: Option<PathBuf>,
    guard: Guarding,
    step_timeout_s: f64,
    weights: Option<PathBuf>,
) -> PyResult<Backend> {
    use shoal::run::hosts::{HostsFile, MultiHost};
    let file = hosts.ok_or_else(|| {
        InputError::new_err("backend=\"multi-host\" needs hosts= (a hosts file, as --hosts)")
    })?;
    let h = HostsFile::load(&file).map_err(|e| InputError::new_err(e.to_string()))?;
    let mut mh = MultiHost::new(h, &file.display().to_string(), run_id(plan));
    mh.key_file = key_file;
    mh.encrypt = guard.encrypt;
    mh.link_auth = guard.link_auth;
    mh.step_timeout = Duration::from_secs_f64(step_timeout_s);
    mh.weights_dir = weights;
    mh.quiet = true;
    Ok(Backend::MultiHost(Box::new(mh)))
}

#[cfg(not(feature = "hosts"))]
pub(crate) fn multi_host(
    _: &Plan,
    _: Option<PathBuf>,
    _: Option<PathBuf>,
    _: Guarding,
    _: f64,
    _: Option<PathBuf>,
) -> PyResult<Backend> {
    Err(InputError::new_err(
        "backend=\"multi-host\" needs the package built with the `hosts` feature: MATURIN_PEP517_ARGS=\"--features hosts\" pip install ./python",
    ))
}

/// One run (docs: `shoal.run`).
#[pyfunction]
#[pyo3(signature = (topology, *, scenario=None, duration_s=None, seed=None, set=None, controller=None, mode="learn", weights=None, kill=Vec::new(), backend="in-process", out=None, figures=false, agent=1, mcap=true, agent_bin=None, iox_prefix=None, iox_root=None, step_timeout_s=10.0, hosts=None, key_file=None, encrypt=false, link_auth=true))]
#[allow(clippy::too_many_arguments)]
pub(crate) fn run(
    py: Python<'_>,
    topology: String,
    scenario: Option<PathBuf>,
    duration_s: Option<f64>,
    seed: Option<&Bound<'_, PyAny>>,
    set: Option<&Bound<'_, PyDict>>,
    controller: Option<&str>,
    mode: &str,
    weights: Option<PathBuf>,
    kill: Vec<(u32, f64)>,
    backend: &str,
    out: Option<PathBuf>,
    figures: bool,
    agent: u32,
    mcap: bool,
    agent_bin: Option<PathBuf>,
    iox_prefix: Option<String>,
    iox_root: Option<PathBuf>,
    step_timeout_s: f64,
    hosts: Option<PathBuf>,
    key_file: Option<PathBuf>,
    encrypt: bool,
    link_auth: bool,
) -> PyResult<Py<PyDict>> {
    let req = request(
        topology,
        scenario,
        duration_s,
        seed,
        set,
        controller,
        mode,
        weights.clone(),
        kill,
    )?;
    let plan = py
        .detach(|| req.plan())
        .map_err(|e| InputError::new_err(e.to_string()))?;
    let dt_s = plan.scenario.dt_s;
    let be = self::backend(
        py,
        backend,
        &plan,
        agent_bin,
        iox_prefix,
        iox_root,
        step_timeout_s,
        weights,
        hosts,
        key_file,
        Guarding { encrypt, link_auth },
    )?;
    let mut outputs = match out {
        Some(dir) => Outputs {
            memory: true,
            mcap,
            figures: figures.then_some(agent),
            ..Outputs::files(dir)
        },
        None if figures => {
            return Err(InputError::new_err(
                "figures=True draws the paper's figures into the run directory: give out=",
            ));
        }
        None => Outputs::memory(),
    };
    outputs.live = None;
    let flag = StopFlag::new();
    let run = Run::new(plan, be, outputs)
        .map_err(|e| run_error(py, e, None, dt_s))?
        .watched_by(Watch::Flag(flag.clone()));
    let (result, interrupt) = wait_interruptibly(py, &flag, move || run.execute(&mut |_| {}))?;
    match result {
        Ok(o) => outcome_dict(py, o),
        Err(e) => Err(run_error(py, e, interrupt, dt_s)),
    }
}

/// A run directory's outputs (docs: `shoal.load`).
#[pyfunction]
pub(crate) fn load(py: Python<'_>, dir: PathBuf) -> PyResult<Py<PyDict>> {
    let loaded = py.detach(|| {
        let run = shoal::output::figures::run_dir::RunDir::load(&dir)?;
        let memory = Memory::from_run(&run)?;
        let summary = std::fs::read_to_string(dir.join("summary.json")).ok();
        Ok::<_, shoal::output::figures::FigureError>((memory, summary))
    });
    let (memory, summary) = loaded.map_err(|e| InputError::new_err(e.to_string()))?;
    memory_dict(py, memory, summary, Vec::new())
}

/// The options of a sweep from Python's arguments (the backend checked).
#[allow(clippy::too_many_arguments)]
fn sweep_options(
    py: Python<'_>,
    sw: &Sweep,
    out: Option<PathBuf>,
    jobs: Option<usize>,
    resume: bool,
    fresh: bool,
    backend: &str,
    agent_bin: Option<PathBuf>,
    iox_prefix: Option<String>,
    iox_root: Option<PathBuf>,
    step_timeout_s: f64,
) -> PyResult<Options> {
    if jobs == Some(0) {
        return Err(InputError::new_err("jobs must be at least 1 (got 0)"));
    }
    let mut opts = Options::new(sw, out, jobs);
    opts.resume = resume;
    opts.fresh = fresh;
    match backend {
        "in-process" => {}
        "multi-process" => {
            if !(step_timeout_s > 0.0 && step_timeout_s.is_finite()) {
                return Err(InputError::new_err(format!(
                    "step_timeout_s must be a positive number of seconds (got {step_timeout_s})"
                )));
            }
            let (bin, args) = agent_program(py, agent_bin)?;
            opts.multi_process = Some(AgentProcesses {
                agent_bin: bin,
                agent_args: args,
                prefix: iox_prefix,
                root: iox_root,
                step_timeout: Duration::from_secs_f64(step_timeout_s),
            });
        }
        other => {
            return Err(InputError::new_err(format!(
                "a sweep's backend must be \"in-process\" or \"multi-process\" (got {other:?})"
            )));
        }
    }
    Ok(opts)
}

/// A sweep (docs: `shoal.sweep`); returns the output directory (its sweep.csv holds the rows).
#[pyfunction]
#[pyo3(signature = (file, *, out=None, jobs=None, resume=false, fresh=false, backend="in-process", agent_bin=None, iox_prefix=None, iox_root=None, step_timeout_s=10.0))]
#[allow(clippy::too_many_arguments)]
pub(crate) fn sweep(
    py: Python<'_>,
    file: PathBuf,
    out: Option<PathBuf>,
    jobs: Option<usize>,
    resume: bool,
    fresh: bool,
    backend: &str,
    agent_bin: Option<PathBuf>,
    iox_prefix: Option<String>,
    iox_root: Option<PathBuf>,
    step_timeout_s: f64,
) -> PyResult<String> {
    let sw = Sweep::load(&file).map_err(|e| sweep_error(e, None))?;
    let mut opts = sweep_options(
        py,
        &sw,
        out,
        jobs,
        resume,
        fresh,
        backend,
        agent_bin,
        iox_prefix,
        iox_root,
        step_timeout_s,
    )?;
    let flag = StopFlag::new();
    opts.watch = Watch::Flag(flag.clone());
    let dir = opts.out.display().to_string();
    let (result, interrupt) = wait_interruptibly(py, &flag, move || {
        shoal::sweep::run(&sw, &opts, &mut Silent).map(|_| ())
    })?;
    result.map_err(|e| sweep_error(e, interrupt))?;
    Ok(dir)
}

/// A sweep that an outside executor runs (docs: `shoal.sweep(executor=...)`): checks and
/// plans every run, prepares the output directory; returns it and the runs to run.
#[pyfunction]
#[pyo3(signature = (file, *, out=None, resume=false, fresh=false))]
pub(crate) fn sweep_pending(
    file: PathBuf,
    out: Option<PathBuf>,
    resume: bool,
    fresh: bool,
) -> PyResult<(String, Vec<usize>)> {
    let sw = Sweep::load(&file).map_err(|e| sweep_error(e, None))?;
    let mut opts = Options::new(&sw, out, Some(1));
    opts.resume = resume;
    opts.fresh = fresh;
    let todo = shoal::sweep::pending(&sw, &opts).map_err(|e| sweep_error(e, None))?;
    Ok((opts.out.display().to_string(), todo))
}

/// One run of a sweep into its directory (docs: `shoal.run_point`); returns its result
/// (result.json's text).
#[pyfunction]
#[pyo3(signature = (file, out, index, *, backend="in-process", agent_bin=None, iox_prefix=None, iox_root=None, step_timeout_s=10.0))]
#[allow(clippy::too_many_arguments)]
pub(crate) fn sweep_point(
    py: Python<'_>,
    file: PathBuf,
    out: PathBuf,
    index: usize,
    backend: &str,
    agent_bin: Option<PathBuf>,
    iox_prefix: Option<String>,
    iox_root: Option<PathBuf>,
    step_timeout_s: f64,
) -> PyResult<String> {
    let sw = Sweep::load(&file).map_err(|e| sweep_error(e, None))?;
    let mut opts = sweep_options(
        py,
        &sw,
        Some(out),
        Some(1),
        true,
        false,
        backend,
        agent_bin,
        iox_prefix,
        iox_root,
        step_timeout_s,
    )?;
    let flag = StopFlag::new();
    opts.watch = Watch::Flag(flag.clone());
    let (result, interrupt) = wait_interruptibly(py, &flag, move || {
        shoal::sweep::run_point(&sw, index, &opts)
    })?;
    let outcome = result.map_err(|e| sweep_error(e, interrupt))?;
    Ok(serde_json::to_string(&outcome).expect("an outcome serialises"))
}

/// sweep.csv, the figures and report.md from the runs' results (docs: `shoal.sweep`);
/// returns the directory. Missing runs raise `RunFailed`, naming them, after writing.
#[pyfunction]
pub(crate) fn sweep_collect(file: PathBuf, out: PathBuf) -> PyResult<String> {
    let sw = Sweep::load(&file).map_err(|e| sweep_error(e, None))?;
    let c = shoal::sweep::collect(&sw, &out).map_err(|e| sweep_error(e, None))?;
    if let Some(e) = c.incomplete(&out) {
        return Err(sweep_error(e, None));
    }
    Ok(out.display().to_string())
}

/// The `agent` program of the Python package (`python -m shoal._agent`, for multi-process
/// runs): parses `argv` as the `agent` binary does and returns its exit status.
#[pyfunction]
pub(crate) fn agent_main(py: Python<'_>, argv: Vec<OsString>) -> i32 {
    use shoal::run::ipc::agent::{AgentProcessError, run_agent_process};
    use shoal::wire::AgentCommand;
    let cmd = match AgentCommand::parse_from(argv) {
        Ok(c) => c,
        Err(e) => {
            let _ = e.print();
            return e.exit_code();
        }
    };
    iceoryx2::prelude::set_log_level_from_env_or(iceoryx2::prelude::LogLevel::Error);
    py.detach(|| match run_agent_process(&cmd) {
        Ok(()) => i32::from(shoal::exit::SUCCESS),
        Err(AgentProcessError::Aborted) => i32::from(shoal::exit::FAILURE),
        Err(e) => {
            eprintln!("agent {}: error: {e}", cmd.id);
            i32::from(e.exit_status())
        }
    })
}
