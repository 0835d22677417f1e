//! The hot loops of a learning step: the contraction WₖᵀS(Z) of the network output (section
//! 2.2) and the weight pass of the low-rank RK4 update ([`crate::model::integration`]), written
//! once and compiled for whatever CPU runs them (decision B25).
//!
//! **Row lengths.** Both loops run along rows of P contiguous weights (P: lattice points per
//! axis). A [`RowLen`] is [`Fixed<P>`], a length known when compiling (the loops unroll and the
//! per-lane accumulators stay in registers), or [`Runtime`], a length known only when running;
//! the bodies ([`portable`]) are the same generic functions for both. [`with_row_len!`] compiles
//! every length up to 16 and every multiple of 4 up to 64 (decision B19); the other lengths of
//! 2..=64 run as [`Runtime`].
//!
//! **Instruction sets.** The binaries and the wheel are built for baseline x86-64, so they run
//! on any x86-64 CPU; the kernels choose at run time ([`isa`]) between explicit AVX-512 and
//! AVX2/FMA vectors (`x86`, for row lengths that are multiples of 8 and 4), the portable bodies
//! compiled for AVX2/FMA, and the portable bodies as built (where `f64::mul_add` calls the C
//! library's `fma`: correctly rounded, in software on a CPU without FMA). Every path performs
//! the same fused multiply-adds and sums in the same order, so every path gives the same bits
//! (tested pairwise below and end to end in `tests/portable.rs`); only the speed differs.
//! `SHOAL_ISA=baseline|avx2|avx512` ([`ISA_VAR`]) caps the choice: to compare the paths, or to
//! time the baseline on a CPU that has more.

mod portable;
#[cfg(target_arch = "x86_64")]
mod x86;

use std::sync::atomic::{AtomicU8, Ordering};

use crate::Vec3;
use portable::{Baseline, Target};

/// The largest supported P (lattice points per axis).
pub const MAX_POINTS_PER_AXIS: usize = 64;

/// The instructions the kernels may use, from the fewest to the most.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub enum Isa {
    /// What the build targets: SSE2 on x86-64, fused multiply-adds by the C library's `fma`.
    Baseline,
    /// AVX2 and FMA (x86-64-v3).
    Avx2,
    /// AVX-512F (with AVX2 and FMA).
    Avx512,
}

/// The environment variable that caps [`isa`]: `baseline`, `avx2` or `avx512`.
pub const ISA_VAR: &str = "SHOAL_ISA";

impl Isa {
    /// Every instruction set, fewest first.
    pub const ALL: [Isa; 3] = [Isa::Baseline, Isa::Avx2, Isa::Avx512];

    /// Its name in [`ISA_VAR`].
    pub fn name(self) -> &'static str {
        match self {
            Isa::Baseline => "baseline",
            Isa::Avx2 => "avx2",
            Isa::Avx512 => "avx512",
        }
    }

    /// The instruction set of a name ([`Isa::name`]).
    pub fn parse(name: &str) -> Option<Isa> {
        Isa::ALL.into_iter().find(|i| i.name() == name.trim())
    }

    /// The most this CPU runs.
    pub fn supported() -> Isa {
        #[cfg(target_arch = "x86_64")]
        {
            let avx2 = is_x86_feature_detected!("avx2") && is_x86_feature_detected!("fma");
            if avx2 && is_x86_feature_detected!("avx512f") {
                return Isa::Avx512;
            }
            if avx2 {
                return Isa::Avx2;
            }
        }
        Isa::Baseline
    }
}

/// A value of [`ISA_VAR`] that names no instruction set.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("{ISA_VAR}={value:?} names no instruction set of the kernels: baseline, avx2 or avx512")]
pub struct IsaError {
    /// The value as set.
    pub value: String,
}

/// What [`ISA_VAR`] asks for: `None` when it is unset or empty.
pub fn requested() -> Result<Option<Isa>, IsaError> {
    match std::env::var(ISA_VAR) {
        Err(_) => Ok(None),
        Ok(v) if v.trim().is_empty() => Ok(None),
        Ok(v) => Isa::parse(&v).map(Some).ok_or(IsaError { value: v }),
    }
}

