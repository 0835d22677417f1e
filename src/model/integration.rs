//! Time integration of one agent over one communication step: classical RK4 substeps
//! with the neighbours' estimates held at their t_k values (model-decisions §16).
//!
//! The state of an agent is (η, ν, χ̂, Â, Ŵ). The first four are small (48 numbers) and are
//! integrated plainly. Ŵ (3·P³ numbers) is never copied per stage: every RK4 stage's
//! weights are written as
//!
//! ```text
//! Ŵ_s = p_s Ŵ + Σ_{r<s} S_r q_{s,r}ᵀ           (p_s ∈ ℝ, q_{s,r} ∈ ℝ³)
//! ```
//! because each stage derivative −Γ(S_s z₂,ₛᵀ + σŴ_s) is a multiple of the previous stage
//! weights plus one rank-1 term. So a stage's Ŵ_sᵀS_s is p_s ŴᵀS_s + Σ q_{s,r}(S_rᵀS_s), one
//! contraction of Ŵ plus separable inner products ([`crate::model::rbf::Activation::inner`]), and the
//! step ends with one pass over Ŵ: Ŵ ← PŴ + Σ_r S_r Q_rᵀ. This is algebraically the same
//! RK4 as the dense form ([`reference_substep`], used by the tests), with a different
//! rounding. On request ([`PassExtras`]) the pass also returns Σ|Ŵₖ| and adds Ŵ into the W̄
//! window sum. Weights are cache-line aligned ([`crate::model::rbf::Weights`]).
//!
//! Nothing here allocates: all buffers live in [`Scratch`].

use crate::Vec3;
use crate::model::controller::{self, Backstep, Gains, Mode};
use crate::model::observer::{self, Coupling, Estimate, ObserverGains};
use crate::model::plant::Plant;
use crate::model::rbf::{
    Activation, Lattice, MAX_POINTS_PER_AXIS, accumulate_row, accumulate_row_dyn, finish_rows,
    finish_rows_dyn, with_row_len,
};
use crate::world::environment::{Environment, Noise};

/// Butcher weights of classical RK4: stage s+1 starts at x + A[s]·h·k_s.
const A: [f64; 3] = [0.5, 0.5, 1.0];
/// Final weights b_s (×1/6).
const B: [f64; 4] = [1.0, 2.0, 2.0, 1.0];

/// Everything constant about one agent that its dynamics need.
#[derive(Debug, Clone)]
pub struct Dynamics {
    /// The simulated vehicle (only the plant derivative uses it).
    pub plant: Plant,
    /// Layer-1 gains.
    pub observer: ObserverGains,
    /// Layer-2 gains.
    pub gains: Gains,
    /// The formation offset dᵢ*.
    pub offset: Vec3,
    /// The RBF lattice.
    pub lattice: Lattice,
    /// Learning or recall.
    pub mode: Mode,
    /// The current, the sensors' noise and the thrusters' limits.
    pub env: Environment,
}

/// When a substep starts and what the sensors add to the state during it (held over the
/// communication step, [`crate::world::environment`]).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Moment {
    /// The substep's start time, s.
    pub t: f64,
    /// The measurement noise (`None`: exact).
    pub noise: Option<Noise>,
    /// τ given from outside, held over the substep ([`Drive`]); `None`: the paper's
    /// controller alone.
    pub tau: Option<Drive>,
}

/// How a vehicle driven from outside takes the τ it is given.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Drive {
    /// Instead of its controller's (an external vehicle: layer 2 is the caller's; the
    /// network neither acts nor learns).
    Replace(Vec3),
    /// Added to its controller's (a residual: the controller and its learning go on).
    Add(Vec3),
}

/// The ν the controller and its network see.
fn sensed_nu(nu: &Vec3, noise: Option<&Noise>) -> Vec3 {
    match noise {
        None => *nu,
        Some(n) => nu + n.nu,
    }
}

/// The small part of the state: (η, ν, χ̂, Â).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Small {
    /// η = (x, y, ψ).
    pub eta: Vec3,
    /// ν = (u, v, r).
    pub nu: Vec3,
    /// The observer's estimate (χ̂, Â).
    pub est: Estimate,
}

impl Small {
    fn add_scaled(&self, d: &Small, h: f64) -> Small {
        Small {
            eta: self.eta + d.eta * h,
            nu: self.nu + d.nu * h,
            est: Estimate {
                chi: self.est.chi + d.est.chi * h,
                a: self.est.a + d.est.a * h,
            },
        }
    }
}

/// What one evaluation of the right-hand side yields.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Stage {
    /// d/dt of (η, ν, χ̂, Â).
    pub deriv: Small,
    /// η̂_d = η̂ + dᵢ*.
    pub eta_ref: Vec3,
    /// z₁, α, z₂.
    pub backstep: Backstep,
    /// τ as the controller commands it (the thrusters deliver it clamped to their limits).
    pub tau: Vec3,
    /// The network output ŴᵀS(Z) (or W̄ᵀS(Z)) that entered τ.
    pub nn: Vec3,
}

/// The right-hand side of the small state at time `t`, given the network output `nn` at
/// this stage, the sensors' `noise` and, for a vehicle driven from outside, how
/// ([`Drive`]).
pub fn stage_rhs(
    d: &Dynamics,
    x: &Small,
    coupling: &Coupling,
    nn: Vec3,
    t: f64,
    noise: Option<&Noise>,
    external: Option<&Drive>,
) -> Stage {
    let est_dot = observer::derivative(&d.observer, &x.est, coupling);
    let eta_hat = x.est.chi.fixed_rows::<3>(0).into_owned();
    let eta_ref = eta_hat + d.offset;
    let eta_ref_dot = est_dot.chi.fixed_rows::<3>(0).into_owned();
    let (eta_m, nu_m) = match noise {
        None => (x.eta, x.nu),
        Some(n) => (x.eta + n.eta, x.nu + n.nu),
    };
    let b = controller::backstep(&d.gains, &eta_m, &nu_m, &eta_ref, &eta_ref_dot);
    let tau = match external {
        None => controller::torque(&d.gains, eta_m.z, &b, &nn),
        Some(Drive::Replace(t)) => *t,
        Some(Drive::Add(r)) => controller::torque(&d.gains, eta_m.z, &b, &nn) + r,
    };
    let (eta_dot, nu_dot) = d.plant.derivative_in(
        &x.eta,
        &x.nu,
        &d.env.saturate(tau),
        t,
        d.env.current.as_ref(),
    );
    Stage {
        deriv: Small {
            eta: eta_dot,
            nu: nu_dot,
            est: est_dot,
        },
        eta_ref,
        backstep: b,
        tau,
        nn,
    }
}

