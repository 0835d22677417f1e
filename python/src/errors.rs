//! The library's errors as the package's exceptions: bad input is `InputError` (a
//! `ValueError`), a divergence `Diverged` with its attributes and the run so far, a stop
//! the `KeyboardInterrupt` that asked for it, anything else `RunFailed` (or `OSError` for
//! an output).

use pyo3::exceptions::{PyKeyboardInterrupt, PyOSError};
use pyo3::prelude::*;
use pyo3::types::PyDict;

use shoal::exit::AgentExit;
use shoal::run::error::{BackendError, RunError};
use shoal::sweep::SweepError;

use crate::convert::memory_dict;
use crate::{Diverged, InputError, RunFailed};

/// `RunError` as the documented Python exception (`interrupt`: the `KeyboardInterrupt`
/// that stopped it, if one did).
pub(crate) fn run_error(py: Python<'_>, e: RunError, interrupt: Option<PyErr>, dt_s: f64) -> PyErr {
    let text = e.to_string();
    match e {
        RunError::Plan(_) => InputError::new_err(text),
        RunError::Interrupted(_) => interrupt.unwrap_or_else(|| PyKeyboardInterrupt::new_err(text)),
        RunError::Diverged { source, so_far, .. } => {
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
        }) => diverged(py, text, agent, step as f64 * dt_s, None, None, None),
        RunError::Output(o) if o.is_bad_input() => InputError::new_err(text),
        RunError::Output(_) => PyOSError::new_err(text),
        _ => RunFailed::new_err(text),
    }
}

/// A `Diverged` exception with its attributes.
pub(crate) fn diverged(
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

/// `SweepError` as the documented Python exception.
pub(crate) fn sweep_error(e: SweepError, interrupt: Option<PyErr>) -> PyErr {
    match e {
        SweepError::Interrupted { .. } => {
            interrupt.unwrap_or_else(|| PyKeyboardInterrupt::new_err(e.to_string()))
        }
        e if e.exit_status() == shoal::exit::BAD_INPUT => InputError::new_err(e.to_string()),
        e => RunFailed::new_err(e.to_string()),
    }
}