/// The instruction set the kernels use in this process: the most the CPU runs, capped by
/// [`ISA_VAR`]. Decided once. Every front refuses an invalid value before a run starts
/// ([`requested`]); here it is ignored.
pub fn isa() -> Isa {
    const UNSET: u8 = u8::MAX;
    static CHOSEN: AtomicU8 = AtomicU8::new(UNSET);
    match CHOSEN.load(Ordering::Relaxed) {
        UNSET => {
            let cap = requested().ok().flatten().unwrap_or(Isa::Avx512);
            let isa = Isa::supported().min(cap);
            CHOSEN.store(isa as u8, Ordering::Relaxed);
            isa
        }
        n => Isa::ALL[usize::from(n)],
    }
}

/// A row length: known when compiling ([`Fixed`]) or when running ([`Runtime`]).
pub trait RowLen: Copy {
    /// Per-lane accumulators for one row (at least [`RowLen::get`] lanes).
    type Lanes: Copy + AsRef<[f64]> + AsMut<[f64]>;
    /// P.
    fn get(self) -> usize;
    /// Zeroed accumulators.
    fn zero() -> Self::Lanes;
    /// The explicit-vector weight pass for this length on `isa`, if there is one.
    fn vector_pass<const ACC: bool, const ABS: bool>(isa: Isa) -> Option<PassKernel<Self>>;
    /// The explicit-vector contraction for this length on `isa`, if there is one.
    fn vector_contract(isa: Isa) -> Option<ContractKernel<Self>>;
}

/// A row length known when compiling.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Fixed<const P: usize>;

impl<const P: usize> RowLen for Fixed<P> {
    type Lanes = [f64; P];

    #[inline(always)]
    fn get(self) -> usize {
        P
    }

    #[inline(always)]
    fn zero() -> [f64; P] {
        [0.0; P]
    }

    #[allow(unused_variables)]
    fn vector_pass<const ACC: bool, const ABS: bool>(isa: Isa) -> Option<PassKernel<Self>> {
        #[cfg(target_arch = "x86_64")]
        {
            if P.is_multiple_of(8) && isa >= Isa::Avx512 {
                return Some(x86::pass512::<P, ACC, ABS>);
            }
            if P.is_multiple_of(4) && isa >= Isa::Avx2 {
                return Some(x86::pass256::<P, ACC, ABS>);
            }
        }
        None
    }

    #[allow(unused_variables)]
    fn vector_contract(isa: Isa) -> Option<ContractKernel<Self>> {
        #[cfg(target_arch = "x86_64")]
        if P.is_multiple_of(8) && isa >= Isa::Avx512 {
            return Some(x86::contract512::<P>);
        }
        None
    }
}

/// A row length known only when running (2..=[`MAX_POINTS_PER_AXIS`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Runtime(usize);

impl Runtime {
    /// The length `p`.
    ///
    /// # Panics
    /// If `p` is not in 2..=[`MAX_POINTS_PER_AXIS`] (a lattice's check refuses it first).
    pub fn new(p: usize) -> Self {
        assert!(
            (2..=MAX_POINTS_PER_AXIS).contains(&p),
            "lattice points per axis must be in 2..={MAX_POINTS_PER_AXIS} (got {p})"
        );
        Self(p)
    }
}

impl RowLen for Runtime {
    type Lanes = [f64; MAX_POINTS_PER_AXIS];

    #[inline(always)]
    fn get(self) -> usize {
        self.0
    }

    #[inline(always)]
    fn zero() -> [f64; MAX_POINTS_PER_AXIS] {
        [0.0; MAX_POINTS_PER_AXIS]
    }

    fn vector_pass<const ACC: bool, const ABS: bool>(_: Isa) -> Option<PassKernel<Self>> {
        None
    }