/// Preallocated buffers for [`substep`], and the next substep's first-stage network output,
/// formed during this substep's weight pass.
#[derive(Debug, Clone)]
pub struct Scratch {
    acts: [Activation; 4],
    next: Activation,
    /// (Z, ŴᵀS(Z)) for the (sensed) ν and weights the last learning substep ended with.
    cached: Option<(Vec3, Vec3)>,
    /// Whether the last pass over Ŵ ended with output 3 (then the next one starts there:
    /// those weights are still in cache; the order never changes a value).
    ended_high: bool,
}

impl Scratch {
    /// Buffers for this lattice.
    pub fn new(lattice: &Lattice) -> Self {
        Self {
            acts: std::array::from_fn(|_| lattice.activation()),
            next: lattice.activation(),
            cached: None,
            ended_high: false,
        }
    }
}

/// The neighbours' coupling at the start, the middle and the end of one substep (RK4's
/// stage 1 uses the first, stages 2 and 3 the second, stage 4 the third). A zero-order hold
/// passes the same coupling three times.
pub type SubstepCoupling<'a> = [&'a Coupling; 3];

/// Which of a substep's three couplings RK4 stage s uses.
const STAGE_COUPLING: [usize; 4] = [0, 1, 1, 2];
/// When RK4 stage s is evaluated, in substeps from the substep's start.
const STAGE_TIME: [f64; 4] = [0.0, 0.5, 0.5, 1.0];

/// What a learning substep's weight pass does besides updating Ŵ (an agent asks for both
/// only on the last substep of a communication step, where it reports and checks them).
#[derive(Debug, Default)]
pub struct PassExtras<'a> {
    /// Add the new Ŵ into this window sum (same layout as Ŵ).
    pub accumulate: Option<&'a mut [f64]>,
    /// Return Σ|Ŵₖ| after the pass. One more operation per weight, so only when wanted.
    pub abs_sum: bool,
}

/// One RK4 substep of length `h` from `at`, of the whole agent state, the Ŵ part in
/// low-rank form.
///
/// `w` is Ŵ (learning) or W̄ (recall, left untouched). Returns the first stage (the
/// quantities at the start of the substep) and, if `extras.abs_sum` (learning only), Σ|Ŵₖ|
/// after it. If `extras.accumulate` is given (learning only), the new Ŵ is added into it.
#[allow(clippy::too_many_arguments)]
pub fn substep(
    d: &Dynamics,
    x: &mut Small,
    w: &mut [f64],
    coupling: SubstepCoupling<'_>,
    h: f64,
    at: Moment,
    scratch: &mut Scratch,
    extras: PassExtras<'_>,
) -> (Stage, Option<Vec3>) {
    let noise = at.noise.as_ref();
    let external = at.tau.as_ref();
    // An external vehicle's network neither acts nor learns.
    let replaced = matches!(external, Some(Drive::Replace(_)));
    let learn = d.mode == Mode::Learn && !replaced;
    let c = d.gains.gamma * d.gains.sigma;
    let x0 = *x;
    let mut xs = x0;
    let mut p = [1.0f64; 4];
    let mut q = [[Vec3::zeros(); 4]; 4];
    let mut kp = [0.0f64; 4];
    let mut kq = [[Vec3::zeros(); 4]; 4];
    let mut sum = Small {
        eta: Vec3::zeros(),
        nu: Vec3::zeros(),
        est: Estimate::zero(),
    };
    let mut first = None;
    for s in 0..4 {
        // Stage 1 starts where the previous substep ended, whose weight pass already formed
        // ŴᵀS(ν) (bit for bit what dot3 gives) unless the state changed since.
        let z = sensed_nu(&xs.nu, noise);
        let mut nn = match (s, scratch.cached.take()) {
            _ if replaced => Vec3::zeros(),
            (0, Some((nu, nn))) if nu == z => {
                std::mem::swap(&mut scratch.acts[0], &mut scratch.next);
                nn
            }
            _ => {
                d.lattice.activate(&z, &mut scratch.acts[s]);
                let reverse = scratch.ended_high;
                scratch.ended_high = !reverse;
                scratch.acts[s].dot3_ordered(w, reverse)
            }
        };
        let act = &scratch.acts[s];
        if learn {
            nn *= p[s];
            for (qr, ar) in q[s][..s].iter().zip(&scratch.acts) {
                nn += qr * ar.inner(act);
            }
        }
        let t = at.t + STAGE_TIME[s] * h;
        let stage = stage_rhs(d, &xs, coupling[STAGE_COUPLING[s]], nn, t, noise, external);
        sum = sum.add_scaled(&stage.deriv, B[s]);
        if learn {
            kp[s] = -c * p[s];
            for r in 0..s {
                kq[s][r] = q[s][r] * -c;
            }
            kq[s][s] = stage.backstep.z2 * -d.gains.gamma;
        }
        if s < 3 {
            xs = x0.add_scaled(&stage.deriv, A[s] * h);
            if learn {
                p[s + 1] = 1.0 + A[s] * h * kp[s];
                for r in 0..=s {
                    q[s + 1][r] = kq[s][r] * (A[s] * h);
                }
            }
        }
        if s == 0 {
            first = Some(stage);
        }
    }
    *x = x0.add_scaled(&sum, h / 6.0);
    let first = first.expect("four stages ran");
    if !learn {
        return (first, None);
    }
    let big_p = 1.0 + h / 6.0 * (0..4).map(|s| B[s] * kp[s]).sum::<f64>();
    let big_q: [Vec3; 4] = std::array::from_fn(|r| {
        (r..4).fold(Vec3::zeros(), |acc, s| acc + kq[s][r] * B[s]) * (h / 6.0)
    });
    let z = sensed_nu(&x.nu, noise);
    d.lattice.activate(&z, &mut scratch.next);
    let reverse = scratch.ended_high;
    scratch.ended_high = !reverse;
    let want_abs = extras.abs_sum;
    let (abs, next_nn) = low_rank_update(
        &d.lattice,
        w,
        big_p,
        &big_q,
        &scratch.acts,
        &scratch.next,
        extras,
        reverse,
    );
    scratch.cached = Some((z, next_nn));
    (first, want_abs.then_some(abs))
}

