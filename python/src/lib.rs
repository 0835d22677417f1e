//! `shoal._shoal`, the native half of the Python package: it only converts between Python
//! and the library's public API. A run is [`shoal::config::request::Request`] →
//! [`shoal::run::Run`] (any backend) → [`shoal::run::Outcome`], whose in-memory telemetry
//! ([`shoal::output::memory::Memory`]) is handed to numpy without a copy (the `Vec` becomes
//! the array's buffer); a stepped run is [`shoal::run::stepping::Sim`]; a sweep is
//! [`shoal::sweep::run`]. The Python package (`shoal/__init__.py`) gives these their
//! documented, typed form.
//!
//! Runs release the GIL. Ctrl-C: a run or a sweep goes on in a thread of its own while the
//! calling thread waits in slices of 50 ms and asks Python for pending signals between
//! them; a `KeyboardInterrupt` raises the run's [`StopFlag`], the run stops at its next step
//! (its outputs kept, its agent processes and shared memory removed) and the
//! `KeyboardInterrupt` is raised. The process's signal handlers stay Python's.

use std::ffi::OsString;
use std::path::PathBuf;
use std::sync::mpsc;
use std::time::{Duration, Instant};

use numpy::{IntoPyArray, PyArrayMethods};
use pyo3::create_exception;
use pyo3::exceptions::{PyKeyboardInterrupt, PyOSError, PyRuntimeError, PyValueError};
use pyo3::prelude::*;
use pyo3::types::{PyBool, PyDict, PyFloat, PyInt, PyList, PyString, PyTuple};

use shoal::config::faults::Kill;
use shoal::config::plan::Plan;
use shoal::config::request::Request;
use shoal::exit::AgentExit;
use shoal::model::controller::Mode;
use shoal::output::Outputs;
use shoal::output::memory::Memory;
use shoal::run::error::{BackendError, RunError};
use shoal::run::ipc::{IpcOptions, MultiProcess};
use shoal::run::signals::{Signal, StopFlag, Watch};
use shoal::run::stepping;
use shoal::run::{Backend, Outcome, Run};
use shoal::sweep::{AgentProcesses, Options, Silent, Sweep, SweepError};

create_exception!(
    shoal,
    InputError,
    PyValueError,
    "Bad input: a file, key or value that cannot be used (the message names it). Nothing was run or written."
);
create_exception!(
    shoal,
    Diverged,
    PyRuntimeError,
    "A vehicle's state diverged: `agent`, `t_s`, `quantity` and `value` say which and when; `result` holds the run so far (None when the agent ran in its own process)."
);
create_exception!(
    shoal,
    RunFailed,
    PyRuntimeError,
    "A run could not complete (an agent process died, a step timed out, shared memory or the network failed); the outputs so far are kept."
);

/// How often a waiting call asks Python for signals.
const SIGNAL_SLICE: Duration = Duration::from_millis(50);

/// A Python value as TOML (bool, int, float, str, and lists or dicts of them), for `set`.
fn to_toml(v: &Bound<'_, PyAny>, key: &str) -> PyResult<toml::Value> {
    if v.is_instance_of::<PyBool>() {
        return Ok(toml::Value::Boolean(v.extract()?));
    }
    if v.is_instance_of::<PyInt>() {
        let i: i64 = v.extract().map_err(|_| {
            InputError::new_err(format!("set {key}: {v} does not fit a 64-bit integer"))
        })?;
        return Ok(toml::Value::Integer(i));
    }
    if v.is_instance_of::<PyFloat>() {
        return Ok(toml::Value::Float(v.extract()?));
    }
    if v.is_instance_of::<PyString>() {
        return Ok(toml::Value::String(v.extract()?));
    }
    if v.is_instance_of::<PyList>() || v.is_instance_of::<PyTuple>() {
        let items: Vec<Bound<'_, PyAny>> = v.try_iter()?.collect::<PyResult<_>>()?;
        return Ok(toml::Value::Array(
            items
                .iter()
                .map(|x| to_toml(x, key))
                .collect::<PyResult<_>>()?,
        ));
    }
    if let Ok(d) = v.cast::<PyDict>() {
        let mut t = toml::Table::new();
        for (k, x) in d.iter() {
            let k: String = k.extract()?;
            let sub = format!("{key}.{k}");
            t.insert(k, to_toml(&x, &sub)?);
        }
        return Ok(toml::Value::Table(t));
    }
    // numpy scalars and anything else float-like.
    if let Ok(f) = v.extract::<f64>() {
        return Ok(toml::Value::Float(f));
    }
    Err(InputError::new_err(format!(
        "set {key}: {} values cannot be set (give a bool, int, float, str, or a list of them)",
        v.get_type().name()?
    )))
}

