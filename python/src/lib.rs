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

mod convert;
mod errors;
mod policy;
mod runs;
mod sim;
mod vecsim;

use std::time::Duration;

use pyo3::create_exception;
use pyo3::exceptions::{PyRuntimeError, PyValueError};
use pyo3::prelude::*;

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

/// The native module.
#[pymodule]
fn _shoal(m: &Bound<'_, PyModule>) -> PyResult<()> {
    let py = m.py();
    m.add("InputError", py.get_type::<InputError>())?;
    m.add("Diverged", py.get_type::<Diverged>())?;
    m.add("RunFailed", py.get_type::<RunFailed>())?;
    m.add_function(wrap_pyfunction!(runs::run, m)?)?;
    m.add_function(wrap_pyfunction!(runs::load, m)?)?;
    m.add_function(wrap_pyfunction!(runs::sweep, m)?)?;
    m.add_function(wrap_pyfunction!(runs::sweep_pending, m)?)?;
    m.add_function(wrap_pyfunction!(runs::sweep_point, m)?)?;
    m.add_function(wrap_pyfunction!(runs::sweep_collect, m)?)?;
    m.add_function(wrap_pyfunction!(runs::agent_main, m)?)?;
    m.add_class::<sim::NativeSim>()?;
    m.add_class::<vecsim::NativeVecSim>()?;
    m.add_class::<policy::NativePolicy>()?;
    m.add("HOSTS", cfg!(feature = "hosts"))?;
    m.add("GROUPS", shoal::output::memory::GROUPS.to_vec())?;
    Ok(())
}