/// Ŵ ← PŴ + Σ_r S_r Q_rᵀ in one pass, returning Σ|Ŵₖ| (zero unless `extras.abs_sum`) and
/// Ŵᵀ`next` (the next substep's first network output), and adding Ŵ into
/// `extras.accumulate`; outputs in reverse order if `reverse`.
#[allow(clippy::too_many_arguments)]
fn low_rank_update(
    lattice: &Lattice,
    w: &mut [f64],
    big_p: f64,
    big_q: &[Vec3; 4],
    acts: &[Activation; 4],
    next: &Activation,
    extras: PassExtras<'_>,
    reverse: bool,
) -> (Vec3, Vec3) {
    let p = lattice.points_per_axis();
    with_row_len!(
        p,
        P,
        update_rows::<P>(w, big_p, big_q, acts, next, extras, reverse),
        update_rows_dyn(p, w, big_p, big_q, acts, next, extras, reverse)
    )
}

#[inline(never)]
#[allow(clippy::too_many_arguments)]
fn update_rows<const P: usize>(
    w: &mut [f64],
    big_p: f64,
    big_q: &[Vec3; 4],
    acts: &[Activation; 4],
    next: &Activation,
    extras: PassExtras<'_>,
    reverse: bool,
) -> (Vec3, Vec3) {
    match (extras.accumulate, extras.abs_sum) {
        (Some(acc), true) => update_all::<P, true, true>(w, acc, big_p, big_q, acts, next, reverse),
        (Some(acc), false) => {
            update_all::<P, true, false>(w, acc, big_p, big_q, acts, next, reverse)
        }
        (None, true) => update_all::<P, false, true>(w, &mut [], big_p, big_q, acts, next, reverse),
        (None, false) => {
            update_all::<P, false, false>(w, &mut [], big_p, big_q, acts, next, reverse)
        }
    }
}

/// The weight pass; with `ACC` the new Ŵ is also added into `acc` (same layout as `w`), with
/// `ABS` Σ|Ŵₖ| is formed (else it comes back zero). Neither changes a weight or the next
/// network output.
#[inline(always)]
#[allow(clippy::too_many_arguments)]
fn update_all<const P: usize, const ACC: bool, const ABS: bool>(
    w: &mut [f64],
    acc: &mut [f64],
    big_p: f64,
    big_q: &[Vec3; 4],
    acts: &[Activation; 4],
    next: &Activation,
    reverse: bool,
) -> (Vec3, Vec3) {
    let uv: [&[f64]; 4] = std::array::from_fn(|r| acts[r].row_factors());
    let er: [&[f64; P]; 4] =
        std::array::from_fn(|r| acts[r].factors()[2][..P].try_into().expect("P factors"));
    let next_uv = next.row_factors();
    let next_er = &next.factors()[2];
    let rows = P * P;
    let kernel = pick_kernel::<P, ACC, ABS>();
    let (mut abs, mut next_nn) = (Vec3::zeros(), Vec3::zeros());
    for i in 0..3 {
        let k = if reverse { 2 - i } else { i };
        let coeff: [f64; 4] = std::array::from_fn(|r| big_q[r][k]);
        // Per-lane partial sums of |Ŵ| (a scalar running sum would serialise the loop).
        let mut lanes = [0.0f64; P];
        // Row ij of the next dot goes into accumulator ij mod 4: rbf's order, so the cached
        // output is bit-identical to computing it afresh.
        let mut dot_acc = [[0.0f64; P]; 4];
        let wk = &mut w[k * rows * P..(k + 1) * rows * P];
        let acc_k: &mut [f64] = if ACC {
            &mut acc[k * rows * P..(k + 1) * rows * P]
        } else {
            &mut []
        };
        // SAFETY: `pick_kernel` returns only a kernel this CPU supports.
        unsafe {
            kernel(
                wk,
                acc_k,
                big_p,
                &coeff,
                &uv,
                &er,
                next_uv,
                &mut lanes,
                &mut dot_acc,
            )
        };
        abs[k] = lanes.iter().sum();
        next_nn[k] = finish_rows::<P>(&dot_acc, next_er);
    }
    (abs, next_nn)
}

/// One output's weight pass over its P² rows: `(wk, acc, P, coeff, uv, er, next_uv, lanes,
/// dot_acc)`, each row ij ← P·row + Σ_r (uv_r[ij]·coeff_r)·er_r, then (with `ABS`) |row| into
/// `lanes`, row into `dot_acc[ij mod 4]` with weight `next_uv[ij]`, and (with `ACC`) row into
/// `acc`. Unsafe because the explicit-vector ones need their CPU features.
type Kernel<const P: usize> = unsafe fn(
    &mut [f64],
    &mut [f64],
    f64,
    &[f64; 4],
    &[&[f64]; 4],
    &[&[f64; P]; 4],
    &[f64],
    &mut [f64; P],
    &mut [[f64; P]; 4],
);

/// The widest weight pass this CPU runs for rows of P: AVX-512, AVX2/FMA or the portable one.
fn pick_kernel<const P: usize, const ACC: bool, const ABS: bool>() -> Kernel<P> {
    #[cfg(target_arch = "x86_64")]
    if let Some(kernel) = simd::kernel::<P, ACC, ABS>() {
        return kernel;
    }
    portable_slab::<P, ACC, ABS>
}

