//! `NativeVecSim`, the native side of `shoal.VecSim`: the library's `run::batch::Batch`, its
//! (B, N, ·) buffers handed to Python as numpy arrays without a copy.

use std::path::PathBuf;
use std::sync::Arc;

use numpy::ndarray::ArrayView;
use numpy::{PyArray, PyReadonlyArrayDyn, PyUntypedArrayMethods};
use pyo3::prelude::*;
use pyo3::types::{PyBool, PyDict, PyInt, PyList};

use shoal::config::randomize::{Apply, Draw, Kind, Randomize};
use shoal::run::batch::{Batch, Ended, PlanFor};
use shoal::run::error::RunError;

use crate::InputError;
use crate::convert::{request, seed_of};
use crate::errors::run_error;

/// B in-process runs stepped together from Python (docs: `shoal.VecSim`).
#[pyclass(module = "shoal._shoal")]
pub(crate) struct NativeVecSim {
    /// (A mutex so that the class is Sync; stepping takes `&mut self` without locking.)
    batch: std::sync::Mutex<Batch>,
    dt_s: f64,
    /// The randomised keys, if any, and the seed of environment b's episode e.
    randomize: Option<Randomize>,
    seed_of: Arc<dyn Fn(usize, u64) -> u64 + Send + Sync>,
    /// The wall time of the last step inside the library, s (benches/vecsim.py: the call's
    /// overhead is the rest; never in the math).
    last_step_s: f64,
}

impl NativeVecSim {
    fn batch(&self) -> std::sync::MutexGuard<'_, Batch> {
        self.batch
            .lock()
            .unwrap_or_else(std::sync::PoisonError::into_inner)
    }
}

/// `num_envs` as a count of environments, or `InputError` naming it.
fn count_of(v: &Bound<'_, PyAny>) -> PyResult<usize> {
    let refuse = || {
        let shown = v.repr().map_or_else(|_| "?".to_string(), |r| r.to_string());
        InputError::new_err(format!(
            "num_envs = {shown}: a batch takes an int of at least 1 environments"
        ))
    };
    if v.is_instance_of::<PyBool>() || !v.is_instance_of::<PyInt>() {
        return Err(refuse());
    }
    match v.extract::<u64>() {
        Ok(n) if n >= 1 => usize::try_from(n).map_err(|_| refuse()),
        _ => Err(refuse()),
    }
}

/// `randomize={key: (distribution, a, b, how)}` as draws, or `InputError` naming the key.
fn draws_of(d: &Bound<'_, PyDict>) -> PyResult<Vec<Draw>> {
    let mut out = Vec::new();
    for (k, v) in d.iter() {
        let key: String = k
            .extract()
            .map_err(|_| InputError::new_err(format!("randomize: the key {k} is not a str")))?;
        let bad = |why: &str| {
            InputError::new_err(format!(
                "randomize {key}: {why} (give (\"uniform\" | \"normal\" | \"loguniform\", a, b, \"set\" | \"scale\" | \"add\"))"
            ))
        };
        let (kind, a, b, how): (String, f64, f64, String) = v.extract().map_err(|_| {
            bad(&format!(
                "{} is not a distribution",
                v.repr().map_or("?".into(), |r| r.to_string())
            ))
        })?;
        let kind =
            Kind::parse(&kind).ok_or_else(|| bad(&format!("unknown distribution {kind:?}")))?;
        let apply =
            Apply::parse(&how).ok_or_else(|| bad(&format!("unknown way to apply it {how:?}")))?;
        out.push(Draw {
            key,
            kind,
            a,
            b,
            apply,
        });
    }
    Ok(out)
}

#[pymethods]
impl NativeVecSim {
    #[new]
    #[pyo3(signature = (num_envs, topology, *, scenario=None, duration_s=None, seed=None, set=None, controller=None, mode="learn", weights=None, external=Vec::new(), residual=false, threads=None, randomize=None))]
    #[allow(clippy::too_many_arguments)]
    fn new(
        py: Python<'_>,
        num_envs: &Bound<'_, PyAny>,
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
        threads: Option<usize>,
        randomize: Option<&Bound<'_, PyDict>>,
    ) -> PyResult<Self> {
        let b = count_of(num_envs)?;
        let seed = seed.map(|s| seed_of(s, "seed")).transpose()?;
        let threads = match threads {
            Some(0) => {
                return Err(InputError::new_err(
                    "threads = 0: a batch needs at least one thread",
                ));
            }
            Some(t) => t,
            None => std::thread::available_parallelism().map_or(1, |n| n.get()),
        };
        let req = request(
            topology,
            scenario,
            duration_s,
            None,
            set,
            controller,
            mode,
            weights,
            Vec::new(),
        )?;
        let first = py
            .detach(|| req.plan())
            .map_err(|e| InputError::new_err(e.to_string()))?;
        let dt_s = first.scenario.dt_s;
        let randomize = randomize
            .map(|d| {
                Randomize::new(&first.scenario, draws_of(d)?)
                    .map_err(|e| InputError::new_err(e.to_string()))
            })
            .transpose()?;
        // Environment b's episode e runs with seed + b + e·B: every run of the batch its own,
        // its randomised keys drawn with that seed.
        let base = seed.unwrap_or(first.scenario.seed);
        let n = b as u64;
        let seed_of: Arc<dyn Fn(usize, u64) -> u64 + Send + Sync> =
            Arc::new(move |env, episode| {
                base.wrapping_add(env as u64)
                    .wrapping_add(episode.wrapping_mul(n))
            });
        let (drawn, seeds) = (randomize.clone(), seed_of.clone());
        let plan_for: PlanFor = Arc::new(move |env, episode| {
            let mut r = req.clone();
            let s = seeds(env, episode);
            r.seed = Some(s);
            if let Some(d) = &drawn {
                r.set.extend(
                    d.values(s)
                        .into_iter()
                        .map(|(k, v)| (k, toml::Value::Float(v))),
                );
            }
            r.plan().map_err(|e| RunError::usage(e.to_string()))
        });
        let batch = py
            .detach(|| Batch::new(b, plan_for, &external, residual, threads))
            .map_err(|e| run_error(py, e, None, dt_s))?;
        Ok(Self {
            batch: std::sync::Mutex::new(batch),
            dt_s,
            randomize,
            seed_of,
            last_step_s: 0.0,
        })
    }