    fn vector_contract(_: Isa) -> Option<ContractKernel<Self>> {
        None
    }
}

/// Calls `$body` with the const `$P` equal to the row length `$p` where the kernels are
/// compiled for it ([`Fixed`]): every length up to 16 and every multiple of 4 up to 64 (the
/// ones with explicit-vector kernels, and those runs use: 16 is the paper's). Any other length
/// runs `$other` ([`Runtime`]): the same bodies, the same bits, 36 fewer copies of every kernel
/// to compile.
macro_rules! with_row_len {
    ($p:expr, $P:ident, $body:expr, $other:expr) => {
        $crate::model::kernels::with_row_len!(@arms $p, $P, $body, $other;
            2 3 4 5 6 7 8 9 10 11 12 13 14 15 16 20 24 28 32 36 40 44 48 52 56 60 64)
    };
    (@arms $p:expr, $P:ident, $body:expr, $other:expr; $($n:literal)*) => {
        match $p {
            $($n => {
                const $P: usize = $n;
                $body
            })*
            _ => $other,
        }
    };
}
pub(crate) use with_row_len;

/// What one output's weight pass updates.
#[derive(Debug)]
pub struct Slab<'a> {
    /// Ŵₖ: P² rows of P weights.
    pub w: &'a mut [f64],
    /// The W̄ window sum's part of output k (same layout as `w`); empty unless it is added to.
    pub acc: &'a mut [f64],
    /// P in Ŵ ← PŴ + Σ_r S_r Q_rᵀ.
    pub big_p: f64,
    /// Q_r[k] for the four RK4 stages r.
    pub coeff: [f64; 4],
}

/// What a weight pass reads: the four stage activations' row factors `uv` (P², i·P + j) and
/// r-factors `er` (P), and the next substep's first activation.
#[derive(Debug, Clone, Copy)]
pub struct PassFactors<'a> {
    /// e_u[i]·e_v[j] of each stage.
    pub uv: [&'a [f64]; 4],
    /// e_r of each stage.
    pub er: [&'a [f64]; 4],
    /// e_u[i]·e_v[j] of the next activation.
    pub next_uv: &'a [f64],
    /// e_r of the next activation.
    pub next_er: &'a [f64],
}

/// One output's weight pass ([`Slab`], [`PassFactors`]): each row ij ← P·row + Σ_r
/// (uv_r[ij]·coeff_r)·er_r (fused, stages in order), then returns Σ|Ŵₖ| (with `ABS`, else 0)
/// and Ŵₖᵀ·next (in [`contract`]'s order), and (with `ACC`) adds Ŵₖ into the window sum.
/// Unsafe because the explicit-vector ones need their CPU features.
pub type PassKernel<L> = unsafe fn(L, Slab<'_>, &PassFactors<'_>) -> (f64, f64);

/// One output's contraction `(len, w, uv, er)` ([`contract`]). Unsafe because the
/// explicit-vector ones need their CPU features.
pub type ContractKernel<L> = unsafe fn(L, &[f64], &[f64], &[f64]) -> f64;

/// WₖᵀS for one output's weights `w` (P³, rows of P) from an activation's row factors `uv`
/// (P²) and r-factors `er` (P): Σₗ er[l] Σ_(i,j) uv[(i,j)]·w[(i,j), l]. Row (i, j) goes into
/// accumulator (i·P + j) mod 4 (four chains break the add latency), the four are combined as
/// (a₀ + a₁) + (a₂ + a₃), and every multiply-add is fused, so the result is the same on every
/// path.
pub fn contract(p: usize, w: &[f64], uv: &[f64], er: &[f64]) -> f64 {
    assert!(w.len() == p * p * p && uv.len() >= p * p && er.len() >= p);
    with_row_len!(
        p,
        P,
        contract_with(Fixed::<P>, w, uv, er),
        contract_with(Runtime::new(p), w, uv, er)
    )
}

fn contract_with<L: RowLen>(len: L, w: &[f64], uv: &[f64], er: &[f64]) -> f64 {
    let kernel = contract_kernel::<L>(isa());
    // SAFETY: `contract_kernel` gives only a kernel this CPU runs.
    unsafe { kernel(len, w, uv, er) }
}

/// The contraction for `isa` (which this CPU must run).
fn contract_kernel<L: RowLen>(isa: Isa) -> ContractKernel<L> {
    if let Some(kernel) = L::vector_contract(isa) {
        return kernel;
    }
    match isa {
        Isa::Baseline => <Baseline as Target>::contract::<L>,
        #[cfg(target_arch = "x86_64")]
        _ => <portable::Fma as Target>::contract::<L>,
        #[cfg(not(target_arch = "x86_64"))]
        _ => <Baseline as Target>::contract::<L>,
    }
}

/// Σ aₖbₖ with four independent fused accumulators and a fused tail, in a fixed order.
pub fn dot(a: &[f64], b: &[f64]) -> f64 {
    match isa() {
        Isa::Baseline => unsafe { <Baseline as Target>::dot(a, b) },
        // SAFETY: `isa` is above the baseline only on a CPU with AVX2 and FMA.
        #[cfg(target_arch = "x86_64")]
        _ => unsafe { <portable::Fma as Target>::dot(a, b) },
        #[cfg(not(target_arch = "x86_64"))]
        _ => unsafe { <Baseline as Target>::dot(a, b) },
    }
}

/// A substep's weight pass over the three outputs (each a [`PassKernel`]).
#[derive(Debug)]
pub struct Pass<'a> {
    /// P in Ŵ ← PŴ + Σ_r S_r Q_rᵀ.
    pub big_p: f64,
    /// Q_r (one component per output) for the four stages.
    pub big_q: [Vec3; 4],
    /// The activations it reads.
    pub factors: PassFactors<'a>,
    /// Take the outputs as k = 3, 2, 1: the same values; the pass then starts on the weights
    /// the last one left in cache.
    pub reverse: bool,
    /// Return Σ|Ŵₖ| (else zeros): one more operation per weight, so only when wanted.
    pub abs_sum: bool,
}

