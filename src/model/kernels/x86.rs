//! The kernels in explicit x86-64 vectors, for row lengths that are multiples of 4 (AVX2/FMA)
//! and 8 (AVX-512F): exactly the arithmetic of the portable bodies (the same fused operations
//! on the same elements in the same order, lane l of every sum being element l of a row), so
//! the same bits. They exist because they keep the per-lane sums in registers, which the
//! compiler's vectorisation of the portable bodies does not.

use std::arch::x86_64::*;

use super::portable::finish_rows;
use super::{Fixed, MAX_POINTS_PER_AXIS, PassFactors, Slab};

/// The per-lane sums a pass leaves: Σ|Ŵ| and the next contraction's four accumulators.
struct Sums<const P: usize> {
    lanes: [f64; P],
    dot_acc: [[f64; P]; 4],
}

impl<const P: usize> Sums<P> {
    fn new() -> Self {
        Self {
            lanes: [0.0; P],
            dot_acc: [[0.0; P]; 4],
        }
    }

    /// (Σ|Ŵₖ|, Ŵₖᵀ next), in the portable bodies' order.
    #[inline(always)]
    fn finish(&self, next_er: &[f64]) -> (f64, f64) {
        (
            self.lanes.iter().sum(),
            finish_rows(Fixed::<P>, &self.dot_acc, next_er),
        )
    }
}

/// The stages' r-factors as arrays of P.
fn stage_factors<'a, const P: usize>(f: &PassFactors<'a>) -> [&'a [f64; P]; 4] {
    std::array::from_fn(|r| f.er[r][..P].try_into().expect("P factors"))
}

/// One output's weight pass ([`super::PassKernel`]) in 256-bit vectors, P a multiple of 4.
///
/// # Safety
/// The CPU must support AVX2 and FMA.
#[target_feature(enable = "avx2,fma")]
pub(super) unsafe fn pass256<const P: usize, const ACC: bool, const ABS: bool>(
    _: Fixed<P>,
    slab: Slab<'_>,
    f: &PassFactors<'_>,
) -> (f64, f64) {
    let mut sums = Sums::<P>::new();
    // SAFETY: this function's caller guarantees AVX2 and FMA.
    unsafe { slab256::<P, ACC, ABS>(slab, f, &stage_factors::<P>(f), &mut sums) };
    sums.finish(f.next_er)
}

/// What every row of a 256-bit pass shares.
struct Ctx256<'a, const P: usize> {
    wp: *mut f64,
    ap: *mut f64,
    pv: __m256d,
    sign: __m256d,
    er: &'a [&'a [f64; P]; 4],
}

/// One row: the update with coefficients `c`, |row| into `absv`, row into `dg` with weight
/// `nv`, row into the window sum (with ACC).
///
/// # Safety
/// AVX2 and FMA; ij·P + P ≤ the length of the slab (and of its window sum with ACC).
#[inline(always)]
unsafe fn row256<const P: usize, const ACC: bool, const ABS: bool>(
    x: &Ctx256<'_, P>,
    ij: usize,
    c: [__m256d; 4],
    nv: __m256d,
    absv: &mut [__m256d; MAX_POINTS_PER_AXIS / 4],
    dg: &mut [__m256d; MAX_POINTS_PER_AXIS / 4],
) {
    for t in 0..P / 4 {
        // SAFETY (caller): ij·P + 4t + 3 < the length of the slab (and of acc with ACC);
        // 4t + 3 < P = er[r].len(); unaligned loads and stores are allowed.
        unsafe {
            let at = ij * P + 4 * t;
            let w = _mm256_loadu_pd(x.wp.add(at));
            let mut v = _mm256_mul_pd(x.pv, w);
            for (r, cr) in c.iter().enumerate() {
                v = _mm256_fmadd_pd(*cr, _mm256_loadu_pd(x.er[r].as_ptr().add(4 * t)), v);
            }
            _mm256_storeu_pd(x.wp.add(at), v);
            if ABS {
                absv[t] = _mm256_add_pd(absv[t], _mm256_andnot_pd(x.sign, v));
            }
            dg[t] = _mm256_fmadd_pd(nv, v, dg[t]);
            if ACC {
                let a = _mm256_loadu_pd(x.ap.add(at));
                _mm256_storeu_pd(x.ap.add(at), _mm256_add_pd(a, v));
            }
        }
    }
}

