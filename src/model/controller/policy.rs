//! `kind = "policy"`: layer 2 is a trained policy, a small multilayer perceptron shared by
//! every vehicle (`examples/train_formation.py` trains one; docs/learning.md). It sees what
//! layer 2 may see and nothing else (the module docs of [`super`]): the vehicle's own η and ν
//! as its sensors give them and its layer-1 reference η̂_d = η̂ᵢ + dᵢ*, at the start of each
//! communication step t_k, and its τ is held over the step (a zero-order hold, as a caller's
//! τ is, [`crate::model::integration::Drive`]). A policy trained as a **residual** adds its τ
//! to the DDL law's, whose network goes on learning (or recalling W̄) underneath.
//!
//! The network, with f the six features of [`features`], divided by `input_scale`:
//!
//! ```text
//! f  = ( Rᵀ(ψ)(η̂_d − η)_{x,y},  ψ̂_d − ψ,  u, v, r ) ⊘ input_scale
//! h₀ = f,   hₗ = tanh(Wₗ hₗ₋₁ + bₗ)   for each hidden layer
//! τ  = action_scale ⊙ tanh(W_out h + b_out)
//! ```
//!
//! Its parameters are one flat vector, layer by layer, each layer's W row-major (one row per
//! output) and then its b: `10H + 3` numbers for one hidden layer of H, 21 for none. tanh is
//! `libm`'s, so the same bits on every CPU (decision B25). The policy file (JSON) is what
//! `shoal.Policy.save` writes: the network and what trained it ([`PolicyFile`]).

use std::path::Path;

use serde::{Deserialize, Serialize};

use crate::Vec3;
use crate::check::Problems;

/// How many features the network reads.
pub const FEATURES: usize = 6;

/// The format version of a policy file this build reads and writes.
pub const FORMAT: u32 = 1;

/// The six features of one observation, before `input_scale`: the position error to the
/// reference in the body frame (m, m), the heading error (rad) and ν (m/s, m/s, rad/s).
pub fn features(eta: &Vec3, nu: &Vec3, eta_ref: &Vec3) -> [f64; FEATURES] {
    let (s, c) = (libm::sin(eta.z), libm::cos(eta.z));
    let (dx, dy) = (eta_ref.x - eta.x, eta_ref.y - eta.y);
    [
        c * dx + s * dy,
        -s * dx + c * dy,
        eta_ref.z - eta.z,
        nu.x,
        nu.y,
        nu.z,
    ]
}

/// A policy's network (`[controller.policy.network]`, or a policy file's `network`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Mlp {
    /// The widths of the hidden layers (`[]`: a linear policy under the output's tanh).
    pub hidden: Vec<u32>,
    /// What each feature is divided by (m, m, rad, m/s, m/s, rad/s), > 0.
    pub input_scale: [f64; FEATURES],
    /// τ's half-range per axis (N, N, N·m), > 0: the output's tanh times this.
    pub action_scale: [f64; 3],
    /// The parameters, layer by layer, W row-major then b ([`Mlp::parameters`] of them).
    pub params: Vec<f64>,
    /// Whether τ adds to the DDL law's (trained as a residual) instead of replacing it.
    #[serde(default)]
    pub residual: bool,
}

/// Why a policy cannot be used.
#[derive(Debug, thiserror::Error)]
pub enum PolicyError {
    /// The file cannot be read.
    #[error("cannot read the policy file {file}: {source}")]
    Read {
        /// The file.
        file: String,
        /// Why.
        source: std::io::Error,
    },
    /// The file is not a policy file of this format.
    #[error("{file} is not a shoal policy file: {why}")]
    Parse {
        /// The file.
        file: String,
        /// Why.
        why: String,
    },
    /// The network does not hold together (each problem names its key).
    #[error(
        "the policy of {file} is unusable:{}",
        crate::check::bullet_list(problems)
    )]
    Invalid {
        /// The file, or the scenario key.
        file: String,
        /// What is wrong.
        problems: Vec<String>,
    },
}

impl Mlp {
    /// How many parameters a network of `hidden` widths has.
    pub fn parameters_of(hidden: &[u32]) -> usize {
        let mut n = 0;
        let mut from = FEATURES;
        for &h in hidden {
            n += (from + 1) * h as usize;
            from = h as usize;
        }
        n + (from + 1) * 3
    }

    /// How many parameters it has.
    pub fn parameters(&self) -> usize {
        Self::parameters_of(&self.hidden)
    }

