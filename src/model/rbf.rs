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
        let decay = spacing.map(|d| (-2.0 * d * d * inv_width_sq).exp());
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
            e[m] = (-d * d * self.inv_width_sq).exp();
            let mut up = ((2.0 * d - delta) * delta * self.inv_width_sq).exp();
            for i in m + 1..p {
                e[i] = e[i - 1] * up;
                up *= q;
            }
            let mut down = ((-2.0 * d - delta) * delta * self.inv_width_sq).exp();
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
            .map(|n| (-(z - self.centre(n)).norm_squared() * self.inv_width_sq).exp())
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

/// The largest supported P (lattice points per axis).
pub const MAX_POINTS_PER_AXIS: usize = 64;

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
        let p = self.p;
        assert_eq!(w.len(), p * p * p);
        let er = &self.e[2];
        with_row_len!(
            p,
            P,
            dot_rows::<P>(w, &self.uv, er),
            dot_rows_dyn(p, w, &self.uv, er)
        )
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
        (0..3).map(|a| dot(&self.e[a], &other.e[a])).product()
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

/// Calls `$body` with the const `$P` equal to the row length `$p` where the kernels are
/// compiled for it: every row length up to 16 and every multiple of 4 up to 64 (the ones with
/// explicit-vector kernels, and those runs use: 16 is the paper's). Compile-time row lengths
/// keep per-lane accumulators in registers. Any other length of 2..=64 runs `$other`, the
/// same arithmetic in the same order with the length at run time (the same bits, a little
/// slower; 36 fewer copies of every kernel to compile).
macro_rules! with_row_len {
    ($p:expr, $P:ident, $body:expr, $other:expr) => {
        match $p {
            2 => {
                const $P: usize = 2;
                $body
            }
            3 => {
                const $P: usize = 3;
                $body
            }
            4 => {
                const $P: usize = 4;
                $body
            }
            5 => {
                const $P: usize = 5;
                $body
            }
            6 => {
                const $P: usize = 6;
                $body
            }
            7 => {
                const $P: usize = 7;
                $body
            }
            8 => {
                const $P: usize = 8;
                $body
            }
            9 => {
                const $P: usize = 9;
                $body
            }
            10 => {
                const $P: usize = 10;
                $body
            }
            11 => {
                const $P: usize = 11;
                $body
            }
            12 => {
                const $P: usize = 12;
                $body
            }
            13 => {
                const $P: usize = 13;
                $body
            }
            14 => {
                const $P: usize = 14;
                $body
            }
            15 => {
                const $P: usize = 15;
                $body
            }
            16 => {
                const $P: usize = 16;
                $body
            }
            20 => {
                const $P: usize = 20;
                $body
            }
            24 => {
                const $P: usize = 24;
                $body
            }
            28 => {
                const $P: usize = 28;
                $body
            }
            32 => {
                const $P: usize = 32;
                $body
            }
            36 => {
                const $P: usize = 36;
                $body
            }
            40 => {
                const $P: usize = 40;
                $body
            }
            44 => {
                const $P: usize = 44;
                $body
            }
            48 => {
                const $P: usize = 48;
                $body
            }
            52 => {
                const $P: usize = 52;
                $body
            }
            56 => {
                const $P: usize = 56;
                $body
            }
            60 => {
                const $P: usize = 60;
                $body
            }
            64 => {
                const $P: usize = 64;
                $body
            }
            other if (2..=$crate::model::rbf::MAX_POINTS_PER_AXIS).contains(&other) => $other,
            other => panic!("lattice points per axis must be in 2..=64 (got {other})"),
        }
    };
}
pub(crate) use with_row_len;

/// Σ_(i,j) uv[(i,j)] · w[(i,j), ·] over rows of P weights, then the dot with `er`.
///
/// Row (i, j) goes into accumulator (i·P + j) mod 4 (four chains break the add latency),
/// the four are combined as (a₀ + a₁) + (a₂ + a₃), and every multiply-add is fused
/// (`mul_add`: one rounding, the same bits with or without hardware FMA).
/// [`crate::model::integration`]'s weight update computes the same sum in the same order.
#[inline(never)]
fn dot_rows<const P: usize>(w: &[f64], uv: &[f64], er: &[f64]) -> f64 {
    #[cfg(target_arch = "x86_64")]
    if P.is_multiple_of(8) && w.len().is_multiple_of(4 * P) && is_x86_feature_detected!("avx512f") {
        // SAFETY: this CPU has AVX-512F.
        return unsafe { dot_rows512::<P>(w, uv, er) };
    }
    dot_rows_portable::<P>(w, uv, er)
}