/// The 256-bit pass over the slab's P² rows into `sums`.
///
/// # Safety
/// The CPU must support AVX2 and FMA.
#[target_feature(enable = "avx2,fma")]
unsafe fn slab256<const P: usize, const ACC: bool, const ABS: bool>(
    slab: Slab<'_>,
    f: &PassFactors<'_>,
    er: &[&[f64; P]; 4],
    sums: &mut Sums<P>,
) {
    const MAX_VECTORS: usize = MAX_POINTS_PER_AXIS / 4;
    let q = P / 4;
    let rows = P * P;
    assert!(P.is_multiple_of(4) && slab.w.len() == rows * P);
    assert!(!ACC || slab.acc.len() == rows * P);
    assert!(f.uv.iter().all(|u| u.len() >= rows) && f.next_uv.len() >= rows);
    let x = Ctx256 {
        wp: slab.w.as_mut_ptr(),
        ap: slab.acc.as_mut_ptr(),
        pv: _mm256_set1_pd(slab.big_p),
        sign: _mm256_set1_pd(-0.0),
        er,
    };
    let mut absv = [_mm256_setzero_pd(); MAX_VECTORS];
    // Four separately named accumulator sets, so that they stay in registers.
    let mut d = [[_mm256_setzero_pd(); MAX_VECTORS]; 4];
    let [d0, d1, d2, d3] = &mut d;
    let coeffs = |ij: usize| -> [__m256d; 4] {
        std::array::from_fn(|r| _mm256_set1_pd(f.uv[r][ij] * slab.coeff[r]))
    };
    let next = |ij: usize| _mm256_set1_pd(f.next_uv[ij]);
    // The four rows of a quad are spelled out (not a loop): that is what keeps each row's
    // accumulators d0..d3 and absv in registers.
    for quad in 0..rows / 4 {
        let ij = 4 * quad;
        // SAFETY: ij + 3 < rows, so every row touched lies inside the slab (asserted above).
        unsafe {
            row256::<P, ACC, ABS>(&x, ij, coeffs(ij), next(ij), &mut absv, d0);
            row256::<P, ACC, ABS>(&x, ij + 1, coeffs(ij + 1), next(ij + 1), &mut absv, d1);
            row256::<P, ACC, ABS>(&x, ij + 2, coeffs(ij + 2), next(ij + 2), &mut absv, d2);
            row256::<P, ACC, ABS>(&x, ij + 3, coeffs(ij + 3), next(ij + 3), &mut absv, d3);
        }
    }
    for t in 0..q {
        // SAFETY: 4t + 3 < P, the length of the lanes and of each accumulator.
        unsafe {
            _mm256_storeu_pd(sums.lanes.as_mut_ptr().add(4 * t), absv[t]);
            for (g, dg) in [&*d0, &*d1, &*d2, &*d3].into_iter().enumerate() {
                _mm256_storeu_pd(sums.dot_acc[g].as_mut_ptr().add(4 * t), dg[t]);
            }
        }
    }
}

/// One output's weight pass ([`super::PassKernel`]) in 512-bit vectors, P a multiple of 8,
/// with the four stage factor vectors held in registers (AVX-512 has 32 of them, AVX2 16,
/// too few for the accumulators and the factors). The rows' coefficients uv_r[ij]·coeff_r
/// are formed a block at a time in vectors and broadcast from memory (a load, not a shuffle
/// competing with the FMAs). Up to 16 points per row the four rows of a quad are spelled out
/// so that each keeps its own next-dot accumulators in registers; longer rows keep those in
/// L1 (at 24³ the register version spills and is ≈ 20 % slower).
///
/// # Safety
/// The CPU must support AVX-512F.
#[target_feature(enable = "avx512f")]
pub(super) unsafe fn pass512<const P: usize, const ACC: bool, const ABS: bool>(
    _: Fixed<P>,
    slab: Slab<'_>,
    f: &PassFactors<'_>,
) -> (f64, f64) {
    let mut sums = Sums::<P>::new();
    // SAFETY: this function's caller guarantees AVX-512F.
    unsafe { slab512::<P, ACC, ABS>(slab, f, &stage_factors::<P>(f), &mut sums) };
    sums.finish(f.next_er)
}