    /// Checks it under `key` into `p`.
    pub fn check(&self, key: &str, p: &mut Problems) {
        for (i, h) in self.hidden.iter().enumerate() {
            if *h == 0 || *h > 4096 {
                p.push(format!("{key}.hidden[{i}] = {h}: a width in 1..=4096"));
            }
        }
        for (i, s) in self.input_scale.iter().enumerate() {
            p.positive(&format!("{key}.input_scale[{i}]"), *s);
        }
        for (i, s) in self.action_scale.iter().enumerate() {
            p.positive(&format!("{key}.action_scale[{i}]"), *s);
        }
        let want = Self::parameters_of(&self.hidden);
        if self.params.len() != want {
            p.push(format!(
                "{key}.params has {} numbers; hidden = {:?} needs {want}",
                self.params.len(),
                self.hidden
            ));
        }
        if let Some(i) = self.params.iter().position(|v| !v.is_finite()) {
            p.push(format!(
                "{key}.params[{i}] = {}: must be finite",
                self.params[i]
            ));
        }
    }

    /// τ for an observation, with `params` in place of its own (a candidate's, in
    /// training) and `scratch` of at least twice the widest layer.
    pub fn act_with(
        &self,
        params: &[f64],
        eta: &Vec3,
        nu: &Vec3,
        eta_ref: &Vec3,
        scratch: &mut [f64],
    ) -> Vec3 {
        let widest = self.widest();
        let (a, b) = scratch[..2 * widest].split_at_mut(widest);
        let f = features(eta, nu, eta_ref);
        for i in 0..FEATURES {
            a[i] = f[i] / self.input_scale[i];
        }
        let (mut x, mut y) = (a, b);
        let mut from = FEATURES;
        let mut at = 0;
        for &h in &self.hidden {
            let h = h as usize;
            dense(&params[at..at + (from + 1) * h], &x[..from], &mut y[..h]);
            for v in &mut y[..h] {
                *v = libm::tanh(*v);
            }
            at += (from + 1) * h;
            from = h;
            std::mem::swap(&mut x, &mut y);
        }
        let mut out = [0.0; 3];
        dense(&params[at..at + (from + 1) * 3], &x[..from], &mut out);
        Vec3::new(
            self.action_scale[0] * libm::tanh(out[0]),
            self.action_scale[1] * libm::tanh(out[1]),
            self.action_scale[2] * libm::tanh(out[2]),
        )
    }

    /// τ for an observation with its own parameters.
    pub fn act(&self, eta: &Vec3, nu: &Vec3, eta_ref: &Vec3, scratch: &mut [f64]) -> Vec3 {
        self.act_with(&self.params, eta, nu, eta_ref, scratch)
    }

    /// The width of its widest layer (the features included): [`Mlp::act_with`]'s scratch
    /// is twice this.
    pub fn widest(&self) -> usize {
        self.hidden
            .iter()
            .map(|&h| h as usize)
            .max()
            .unwrap_or(0)
            .max(FEATURES)
    }
}

/// `y = W x + b` for one layer whose W (row-major, `y.len()` rows of `x.len()`) and then b
/// are `p`.
fn dense(p: &[f64], x: &[f64], y: &mut [f64]) {
    let n = x.len();
    let (w, b) = p.split_at(n * y.len());
    for (j, out) in y.iter_mut().enumerate() {
        let row = &w[j * n..(j + 1) * n];
        let mut s = b[j];
        for (wi, xi) in row.iter().zip(x) {
            s += wi * xi;
        }
        *out = s;
    }
}

/// A policy file: the format, the network, and what trained it (free-form, kept for reports:
/// the algorithm, the environment steps and the wall time of training).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PolicyFile {
    /// Always `"shoal-policy"`.
    pub format: String,
    /// [`FORMAT`].
    pub version: u32,
    /// The network.
    pub network: Mlp,
    /// How it was trained.
    #[serde(default)]
    pub training: serde_json::Map<String, serde_json::Value>,
}

impl PolicyFile {
    /// Reads and checks the policy file `path`.
    pub fn load(path: &Path) -> Result<Self, PolicyError> {
        let file = path.display().to_string();
        let text = std::fs::read_to_string(path).map_err(|source| PolicyError::Read {
            file: file.clone(),
            source,
        })?;
        Self::parse(&text, &file)
    }

    /// Parses and checks a policy file's text (`file` names it in errors).
    pub fn parse(text: &str, file: &str) -> Result<Self, PolicyError> {
        let f: PolicyFile = serde_json::from_str(text).map_err(|e| PolicyError::Parse {
            file: file.to_string(),
            why: e.to_string(),
        })?;
        if f.format != "shoal-policy" || f.version != FORMAT {
            return Err(PolicyError::Parse {
                file: file.to_string(),
                why: format!(
                    "format {:?} version {} (this build reads \"shoal-policy\" version {FORMAT})",
                    f.format, f.version
                ),
            });
        }
        let mut p = Problems::default();
        f.network.check("network", &mut p);
        if !p.is_empty() {
            return Err(PolicyError::Invalid {
                file: file.to_string(),
                problems: p.0,
            });
        }
        Ok(f)
    }