/// The portable [`Kernel`]: rows in groups of four (the last group may be shorter), each
/// group out of line.
#[allow(clippy::too_many_arguments)]
fn portable_slab<const P: usize, const ACC: bool, const ABS: bool>(
    wk: &mut [f64],
    acc: &mut [f64],
    big_p: f64,
    coeff: &[f64; 4],
    uv: &[&[f64]; 4],
    er: &[&[f64; P]; 4],
    next_uv: &[f64],
    lanes: &mut [f64; P],
    dot_acc: &mut [[f64; P]; 4],
) {
    let rows = P * P;
    let mut ij = 0;
    while ij < rows {
        let g = (rows - ij).min(4);
        let span = ij * P..(ij + g) * P;
        let c: [[f64; 4]; 4] = std::array::from_fn(|t| {
            std::array::from_fn(|r| if t < g { uv[r][ij + t] * coeff[r] } else { 0.0 })
        });
        let nuv: [f64; 4] = std::array::from_fn(|t| if t < g { next_uv[ij + t] } else { 0.0 });
        let acc_rows: &mut [f64] = if ACC { &mut acc[span.clone()] } else { &mut [] };
        update_group::<P, ACC, ABS>(&mut wk[span], acc_rows, big_p, &c, er, lanes, &nuv, dot_acc);
        ij += g;
    }
}

/// Up to four consecutive rows (a group starts at a row index divisible by 4): row ←
/// P·row + Σ_r c_r e_r (fused), (with `ABS`) |row| into the lanes, row t into `dot_acc[t]`
/// with weight `nuv[t]`, and (with `ACC`) row into `acc`. Out of line so the compiler
/// vectorises along the rows (contiguous) rather than across them.
#[allow(clippy::too_many_arguments)]
#[inline(never)]
fn update_group<const P: usize, const ACC: bool, const ABS: bool>(
    rows: &mut [f64],
    acc: &mut [f64],
    big_p: f64,
    c: &[[f64; 4]; 4],
    er: &[&[f64; P]; 4],
    lanes: &mut [f64; P],
    nuv: &[f64; 4],
    dot_acc: &mut [[f64; P]; 4],
) {
    for (t, row) in rows.chunks_exact_mut(P).enumerate() {
        let row: &mut [f64; P] = row.try_into().expect("rows of P");
        let c = &c[t];
        for l in 0..P {
            let v = c[3].mul_add(
                er[3][l],
                c[2].mul_add(
                    er[2][l],
                    c[1].mul_add(er[1][l], c[0].mul_add(er[0][l], big_p * row[l])),
                ),
            );
            row[l] = v;
            if ABS {
                lanes[l] += v.abs();
            }
        }
        accumulate_row::<P>(&mut dot_acc[t], nuv[t], row);
        if ACC {
            let a: &mut [f64; P] = (&mut acc[t * P..(t + 1) * P]).try_into().expect("P");
            for l in 0..P {
                a[l] += row[l];
            }
        }
    }
}

/// [`update_rows`] for a row length `p` that has no compiled kernels ([`with_row_len`]): the
/// portable pass with `p` at run time, the same fused operations in the same order, so the
/// same bits.
#[inline(never)]
#[allow(clippy::too_many_arguments)]
fn update_rows_dyn(
    p: usize,
    w: &mut [f64],
    big_p: f64,
    big_q: &[Vec3; 4],
    acts: &[Activation; 4],
    next: &Activation,
    extras: PassExtras<'_>,
    reverse: bool,
) -> (Vec3, Vec3) {
    let args = (p, big_p, big_q, acts, next, reverse);
    match (extras.accumulate, extras.abs_sum) {
        (Some(acc), true) => update_all_dyn::<true, true>(w, acc, args),
        (Some(acc), false) => update_all_dyn::<true, false>(w, acc, args),
        (None, true) => update_all_dyn::<false, true>(w, &mut [], args),
        (None, false) => update_all_dyn::<false, false>(w, &mut [], args),
    }
}

/// [`update_all`] with the row length at run time.
#[inline(always)]
fn update_all_dyn<const ACC: bool, const ABS: bool>(
    w: &mut [f64],
    acc: &mut [f64],
    (p, big_p, big_q, acts, next, reverse): (
        usize,
        f64,
        &[Vec3; 4],
        &[Activation; 4],
        &Activation,
        bool,
    ),
) -> (Vec3, Vec3) {
    let uv: [&[f64]; 4] = std::array::from_fn(|r| acts[r].row_factors());
    let er: [&[f64]; 4] = std::array::from_fn(|r| &acts[r].factors()[2][..p]);
    let next_uv = next.row_factors();
    let next_er = &next.factors()[2];
    let rows = p * p;
    let (mut abs, mut next_nn) = (Vec3::zeros(), Vec3::zeros());
    for i in 0..3 {
        let k = if reverse { 2 - i } else { i };
        let coeff: [f64; 4] = std::array::from_fn(|r| big_q[r][k]);
        let mut lanes = [0.0f64; MAX_POINTS_PER_AXIS];
        let mut dot_acc = [[0.0f64; MAX_POINTS_PER_AXIS]; 4];
        let wk = &mut w[k * rows * p..(k + 1) * rows * p];
        let acc_k: &mut [f64] = if ACC {
            &mut acc[k * rows * p..(k + 1) * rows * p]
        } else {
            &mut []
        };
        let mut ij = 0;
        while ij < rows {
            let g = (rows - ij).min(4);
            let span = ij * p..(ij + g) * p;
            let c: [[f64; 4]; 4] = std::array::from_fn(|t| {
                std::array::from_fn(|r| if t < g { uv[r][ij + t] * coeff[r] } else { 0.0 })
            });
            let nuv: [f64; 4] = std::array::from_fn(|t| if t < g { next_uv[ij + t] } else { 0.0 });
            let acc_rows: &mut [f64] = if ACC {
                &mut acc_k[span.clone()]
            } else {
                &mut []
            };
            update_group_dyn::<ACC, ABS>(
                p,
                &mut wk[span],
                acc_rows,
                big_p,
                &c,
                &er,
                &mut lanes[..p],
                &nuv,
                &mut dot_acc,
            );
            ij += g;
        }
        abs[k] = lanes[..p].iter().sum();
        next_nn[k] = finish_rows_dyn(&dot_acc, p, next_er);
    }
    (abs, next_nn)
}