/// Ŵ ← PŴ + Σ_r S_r Q_rᵀ for output-major weights `w` (3P³) with rows of `p`, adding the new
/// Ŵ into `accumulate` if given: returns (Σ|Ŵₖ|, Ŵₖᵀ next) per output.
pub fn weight_pass(
    p: usize,
    w: &mut [f64],
    accumulate: Option<&mut [f64]>,
    pass: &Pass<'_>,
) -> (Vec3, Vec3) {
    with_row_len!(
        p,
        P,
        pass_outputs(Fixed::<P>, w, accumulate, pass),
        pass_outputs(Runtime::new(p), w, accumulate, pass)
    )
}

fn pass_outputs<L: RowLen>(
    len: L,
    w: &mut [f64],
    accumulate: Option<&mut [f64]>,
    pass: &Pass<'_>,
) -> (Vec3, Vec3) {
    let isa = isa();
    let kernel: PassKernel<L> = match (accumulate.is_some(), pass.abs_sum) {
        (true, true) => pass_kernel::<L, true, true>(isa),
        (true, false) => pass_kernel::<L, true, false>(isa),
        (false, true) => pass_kernel::<L, false, true>(isa),
        (false, false) => pass_kernel::<L, false, false>(isa),
    };
    let n = len.get().pow(3);
    assert_eq!(w.len(), 3 * n, "weights of three outputs");
    let ws = thirds(w, n);
    let accs: [&mut [f64]; 3] = match accumulate {
        Some(a) => {
            assert_eq!(a.len(), 3 * n, "a window sum as long as the weights");
            thirds(a, n)
        }
        None => [&mut [], &mut [], &mut []],
    };
    let (mut abs, mut next) = (Vec3::zeros(), Vec3::zeros());
    let order: [usize; 3] = if pass.reverse { [2, 1, 0] } else { [0, 1, 2] };
    for k in order {
        let slab = Slab {
            w: &mut *ws[k],
            acc: &mut *accs[k],
            big_p: pass.big_p,
            coeff: std::array::from_fn(|r| pass.big_q[r][k]),
        };
        // SAFETY: `pass_kernel` gives only a kernel this CPU runs.
        (abs[k], next[k]) = unsafe { kernel(len, slab, &pass.factors) };
    }
    (abs, next)
}

