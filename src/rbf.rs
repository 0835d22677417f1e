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

use serde::{Deserialize, Serialize};

use crate::Vec3;

/// The lattice as configured and as stored in knowledge files.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct LatticeSpec {
    /// P, centres per axis.
    pub points_per_axis: u32,
    /// Lowest centre per axis.
    pub lower: [f64; 3],
    /// Highest centre per axis.
    pub upper: [f64; 3],
    /// γ.
    pub width: f64,
}

impl From<&crate::scenario::LatticeConfig> for LatticeSpec {
    fn from(c: &crate::scenario::LatticeConfig) -> Self {
        Self {
            points_per_axis: c.points_per_axis,
            lower: c.lower,
            upper: c.upper,
            width: c.width,
        }
    }
}

/// A lattice ready for evaluation.
#[derive(Debug, Clone, PartialEq)]
pub struct Lattice {
    spec: LatticeSpec,
    p: usize,
    centres: [Vec<f64>; 3],
    inv_width_sq: f64,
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
        Self {
            spec,
            p,
            centres: [axis(0), axis(1), axis(2)],
            inv_width_sq: 1.0 / (spec.width * spec.width),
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

    /// An activation buffer for this lattice (allocate once, reuse every step).
    pub fn activation(&self) -> Activation {
        Activation {
            p: self.p,
            e: [vec![0.0; self.p], vec![0.0; self.p], vec![0.0; self.p]],
        }
    }

    /// Evaluates S(z) into `out` (3P exponentials, no allocation).
    pub fn activate(&self, z: &Vec3, out: &mut Activation) {
        for a in 0..3 {
            for (e, c) in out.e[a].iter_mut().zip(&self.centres[a]) {
                let d = z[a] - c;
                *e = (-d * d * self.inv_width_sq).exp();
            }
        }
    }

    /// S(z) by the definition: one exponential of the full squared distance per neuron.
    /// The reference for tests and benchmarks; the simulator never calls it.
    pub fn direct(&self, z: &Vec3) -> Vec<f64> {
        (0..self.neurons())
            .map(|n| (-(z - self.centre(n)).norm_squared() * self.inv_width_sq).exp())
            .collect()
    }
}

/// S(Z) in separable form: three per-axis factor vectors.
#[derive(Debug, Clone, PartialEq)]
pub struct Activation {
    p: usize,
    e: [Vec<f64>; 3],
}

impl Activation {
    /// The per-axis factors (e_u, e_v, e_r).
    pub fn factors(&self) -> &[Vec<f64>; 3] {
        &self.e
    }

    /// wᵀS for one output's weights `w` (length P³): Σᵢ e_u[i] Σⱼ e_v[j] Σₗ e_r[l] w[n].
    pub fn dot(&self, w: &[f64]) -> f64 {
        let p = self.p;
        debug_assert_eq!(w.len(), p * p * p);
        let (eu, ev, er) = (&self.e[0], &self.e[1], &self.e[2]);
        let mut total = 0.0;
        for (i, plane) in w.chunks_exact(p * p).enumerate() {
            let mut acc_i = 0.0;
            for (j, row) in plane.chunks_exact(p).enumerate() {
                acc_i += ev[j] * dot(row, er);
            }
            total += eu[i] * acc_i;
        }
        total
    }

    /// S(Z)ᵀS(Z') = Πₐ (e_a · e'_a): 3P multiply-adds instead of P³.
    pub fn inner(&self, other: &Activation) -> f64 {
        (0..3).map(|a| dot(&self.e[a], &other.e[a])).product()
    }

    /// Writes the dense S(Z) (P³ values) into `out`.
    pub fn fill_dense(&self, out: &mut [f64]) {
        let p = self.p;
        let (eu, ev, er) = (&self.e[0], &self.e[1], &self.e[2]);
        for (n, row) in out.chunks_exact_mut(p).enumerate() {
            let uv = eu[n / p] * ev[n % p];
            for (o, e) in row.iter_mut().zip(er) {
                *o = uv * e;
            }
        }
    }
}

/// Σ aₖbₖ with four independent accumulators (lets the compiler vectorise; the order is
/// fixed, so results are reproducible).
#[inline]
pub(crate) fn dot(a: &[f64], b: &[f64]) -> f64 {
    let mut acc = [0.0f64; 4];
    let (ca, cb) = (a.chunks_exact(4), b.chunks_exact(4));
    let (ra, rb) = (ca.remainder(), cb.remainder());
    for (x, y) in ca.zip(cb) {
        for k in 0..4 {
            acc[k] += x[k] * y[k];
        }
    }
    let mut tail = 0.0;
    for (x, y) in ra.iter().zip(rb) {
        tail += x * y;
    }
    (acc[0] + acc[1]) + (acc[2] + acc[3]) + tail
}

#[cfg(test)]
mod tests {
    use super::*;

    fn paper() -> Lattice {
        Lattice::new(LatticeSpec::from(&crate::scenario::LatticeConfig::default()))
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
            .map(|n| ((n as f64 * 0.7311).sin() * 3.0))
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
