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
use crate::model::controller::{self, Backstep, Gains, Law, Mode, Observation};
use crate::model::kernels::{self, Pass, PassFactors};
use crate::model::observer::{self, Coupling, Estimate, ObserverGains};
use crate::model::plant::Plant;
use crate::model::rbf::{Activation, Lattice};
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

/// η and ν as the sensors give them: what every law of layer 2 sees.
pub fn sensed(x: &Small, noise: Option<&Noise>) -> (Vec3, Vec3) {
    match noise {
        None => (x.eta, x.nu),
        Some(n) => (x.eta + n.eta, x.nu + n.nu),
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
    let (est_dot, obs) = observe(d, x, coupling, t, noise);
    let b = controller::backstep(&d.gains, &obs.eta, &obs.nu, &obs.eta_ref, &obs.eta_ref_dot);
    let tau = match external {
        None => controller::torque(&d.gains, obs.eta.z, &b, &nn),
        Some(Drive::Replace(t)) => *t,
        Some(Drive::Add(r)) => controller::torque(&d.gains, obs.eta.z, &b, &nn) + r,
    };
    finish_stage(d, x, est_dot, obs.eta_ref, b, tau, nn, t)
}

/// The observer's derivative and what layer 2 sees at this stage: the sensed η, ν and the
/// layer-1 reference η̂_d = η̂ + dᵢ* with its derivative.
fn observe(
    d: &Dynamics,
    x: &Small,
    coupling: &Coupling,
    t: f64,
    noise: Option<&Noise>,
) -> (Estimate, Observation) {
    let est_dot = observer::derivative(&d.observer, &x.est, coupling);
    let eta_hat = x.est.chi.fixed_rows::<3>(0).into_owned();
    let eta_ref = eta_hat + d.offset;
    let eta_ref_dot = est_dot.chi.fixed_rows::<3>(0).into_owned();
    let eta_ref_ddot = est_dot.chi.fixed_rows::<3>(3).into_owned();
    let (eta, nu) = sensed(x, noise);
    let obs = Observation {
        t_s: t,
        eta,
        nu,
        eta_ref,
        eta_ref_dot,
        eta_ref_ddot,
        chi_hat: x.est.chi,
        a_hat: x.est.a,
    };
    (est_dot, obs)
}

/// The stage of a commanded `tau`: the plant's derivative under the thrusters' limits.
#[allow(clippy::too_many_arguments)]
fn finish_stage(
    d: &Dynamics,
    x: &Small,
    est_dot: Estimate,
    eta_ref: Vec3,
    backstep: Backstep,
    tau: Vec3,
    nn: Vec3,
    t: f64,
) -> Stage {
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
        backstep,
        tau,
        nn,
    }
}

/// The right-hand side of a [`Law`]'s stage: τ from the law (or from outside, [`Drive`]),
/// the derivative of its state into `state_dot` (zero while a `Replace` drive stands in for
/// it: the law neither acts nor integrates), and what the telemetry reports: z₁ = η − η̂_d,
/// α = ν_d (the body-frame reference velocity, [`controller::BodyErrors`]), z₂ = ν − ν_d, and
/// no network output.
#[allow(clippy::too_many_arguments)]
pub fn law_stage_rhs(
    d: &Dynamics,
    law: &dyn Law,
    x: &Small,
    state: &[f64],
    state_dot: &mut [f64],
    coupling: &Coupling,
    t: f64,
    noise: Option<&Noise>,
    external: Option<&Drive>,
) -> Stage {
    let (est_dot, obs) = observe(d, x, coupling, t, noise);
    let tau = match external {
        Some(Drive::Replace(t)) => {
            state_dot.fill(0.0);
            *t
        }
        Some(Drive::Add(r)) => law.torque(&obs, state, state_dot) + r,
        None => law.torque(&obs, state, state_dot),
    };
    let errors = controller::BodyErrors::of(&obs);
    let backstep = Backstep {
        z1: obs.eta - obs.eta_ref,
        alpha: errors.nu_ref,
        z2: errors.e_dot,
    };
    finish_stage(d, x, est_dot, obs.eta_ref, backstep, tau, Vec3::zeros(), t)
}