const MAX_VECTORS_512: usize = MAX_POINTS_PER_AXIS / 8;

/// What every row of a 512-bit pass shares: the slab, its window sum, P and the stage
/// factors in registers.
struct Ctx512<'a> {
    wk: &'a mut [f64],
    acc: &'a mut [f64],
    pv: __m512d,
    e: [[__m512d; MAX_VECTORS_512]; 4],
}

/// Row ij: the update with coefficients `c` (one per stage), |row| into `absv` (with ABS),
/// row into `dg` with weight `nv`, row into the window sum (with ACC).
///
/// # Safety
/// The CPU must support AVX-512F.
#[inline(always)]
unsafe fn row512<const P: usize, const ACC: bool, const ABS: bool>(
    x: &mut Ctx512<'_>,
    ij: usize,
    c: [&f64; 4],
    nv: &f64,
    absv: &mut [__m512d; MAX_VECTORS_512],
    dg: &mut [__m512d; MAX_VECTORS_512],
) {
    // SAFETY (caller): the CPU supports AVX-512F.
    unsafe {
        let c = c.map(|c| _mm512_set1_pd(*c));
        let nv = _mm512_set1_pd(*nv);
        // Checked slices, not pointer offsets: the offsets' debug-build UB checks would
        // cost more than the arithmetic.
        let row = &mut x.wk[ij * P..(ij + 1) * P];
        for (t, x8) in row.chunks_exact_mut(8).enumerate() {
            let w = _mm512_loadu_pd(x8.as_ptr());
            let mut v = _mm512_mul_pd(x.pv, w);
            for (cr, er_r) in c.iter().zip(&x.e) {
                v = _mm512_fmadd_pd(*cr, er_r[t], v);
            }
            _mm512_storeu_pd(x8.as_mut_ptr(), v);
            if ABS {
                absv[t] = _mm512_add_pd(absv[t], _mm512_abs_pd(v));
            }
            dg[t] = _mm512_fmadd_pd(nv, v, dg[t]);
            if ACC {
                let a8 = &mut x.acc[ij * P + 8 * t..ij * P + 8 * t + 8];
                let a = _mm512_loadu_pd(a8.as_ptr());
                _mm512_storeu_pd(a8.as_mut_ptr(), _mm512_add_pd(a, v));
            }
        }
    }
}

