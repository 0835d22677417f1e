//! `NativeSim`, the native side of `shoal.Sim`: the library's `run::stepping::Sim`.

use std::path::PathBuf;
use std::time::Instant;

use numpy::{IntoPyArray, PyArrayMethods};
use pyo3::prelude::*;
use pyo3::types::PyDict;

use shoal::run::stepping;

use crate::convert::{outcome_dict, request};
use crate::errors::run_error;
use crate::{InputError, SIGNAL_SLICE};

/// An in-process run stepped from Python (docs: `shoal.Sim`).
#[pyclass(module = "shoal._shoal")]
pub(crate) struct NativeSim {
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
    #[pyo3(signature = (topology, *, scenario=None, duration_s=None, seed=None, set=None, controller=None, mode="learn", weights=None, external=Vec::new(), residual=false))]
    #[allow(clippy::too_many_arguments)]
    fn new(
        py: Python<'_>,
        topology: String,
        scenario: Option<PathBuf>,
        duration_s: Option<f64>,
        seed: Option<&Bound<'_, PyAny>>,
        set: Option<&Bound<'_, PyDict>>,
        controller: Option<&str>,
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
            controller,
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
        self.sim()
            .check_step(n, &tau)
            .map_err(|e| run_error(py, e, None, dt_s))?;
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
        d.set_item("eta_sensed", s.eta_sensed.into_pyarray(py).reshape([n, 3])?)?;
        d.set_item("nu_sensed", s.nu_sensed.into_pyarray(py).reshape([n, 3])?)?;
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
