//! The Gaussian RBF network WᵀS(Z) on a regular lattice (section 2.2; model-decisions §10,
//! §11).
//!
//! Centres μ lie on a P×P×P lattice over [lower, upper] on each axis of Z = ν = (u, v, r),
//! end points included; s(Z) = exp(−‖Z − μ‖²/γ²). The Gaussian factorises per axis,
//!
//! ```text
//! s_(i,j,l)(Z) = e_u[i] · e_v[j] · e_r[l],   e_u[i] = exp(−(u − c_u[i])²/γ²), …
//! ```
//! so an [`Activation`] holds only 3P one-dimensional exponentials (48 for P = 16) and every
//! product with S is a contraction over that structure, never a 4096-term exponential sum.
//! Neuron index n = (i·P + j)·P + l, i along u, j along v, l along r. Weight vectors for the
//! three outputs are stored output-major: W = [W₁ (P³ values), W₂, W₃].

use aligned_vec::{AVec, ConstAlign};
use serde::{Deserialize, Serialize};

use crate::Vec3;
use crate::check::Problems;
use crate::model::kernels;

/// Bytes of a cache line (and of a 512-bit vector) on the project's machines.
pub const CACHE_LINE: usize = 64;

/// A weight vector (Ŵ, W̄ or a sum of them) that starts on a cache line. Rows of P weights
/// then start on lines too whenever P is a multiple of 8, so no vector load of a row
/// straddles two lines; an ordinary `Vec<f64>` is only 16-byte aligned (measured: a 24³
/// learning step took 22 or 30 µs depending on where the allocator put Ŵ). Derefs to
/// `[f64]`.
pub type Weights = AVec<f64, ConstAlign<CACHE_LINE>>;

/// `len` zero weights, cache-line aligned.
pub fn zero_weights(len: usize) -> Weights {
    Weights::from_iter(CACHE_LINE, std::iter::repeat_n(0.0, len))
}

/// A cache-line aligned copy of `w`.
pub fn weights_from(w: &[f64]) -> Weights {
    Weights::from_slice(CACHE_LINE, w)
}

/// The Gaussian RBF lattice (model-decisions §10, §11), as the scenario's `[lattice]`
/// configures it and as knowledge files store it: centres are `points_per_axis` evenly
/// spaced values from `lower` to `upper` inclusive on each axis of Z = ν = (u, v, r).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LatticeSpec {
    /// P, points per axis (2..=64); the network has P³ neurons per output. Default 16.
    #[serde(default = "default_points")]
    pub points_per_axis: u32,
    /// Lowest centre per axis (m/s, m/s, rad/s). Default [−100, −100, −100].
    #[serde(default = "default_lower")]
    pub lower: [f64; 3],
    /// Highest centre per axis (m/s, m/s, rad/s). Default [100, 100, 100].
    #[serde(default = "default_upper")]
    pub upper: [f64; 3],
    /// Width γ in s(Z) = exp(−‖Z − μ‖²/γ²), in the units of Z. Default 60.
    #[serde(default = "default_width")]
    pub width: f64,
}

fn default_points() -> u32 {
    16
}
fn default_lower() -> [f64; 3] {
    [-100.0; 3]
}
fn default_upper() -> [f64; 3] {
    [100.0; 3]
}
fn default_width() -> f64 {
    60.0
}

impl Default for LatticeSpec {
    fn default() -> Self {
        Self {
            points_per_axis: default_points(),
            lower: default_lower(),
            upper: default_upper(),
            width: default_width(),
        }
    }
}

impl LatticeSpec {
    /// Checks the lattice under `key` (`lattice`) into `p`.
    pub fn check(&self, key: &str, p: &mut Problems) {
        if !(2..=64).contains(&self.points_per_axis) {
            p.push(format!(
                "{key}.points_per_axis must be in 2..=64 (got {})",
                self.points_per_axis
            ));
        }
        for i in 0..3 {
            p.finite(&format!("{key}.lower[{i}]"), self.lower[i]);
            p.finite(&format!("{key}.upper[{i}]"), self.upper[i]);
            if !(self.lower[i] < self.upper[i]) {
                p.push(format!(
                    "{key}.lower[{i}] must be < {key}.upper[{i}] (got {} and {})",
                    self.lower[i], self.upper[i]
                ));
            }
        }
        p.positive(&format!("{key}.width"), self.width);
    }
}

/// A lattice ready for evaluation.
#[derive(Debug, Clone, PartialEq)]
pub struct Lattice {
    spec: LatticeSpec,
    p: usize,
    centres: [Vec<f64>; 3],
    inv_width_sq: f64,
    /// Centre spacing Δ per axis.
    spacing: [f64; 3],
    /// exp(−2Δ²/γ²) per axis: the step of the factor ratios.
    decay: [f64; 3],
}