    /// Environment b's seed and randomised keys (key, value) in its current episode.
    fn drawn(&self, b: usize) -> PyResult<(u64, Vec<(String, f64)>)> {
        let batch = self.batch();
        if b >= batch.len() {
            return Err(InputError::new_err(format!(
                "environment {b}: the batch has {} (0..{})",
                batch.len(),
                batch.len()
            )));
        }
        let s = (self.seed_of)(b, batch.buffers().episode[b]);
        Ok((
            s,
            self.randomize
                .as_ref()
                .map_or_else(Vec::new, |r| r.values(s)),
        ))
    }

    /// One step of every environment, `tau` (B, E, 3) float64.
    fn step(&mut self, py: Python<'_>, tau: PyReadonlyArrayDyn<'_, f64>) -> PyResult<()> {
        let dt_s = self.dt_s;
        let batch = self
            .batch
            .get_mut()
            .unwrap_or_else(std::sync::PoisonError::into_inner);
        let want = [batch.len(), batch.external().len(), 3];
        if tau.shape() != want {
            return Err(InputError::new_err(format!(
                "tau has shape {:?}; this batch takes (num_envs, external vehicles, 3) = {want:?}",
                tau.shape()
            )));
        }
        let values = crate::convert::values(&tau);
        let values: &[f64] = &values;
        let (r, took) = py.detach(|| {
            let t = std::time::Instant::now();
            let r = batch.step(values);
            (r, t.elapsed().as_secs_f64())
        });
        self.last_step_s = took;
        r.map_err(|e| run_error(py, e, None, dt_s))
    }

    /// The library's wall time of the last step, s.
    #[getter]
    fn last_step_s(&self) -> f64 {
        self.last_step_s
    }

    /// The buffers as numpy arrays that share their memory (module docs).
    fn views(slf: Bound<'_, Self>) -> PyResult<Py<PyDict>> {
        let py = slf.py();
        let d = PyDict::new(py);
        let me = slf.borrow();
        let batch = me.batch();
        let (b, n) = (batch.len(), batch.agents());
        let buf = batch.buffers();
        let owner = slf.clone().into_any();
        let view = |v: &[f64], shape: &[usize]| -> PyResult<Bound<'_, PyAny>> {
            let a = ArrayView::from_shape(shape.to_vec(), v)
                .map_err(|e| InputError::new_err(e.to_string()))?;
            // SAFETY: the buffers are allocated once, in the batch, which this object owns
            // and never reallocates; the array keeps this object alive.
            Ok(unsafe { PyArray::borrow_from_array(&a, owner.clone()) }.into_any())
        };
        d.set_item("eta", view(&buf.eta, &[b, n, 3])?)?;
        d.set_item("nu", view(&buf.nu, &[b, n, 3])?)?;
        d.set_item("eta_sensed", view(&buf.eta_sensed, &[b, n, 3])?)?;
        d.set_item("nu_sensed", view(&buf.nu_sensed, &[b, n, 3])?)?;
        d.set_item("chi_hat", view(&buf.chi_hat, &[b, n, 6])?)?;
        d.set_item("a_hat", view(&buf.a_hat, &[b, n, 6, 6])?)?;
        d.set_item("eta_ref", view(&buf.eta_ref, &[b, n, 3])?)?;
        d.set_item("reference", view(&buf.reference, &[b, n, 3])?)?;
        d.set_item("tau", view(&buf.tau, &[b, n, 3])?)?;
        d.set_item("tracking_error", view(&buf.tracking_error, &[b, n])?)?;
        d.set_item("leader", view(&buf.leader, &[b, 6])?)?;
        Ok(d.unbind())
    }

    /// Each environment's next step and episode.
    fn steps(&self) -> (Vec<u64>, Vec<u64>) {
        let batch = self.batch();
        let buf = batch.buffers();
        (buf.step.clone(), buf.episode.clone())
    }

    /// What happened to each environment in the last step: ("no" | "truncated" |
    /// "diverged" | "reset", why).
    fn ended(&self, py: Python<'_>) -> PyResult<Py<PyList>> {
        let items: Vec<(&str, String)> = self
            .batch()
            .ended()
            .into_iter()
            .map(|e| match e {
                Ended::No => ("no", String::new()),
                Ended::Truncated => ("truncated", String::new()),
                Ended::Diverged(why) => ("diverged", why),
                Ended::Reset => ("reset", String::new()),
            })
            .collect();
        Ok(PyList::new(py, items)?.unbind())
    }

    /// B.
    #[getter]
    fn num_envs(&self) -> usize {
        self.batch().len()
    }

    /// N.
    #[getter]
    fn agents(&self) -> usize {
        self.batch().agents()
    }

    /// The external vehicles.
    #[getter]
    fn external(&self) -> Vec<u32> {
        self.batch().external().to_vec()
    }

    /// The threads it steps on.
    #[getter]
    fn threads(&self) -> usize {
        self.batch().threads()
    }

    /// The communication step h, s.
    #[getter]
    fn dt_s(&self) -> f64 {
        self.dt_s
    }
}
