//! The matrix exponential e^M of a square matrix: the leader's propagator e^{A₀h}
//! ([`crate::model::leader`]), the model hold's e^{Âⱼτ} (decision B11,
//! [`crate::model::agent`]) (both 6×6) and the `mpc` law's zero-order-hold discretisation
//! ([`crate::model::controller::mpc`], 10×10).
//!
//! Scaling and squaring with a diagonal Padé approximant of degree 3, 5, 7, 9 or 13, chosen
//! by the 1-norm as in Higham, "The scaling and squaring method for the matrix exponential
//! revisited" (SIAM J. Matrix Anal. Appl. 26, 2005), Algorithm 2.3. Everything is arithmetic:
//! the scaling is by exact powers of two found by halving, never by a logarithm, and the
//! linear solve is nalgebra's LU with partial pivoting. So e^M has the same bits on every CPU
//! and C library (decision B25), which nalgebra's own `exp` (it takes `log2` and `powf` of the
//! platform's libm to choose its scaling) does not promise.

use nalgebra::{Const, DimMin, SMatrix};

/// θ_m of Higham's Table 2.3: the largest 1-norm for which the degree-m approximant is
/// accurate to double precision without scaling.
const THETA: [(usize, f64); 4] = [
    (3, 1.495_585_217_958_292e-2),
    (5, 2.539_398_330_063_23e-1),
    (7, 9.504_178_996_162_932e-1),
    (9, 2.097_847_961_257_068),
];
/// θ₁₃: matrices of a larger 1-norm are halved until they are below it.
const THETA_13: f64 = 5.371_920_351_148_152;

/// The coefficients b₀ … b_m of the degree-m Padé approximant.
const B3: [f64; 4] = [120.0, 60.0, 12.0, 1.0];
const B5: [f64; 6] = [30240.0, 15120.0, 3360.0, 420.0, 30.0, 1.0];
const B7: [f64; 8] = [
    17_297_280.0,
    8_648_640.0,
    1_995_840.0,
    277_200.0,
    25_200.0,
    1_512.0,
    56.0,
    1.0,
];
const B9: [f64; 10] = [
    17_643_225_600.0,
    8_821_612_800.0,
    2_075_673_600.0,
    302_702_400.0,
    30_270_240.0,
    2_162_160.0,
    110_880.0,
    3_960.0,
    90.0,
    1.0,
];
const B13: [f64; 14] = [
    64_764_752_532_480_000.0,
    32_382_376_266_240_000.0,
    7_771_770_303_897_600.0,
    1_187_353_796_428_800.0,
    129_060_195_264_000.0,
    10_559_470_521_600.0,
    670_442_572_800.0,
    33_522_128_640.0,
    1_323_241_920.0,
    40_840_800.0,
    960_960.0,
    16_380.0,
    182.0,
    1.0,
];

/// ‖M‖₁, the largest column sum of |mᵢⱼ|.
fn one_norm<const N: usize>(m: &SMatrix<f64, N, N>) -> f64 {
    m.column_iter()
        .map(|c| c.iter().map(|x| x.abs()).sum::<f64>())
        .fold(0.0, f64::max)
}

/// e^M. A matrix with a non-finite entry gives NaNs (which the divergence checks report).
pub fn expm<const N: usize>(m: &SMatrix<f64, N, N>) -> SMatrix<f64, N, N>
where
    Const<N>: DimMin<Const<N>, Output = Const<N>>,
{
    let norm = one_norm(m);
    if !norm.is_finite() || m.iter().any(|x| !x.is_finite()) {
        return SMatrix::from_element(f64::NAN);
    }
    let ident = SMatrix::<f64, N, N>::identity();
    let m2 = m * m;
    for (degree, theta) in THETA {
        if norm <= theta {
            let b: &[f64] = match degree {
                3 => &B3,
                5 => &B5,
                7 => &B7,
                _ => &B9,
            };
            // U = M Σ_odd b_j M^{j−1}, V = Σ_even b_j M^j, with the even powers of M.
            let mut power = ident;
            let (mut u, mut v) = (SMatrix::zeros(), SMatrix::zeros());
            for (j, pair) in b.chunks_exact(2).enumerate() {
                if j > 0 {
                    power *= m2;
                }
                v += power * pair[0];
                u += power * pair[1];
            }
            return pade(m * u, v);
        }
    }
    // Halve until the norm is below θ₁₃ (exact: multiplying by 0.5 only changes exponents).
    let (mut scale, mut squarings, mut scaled) = (1.0f64, 0u32, norm);
    while scaled > THETA_13 {
        scaled *= 0.5;
        scale *= 0.5;
        squarings += 1;
    }
    let a = m * scale;
    let a2 = a * a;
    let a4 = a2 * a2;
    let a6 = a4 * a2;
    let b = &B13;
    let u = a
        * (a6 * (a6 * b[13] + a4 * b[11] + a2 * b[9])
            + a6 * b[7]
            + a4 * b[5]
            + a2 * b[3]
            + ident * b[1]);
    let v = a6 * (a6 * b[12] + a4 * b[10] + a2 * b[8])
        + a6 * b[6]
        + a4 * b[4]
        + a2 * b[2]
        + ident * b[0];
    let mut r = pade(u, v);
    for _ in 0..squarings {
        r = r * r;
    }
    r
}