/// The inputs every run takes, as `shoal.run` and `shoal.Sim` pass them.
#[allow(clippy::too_many_arguments)]
fn request(
    topology: String,
    scenario: Option<PathBuf>,
    duration_s: Option<f64>,
    seed: Option<u64>,
    set: Option<&Bound<'_, PyDict>>,
    mode: &str,
    weights: Option<PathBuf>,
    kill: Vec<(u32, f64)>,
) -> PyResult<Request> {
    let mut r = Request::new(topology);
    r.scenario = scenario;
    r.duration_s = duration_s;
    r.seed = seed;
    r.weights = weights;
    r.mode = match mode {
        "learn" => Mode::Learn,
        "recall" => Mode::Recall,
        other => {
            return Err(InputError::new_err(format!(
                "mode must be \"learn\" or \"recall\" (got {other:?})"
            )));
        }
    };
    if let Some(d) = set {
        for (k, v) in d.iter() {
            let k: String = k
                .extract()
                .map_err(|_| InputError::new_err(format!("set: the key {k} is not a str")))?;
            let value = to_toml(&v, &k)?;
            r.set.push((k, value));
        }
    }
    r.faults.kills = kill
        .into_iter()
        .map(|(agent, t_s)| Kill { agent, t_s })
        .collect();
    Ok(r)
}

/// `RunError` as the documented Python exception (`interrupt`: the `KeyboardInterrupt`
/// that stopped it, if one did).
fn run_error(py: Python<'_>, e: RunError, interrupt: Option<PyErr>, dt_s: f64) -> PyErr {
    match e {
        RunError::Plan(p) => InputError::new_err(p.to_string()),
        RunError::Interrupted(i) => {
            interrupt.unwrap_or_else(|| PyKeyboardInterrupt::new_err(i.to_string()))
        }
        RunError::Diverged {
            source,
            so_far,
            ref out,
        } => {
            let text = RunError::Diverged {
                source: source.clone(),
                so_far: None,
                out: out.clone(),
            }
            .to_string();
            let shoal::model::agent::AgentError::Diverged {
                agent,
                t_s,
                quantity,
                value,
                ..
            } = source;
            let result = so_far.map(|m| memory_dict(py, *m, None, Vec::new()));
            diverged(py, text, agent, t_s, Some(quantity), Some(value), result)
        }
        RunError::Backend(BackendError::AgentExited {
            agent,
            step,
            exit: AgentExit::Diverged,
            ..
        }) => {
            let text = e_text(&RunError::Backend(BackendError::AgentExited {
                agent,
                step,
                exit: AgentExit::Diverged,
                why: String::new(),
            }));
            diverged(py, text, agent, step as f64 * dt_s, None, None, None)
        }
        RunError::Output(o) if o.is_bad_input() => InputError::new_err(o.to_string()),
        RunError::Output(o) => PyOSError::new_err(o.to_string()),
        other => RunFailed::new_err(other.to_string()),
    }
}

fn e_text(e: &RunError) -> String {
    e.to_string()
}

/// A `Diverged` exception with its attributes.
fn diverged(
    py: Python<'_>,
    text: String,
    agent: u32,
    t_s: f64,
    quantity: Option<String>,
    value: Option<f64>,
    result: Option<PyResult<Py<PyDict>>>,
) -> PyErr {
    let err = Diverged::new_err(text);
    let v = err.value(py);
    let set = || -> PyResult<()> {
        v.setattr("agent", agent)?;
        v.setattr("t_s", t_s)?;
        v.setattr("quantity", quantity)?;
        v.setattr("value", value)?;
        v.setattr("result", result.transpose()?)?;
        Ok(())
    };
    match set() {
        Ok(()) => err,
        Err(e) => e,
    }
}