/// The 512-bit pass over the slab's P² rows into `sums`.
///
/// # Safety
/// The CPU must support AVX-512F.
#[target_feature(enable = "avx512f")]
unsafe fn slab512<const P: usize, const ACC: bool, const ABS: bool>(
    slab: Slab<'_>,
    f: &PassFactors<'_>,
    er: &[&[f64; P]; 4],
    sums: &mut Sums<P>,
) {
    /// Rows per coefficient block (P² is a multiple of 64 when P is of 8).
    const BLOCK: usize = 16;
    let q = P / 8;
    let rows = P * P;
    assert!(P.is_multiple_of(8) && slab.w.len() == rows * P);
    assert!(!ACC || slab.acc.len() == rows * P);
    assert!(f.uv.iter().all(|u| u.len() >= rows) && f.next_uv.len() >= rows);
    let mut absv = [_mm512_setzero_pd(); MAX_VECTORS_512];
    let mut d = [[_mm512_setzero_pd(); MAX_VECTORS_512]; 4];
    // (Plain loops and a nested fn, no closures: a closure would not inherit this
    // function's target features, and its intrinsics would not be inlined.)
    let mut e = [[_mm512_setzero_pd(); MAX_VECTORS_512]; 4];
    for (e_r, er_r) in e.iter_mut().zip(er) {
        for (v, x8) in e_r.iter_mut().zip(er_r.chunks_exact(8)) {
            // SAFETY: x8 holds 8 values.
            *v = unsafe { _mm512_loadu_pd(x8.as_ptr()) };
        }
    }
    let mut x = Ctx512 {
        wk: slab.w,
        acc: slab.acc,
        pv: _mm512_set1_pd(slab.big_p),
        e,
    };
    let mut cbuf = [[0.0f64; BLOCK]; 4];
    for b0 in (0..rows).step_by(BLOCK) {
        for (cb, (u, k)) in cbuf.iter_mut().zip(f.uv.iter().zip(&slab.coeff)) {
            let kv = _mm512_set1_pd(*k);
            for (c8, u8) in cb
                .chunks_exact_mut(8)
                .zip(u[b0..b0 + BLOCK].chunks_exact(8))
            {
                // SAFETY: c8 and u8 hold 8 values each.
                unsafe {
                    let prod = _mm512_mul_pd(_mm512_loadu_pd(u8.as_ptr()), kv);
                    _mm512_storeu_pd(c8.as_mut_ptr(), prod);
                }
            }
        }
        let c = |t: usize| -> [&f64; 4] { std::array::from_fn(|r| &cbuf[r][t]) };
        if P <= 16 {
            // Four rows' accumulators (4·P/8 vectors) fit in registers with the factors: the
            // rows of a quad spelled out, each with its own named set.
            let [d0, d1, d2, d3] = &mut d;
            for t in (0..BLOCK).step_by(4) {
                let ij = b0 + t;
                let n = &f.next_uv[ij..ij + 4];
                // SAFETY: this function's caller guarantees AVX-512F.
                unsafe {
                    row512::<P, ACC, ABS>(&mut x, ij, c(t), &n[0], &mut absv, d0);
                    row512::<P, ACC, ABS>(&mut x, ij + 1, c(t + 1), &n[1], &mut absv, d1);
                    row512::<P, ACC, ABS>(&mut x, ij + 2, c(t + 2), &n[2], &mut absv, d2);
                    row512::<P, ACC, ABS>(&mut x, ij + 3, c(t + 3), &n[3], &mut absv, d3);
                }
            }
        } else {
            // Longer rows: too many accumulators for the registers; they stay in L1 (indexed
            // by row), the factors in registers.
            for t in 0..BLOCK {
                let ij = b0 + t;
                let nv = &f.next_uv[ij];
                // SAFETY: this function's caller guarantees AVX-512F.
                unsafe { row512::<P, ACC, ABS>(&mut x, ij, c(t), nv, &mut absv, &mut d[ij % 4]) };
            }
        }
    }
    for t in 0..q {
        // SAFETY: 8t + 7 < P, the length of the lanes and of each accumulator.
        unsafe {
            _mm512_storeu_pd(sums.lanes.as_mut_ptr().add(8 * t), absv[t]);
            for (g, dg) in d.iter().enumerate() {
                _mm512_storeu_pd(sums.dot_acc[g].as_mut_ptr().add(8 * t), dg[t]);
            }
        }
    }
}

/// The contraction ([`super::ContractKernel`]) with 512-bit vectors, P a multiple of 8 (so
/// whole quads of rows): the same fused operations on the same elements into the same
/// accumulators (lane l is element l), so the same bits, with the 4·P/8 accumulators in
/// registers.
///
/// # Safety
/// The CPU must support AVX-512F.
#[target_feature(enable = "avx512f")]
pub(super) unsafe fn contract512<const P: usize>(
    _: Fixed<P>,
    w: &[f64],
    uv: &[f64],
    er: &[f64],
) -> f64 {
    let q = P / 8;
    let rows = w.len() / P;
    assert!(rows.is_multiple_of(4) && uv.len() >= rows && q <= MAX_VECTORS_512);
    let mut a = [[_mm512_setzero_pd(); MAX_VECTORS_512]; 4];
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
    finish_rows(Fixed::<P>, &acc, er)
}