    /// The file's text (pretty JSON, a newline at the end).
    pub fn to_text(&self) -> String {
        let mut s = serde_json::to_string_pretty(self).expect("a policy serialises");
        s.push('\n');
        s
    }
}

/// `[controller.policy]`: the policy `kind = "policy"` runs, from a file or inline. A plan
/// reads `file` into `network` (so `resolved.toml`, which the agent processes and hosts read,
/// carries the network itself).
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PolicyConfig {
    /// A policy file ([`PolicyFile`]): relative to the scenario file that names it, to the
    /// sweep file in a sweep's keys, else to the current directory. Default: none.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub file: Option<String>,
    /// The network itself. Default: none (then `file` must be given).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub network: Option<Mlp>,
}

/// The key naming a policy file: a path, resolved against the file it is written in.
pub const FILE_KEY: &str = "controller.policy.file";

impl PolicyConfig {
    /// Checks it under `key` into `p`.
    pub fn check(&self, key: &str, p: &mut Problems) {
        if let Some(n) = &self.network {
            n.check(&format!("{key}.network"), p);
        }
    }

    /// Reads `file` into `network` (and forgets the file), unless there is none.
    pub fn resolve(&mut self) -> Result<(), PolicyError> {
        if let Some(file) = self.file.take() {
            self.network = Some(PolicyFile::load(Path::new(&file))?.network);
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn linear(params: Vec<f64>) -> Mlp {
        Mlp {
            hidden: vec![],
            input_scale: [1.0; 6],
            action_scale: [10.0, 20.0, 30.0],
            params,
            residual: false,
        }
    }

    #[test]
    fn a_linear_policy_is_tanh_of_w_f_plus_b() {
        let mut p = vec![0.0; 21];
        p[0] = 0.5; // τ_u from the surge error
        p[18] = 0.1; // τ_u's bias
        p[6 + 5] = -1.0; // τ_v from r
        let m = linear(p);
        let eta = Vec3::new(1.0, 2.0, 0.0);
        let mut s = vec![0.0; 2 * m.widest()];
        let tau = m.act(
            &eta,
            &Vec3::new(0.0, 0.0, 0.3),
            &Vec3::new(3.0, 2.0, 0.0),
            &mut s,
        );
        assert_eq!(tau.x, 10.0 * libm::tanh(0.5 * 2.0 + 0.1));
        assert_eq!(tau.y, 20.0 * libm::tanh(-0.3));
        assert_eq!(tau.z, 0.0);
    }

    #[test]
    fn the_features_are_in_the_body_frame() {
        // Heading +90°: an error of +1 m in y (earth) is +1 m surge.
        let f = features(
            &Vec3::new(0.0, 0.0, std::f64::consts::FRAC_PI_2),
            &Vec3::zeros(),
            &Vec3::new(0.0, 1.0, std::f64::consts::FRAC_PI_2),
        );
        assert!(
            (f[0] - 1.0).abs() < 1e-15 && f[1].abs() < 1e-15 && f[2] == 0.0,
            "{f:?}"
        );
    }

    #[test]
    fn a_network_that_does_not_fit_its_parameters_is_refused_naming_the_key() {
        let mut m = linear(vec![0.0; 20]);
        m.action_scale[2] = f64::NAN;
        let mut p = Problems::default();
        m.check("controller.policy.network", &mut p);
        let v = p.0;
        assert!(
            v.iter()
                .any(|s| s.contains("params has 20 numbers") && s.contains("needs 21")),
            "{v:?}"
        );
        assert!(v.iter().any(|s| s.contains("action_scale[2]")), "{v:?}");
        assert_eq!(Mlp::parameters_of(&[16]), 7 * 16 + 17 * 3);
    }

    #[test]
    fn a_policy_file_round_trips_and_a_wrong_format_is_named() {
        let f = PolicyFile {
            format: "shoal-policy".into(),
            version: FORMAT,
            network: linear(vec![0.25; 21]),
            training: serde_json::Map::new(),
        };
        assert_eq!(PolicyFile::parse(&f.to_text(), "p.json").unwrap(), f);
        let bad = f.to_text().replace("\"version\": 1", "\"version\": 9");
        let e = PolicyFile::parse(&bad, "p.json").unwrap_err().to_string();
        assert!(e.contains("p.json") && e.contains("version 9"), "{e}");
    }
}