/// (V − U)⁻¹ (V + U).
fn pade<const N: usize>(u: SMatrix<f64, N, N>, v: SMatrix<f64, N, N>) -> SMatrix<f64, N, N>
where
    Const<N>: DimMin<Const<N>, Output = Const<N>>,
{
    (v - u)
        .lu()
        .solve(&(v + u))
        .unwrap_or_else(|| SMatrix::from_element(f64::NAN))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::Mat6;

    /// A matrix of 1-norm about `size`, its entries a smooth function of the index.
    fn sample(size: f64, phase: f64) -> Mat6 {
        let m = Mat6::from_fn(|i, j| libm::sin((i * 6 + j) as f64 * 0.9 + phase));
        m * (size / one_norm(&m))
    }

    /// The Taylor series, summed until it stops changing (for small norms only).
    fn taylor(m: &Mat6) -> Mat6 {
        let (mut term, mut sum) = (Mat6::identity(), Mat6::identity());
        for k in 1..60 {
            term = term * m / k as f64;
            sum += term;
        }
        sum
    }

    #[test]
    fn every_degree_agrees_with_the_series() {
        for size in [1e-4, 0.01, 0.2, 0.9, 2.0, 5.0, 12.0, 40.0] {
            for phase in [0.0, 1.3, 2.9] {
                let m = sample(size, phase);
                let want = if size <= 2.0 {
                    taylor(&m)
                } else {
                    // e^M = (e^{M/64})^64: the series where it converges fast.
                    let mut r = taylor(&(m / 64.0));
                    for _ in 0..6 {
                        r = r * r;
                    }
                    r
                };
                let got = expm(&m);
                let err = (got - want).amax() / want.amax();
                assert!(
                    err < 1e-13,
                    "norm {size}, phase {phase}: relative error {err}"
                );
            }
        }
    }

    #[test]
    fn a_rotation_generator_gives_the_rotation() {
        // The leader's A₀ block [[0, 1], [−1, 0]] over t: e^{A₀t} = [[cos t, sin t], [−sin t, cos t]].
        for t in [1e-3, 0.02, 1.0, 7.5, 100.0] {
            let mut a = Mat6::zeros();
            a[(0, 1)] = 1.0;
            a[(1, 0)] = -1.0;
            let e = expm(&(a * t));
            let (s, c) = libm::sincos(t);
            let err = (e[(0, 0)] - c)
                .abs()
                .max((e[(0, 1)] - s).abs())
                .max((e[(1, 0)] + s).abs())
                .max((e[(1, 1)] - c).abs())
                .max((e[(2, 2)] - 1.0).abs());
            assert!(err < 1e-12 * t.max(1.0), "t = {t}: error {err}");
        }
    }

    #[test]
    fn non_finite_input_gives_nan() {
        let mut m = Mat6::identity();
        m[(2, 3)] = f64::INFINITY;
        assert!(expm(&m).iter().all(|x| x.is_nan()));
        m[(2, 3)] = f64::NAN;
        assert!(expm(&m).iter().all(|x| x.is_nan()));
        assert_eq!(expm(&Mat6::zeros()), Mat6::identity());
    }
}