/// [`update_group`] for rows of `p`.
#[allow(clippy::too_many_arguments)]
#[inline(never)]
fn update_group_dyn<const ACC: bool, const ABS: bool>(
    p: usize,
    rows: &mut [f64],
    acc: &mut [f64],
    big_p: f64,
    c: &[[f64; 4]; 4],
    er: &[&[f64]; 4],
    lanes: &mut [f64],
    nuv: &[f64; 4],
    dot_acc: &mut [[f64; MAX_POINTS_PER_AXIS]; 4],
) {
    for (t, row) in rows.chunks_exact_mut(p).enumerate() {
        let c = &c[t];
        for l in 0..p {
            let v = c[3].mul_add(
                er[3][l],
                c[2].mul_add(
                    er[2][l],
                    c[1].mul_add(er[1][l], c[0].mul_add(er[0][l], big_p * row[l])),
                ),
            );
            row[l] = v;
            if ABS {
                lanes[l] += v.abs();
            }
        }
        accumulate_row_dyn(&mut dot_acc[t][..p], nuv[t], row);
        if ACC {
            for (a, x) in acc[t * p..(t + 1) * p].iter_mut().zip(row.iter()) {
                *a += x;
            }
        }
    }
}

/// The weight pass in explicit AVX2/FMA vectors: exactly the arithmetic of
/// [`update_group`] (the same fused operations in the same order per lane), so it gives the
/// same bits; it only keeps the per-lane sums in registers, which the compiler's own
/// vectorisation of the scalar code does not.
#[cfg(target_arch = "x86_64")]
mod simd {
    use std::arch::x86_64::*;

    use super::Kernel;

    /// Whether this CPU can run [`update_slab`] (checked once, then cached by std).
    pub fn available() -> bool {
        is_x86_feature_detected!("avx2") && is_x86_feature_detected!("fma")
    }

    /// The widest explicit-vector weight pass this CPU runs for rows of P, if any.
    pub fn kernel<const P: usize, const ACC: bool, const ABS: bool>() -> Option<Kernel<P>> {
        if P.is_multiple_of(8) && available512() {
            Some(update_slab512::<P, ACC, ABS>)
        } else if P.is_multiple_of(4) && available() {
            Some(update_slab::<P, ACC, ABS>)
        } else {
            None
        }
    }

    /// One output's weights `wk` (P² rows of P, P a multiple of 4): each row ij ←
    /// P·row + Σ_r (uv_r[ij]·coeff_r)·er_r, then (with `ABS`) |row| into `lanes`, row into
    /// `dot_acc[ij mod 4]` with weight `next_uv[ij]`, and (with `ACC`) row into `acc`.
    ///
    /// # Safety
    /// The CPU must support AVX2 and FMA ([`available`]).
    #[allow(clippy::too_many_arguments)]
    #[target_feature(enable = "avx2,fma")]
    pub unsafe fn update_slab<const P: usize, const ACC: bool, const ABS: bool>(
        wk: &mut [f64],
        acc: &mut [f64],
        big_p: f64,
        coeff: &[f64; 4],
        uv: &[&[f64]; 4],
        er: &[&[f64; P]; 4],
        next_uv: &[f64],
        lanes: &mut [f64; P],
        dot_acc: &mut [[f64; P]; 4],
    ) {
        const MAX_VECTORS: usize = super::super::rbf::MAX_POINTS_PER_AXIS / 4;
        let q = P / 4;
        let rows = P * P;
        assert!(P.is_multiple_of(4) && wk.len() == rows * P && (!ACC || acc.len() == rows * P));
        assert!(uv.iter().all(|u| u.len() >= rows) && next_uv.len() >= rows);
        let pv = _mm256_set1_pd(big_p);
        let sign = _mm256_set1_pd(-0.0);
        let mut absv = [_mm256_setzero_pd(); MAX_VECTORS];
        // Four separately named accumulator sets, so that they stay in registers.
        let mut d = [[_mm256_setzero_pd(); MAX_VECTORS]; 4];
        let [d0, d1, d2, d3] = &mut d;
        let wp = wk.as_mut_ptr();
        let ap = acc.as_mut_ptr();
        // One row: the update, |row| into absv, row into dg with weight next_uv[ij].
        #[inline(always)]
        unsafe fn row<const P: usize, const ACC: bool, const ABS: bool>(
            ij: usize,
            wp: *mut f64,
            ap: *mut f64,
            pv: __m256d,
            sign: __m256d,
            c: [__m256d; 4],
            nv: __m256d,
            er: &[&[f64; P]; 4],
            absv: &mut [__m256d; MAX_VECTORS],
            dg: &mut [__m256d; MAX_VECTORS],
        ) {
            for t in 0..P / 4 {
                // SAFETY (caller): ij·P + 4t + 3 < the length of wk (and of acc with ACC);
                // 4t + 3 < P = er[r].len(); unaligned loads and stores are allowed.
                unsafe {
                    let at = ij * P + 4 * t;
                    let x = _mm256_loadu_pd(wp.add(at));
                    let mut v = _mm256_mul_pd(pv, x);
                    for (r, cr) in c.iter().enumerate() {
                        v = _mm256_fmadd_pd(*cr, _mm256_loadu_pd(er[r].as_ptr().add(4 * t)), v);
                    }
                    _mm256_storeu_pd(wp.add(at), v);
                    if ABS {
                        absv[t] = _mm256_add_pd(absv[t], _mm256_andnot_pd(sign, v));
                    }
                    dg[t] = _mm256_fmadd_pd(nv, v, dg[t]);
                    if ACC {
                        let a = _mm256_loadu_pd(ap.add(at));
                        _mm256_storeu_pd(ap.add(at), _mm256_add_pd(a, v));
                    }
                }
            }
        }
        let coeffs = |ij: usize| -> [__m256d; 4] {
            std::array::from_fn(|r| _mm256_set1_pd(uv[r][ij] * coeff[r]))
        };
        // The four rows of a quad are spelled out (not a loop or a closure): that is what
        // keeps each row's accumulators d0..d3 and absv in registers.
        for quad in 0..rows / 4 {
            let ij = 4 * quad;
            // SAFETY: ij + 3 < rows, so every row touched lies inside wk (asserted above).
            unsafe {
                let n0 = _mm256_set1_pd(next_uv[ij]);
                row::<P, ACC, ABS>(ij, wp, ap, pv, sign, coeffs(ij), n0, er, &mut absv, d0);
                let n1 = _mm256_set1_pd(next_uv[ij + 1]);
                row::<P, ACC, ABS>(
                    ij + 1,
                    wp,
                    ap,
                    pv,
                    sign,
                    coeffs(ij + 1),
                    n1,
                    er,
                    &mut absv,
                    d1,
                );
                let n2 = _mm256_set1_pd(next_uv[ij + 2]);
                row::<P, ACC, ABS>(
                    ij + 2,
                    wp,
                    ap,
                    pv,
                    sign,
                    coeffs(ij + 2),
                    n2,
                    er,
                    &mut absv,
                    d2,
                );
                let n3 = _mm256_set1_pd(next_uv[ij + 3]);
                row::<P, ACC, ABS>(
                    ij + 3,
                    wp,
                    ap,
                    pv,
                    sign,
                    coeffs(ij + 3),
                    n3,
                    er,
                    &mut absv,
                    d3,
                );
            }
        }
        for t in 0..q {
            // SAFETY: 4t + 3 < P, the length of `lanes` and of each `dot_acc[g]`.
            unsafe {
                _mm256_storeu_pd(lanes.as_mut_ptr().add(4 * t), absv[t]);
                for (g, dg) in [&*d0, &*d1, &*d2, &*d3].into_iter().enumerate() {
                    _mm256_storeu_pd(dot_acc[g].as_mut_ptr().add(4 * t), dg[t]);
                }
            }
        }
    }

