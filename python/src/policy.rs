//! `NativePolicy`, the native side of `shoal.Policy`: the library's trained-policy network
//! (`shoal::model::controller::policy`), so that what trains in Python and what runs in a
//! scenario (`controller.kind = "policy"`) are one piece of code, bit for bit.

use std::path::PathBuf;

use numpy::ndarray::{ArrayD, IxDyn};
use numpy::{IntoPyArray, PyArrayDyn, PyReadonlyArrayDyn, PyUntypedArrayMethods};
use pyo3::prelude::*;

use shoal::Vec3;
use shoal::check::Problems;
use shoal::model::controller::policy::{FEATURES, FORMAT, Mlp, PolicyFile};

use crate::InputError;
use crate::convert::values;

/// A policy network (docs: `shoal.Policy`).
#[pyclass(module = "shoal._shoal")]
pub(crate) struct NativePolicy {
    net: Mlp,
}

/// `net` checked under `key`, or `InputError` with every problem.
fn checked(net: Mlp, key: &str) -> PyResult<Mlp> {
    let mut p = Problems::default();
    net.check(key, &mut p);
    if p.is_empty() {
        Ok(net)
    } else {
        Err(InputError::new_err(format!(
            "the policy is unusable: {}",
            p.0.join("; ")
        )))
    }
}

#[pymethods]
impl NativePolicy {
    #[new]
    #[pyo3(signature = (hidden, input_scale, action_scale, residual, params=None))]
    fn new(
        hidden: Vec<u32>,
        input_scale: [f64; FEATURES],
        action_scale: [f64; 3],
        residual: bool,
        params: Option<Vec<f64>>,
    ) -> PyResult<Self> {
        let params = params.unwrap_or_else(|| vec![0.0; Mlp::parameters_of(&hidden)]);
        let net = Mlp {
            hidden,
            input_scale,
            action_scale,
            params,
            residual,
        };
        Ok(Self {
            net: checked(net, "policy")?,
        })
    }

    /// The policy file `path` and its `training` table as JSON text.
    #[staticmethod]
    fn load(path: PathBuf) -> PyResult<(Self, String)> {
        let f = PolicyFile::load(&path).map_err(|e| InputError::new_err(e.to_string()))?;
        let training = serde_json::Value::Object(f.training).to_string();
        Ok((Self { net: f.network }, training))
    }

    /// Writes the policy file `path` (atomically) with `training`, a JSON object's text.
    fn save(&self, path: PathBuf, training: &str) -> PyResult<()> {
        let training = match serde_json::from_str::<serde_json::Value>(training) {
            Ok(serde_json::Value::Object(m)) => m,
            _ => {
                return Err(InputError::new_err(
                    "training must be a dict of JSON values (str, numbers, lists, dicts)",
                ));
            }
        };
        let f = PolicyFile {
            format: "shoal-policy".into(),
            version: FORMAT,
            network: self.net.clone(),
            training,
        };
        shoal::model::weights::write_atomic(&path, f.to_text().as_bytes()).map_err(|e| {
            pyo3::exceptions::PyOSError::new_err(format!("cannot write {}: {e}", path.display()))
        })
    }

    #[getter]
    fn hidden(&self) -> Vec<u32> {
        self.net.hidden.clone()
    }

    #[getter]
    fn input_scale(&self) -> Vec<f64> {
        self.net.input_scale.to_vec()
    }

    #[getter]
    fn action_scale(&self) -> Vec<f64> {
        self.net.action_scale.to_vec()
    }

    #[getter]
    fn residual(&self) -> bool {
        self.net.residual
    }

    #[getter]
    fn num_params(&self) -> usize {
        self.net.parameters()
    }

    #[getter]
    fn params<'py>(&self, py: Python<'py>) -> Bound<'py, PyArrayDyn<f64>> {
        ArrayD::from_shape_vec(IxDyn(&[self.net.params.len()]), self.net.params.clone())
            .expect("a vector")
            .into_pyarray(py)
    }

    /// The policy with `params` instead of its own.
    fn with_params(&self, params: Vec<f64>) -> PyResult<Self> {
        let mut net = self.net.clone();
        net.params = params;
        Ok(Self {
            net: checked(net, "policy")?,
        })
    }

    /// τ (…, 3) for observations (…, 9) (η, ν, η̂_d per vehicle), with the policy's
    /// parameters, or `params` (P,) for all, or (B, P) for the B leading rows of `obs`
    /// (B, …, 9) each.
    #[pyo3(signature = (obs, params=None))]
    fn act<'py>(
        &self,
        py: Python<'py>,
        obs: PyReadonlyArrayDyn<'py, f64>,
        params: Option<PyReadonlyArrayDyn<'py, f64>>,
    ) -> PyResult<Bound<'py, PyArrayDyn<f64>>> {
        let shape = obs.shape().to_vec();
        if shape.last() != Some(&9) {
            return Err(InputError::new_err(format!(
                "obs has shape {shape:?}; a policy reads (..., 9): eta, nu, eta_ref per vehicle"
            )));
        }
        let rows = shape[..shape.len() - 1].iter().product::<usize>();
        let o = values(&obs);
        let p = self.net.parameters();
        let (table, per): (std::borrow::Cow<'_, [f64]>, usize) = match &params {
            None => ((&self.net.params[..]).into(), rows.max(1)),
            Some(a) => {
                let s = a.shape().to_vec();
                let v = values(a);
                match s.as_slice() {
                    [q] if *q == p => (v, rows.max(1)),
                    [b, q] if *q == p && shape.len() >= 2 && *b == shape[0] && *b > 0 => {
                        (v, rows / b)
                    }
                    _ => {
                        return Err(InputError::new_err(format!(
                            "params has shape {s:?}; this policy takes ({p},) or (obs.shape[0] = {}, {p})",
                            shape.first().copied().unwrap_or(0)
                        )));
                    }
                }
            }
        };
        if let Some(i) = table.iter().position(|v| !v.is_finite()) {
            return Err(InputError::new_err(format!(
                "params holds {} at index {i}: every parameter must be finite",
                table[i]
            )));
        }
        let net = &self.net;
        let out = py.detach(|| {
            let mut scratch = vec![0.0; 2 * net.widest()];
            let mut out = vec![0.0; rows * 3];
            for r in 0..rows {
                let x = &o[9 * r..9 * r + 9];
                let which = r / per;
                let params = &table[which * p..(which + 1) * p];
                let tau = net.act_with(
                    params,
                    &Vec3::new(x[0], x[1], x[2]),
                    &Vec3::new(x[3], x[4], x[5]),
                    &Vec3::new(x[6], x[7], x[8]),
                    &mut scratch,
                );
                out[3 * r..3 * r + 3].copy_from_slice(tau.as_slice());
            }
            out
        });
        let mut oshape = shape;
        *oshape.last_mut().expect("checked") = 3;
        Ok(ArrayD::from_shape_vec(IxDyn(&oshape), out)
            .expect("the shape holds the values")
            .into_pyarray(py))
    }
}