impl Lattice {
    /// Builds the centres of a (validated) spec.
    pub fn new(spec: LatticeSpec) -> Self {
        let p = spec.points_per_axis as usize;
        let axis = |a: usize| -> Vec<f64> {
            let (lo, hi) = (spec.lower[a], spec.upper[a]);
            (0..p)
                .map(|i| lo + (hi - lo) * i as f64 / (p - 1) as f64)
                .collect()
        };
        let centres = [axis(0), axis(1), axis(2)];
        let inv_width_sq = 1.0 / (spec.width * spec.width);
        let spacing: [f64; 3] = std::array::from_fn(|a| centres[a][1] - centres[a][0]);
        let decay = spacing.map(|d| libm::exp(-2.0 * d * d * inv_width_sq));
        Self {
            spec,
            p,
            centres,
            inv_width_sq,
            spacing,
            decay,
        }
    }

    /// The spec.
    pub fn spec(&self) -> &LatticeSpec {
        &self.spec
    }

    /// P, centres per axis.
    pub fn points_per_axis(&self) -> usize {
        self.p
    }

    /// P³, neurons per output.
    pub fn neurons(&self) -> usize {
        self.p * self.p * self.p
    }

    /// The centre μ of neuron n.
    pub fn centre(&self, n: usize) -> Vec3 {
        let (i, j, l) = (n / (self.p * self.p), (n / self.p) % self.p, n % self.p);
        Vec3::new(self.centres[0][i], self.centres[1][j], self.centres[2][l])
    }

    /// The 8 neurons at the corners of the lattice cell that holds `z` (clamped into the
    /// lattice), ascending: the ones a trajectory near `z` excites most. For P = 16 on
    /// [−100, 100]³ and z = 0 these are the centres at ±6.67 on every axis.
    pub fn neurons_around(&self, z: &Vec3) -> [usize; 8] {
        let p = self.p;
        let cell = |a: usize| -> usize {
            let f = (z[a] - self.centres[a][0]) / self.spacing[a];
            (f.floor().max(0.0) as usize).min(p - 2)
        };
        let (i, j, l) = (cell(0), cell(1), cell(2));
        let mut out = [0; 8];
        for (m, o) in out.iter_mut().enumerate() {
            let (di, dj, dl) = (m >> 2, (m >> 1) & 1, m & 1);
            *o = ((i + di) * p + (j + dj)) * p + (l + dl);
        }
        out
    }

    /// An activation buffer for this lattice (allocate once, reuse every step).
    pub fn activation(&self) -> Activation {
        Activation {
            p: self.p,
            e: [vec![0.0; self.p], vec![0.0; self.p], vec![0.0; self.p]],
            uv: vec![0.0; self.p * self.p],
        }
    }

    /// Evaluates S(z) into `out` (3P exponentials and P² products, no allocation).
    ///
    /// Along an axis with spacing Δ the factors satisfy `e[i+1] = e[i]·ρᵢ` with
    /// ρᵢ = exp((2(z − cᵢ)Δ − Δ²)/γ²) and ρᵢ₊₁ = ρᵢ·exp(−2Δ²/γ²), so each axis needs three
    /// exponentials (the peak at the centre nearest z and the two ratios next to it); walking
    /// away from the peak every factor only shrinks, so nothing overflows. The result agrees
    /// with the definition to ~1e-13 relative (tested against [`Lattice::direct`]).
    pub fn activate(&self, z: &Vec3, out: &mut Activation) {
        let p = self.p;
        for a in 0..3 {
            let (c, e) = (&self.centres[a], &mut out.e[a]);
            let (delta, q) = (self.spacing[a], self.decay[a]);
            let m = (((z[a] - c[0]) / delta).round().max(0.0) as usize).min(p - 1);
            let d = z[a] - c[m];
            e[m] = libm::exp(-d * d * self.inv_width_sq);
            let mut up = libm::exp((2.0 * d - delta) * delta * self.inv_width_sq);
            for i in m + 1..p {
                e[i] = e[i - 1] * up;
                up *= q;
            }
            let mut down = libm::exp((-2.0 * d - delta) * delta * self.inv_width_sq);
            for i in (0..m).rev() {
                e[i] = e[i + 1] * down;
                down *= q;
            }
        }
        let (eu, ev) = (&out.e[0], &out.e[1]);
        for (row, u) in out.uv.chunks_exact_mut(self.p).zip(eu) {
            for (o, v) in row.iter_mut().zip(ev) {
                *o = u * v;
            }
        }
    }

    /// S(z) by the definition: one exponential of the full squared distance per neuron.
    /// The reference for tests and benchmarks; the simulator never calls it.
    pub fn direct(&self, z: &Vec3) -> Vec<f64> {
        (0..self.neurons())
            .map(|n| libm::exp(-(z - self.centre(n)).norm_squared() * self.inv_width_sq))
            .collect()
    }
}

/// S(Z) in separable form: three per-axis factor vectors, and the P² products `e_u[i]·e_v[j]`.
#[derive(Debug, Clone, PartialEq)]
pub struct Activation {
    p: usize,
    e: [Vec<f64>; 3],
    uv: Vec<f64>,
}

impl Activation {
    /// The per-axis factors (e_u, e_v, e_r).
    pub fn factors(&self) -> &[Vec<f64>; 3] {
        &self.e
    }