/// The three outputs' parts of output-major `v` (n values each).
fn thirds(v: &mut [f64], n: usize) -> [&mut [f64]; 3] {
    let (a, rest) = v.split_at_mut(n);
    let (b, c) = rest.split_at_mut(n);
    [a, b, c]
}

/// The weight pass for `isa` (which this CPU must run).
fn pass_kernel<L: RowLen, const ACC: bool, const ABS: bool>(isa: Isa) -> PassKernel<L> {
    if let Some(kernel) = L::vector_pass::<ACC, ABS>(isa) {
        return kernel;
    }
    match isa {
        Isa::Baseline => <Baseline as Target>::pass::<L, ACC, ABS>,
        #[cfg(target_arch = "x86_64")]
        _ => <portable::Fma as Target>::pass::<L, ACC, ABS>,
        #[cfg(not(target_arch = "x86_64"))]
        _ => <Baseline as Target>::pass::<L, ACC, ABS>,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Deterministic test data: n values of a smooth function of the index.
    fn data(n: usize, a: f64, b: f64) -> Vec<f64> {
        (0..n).map(|i| libm::sin(i as f64 * a) * b + 0.1).collect()
    }

    fn bits(v: &[f64]) -> Vec<u64> {
        v.iter().map(|x| x.to_bits()).collect()
    }

    /// Every instruction set this CPU runs, and a complaint about the ones it does not.
    fn isas() -> Vec<Isa> {
        let have = Isa::supported();
        // Every machine of the project's kind has AVX2/FMA; on one without, this fails
        // loudly rather than passing without comparing the vector paths.
        assert!(
            have >= Isa::Avx2,
            "this CPU lacks AVX2/FMA: the vector kernels are untested here"
        );
        if have < Isa::Avx512 {
            // Some machines of this kind are AMD EPYCs without AVX-512: there no run uses
            // the AVX-512 kernels; they are compared where the CPU has them.
            eprintln!(
                "NOT COMPARED: this CPU lacks AVX-512F, so the AVX-512 kernels (never used on \
                 this CPU) are not checked here; the AVX2/FMA and baseline ones are"
            );
        }
        Isa::ALL.into_iter().filter(|i| *i <= have).collect()
    }

    /// The outcome of one output's pass: (weights, window sum, Σ|Ŵ|, next dot).
    type Outcome = (Vec<u64>, Vec<u64>, u64, u64);

    fn run_pass<L: RowLen, const ACC: bool, const ABS: bool>(
        len: L,
        isa: Isa,
        w0: &[f64],
        acc0: &[f64],
        f: &PassFactors<'_>,
    ) -> Outcome {
        let (mut w, mut acc) = (w0.to_vec(), acc0.to_vec());
        let slab = Slab {
            w: &mut w,
            acc: if ACC { &mut acc } else { &mut [] },
            big_p: 0.999,
            coeff: [0.3, -1.7, 2.9, -0.05],
        };
        let kernel = pass_kernel::<L, ACC, ABS>(isa);
        // SAFETY: only instruction sets this CPU runs are passed in.
        let (abs, next) = unsafe { kernel(len, slab, f) };
        (bits(&w), bits(&acc), abs.to_bits(), next.to_bits())
    }

    fn check<const P: usize>() {
        let rows = P * P;
        let uv: Vec<Vec<f64>> = (0..5)
            .map(|r| data(rows, 0.13 + 0.01 * r as f64, 1.0))
            .collect();
        let er: Vec<Vec<f64>> = (0..5).map(|r| data(P, 0.7 + 0.1 * r as f64, 0.9)).collect();
        let f = PassFactors {
            uv: std::array::from_fn(|r| &uv[r][..]),
            er: std::array::from_fn(|r| &er[r][..]),
            next_uv: &uv[4],
            next_er: &er[4],
        };
        let w0 = data(rows * P, 0.77, 3.0);
        let acc0 = data(rows * P, 0.31, 1.0);
        let want = run_pass::<Runtime, true, true>(Runtime::new(P), Isa::Baseline, &w0, &acc0, &f);
        let no_abs = (want.0.clone(), want.1.clone(), 0.0f64.to_bits(), want.3);
        let no_acc = (want.0.clone(), bits(&acc0), want.2, want.3);
        let contraction = contract_kernel::<Runtime>(Isa::Baseline);
        // SAFETY: the baseline runs everywhere.
        let want_dot = unsafe { contraction(Runtime::new(P), &w0, &uv[0], &er[0]) }.to_bits();
        for isa in isas() {
            let at = format!("P = {P}, {}", isa.name());
            let (fixed, rt) = (Fixed::<P>, Runtime::new(P));
            assert_eq!(
                run_pass::<_, true, true>(fixed, isa, &w0, &acc0, &f),
                want,
                "{at}"
            );
            assert_eq!(
                run_pass::<_, true, true>(rt, isa, &w0, &acc0, &f),
                want,
                "{at}, run time"
            );
            assert_eq!(
                run_pass::<_, true, false>(fixed, isa, &w0, &acc0, &f),
                no_abs,
                "{at}"
            );
            assert_eq!(
                run_pass::<_, false, true>(fixed, isa, &w0, &acc0, &f),
                no_acc,
                "{at}"
            );
            assert_eq!(
                run_pass::<_, false, true>(rt, isa, &w0, &acc0, &f),
                no_acc,
                "{at}"
            );
            // SAFETY: only instruction sets this CPU runs.
            unsafe {
                let c = contract_kernel::<Fixed<P>>(isa)(fixed, &w0, &uv[0], &er[0]);
                assert_eq!(c.to_bits(), want_dot, "{at}: contraction");
                let c = contract_kernel::<Runtime>(isa)(rt, &w0, &uv[0], &er[0]);
                assert_eq!(c.to_bits(), want_dot, "{at}: contraction, run time");
            }
        }
    }

    /// Every kernel (explicit vectors, the portable bodies for AVX2/FMA and as built; P at
    /// compile time and at run time) gives the baseline's bits.
    #[test]
    fn every_kernel_gives_the_same_bits() {
        check::<2>();
        check::<3>();
        check::<4>();
        check::<5>();
        check::<8>();
        check::<16>();
        check::<17>();
        check::<24>();
        check::<64>();
    }

    /// The dot product of every instruction set gives the same bits, tails included.
    #[test]
    fn dot_is_the_same_on_every_path() {
        for n in [1, 4, 7, 16, 48, 50] {
            let (a, b) = (data(n, 0.3, 2.0), data(n, 0.9, -1.5));
            // SAFETY: the baseline runs everywhere.
            let want = unsafe { <Baseline as Target>::dot(&a, &b) };
            for isa in isas() {
                if isa > Isa::Baseline {
                    #[cfg(target_arch = "x86_64")]
                    // SAFETY: this CPU runs `isa`, which includes AVX2 and FMA.
                    let got = unsafe { <portable::Fma as Target>::dot(&a, &b) };
                    #[cfg(target_arch = "x86_64")]
                    assert_eq!(got.to_bits(), want.to_bits(), "n = {n}");
                }
            }
            assert_eq!(dot(&a, &b).to_bits(), want.to_bits(), "n = {n}, dispatched");
        }
    }

    #[test]
    fn the_cap_names_every_instruction_set() {
        for isa in Isa::ALL {
            assert_eq!(Isa::parse(isa.name()), Some(isa));
        }
        assert_eq!(Isa::parse("sse9"), None);
        assert!(isa() <= Isa::supported());
    }
}
