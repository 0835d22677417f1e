//! Python values to the library's inputs, and the library's outputs to Python: `set`'s
//! values as TOML, a run's inputs as a `Request`, the in-memory outputs as numpy arrays
//! (moved, not copied).

use std::path::PathBuf;

use numpy::{IntoPyArray, PyArrayMethods};
use pyo3::prelude::*;
use pyo3::types::{PyBool, PyDict, PyFloat, PyInt, PyList, PyString, PyTuple};

use shoal::config::faults::Kill;
use shoal::config::request::Request;
use shoal::model::controller::{Kind, Mode};
use shoal::output::memory::Memory;
use shoal::run::Outcome;

use crate::InputError;

/// A Python value as TOML (bool, int, float, str, and lists or dicts of them), for `set`.
pub(crate) fn to_toml(v: &Bound<'_, PyAny>, key: &str) -> PyResult<toml::Value> {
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

/// A seed argument `name`: an int from 0 to 2⁶⁴ − 1, else `InputError` naming it and the
/// value (not the bare `OverflowError` of a conversion).
pub(crate) fn seed_of(v: &Bound<'_, PyAny>, name: &str) -> PyResult<u64> {
    let refuse = || {
        let shown = v.repr().map_or_else(|_| "?".to_string(), |r| r.to_string());
        InputError::new_err(format!(
            "{name} = {shown}: a seed is an int from 0 to 2**64 - 1"
        ))
    };
    if v.is_instance_of::<PyBool>() || !v.is_instance_of::<PyInt>() {
        return Err(refuse());
    }
    v.extract::<u64>().map_err(|_| refuse())
}

/// The inputs every run takes, as `shoal.run` and `shoal.Sim` pass them.
#[allow(clippy::too_many_arguments)]
pub(crate) fn request(
    topology: String,
    scenario: Option<PathBuf>,
    duration_s: Option<f64>,
    seed: Option<&Bound<'_, PyAny>>,
    set: Option<&Bound<'_, PyDict>>,
    controller: Option<&str>,
    mode: &str,
    weights: Option<PathBuf>,
    kill: Vec<(u32, f64)>,
) -> PyResult<Request> {
    let mut r = Request::new(topology);
    r.scenario = scenario;
    r.duration_s = duration_s;
    r.seed = seed.map(|s| seed_of(s, "seed")).transpose()?;
    r.controller = controller
        .map(|k| Kind::parse(k).map_err(|e| InputError::new_err(format!("controller: {e}"))))
        .transpose()?;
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

/// N, C), `t` (K,), `steps` (K,), `weights` (N, 3, neurons), `columns`, `absent`, and
/// `summary` (summary.json's text) and `files` when given.
pub(crate) fn memory_dict(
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
pub(crate) fn outcome_dict(py: Python<'_>, o: Outcome) -> PyResult<Py<PyDict>> {
    let summary = serde_json::to_string(&o.summary).expect("a summary serialises");
    let memory = o.memory.unwrap_or_default();
    memory_dict(py, memory, Some(summary), o.files)
}

/// A float64 array's values in C order: its own memory when it is contiguous, else a copy.
pub(crate) fn values<'a>(a: &'a numpy::PyReadonlyArrayDyn<'_, f64>) -> std::borrow::Cow<'a, [f64]> {
    match a.as_slice() {
        Ok(s) => std::borrow::Cow::Borrowed(s),
        Err(_) => std::borrow::Cow::Owned(a.as_array().iter().copied().collect()),
    }
}