/// [`dot_rows`] with 512-bit vectors (P a multiple of 8, whole quads of rows): the same
/// fused operations on the same elements into the same accumulators (lane l is element l),
/// so the same bits, with the 4·P/8 accumulators in registers.
///
/// # Safety
/// The CPU must support AVX-512F.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f")]
unsafe fn dot_rows512<const P: usize>(w: &[f64], uv: &[f64], er: &[f64]) -> f64 {
    use std::arch::x86_64::*;
    const MAX_VECTORS: usize = MAX_POINTS_PER_AXIS / 8;
    let q = P / 8;
    let rows = w.len() / P;
    assert!(rows.is_multiple_of(4) && uv.len() >= rows && q <= MAX_VECTORS);
    let mut a = [[_mm512_setzero_pd(); MAX_VECTORS]; 4];
    // Loads through checked slices, not pointer offsets: the offsets' debug-build UB checks
    // would cost more than the arithmetic.
    for (quad, c4) in w.chunks_exact(4 * P).zip(uv.chunks_exact(4)) {
        for (g, ag) in a.iter_mut().enumerate() {
            let c = _mm512_set1_pd(c4[g]);
            let row = &quad[g * P..(g + 1) * P];
            for (at, x8) in ag.iter_mut().zip(row.chunks_exact(8)) {
                // SAFETY: x8 holds 8 values.
                let x = unsafe { _mm512_loadu_pd(x8.as_ptr()) };
                *at = _mm512_fmadd_pd(c, x, *at);
            }
        }
    }
    let mut acc = [[0.0f64; P]; 4];
    for (g, ag) in a.iter().enumerate() {
        for (t, at) in ag.iter().enumerate().take(q) {
            // SAFETY: 8t + 7 < P.
            unsafe { _mm512_storeu_pd(acc[g].as_mut_ptr().add(8 * t), *at) };
        }
    }
    finish_rows::<P>(&acc, er)
}

fn dot_rows_portable<const P: usize>(w: &[f64], uv: &[f64], er: &[f64]) -> f64 {
    let mut acc = [[0.0f64; P]; 4];
    let quads = w.chunks_exact(4 * P);
    let first_tail_row = (w.len() - quads.remainder().len()) / P;
    for (quad, c) in quads.clone().zip(uv.chunks_exact(4)) {
        for g in 0..4 {
            let row = quad[g * P..(g + 1) * P].try_into().expect("rows of P");
            accumulate_row::<P>(&mut acc[g], c[g], row);
        }
    }
    for (t, row) in quads.remainder().chunks_exact(P).enumerate() {
        let ij = first_tail_row + t;
        accumulate_row::<P>(&mut acc[ij % 4], uv[ij], row.try_into().expect("rows of P"));
    }
    finish_rows::<P>(&acc, er)
}

/// [`dot_rows_portable`] with the row length `p` at run time: the same fused operations on the
/// same elements into the same accumulators, so the same bits.
fn dot_rows_dyn(p: usize, w: &[f64], uv: &[f64], er: &[f64]) -> f64 {
    let mut acc = [[0.0f64; MAX_POINTS_PER_AXIS]; 4];
    let quads = w.chunks_exact(4 * p);
    let first_tail_row = (w.len() - quads.remainder().len()) / p;
    for (quad, c) in quads.clone().zip(uv.chunks_exact(4)) {
        for g in 0..4 {
            accumulate_row_dyn(&mut acc[g][..p], c[g], &quad[g * p..(g + 1) * p]);
        }
    }
    for (t, row) in quads.remainder().chunks_exact(p).enumerate() {
        let ij = first_tail_row + t;
        accumulate_row_dyn(&mut acc[ij % 4][..p], uv[ij], row);
    }
    finish_rows_dyn(&acc, p, er)
}

/// [`accumulate_row`] for a row of any length.
#[inline(always)]
pub(crate) fn accumulate_row_dyn(acc: &mut [f64], c: f64, row: &[f64]) {
    for (a, x) in acc.iter_mut().zip(row) {
        *a = c.mul_add(*x, *a);
    }
}

/// [`finish_rows`] for rows of `p`, the accumulators' first `p` lanes.
#[inline(always)]
pub(crate) fn finish_rows_dyn(acc: &[[f64; MAX_POINTS_PER_AXIS]; 4], p: usize, er: &[f64]) -> f64 {
    let mut total = 0.0;
    for l in 0..p {
        let a = (acc[0][l] + acc[1][l]) + (acc[2][l] + acc[3][l]);
        total = a.mul_add(er[l], total);
    }
    total
}