    /// Whether this CPU can run [`update_slab512`].
    pub fn available512() -> bool {
        is_x86_feature_detected!("avx512f")
    }

    /// [`update_slab`] with 512-bit vectors, for P a multiple of 8: the same operations on
    /// the same elements in the same order (lane l of the sums is still element l of a
    /// row), so the same bits, with the four stage factor vectors held in registers (AVX-512
    /// has 32 of them, AVX2 16, too few for the accumulators and the factors). The rows'
    /// coefficients uv_r[ij]·coeff_r are formed a block at a time in vectors and broadcast
    /// from memory (a load, not a shuffle competing with the FMAs). Up to 16 points per row
    /// the four rows of a quad are spelled out so that each keeps its own next-dot
    /// accumulators in registers; longer rows keep those in L1 (at 24³ the register version
    /// spills and is ≈ 20 % slower).
    ///
    /// # Safety
    /// The CPU must support AVX-512F ([`available512`]).
    #[allow(clippy::too_many_arguments)]
    #[target_feature(enable = "avx512f")]
    pub unsafe fn update_slab512<const P: usize, const ACC: bool, const ABS: bool>(
        wk: &mut [f64],
        acc: &mut [f64],
        big_p: f64,
        coeff: &[f64; 4],
        uv: &[&[f64]; 4],
        er: &[&[f64; P]; 4],
        next_uv: &[f64],
        lanes: &mut [f64; P],
        dot_acc: &mut [[f64; P]; 4],
    ) {
        const MAX_VECTORS: usize = super::super::rbf::MAX_POINTS_PER_AXIS / 8;
        /// Rows per coefficient block (P² is a multiple of 64 when P is of 8).
        const BLOCK: usize = 16;
        let q = P / 8;
        let rows = P * P;
        assert!(P.is_multiple_of(8) && wk.len() == rows * P && (!ACC || acc.len() == rows * P));
        assert!(uv.iter().all(|u| u.len() >= rows) && next_uv.len() >= rows);
        let pv = _mm512_set1_pd(big_p);
        let mut absv = [_mm512_setzero_pd(); MAX_VECTORS];
        let mut d = [[_mm512_setzero_pd(); MAX_VECTORS]; 4];
        // (Plain loops and a nested fn, no closures: a closure would not inherit this
        // function's target features, and its intrinsics would not be inlined.)
        let mut e = [[_mm512_setzero_pd(); MAX_VECTORS]; 4];
        for (e_r, er_r) in e.iter_mut().zip(er) {
            for (v, x8) in e_r.iter_mut().zip(er_r.chunks_exact(8)) {
                // SAFETY: x8 holds 8 values.
                *v = unsafe { _mm512_loadu_pd(x8.as_ptr()) };
            }
        }
        /// Row ij: the update with coefficients `c` (one per stage), |row| into `absv`
        /// (with ABS), row into `dg` with weight `nv`, row into `acc` (with ACC).
        #[inline(always)]
        #[allow(clippy::too_many_arguments)]
        unsafe fn row<const P: usize, const ACC: bool, const ABS: bool>(
            ij: usize,
            wk: &mut [f64],
            acc: &mut [f64],
            pv: __m512d,
            c: [&f64; 4],
            nv: &f64,
            e: &[[__m512d; MAX_VECTORS]; 4],
            absv: &mut [__m512d; MAX_VECTORS],
            dg: &mut [__m512d; MAX_VECTORS],
        ) {
            // SAFETY (caller): the CPU supports AVX-512F.
            unsafe {
                let c = c.map(|c| _mm512_set1_pd(*c));
                let nv = _mm512_set1_pd(*nv);
                // Checked slices, not pointer offsets: the offsets' debug-build UB checks
                // would cost more than the arithmetic.
                let row = &mut wk[ij * P..(ij + 1) * P];
                for (t, x8) in row.chunks_exact_mut(8).enumerate() {
                    let x = _mm512_loadu_pd(x8.as_ptr());
                    let mut v = _mm512_mul_pd(pv, x);
                    for (cr, er_r) in c.iter().zip(e) {
                        v = _mm512_fmadd_pd(*cr, er_r[t], v);
                    }
                    _mm512_storeu_pd(x8.as_mut_ptr(), v);
                    if ABS {
                        absv[t] = _mm512_add_pd(absv[t], _mm512_abs_pd(v));
                    }
                    dg[t] = _mm512_fmadd_pd(nv, v, dg[t]);
                    if ACC {
                        let a8 = &mut acc[ij * P + 8 * t..ij * P + 8 * t + 8];
                        let a = _mm512_loadu_pd(a8.as_ptr());
                        _mm512_storeu_pd(a8.as_mut_ptr(), _mm512_add_pd(a, v));
                    }
                }
            }
        }
        let mut cbuf = [[0.0f64; BLOCK]; 4];
        for b0 in (0..rows).step_by(BLOCK) {
            for (cb, (u, k)) in cbuf.iter_mut().zip(uv.iter().zip(coeff)) {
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
                // Four rows' accumulators (4·P/8 vectors) fit in registers with the factors:
                // the rows of a quad spelled out, each with its own named set.
                let [d0, d1, d2, d3] = &mut d;
                for t in (0..BLOCK).step_by(4) {
                    let ij = b0 + t;
                    let n = &next_uv[ij..ij + 4];
                    // SAFETY: this function's caller guarantees AVX-512F.
                    unsafe {
                        row::<P, ACC, ABS>(ij, wk, acc, pv, c(t), &n[0], &e, &mut absv, d0);
                        row::<P, ACC, ABS>(ij + 1, wk, acc, pv, c(t + 1), &n[1], &e, &mut absv, d1);
                        row::<P, ACC, ABS>(ij + 2, wk, acc, pv, c(t + 2), &n[2], &e, &mut absv, d2);
                        row::<P, ACC, ABS>(ij + 3, wk, acc, pv, c(t + 3), &n[3], &e, &mut absv, d3);
                    }
                }
            } else {
                // Longer rows: too many accumulators for the registers; they stay in L1
                // (indexed by row), the factors in registers.
                for t in 0..BLOCK {
                    let ij = b0 + t;
                    // SAFETY: this function's caller guarantees AVX-512F.
                    unsafe {
                        row::<P, ACC, ABS>(
                            ij,
                            wk,
                            acc,
                            pv,
                            c(t),
                            &next_uv[ij],
                            &e,
                            &mut absv,
                            &mut d[ij % 4],
                        )
                    };
                }
            }
        }
        for t in 0..q {
            // SAFETY: 8t + 7 < P, the length of `lanes` and of each `dot_acc[g]`.
            unsafe {
                _mm512_storeu_pd(lanes.as_mut_ptr().add(8 * t), absv[t]);
                for (g, dg) in d.iter().enumerate() {
                    _mm512_storeu_pd(dot_acc[g].as_mut_ptr().add(8 * t), dg[t]);
                }
            }
        }
    }
}

