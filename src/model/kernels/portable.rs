//! The kernels' bodies, written once: generic over the row length ([`RowLen`]: compiled or
//! run-time P) and compiled once per [`Target`] (the build's baseline, and AVX2/FMA chosen at
//! run time). Each body is `#[inline(always)]`, so it takes the instructions of the target
//! function it is inlined into; the fused multiply-adds are explicit (`mul_add`) and every sum
//! has a fixed order, so every target gives the same bits.

use super::{PassFactors, RowLen, Slab};

/// A set of instructions the bodies are compiled for. The methods are unsafe because a
/// target's may need CPU features ([`super::isa`] says which this CPU has).
pub(super) trait Target {
    /// [`super::contract`] for rows of `len`.
    unsafe fn contract<L: RowLen>(len: L, w: &[f64], uv: &[f64], er: &[f64]) -> f64;
    /// One output's weight pass ([`super::PassKernel`]).
    unsafe fn pass<L: RowLen, const ACC: bool, const ABS: bool>(
        len: L,
        slab: Slab<'_>,
        f: &PassFactors<'_>,
    ) -> (f64, f64);
    /// Up to four rows of a weight pass ([`Rows`]), out of line so that the compiler
    /// vectorises along the rows (contiguous) rather than across them.
    unsafe fn rows<L: RowLen, const ACC: bool, const ABS: bool>(len: L, rows: Rows<'_, L>);
    /// [`super::dot`].
    unsafe fn dot(a: &[f64], b: &[f64]) -> f64;
}

/// Implements [`Target`] for `$name` with the bodies below, each method under `$attr` (the
/// target's features).
macro_rules! target {
    ($(#[$attr:meta])* $name:ident) => {
        impl Target for $name {
            $(#[$attr])*
            #[inline(never)]
            unsafe fn contract<L: RowLen>(len: L, w: &[f64], uv: &[f64], er: &[f64]) -> f64 {
                contract_body(len, w, uv, er)
            }

            $(#[$attr])*
            #[inline(never)]
            unsafe fn pass<L: RowLen, const ACC: bool, const ABS: bool>(
                len: L,
                slab: Slab<'_>,
                f: &PassFactors<'_>,
            ) -> (f64, f64) {
                pass_body::<Self, L, ACC, ABS>(len, slab, f)
            }

            $(#[$attr])*
            #[inline(never)]
            unsafe fn rows<L: RowLen, const ACC: bool, const ABS: bool>(
                len: L,
                rows: Rows<'_, L>,
            ) {
                rows_body::<L, ACC, ABS>(len, rows)
            }

            $(#[$attr])*
            #[inline(never)]
            unsafe fn dot(a: &[f64], b: &[f64]) -> f64 {
                dot_body(a, b)
            }
        }
    };
}

/// What the build targets (on x86-64: SSE2; `mul_add` calls the C library's `fma`).
pub(super) struct Baseline;
target!(Baseline);

/// AVX2 and FMA (x86-64-v3): `mul_add` is one instruction and the rows run in 256-bit vectors.
#[cfg(target_arch = "x86_64")]
pub(super) struct Fma;
#[cfg(target_arch = "x86_64")]
target!(
    #[target_feature(enable = "avx2,fma")]
    Fma
);

/// Up to four consecutive rows of one output's weight pass (a group starts at a row index
/// divisible by 4).
pub(super) struct Rows<'a, L: RowLen> {
    /// The rows' weights (g·P values).
    pub w: &'a mut [f64],
    /// Their part of the window sum (empty unless `ACC`).
    pub acc: &'a mut [f64],
    /// P in Ŵ ← PŴ + Σ_r S_r Q_rᵀ.
    pub big_p: f64,
    /// Row t's coefficient of stage r: uv_r[ij + t]·coeff_r.
    pub c: [[f64; 4]; 4],
    /// The stages' r-factors, P each.
    pub er: [&'a [f64]; 4],
    /// Row t's weight in the next contraction: next_uv[ij + t].
    pub nuv: [f64; 4],
    /// Per-lane Σ|Ŵ| (with `ABS`).
    pub lanes: &'a mut L::Lanes,
    /// The next contraction's four accumulators (row t into accumulator t).
    pub dot_acc: &'a mut [L::Lanes; 4],
}

/// acc += c · row, fused, lane by lane.
#[inline(always)]
pub(super) fn accumulate_row(acc: &mut [f64], c: f64, row: &[f64]) {
    for (a, x) in acc.iter_mut().zip(row) {
        *a = c.mul_add(*x, *a);
    }
}

/// Σₗ ((a₀ + a₁) + (a₂ + a₃))[l] · er[l], fused: the last step of a contraction.
#[inline(always)]
pub(super) fn finish_rows<L: RowLen>(len: L, acc: &[L::Lanes; 4], er: &[f64]) -> f64 {
    let p = len.get();
    let (a0, a1) = (&acc[0].as_ref()[..p], &acc[1].as_ref()[..p]);
    let (a2, a3) = (&acc[2].as_ref()[..p], &acc[3].as_ref()[..p]);
    let er = &er[..p];
    let mut total = 0.0f64;
    for l in 0..p {
        let a = (a0[l] + a1[l]) + (a2[l] + a3[l]);
        total = a.mul_add(er[l], total);
    }
    total
}

#[inline(always)]
fn contract_body<L: RowLen>(len: L, w: &[f64], uv: &[f64], er: &[f64]) -> f64 {
    let p = len.get();
    let mut acc = [L::zero(); 4];
    let quads = w.chunks_exact(4 * p);
    let first_tail_row = (w.len() - quads.remainder().len()) / p;
    for (quad, c) in quads.clone().zip(uv.chunks_exact(4)) {
        for (g, ag) in acc.iter_mut().enumerate() {
            accumulate_row(&mut ag.as_mut()[..p], c[g], &quad[g * p..(g + 1) * p]);
        }
    }
    for (t, row) in quads.remainder().chunks_exact(p).enumerate() {
        let ij = first_tail_row + t;
        accumulate_row(&mut acc[ij % 4].as_mut()[..p], uv[ij], row);
    }
    finish_rows(len, &acc, er)
}

#[inline(always)]
fn pass_body<T: Target + ?Sized, L: RowLen, const ACC: bool, const ABS: bool>(
    len: L,
    slab: Slab<'_>,
    f: &PassFactors<'_>,
) -> (f64, f64) {
    let p = len.get();
    let rows = p * p;
    assert!(slab.w.len() == rows * p && (!ACC || slab.acc.len() == rows * p));
    assert!(f.uv.iter().all(|u| u.len() >= rows) && f.next_uv.len() >= rows);
    let er: [&[f64]; 4] = f.er.map(|e| &e[..p]);
    let mut lanes = L::zero();
    let mut dot_acc = [L::zero(); 4];
    let mut ij = 0;
    while ij < rows {
        let g = (rows - ij).min(4);
        let span = ij * p..(ij + g) * p;
        let c: [[f64; 4]; 4] = std::array::from_fn(|t| {
            std::array::from_fn(|r| {
                if t < g {
                    f.uv[r][ij + t] * slab.coeff[r]
                } else {
                    0.0
                }
            })
        });
        let nuv: [f64; 4] = std::array::from_fn(|t| if t < g { f.next_uv[ij + t] } else { 0.0 });
        let acc: &mut [f64] = if ACC {
            &mut slab.acc[span.clone()]
        } else {
            &mut []
        };
        let group = Rows {
            w: &mut slab.w[span],
            acc,
            big_p: slab.big_p,
            c,
            er,
            nuv,
            lanes: &mut lanes,
            dot_acc: &mut dot_acc,
        };
        // SAFETY: the caller runs on a CPU with T's features.
        unsafe { T::rows::<L, ACC, ABS>(len, group) };
        ij += g;
    }
    let abs = lanes.as_ref()[..p].iter().sum();
    (abs, finish_rows(len, &dot_acc, f.next_er))
}

/// Each row t of the group ← P·row + Σ_r c[t][r]·er_r (fused, stages in order), (with `ABS`)
/// |row| into the lanes, row into `dot_acc[t]` with weight `nuv[t]`, (with `ACC`) row into
/// `acc`.
#[inline(always)]
fn rows_body<L: RowLen, const ACC: bool, const ABS: bool>(len: L, r: Rows<'_, L>) {
    let p = len.get();
    let [e0, e1, e2, e3] = r.er.map(|e| &e[..p]);
    let lanes = &mut r.lanes.as_mut()[..p];
    for (t, row) in r.w.chunks_exact_mut(p).enumerate() {
        let row = &mut row[..p];
        let c = &r.c[t];
        for l in 0..p {
            let v = c[3].mul_add(
                e3[l],
                c[2].mul_add(
                    e2[l],
                    c[1].mul_add(e1[l], c[0].mul_add(e0[l], r.big_p * row[l])),
                ),
            );
            row[l] = v;
            if ABS {
                lanes[l] += v.abs();
            }
        }
        accumulate_row(&mut r.dot_acc[t].as_mut()[..p], r.nuv[t], row);
        if ACC {
            for (a, x) in r.acc[t * p..(t + 1) * p].iter_mut().zip(row.iter()) {
                *a += x;
            }
        }
    }
}

#[inline(always)]
fn dot_body(a: &[f64], b: &[f64]) -> f64 {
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