/// acc += c · row, fused.
#[inline(always)]
pub(crate) fn accumulate_row<const P: usize>(acc: &mut [f64; P], c: f64, row: &[f64; P]) {
    for l in 0..P {
        acc[l] = c.mul_add(row[l], acc[l]);
    }
}

/// ((a₀ + a₁) + (a₂ + a₃)) · er, the last step of [`dot_rows`].
#[inline(always)]
pub(crate) fn finish_rows<const P: usize>(acc: &[[f64; P]; 4], er: &[f64]) -> f64 {
    let mut total = 0.0;
    for l in 0..P {
        let a = (acc[0][l] + acc[1][l]) + (acc[2][l] + acc[3][l]);
        total = a.mul_add(er[l], total);
    }
    total
}

/// Σ aₖbₖ with four independent fused accumulators (the order is fixed, so results are
/// reproducible).
#[inline]
pub(crate) fn dot(a: &[f64], b: &[f64]) -> f64 {
    let mut acc = [0.0f64; 4];
    let (ca, cb) = (a.chunks_exact(4), b.chunks_exact(4));
    let (ra, rb) = (ca.remainder(), cb.remainder());
    for (x, y) in ca.zip(cb) {
        for k in 0..4 {
            acc[k] = x[k].mul_add(y[k], acc[k]);
        }
    }
    let mut tail = 0.0;
    for (x, y) in ra.iter().zip(rb) {
        tail = x.mul_add(*y, tail);
    }
    (acc[0] + acc[1]) + (acc[2] + acc[3]) + tail
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The contraction with the row length at run time gives the compiled one's bits.
    #[test]
    fn the_run_time_row_length_dot_is_bit_identical_to_the_compiled_one() {
        fn check<const P: usize>() {
            let l = Lattice::new(LatticeSpec {
                points_per_axis: P as u32,
                ..LatticeSpec::default()
            });
            let mut act = l.activation();
            l.activate(&Vec3::new(31.0, -12.5, 0.7), &mut act);
            let w: Vec<f64> = (0..P * P * P).map(|i| (i as f64 * 0.53).cos()).collect();
            let er = &act.factors()[2];
            assert_eq!(
                dot_rows_dyn(P, &w, act.row_factors(), er).to_bits(),
                dot_rows::<P>(&w, act.row_factors(), er).to_bits(),
                "P = {P}"
            );
        }
        check::<2>();
        check::<7>();
        check::<8>();
        check::<16>();
        check::<24>();
    }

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
            .map(|n| (n as f64 * 0.7311).sin() * 3.0)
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

#[cfg(all(test, target_arch = "x86_64"))]
mod simd_tests {
    use super::*;

    /// The contraction a run uses (the 512-bit one where the CPU has AVX-512F) and the
    /// portable one give the same bits.
    #[test]
    fn the_512_bit_contraction_is_bit_identical() {
        let avx512 = is_x86_feature_detected!("avx512f");
        if !avx512 {
            // Some machines of this kind are AMD EPYCs without AVX-512: there the dispatch
            // never picks the 512-bit contraction; the dispatched one is still compared.
            eprintln!(
                "NOT COMPARED: this CPU lacks AVX-512F, so the 512-bit contraction (never used \
                 on this CPU) is not checked here; the dispatched contraction is"
            );
        }
        fn check<const P: usize>() {
            let rows = P * P;
            let w: Vec<f64> = (0..rows * P).map(|i| (i as f64 * 0.77).sin()).collect();
            let uv: Vec<f64> = (0..rows).map(|i| (i as f64 * 0.13).cos()).collect();
            let er: Vec<f64> = (0..P).map(|i| (-(i as f64) * 0.2).exp()).collect();
            let a = dot_rows_portable::<P>(&w, &uv, &er);
            assert_eq!(
                a.to_bits(),
                dot_rows::<P>(&w, &uv, &er).to_bits(),
                "P = {P}, dispatched"
            );
            if is_x86_feature_detected!("avx512f") {
                // SAFETY: checked just above.
                let b = unsafe { dot_rows512::<P>(&w, &uv, &er) };
                assert_eq!(a.to_bits(), b.to_bits(), "P = {P}");
            }
        }
        check::<8>();
        check::<16>();
        check::<24>();
        check::<64>();
    }
}