/// The same RK4 substep in its plain form: each stage's Ŵ and S(Z) materialised densely.
/// The reference for tests and benchmarks (it allocates; the simulator never calls it).
pub fn reference_substep(
    d: &Dynamics,
    x: &mut Small,
    w: &mut [f64],
    coupling: SubstepCoupling<'_>,
    h: f64,
    at: Moment,
) -> Stage {
    let noise = at.noise.as_ref();
    let n = d.lattice.neurons();
    let learn = d.mode == Mode::Learn;
    let mut act = d.lattice.activation();
    let mut s_dense = vec![0.0; n];
    let x0 = *x;
    let w0 = w.to_vec();
    let (mut xs, mut ws) = (x0, w0.clone());
    let mut sum_x = Small {
        eta: Vec3::zeros(),
        nu: Vec3::zeros(),
        est: Estimate::zero(),
    };
    let mut sum_w = vec![0.0; 3 * n];
    let mut kw = vec![0.0; 3 * n];
    let mut first = None;
    for s in 0..4 {
        d.lattice.activate(&sensed_nu(&xs.nu, noise), &mut act);
        act.fill_dense(&mut s_dense);
        let nn = Vec3::from_fn(|k, _| {
            ws[k * n..(k + 1) * n]
                .iter()
                .zip(&s_dense)
                .map(|(a, b)| a * b)
                .sum()
        });
        let t = at.t + STAGE_TIME[s] * h;
        let stage = stage_rhs(d, &xs, coupling[STAGE_COUPLING[s]], nn, t, noise, None);
        sum_x = sum_x.add_scaled(&stage.deriv, B[s]);
        if learn {
            controller::weight_rate(&d.gains, &s_dense, &stage.backstep.z2, &ws, &mut kw);
            for (acc, k) in sum_w.iter_mut().zip(&kw) {
                *acc += B[s] * k;
            }
        }
        if s < 3 {
            xs = x0.add_scaled(&stage.deriv, A[s] * h);
            if learn {
                for ((wsi, w0i), k) in ws.iter_mut().zip(&w0).zip(&kw) {
                    *wsi = w0i + A[s] * h * k;
                }
            }
        }
        if s == 0 {
            first = Some(stage);
        }
    }
    *x = x0.add_scaled(&sum_x, h / 6.0);
    if learn {
        for ((wi, w0i), k) in w.iter_mut().zip(&w0).zip(&sum_w) {
            *wi = w0i + h / 6.0 * k;
        }
    }
    first.expect("four stages ran")
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::rbf::LatticeSpec;

    /// The explicit-vector weight pass and the portable one give the same bits.
    #[test]
    #[cfg(target_arch = "x86_64")]
    fn simd_weight_pass_is_bit_identical_to_the_portable_one() {
        // Every machine of the project's kind has AVX2/FMA; on one without, this fails loudly
        // rather than passing without comparing anything.
        assert!(
            simd::available(),
            "this CPU lacks AVX2/FMA: the explicit pass is untested here"
        );
        fn check<const P: usize>() {
            let lattice = Lattice::new(LatticeSpec {
                points_per_axis: P as u32,
                lower: [-100.0; 3],
                upper: [100.0; 3],
                width: 60.0,
            });
            let rows = P * P;
            let mut acts: [Activation; 4] = std::array::from_fn(|_| lattice.activation());
            for (r, a) in acts.iter_mut().enumerate() {
                lattice.activate(&Vec3::new(10.0 * r as f64 - 7.0, 3.0, 0.5 * r as f64), a);
            }
            let mut next = lattice.activation();
            lattice.activate(&Vec3::new(1.0, -2.0, 0.3), &mut next);
            let uv: [&[f64]; 4] = std::array::from_fn(|r| acts[r].row_factors());
            let er: [&[f64; P]; 4] =
                std::array::from_fn(|r| acts[r].factors()[2][..P].try_into().unwrap());
            let coeff = [0.3, -1.7, 2.9, -0.05];
            let w0: Vec<f64> = (0..rows * P).map(|i| (i as f64 * 0.77).sin()).collect();
            let acc0: Vec<f64> = (0..rows * P).map(|i| (i as f64 * 0.31).cos()).collect();
            let bits = |v: &[f64]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
            // (weights, window sum, |W| lanes, next dot) after one pass of `kernel`.
            let run = |kernel: Kernel<P>| {
                let (mut w, mut acc) = (w0.clone(), acc0.clone());
                let (mut lanes, mut dot) = ([0.0f64; P], [[0.0f64; P]; 4]);
                // SAFETY: the CPU features were checked before any kernel is passed in.
                unsafe {
                    kernel(
                        &mut w,
                        &mut acc,
                        0.999,
                        &coeff,
                        &uv,
                        &er,
                        next.row_factors(),
                        &mut lanes,
                        &mut dot,
                    )
                };
                (bits(&w), bits(&acc), bits(&lanes), bits(dot.as_flattened()))
            };
            let want = run(portable_slab::<P, true, true>);
            let mut kernels: Vec<(&str, Kernel<P>)> = vec![
                ("avx2", simd::update_slab::<P, true, true>),
                ("avx2 without |W|", simd::update_slab::<P, true, false>),
                ("portable without |W|", portable_slab::<P, true, false>),
            ];
            if P.is_multiple_of(8) && simd::available512() {
                kernels.push(("avx512", simd::update_slab512::<P, true, true>));
                kernels.push(("avx512 without |W|", simd::update_slab512::<P, true, false>));
            } else if P.is_multiple_of(8) {
                // Some machines of this kind are AMD EPYCs without AVX-512. The run-time
                // dispatch never picks the AVX-512 pass there, so no result on such a machine
                // depends on it; it is compared where the CPU has it.
                eprintln!(
                    "NOT COMPARED: P = {P}: this CPU lacks AVX-512F, so the AVX-512 weight pass \
                     (never used on this CPU) is not checked here; the AVX2/FMA and portable \
                     passes are"
                );
            }
            for (name, kernel) in kernels {
                let got = run(kernel);
                assert_eq!(got.0, want.0, "P = {P}, {name}: weights");
                assert_eq!(got.1, want.1, "P = {P}, {name}: window sum");
                assert_eq!(got.3, want.3, "P = {P}, {name}: next dot");
                if name.ends_with("without |W|") {
                    assert!(
                        got.2.iter().all(|&b| b == 0),
                        "P = {P}, {name}: lanes untouched"
                    );
                } else {
                    assert_eq!(got.2, want.2, "P = {P}, {name}: |W| lanes");
                }
            }
            // Without the window sum: the same weights and next dot, the sum untouched.
            let got = run(simd::update_slab::<P, false, true>);
            assert_eq!(
                (&got.0, &got.2, &got.3),
                (&want.0, &want.2, &want.3),
                "P = {P}: no ACC"
            );
            assert_eq!(got.1, bits(&acc0), "P = {P}: no ACC leaves the sum alone");
        }
        check::<4>();
        check::<8>();
        check::<16>();
        check::<24>();
    }

    /// The weight pass with the row length at run time (row lengths without compiled
    /// kernels) gives the bits of the compiled pass, for every combination of extras.
    #[test]
    fn the_run_time_row_length_pass_is_bit_identical_to_the_compiled_one() {
        fn check<const P: usize>() {
            let lattice = Lattice::new(LatticeSpec {
                points_per_axis: P as u32,
                lower: [-100.0; 3],
                upper: [100.0; 3],
                width: 60.0,
            });
            let n = 3 * P * P * P;
            let mut acts: [Activation; 4] = std::array::from_fn(|_| lattice.activation());
            for (r, a) in acts.iter_mut().enumerate() {
                lattice.activate(&Vec3::new(9.0 * r as f64 - 5.0, 2.5, 0.4 * r as f64), a);
            }
            let mut next = lattice.activation();
            lattice.activate(&Vec3::new(1.5, -2.0, 0.25), &mut next);
            let big_q: [Vec3; 4] = std::array::from_fn(|r| {
                Vec3::new(0.3 - r as f64, 1.1 * r as f64, -0.7 + 0.2 * r as f64)
            });
            let w0: Vec<f64> = (0..n).map(|i| (i as f64 * 0.37).sin()).collect();
            let acc0: Vec<f64> = (0..n).map(|i| (i as f64 * 0.11).cos()).collect();
            let bits = |v: &[f64]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
            for (with_acc, abs_sum) in [(true, true), (true, false), (false, true), (false, false)]
            {
                for reverse in [false, true] {
                    let run = |dynamic: bool| {
                        let (mut w, mut acc) = (w0.clone(), acc0.clone());
                        let extras = PassExtras {
                            accumulate: with_acc.then_some(&mut acc[..]),
                            abs_sum,
                        };
                        let (abs, nn) = if dynamic {
                            update_rows_dyn(P, &mut w, 0.999, &big_q, &acts, &next, extras, reverse)
                        } else {
                            update_rows::<P>(&mut w, 0.999, &big_q, &acts, &next, extras, reverse)
                        };
                        (
                            bits(&w),
                            bits(&acc),
                            bits(abs.as_slice()),
                            bits(nn.as_slice()),
                        )
                    };
                    assert_eq!(
                        run(true),
                        run(false),
                        "P = {P}, acc {with_acc}, abs {abs_sum}, reverse {reverse}"
                    );
                }
            }
        }
        check::<3>();
        check::<5>();
        check::<8>();
        check::<16>();
        check::<24>();
    }
}