/// The in-memory outputs as a dict of numpy arrays, none of them copied: `telemetry` (K,
/// N, C), `t` (K,), `steps` (K,), `weights` (N, 3, neurons), `columns`, `absent`, and
/// `summary` (summary.json's text) and `files` when given.
fn memory_dict(
    py: Python<'_>,
    m: Memory,
    summary: Option<String>,
    files: Vec<PathBuf>,
) -> PyResult<Py<PyDict>> {
    let d = PyDict::new(py);
    let t = m.telemetry;
    let groups = PyDict::new(py);
    for g in shoal::output::memory::GROUPS {
        if let Some((first, width)) = t.group(g) {
            groups.set_item(g, (first, width))?;
        }
    }
    d.set_item("groups", groups)?;
    let (k, n, c) = (t.rows(), t.agents, t.columns.len());
    d.set_item("telemetry", t.values.into_pyarray(py).reshape([k, n, c])?)?;
    d.set_item("t", t.t_s.into_pyarray(py))?;
    d.set_item("steps", t.steps.into_pyarray(py))?;
    d.set_item("columns", t.columns)?;
    d.set_item("absent", t.absent)?;
    let neurons = m.neurons;
    let wn = if neurons == 0 { 0 } else { n };
    d.set_item(
        "weights",
        m.wbar.into_pyarray(py).reshape([wn, 3, neurons])?,
    )?;
    d.set_item("summary", summary)?;
    d.set_item(
        "files",
        files
            .iter()
            .map(|f| f.display().to_string())
            .collect::<Vec<_>>(),
    )?;
    Ok(d.unbind())
}

/// An outcome as the dict `shoal.Result` is made from.
fn outcome_dict(py: Python<'_>, o: Outcome) -> PyResult<Py<PyDict>> {
    let summary = serde_json::to_string(&o.summary).expect("a summary serialises");
    let memory = o.memory.unwrap_or_default();
    memory_dict(py, memory, Some(summary), o.files)
}