/// A sampling [`Law`]'s act ([`Law::sample`]) before a substep: at time `t` from the state
/// `x`, with the substep's first coupling and the step's sensor `noise`.
pub fn law_sample(
    d: &Dynamics,
    law: &dyn Law,
    x: &Small,
    state: &mut [f64],
    coupling: &Coupling,
    t: f64,
    noise: Option<&Noise>,
) {
    let (_, obs) = observe(d, x, coupling, t, noise);
    law.sample(&obs, state);
}

/// The buffers of a [`Law`]'s state over one RK4 substep (allocated once per agent).
#[derive(Debug, Clone)]
pub struct LawScratch {
    x0: Vec<f64>,
    xs: Vec<f64>,
    k: Vec<f64>,
    sum: Vec<f64>,
}

impl LawScratch {
    /// Buffers for a state of `n` numbers.
    pub fn new(n: usize) -> Self {
        Self {
            x0: vec![0.0; n],
            xs: vec![0.0; n],
            k: vec![0.0; n],
            sum: vec![0.0; n],
        }
    }
}

/// One RK4 substep of length `h` from `at` of a vehicle under a [`Law`]: (η, ν, χ̂, Â) and the
/// law's `state` integrated together, the same stages as [`substep`] (couplings, times,
/// noise held). Returns the first stage.
#[allow(clippy::too_many_arguments)]
pub fn law_substep(
    d: &Dynamics,
    law: &dyn Law,
    x: &mut Small,
    state: &mut [f64],
    coupling: SubstepCoupling<'_>,
    h: f64,
    at: Moment,
    scratch: &mut LawScratch,
) -> Stage {
    let noise = at.noise.as_ref();
    let external = at.tau.as_ref();
    let x0 = *x;
    scratch.x0.copy_from_slice(state);
    scratch.xs.copy_from_slice(state);
    scratch.sum.fill(0.0);
    let mut xs = x0;
    let mut sum = Small {
        eta: Vec3::zeros(),
        nu: Vec3::zeros(),
        est: Estimate::zero(),
    };
    let mut first = None;
    for s in 0..4 {
        let t = at.t + STAGE_TIME[s] * h;
        let c = coupling[STAGE_COUPLING[s]];
        let stage = law_stage_rhs(
            d,
            law,
            &xs,
            &scratch.xs,
            &mut scratch.k,
            c,
            t,
            noise,
            external,
        );
        sum = sum.add_scaled(&stage.deriv, B[s]);
        for (acc, k) in scratch.sum.iter_mut().zip(&scratch.k) {
            *acc += B[s] * k;
        }
        if s < 3 {
            xs = x0.add_scaled(&stage.deriv, A[s] * h);
            for ((xi, x0i), k) in scratch.xs.iter_mut().zip(&scratch.x0).zip(&scratch.k) {
                *xi = x0i + A[s] * h * k;
            }
        }
        if s == 0 {
            first = Some(stage);
        }
    }
    *x = x0.add_scaled(&sum, h / 6.0);
    for ((xi, x0i), k) in state.iter_mut().zip(&scratch.x0).zip(&scratch.sum) {
        *xi = x0i + h / 6.0 * k;
    }
    law.project(state);
    first.expect("four stages ran")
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
    let factors = PassFactors {
        uv: std::array::from_fn(|r| scratch.acts[r].row_factors()),
        er: std::array::from_fn(|r| &scratch.acts[r].factors()[2][..]),
        next_uv: scratch.next.row_factors(),
        next_er: &scratch.next.factors()[2],
    };
    let pass = Pass {
        big_p,
        big_q,
        factors,
        reverse,
        abs_sum: extras.abs_sum,
    };
    let p = d.lattice.points_per_axis();
    let (abs, next_nn) = kernels::weight_pass(p, w, extras.accumulate, &pass);
    scratch.cached = Some((z, next_nn));
    (first, pass.abs_sum.then_some(abs))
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