    /// The products `e_u[i]·e_v[j]` at index i·P + j: the factor of row (i, j) of the lattice.
    pub fn row_factors(&self) -> &[f64] {
        &self.uv
    }

    /// wᵀS for one output's weights `w` (length P³), as `Σₗ e_r[l] Σ_(i,j) (e_u[i]e_v[j]) w[(i,j),l]`:
    /// the inner sum runs along whole rows of P contiguous weights (it vectorises), and the
    /// summation order is fixed, so results are reproducible.
    pub fn dot(&self, w: &[f64]) -> f64 {
        kernels::contract(self.p, w, &self.uv, &self.e[2])
    }

    /// WₖᵀS for the three outputs of output-major weights `w` (length 3P³).
    pub fn dot3(&self, w: &[f64]) -> Vec3 {
        self.dot3_ordered(w, false)
    }

    /// [`Activation::dot3`], the outputs taken in reverse order (k = 3, 2, 1) when
    /// `reverse`: the same values; only which output's weights are read last (and so are
    /// still in cache for the next pass) changes.
    pub fn dot3_ordered(&self, w: &[f64], reverse: bool) -> Vec3 {
        let n = self.p * self.p * self.p;
        let mut y = Vec3::zeros();
        for i in 0..3 {
            let k = if reverse { 2 - i } else { i };
            y[k] = self.dot(&w[k * n..(k + 1) * n]);
        }
        y
    }

    /// S(Z)ᵀS(Z') = Πₐ (e_a · e'_a): 3P multiply-adds instead of P³.
    pub fn inner(&self, other: &Activation) -> f64 {
        (0..3)
            .map(|a| kernels::dot(&self.e[a], &other.e[a]))
            .product()
    }

    /// Writes the dense S(Z) (P³ values) into `out`.
    pub fn fill_dense(&self, out: &mut [f64]) {
        for (row, uv) in out.chunks_exact_mut(self.p).zip(&self.uv) {
            for (o, e) in row.iter_mut().zip(&self.e[2]) {
                *o = uv * e;
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn paper() -> Lattice {
        Lattice::new(LatticeSpec::default())
    }

    #[test]
    fn weights_start_on_a_cache_line() {
        for len in [1, 3 * 512, 3 * 4096, 3 * 13824] {
            let z = zero_weights(len);
            let c = weights_from(&vec![1.5; len]);
            assert!(z.iter().all(|&w| w == 0.0) && z.len() == len);
            assert!(c.iter().all(|&w| w == 1.5) && c.len() == len);
            assert_eq!(z.as_ptr() as usize % CACHE_LINE, 0, "len {len}");
            assert_eq!(c.as_ptr() as usize % CACHE_LINE, 0, "len {len}");
            assert_eq!(
                c.clone().as_ptr() as usize % CACHE_LINE,
                0,
                "a clone, len {len}"
            );
        }
    }

    #[test]
    fn lattice_includes_end_points() {
        let l = paper();
        assert_eq!(l.neurons(), 4096);
        assert_eq!(l.centre(0), Vec3::new(-100.0, -100.0, -100.0));
        assert_eq!(l.centre(4095), Vec3::new(100.0, 100.0, 100.0));
        let step = l.centre(1).z - l.centre(0).z;
        assert!((step - 200.0 / 15.0).abs() < 1e-12);
    }

    #[test]
    fn separable_matches_direct_sum() {
        let l = paper();
        let mut act = l.activation();
        let mut dense = vec![0.0; l.neurons()];
        // Deterministic pseudo-random weights and inputs (no RNG dependency needed).
        let w: Vec<f64> = (0..l.neurons())
            .map(|n| libm::sin(n as f64 * 0.7311) * 3.0)
            .collect();
        for z in [
            Vec3::new(0.0, 0.0, 0.0),
            Vec3::new(80.0, -13.0, 1.4),
            Vec3::new(-95.0, 42.0, -60.0),
            Vec3::new(150.0, 0.5, 7.0),
        ] {
            l.activate(&z, &mut act);
            act.fill_dense(&mut dense);
            let direct = l.direct(&z);
            let mut worst: f64 = 0.0;
            for (d, s) in direct.iter().zip(&dense) {
                worst = worst.max((d - s).abs() / d.max(1e-300));
            }
            assert!(worst < 1e-12, "z = {z:?}: relative difference {worst}");
            let want: f64 = direct.iter().zip(&w).map(|(s, w)| s * w).sum();
            let got = act.dot(&w);
            assert!(
                (got - want).abs() < 1e-11 * want.abs().max(1.0),
                "{got} vs {want}"
            );
            let z2 = z + Vec3::new(3.0, -7.0, 0.2);
            let mut act2 = l.activation();
            l.activate(&z2, &mut act2);
            let want_inner: f64 = direct.iter().zip(l.direct(&z2)).map(|(a, b)| a * b).sum();
            assert!((act.inner(&act2) - want_inner).abs() < 1e-11 * want_inner.max(1e-300));
        }
    }
}