/// Waits for `work` (run in a thread of its own) while asking Python for signals every
/// 50 ms; a `KeyboardInterrupt` raises `flag` and is handed back beside the result.
fn wait_interruptibly<T: Send + 'static>(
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
fn agent_program(py: Python<'_>, agent_bin: Option<PathBuf>) -> PyResult<(PathBuf, Vec<OsString>)> {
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
fn run_id(plan: &Plan) -> String {
    static NEXT: std::sync::atomic::AtomicU64 = std::sync::atomic::AtomicU64::new(0);
    let n = NEXT.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
    format!("{}-py{}-{n}", plan.name(), std::process::id())
}

/// The backend `backend` names, with its options.
#[allow(clippy::too_many_arguments)]
fn backend(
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
) -> PyResult<Backend> {
    if !(step_timeout_s > 0.0 && step_timeout_s.is_finite()) {
        return Err(InputError::new_err(format!(
            "step_timeout_s must be a positive number of seconds (got {step_timeout_s})"
        )));
    }
    if hosts.is_some() && backend != "multi-host" {
        return Err(InputError::new_err(format!(
            "hosts= is for backend=\"multi-host\" (got backend={backend:?})"
        )));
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
        "multi-host" => multi_host(plan, hosts, key_file, step_timeout_s, weights),
        other => Err(InputError::new_err(format!(
            "backend must be \"in-process\", \"multi-process\" or \"multi-host\" (got {other:?})"
        ))),
    }
}

#[cfg(feature = "hosts")]
fn multi_host(
    plan: &Plan,
    hosts: Option<PathBuf>,
    key_file: Option<PathBuf>,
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
    mh.step_timeout = Duration::from_secs_f64(step_timeout_s);
    mh.weights_dir = weights;
    mh.quiet = true;
    Ok(Backend::MultiHost(Box::new(mh)))
}

#[cfg(not(feature = "hosts"))]
fn multi_host(
    _: &Plan,
    _: Option<PathBuf>,
    _: Option<PathBuf>,
    _: f64,
    _: Option<PathBuf>,
) -> PyResult<Backend> {
    Err(InputError::new_err(
        "backend=\"multi-host\" needs the package built with the `hosts` feature: pip install ./python --config-settings=build-args=\"--features hosts\"",
    ))
}

/// One run (docs: `shoal.run`).
#[pyfunction]
#[pyo3(signature = (topology, *, scenario=None, duration_s=None, seed=None, set=None, mode="learn", weights=None, kill=Vec::new(), backend="in-process", out=None, figures=false, agent=1, mcap=true, agent_bin=None, iox_prefix=None, iox_root=None, step_timeout_s=10.0, hosts=None, key_file=None))]
#[allow(clippy::too_many_arguments)]
fn run(
    py: Python<'_>,
    topology: String,
    scenario: Option<PathBuf>,
    duration_s: Option<f64>,
    seed: Option<u64>,
    set: Option<&Bound<'_, PyDict>>,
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
) -> PyResult<Py<PyDict>> {
    let req = request(
        topology,
        scenario,
        duration_s,
        seed,
        set,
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
fn load(py: Python<'_>, dir: PathBuf) -> PyResult<Py<PyDict>> {
    let loaded = py.detach(|| {
        let run = shoal::output::figures::Run::load(&dir)?;
        let memory = Memory::from_run(&run)?;
        let summary = std::fs::read_to_string(dir.join("summary.json")).ok();
        Ok::<_, shoal::output::figures::FigureError>((memory, summary))
    });
    let (memory, summary) = loaded.map_err(|e| InputError::new_err(e.to_string()))?;
    memory_dict(py, memory, summary, Vec::new())
}

/// A sweep (docs: `shoal.sweep`); returns the output directory (its sweep.csv holds the rows).
#[pyfunction]
#[pyo3(signature = (file, *, out=None, jobs=None, resume=false, fresh=false, backend="in-process", agent_bin=None, iox_prefix=None, iox_root=None, step_timeout_s=10.0))]
#[allow(clippy::too_many_arguments)]
fn sweep(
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
    if jobs == Some(0) {
        return Err(InputError::new_err("jobs must be at least 1 (got 0)"));
    }
    let mut opts = Options::new(&sw, out, jobs);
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
    let flag = StopFlag::new();
    opts.watch = Watch::Flag(flag.clone());
    let dir = opts.out.display().to_string();
    let (result, interrupt) = wait_interruptibly(py, &flag, move || {
        shoal::sweep::run(&sw, &opts, &mut Silent).map(|_| ())
    })?;
    result.map_err(|e| sweep_error(e, interrupt))?;
    Ok(dir)
}

fn sweep_error(e: SweepError, interrupt: Option<PyErr>) -> PyErr {
    match e {
        SweepError::Interrupted { .. } => {
            interrupt.unwrap_or_else(|| PyKeyboardInterrupt::new_err(e.to_string()))
        }
        e if e.exit_status() == shoal::exit::BAD_INPUT => InputError::new_err(e.to_string()),
        e => RunFailed::new_err(e.to_string()),
    }
}

/// The library's agent process (`python -m shoal._agent …`, started by multi-process
/// runs): parses `argv` as the `agent` binary does and returns its exit status.
#[pyfunction]
fn agent_main(py: Python<'_>, argv: Vec<OsString>) -> i32 {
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

/// An in-process run stepped from Python (docs: `shoal.Sim`).
#[pyclass(module = "shoal._shoal")]
struct NativeSim {
    /// (A mutex so that the class is Sync, as Python objects are shared; the methods that
    /// step take `&mut self` and reach it without locking.)
    sim: std::sync::Mutex<stepping::Sim>,
}

impl NativeSim {
    fn sim(&self) -> std::sync::MutexGuard<'_, stepping::Sim> {
        self.sim
            .lock()
            .unwrap_or_else(std::sync::PoisonError::into_inner)
    }

    fn sim_mut(&mut self) -> &mut stepping::Sim {
        self.sim
            .get_mut()
            .unwrap_or_else(std::sync::PoisonError::into_inner)
    }
}

#[pymethods]
impl NativeSim {
    #[new]
    #[pyo3(signature = (topology, *, scenario=None, duration_s=None, seed=None, set=None, mode="learn", weights=None, external=Vec::new(), residual=false))]
    #[allow(clippy::too_many_arguments)]
    fn new(
        py: Python<'_>,
        topology: String,
        scenario: Option<PathBuf>,
        duration_s: Option<f64>,
        seed: Option<u64>,
        set: Option<&Bound<'_, PyDict>>,
        mode: &str,
        weights: Option<PathBuf>,
        external: Vec<u32>,
        residual: bool,
    ) -> PyResult<Self> {
        let req = request(
            topology,
            scenario,
            duration_s,
            seed,
            set,
            mode,
            weights,
            Vec::new(),
        )?;
        let plan = py
            .detach(|| req.plan())
            .map_err(|e| InputError::new_err(e.to_string()))?;
        let dt_s = plan.scenario.dt_s;
        let sim = stepping::Sim::new(plan, &external, residual)
            .map_err(|e| run_error(py, e, None, dt_s))?;
        Ok(Self {
            sim: std::sync::Mutex::new(sim),
        })
    }

    /// Takes `n` steps; `tau` lists (vehicle, τ) for every external vehicle. Asks Python
    /// for signals every 50 ms: a `KeyboardInterrupt` stops between two steps, the run
    /// intact.
    #[pyo3(signature = (n, tau))]
    fn step(&mut self, py: Python<'_>, n: u64, tau: Vec<(u32, [f64; 3])>) -> PyResult<()> {
        let tau: Vec<(u32, shoal::Vec3)> = tau
            .into_iter()
            .map(|(id, t)| (id, shoal::Vec3::from(t)))
            .collect();
        let dt_s = self.sim().plan().scenario.dt_s;
        // Checked at once for the n steps (nothing done if refused).
        if n > self.sim().steps_left() {
            return Err(run_error(
                py,
                self.sim().step(n, &tau).expect_err("refused"),
                None,
                dt_s,
            ));
        }
        let mut left = n;
        while left > 0 {
            let started = Instant::now();
            let sim = self.sim_mut();
            let (taken, r) = py.detach(|| {
                let mut taken = 0;
                while taken < left {
                    if let Err(e) = sim.step(1, &tau) {
                        return (taken, Err(e));
                    }
                    taken += 1;
                    if started.elapsed() >= SIGNAL_SLICE {
                        break;
                    }
                }
                (taken, Ok(()))
            });
            r.map_err(|e| run_error(py, e, None, dt_s))?;
            left -= taken;
            if left > 0 {
                py.check_signals()?;
            }
        }
        Ok(())
    }

    /// Restarts agent `id` at the next boundary (as --kill).
    fn kill(&mut self, py: Python<'_>, id: u32) -> PyResult<()> {
        let dt_s = self.sim().plan().scenario.dt_s;
        self.sim()
            .kill(id)
            .map_err(|e| run_error(py, e, None, dt_s))
    }

    /// The state at the current time, as a dict of numpy arrays.
    fn state(&self, py: Python<'_>) -> PyResult<Py<PyDict>> {
        let s = self.sim().state();
        let n = s.tracking_error.len();
        let d = PyDict::new(py);
        d.set_item("step", s.step)?;
        d.set_item("t", s.t_s)?;
        d.set_item("eta", s.eta.into_pyarray(py).reshape([n, 3])?)?;
        d.set_item("nu", s.nu.into_pyarray(py).reshape([n, 3])?)?;
        d.set_item("chi_hat", s.chi_hat.into_pyarray(py).reshape([n, 6])?)?;
        d.set_item("a_hat", s.a_hat.into_pyarray(py).reshape([n, 6, 6])?)?;
        d.set_item("eta_ref", s.eta_ref.into_pyarray(py).reshape([n, 3])?)?;
        d.set_item("reference", s.reference.into_pyarray(py).reshape([n, 3])?)?;
        d.set_item("tau", s.tau.into_pyarray(py).reshape([n, 3])?)?;
        d.set_item("tracking_error", s.tracking_error.into_pyarray(py))?;
        d.set_item("leader", s.leader.into_pyarray(py))?;
        Ok(d.unbind())
    }

    /// The outcome after the last step.
    fn finish(&mut self, py: Python<'_>) -> PyResult<Py<PyDict>> {
        let dt_s = self.sim().plan().scenario.dt_s;
        let sim = self.sim_mut();
        let o = py
            .detach(|| sim.finish())
            .map_err(|e| run_error(py, e, None, dt_s))?;
        outcome_dict(py, o)
    }

    /// Steps left.
    #[getter]
    fn steps_left(&self) -> u64 {
        self.sim().steps_left()
    }

    /// The next step k.
    #[getter]
    fn next_step(&self) -> u64 {
        self.sim().next_step()
    }

    /// Agents.
    #[getter]
    fn agents(&self) -> u32 {
        self.sim().plan().topology.agents()
    }

    /// The external vehicles.
    #[getter]
    fn external(&self) -> Vec<u32> {
        self.sim().external().to_vec()
    }

    /// The communication step h, s.
    #[getter]
    fn dt_s(&self) -> f64 {
        self.sim().plan().scenario.dt_s
    }

    /// The run's duration, s.
    #[getter]
    fn duration_s(&self) -> f64 {
        self.sim().plan().scenario.duration_s
    }

    /// Each vehicle's thrust limits (τ_u, τ_v, τ_r), or None.
    fn tau_limits(&self) -> Vec<Option<[f64; 3]>> {
        let sim = self.sim();
        let p = sim.plan();
        (1..=p.topology.agents())
            .map(|i| p.scenario.vehicle(i).and_then(|v| v.tau_limit))
            .collect()
    }
}

/// The native module.
#[pymodule]
fn _shoal(m: &Bound<'_, PyModule>) -> PyResult<()> {
    let py = m.py();
    m.add("InputError", py.get_type::<InputError>())?;
    m.add("Diverged", py.get_type::<Diverged>())?;
    m.add("RunFailed", py.get_type::<RunFailed>())?;
    m.add_function(wrap_pyfunction!(run, m)?)?;
    m.add_function(wrap_pyfunction!(load, m)?)?;
    m.add_function(wrap_pyfunction!(sweep, m)?)?;
    m.add_function(wrap_pyfunction!(agent_main, m)?)?;
    m.add_class::<NativeSim>()?;
    m.add("HOSTS", cfg!(feature = "hosts"))?;
    Ok(())
}
