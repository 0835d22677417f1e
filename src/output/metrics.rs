//! Evaluation of a run: what `summary.json` reports per agent.
//!
//! * Tracking ([`TrackingStats`]): over the metrics window (default the last 20 % of the
//!   run), the planar distance ‖(x, y) − (x₀ + dₓ, y₀ + d_y)‖ to the *true* reference
//!   η₀(t) + dᵢ* (RMS and max, m) and the heading error |ψ − (ψ₀ + d_ψ)| (RMS, rad), at every
//!   step boundary in the window, the final state included.
//! * Observer: `observer_error_final` = maxₘ |χ̂ᵢ,ₘ − χ₀,ₘ| at the end of the run (∞-norm).
//! * Approximation ([`FunctionProbe`]): the true unknown function of eq. (nonlinearfunc),
//!   F = M α̇ + C(ν)ν + D(ν)ν + Δ, along the run's own trajectory, with α̇ by central
//!   differences of α over the step boundaries (one-sided at the ends). The controller never
//!   sees F. `approx_rel_rms[k]` = RMS(W̄ₖᵀS(Z) − fₖ) / RMS(fₖ) over the samples taken every
//!   `approx_sample_interval_s` in the metrics window, with W̄ the run's learned mean (learning)
//!   or the loaded one (recall). Theorem 4 says this is small for a converged learner.
//!
//! * Recovery ([`Recovery`]): after a restart (docs: [`crate::config::faults`]), per agent, the
//!   peak planar error to the true reference from the rejoin step until the next rejoin (or
//!   the end), and `recovery_s`, the simulated time from the rejoin until the error is back
//!   under `metrics.recovery_threshold_m` for good (within that span); 0 if it never left,
//!   `null` if it was still above at the end of the span.
//!
//! The tracking and observer errors need the leader, so they are computed where the leader
//! is known (the runner, later the supervisor); the probe needs the plant, so it lives beside
//! the agent that simulates it.

use serde::{Deserialize, Serialize};

use crate::config::faults::{Reason, RejoinObserver};
use crate::model::agent::StepReport;
use crate::model::plant::Plant;
use crate::model::rbf::Lattice;
use crate::{Vec3, Vec6};

/// Tracking statistics of one agent over the metrics window.
#[derive(Debug, Clone, PartialEq)]
pub struct TrackingStats {
    first: u64,
    last: u64,
    count: u64,
    sum_sq: f64,
    max: f64,
    sum_sq_heading: f64,
}

impl TrackingStats {
    /// Statistics over steps `first..=last`.
    pub fn new((first, last): (u64, u64)) -> Self {
        Self {
            first,
            last,
            count: 0,
            sum_sq: 0.0,
            max: 0.0,
            sum_sq_heading: 0.0,
        }
    }

    /// Adds the state η at step k against the leader's η₀(t_k) and the offset dᵢ*.
    pub fn add(&mut self, k: u64, eta: &Vec3, leader_eta: &Vec3, offset: &Vec3) {
        if !(self.first..=self.last).contains(&k) {
            return;
        }
        let e = eta - (leader_eta + offset);
        let planar_sq = e.x * e.x + e.y * e.y;
        self.count += 1;
        self.sum_sq += planar_sq;
        self.max = self.max.max(planar_sq.sqrt());
        self.sum_sq_heading += e.z * e.z;
    }

    /// (RMS planar error m, max planar error m, RMS heading error rad); NaN if empty.
    pub fn result(&self) -> (f64, f64, f64) {
        if self.count == 0 {
            return (f64::NAN, f64::NAN, f64::NAN);
        }
        let n = self.count as f64;
        (
            (self.sum_sq / n).sqrt(),
            self.max,
            (self.sum_sq_heading / n).sqrt(),
        )
    }
}

/// max over components of |χ̂ − χ₀|.
pub fn observer_error(chi_hat: &Vec6, chi0: &Vec6) -> f64 {
    (chi_hat - chi0).amax()
}

/// The planar distance of η to η₀ + d.
pub fn planar_error(eta: &Vec3, leader_eta: &Vec3, offset: &Vec3) -> f64 {
    let e = eta - (leader_eta + offset);
    libm::hypot(e.x, e.y)
}

/// A step report with the true F at its time.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Evaluated {
    /// The report at t_k.
    pub report: StepReport,
    /// F(t_k).
    pub f: Vec3,
}

/// Evaluates F along an agent's reports (one step late: F at t_k needs α(t_{k+1})) and
/// keeps the samples of (Z, F) that the approximation error is taken over.
#[derive(Debug, Clone)]
pub struct FunctionProbe {
    plant: Plant,
    dt: f64,
    window: (u64, u64),
    every: u64,
    before: Option<Vec3>,
    pending: Option<StepReport>,
    samples: Vec<(Vec3, Vec3)>,
    /// A restart happened between `pending` and the next report.
    broken: bool,
}

impl FunctionProbe {
    /// A probe for `plant` with step `dt`, sampling every `every` steps within `window`.
    pub fn new(plant: Plant, dt: f64, window: (u64, u64), every: u64) -> Self {
        Self {
            plant,
            dt,
            window,
            every: every.max(1),
            before: None,
            pending: None,
            samples: Vec::new(),
            broken: false,
        }
    }

    /// Takes the report of step k; returns step k − 1 evaluated (`None` for the first).
    pub fn push(&mut self, report: StepReport) -> Option<Evaluated> {
        let broken = std::mem::take(&mut self.broken);
        let out = self.pending.take().map(|prev| {
            let alpha_dot = match (self.before, broken) {
                (Some(a), false) => (report.alpha - a) / (2.0 * self.dt),
                (Some(a), true) => (prev.alpha - a) / self.dt,
                (None, false) => (report.alpha - prev.alpha) / self.dt,
                (None, true) => Vec3::zeros(),
            };
            self.evaluate(prev, alpha_dot)
        });
        if let Some(ev) = &out {
            self.before = (!broken).then_some(ev.report.alpha);
        }
        self.pending = Some(report);
        out
    }

    /// The agent restarted before its next report: α jumps there, so the pending report is
    /// evaluated with a backward difference and the next one starts afresh.
    pub fn restart(&mut self) {
        self.broken = true;
    }

    /// Evaluates the last report (backward difference) at the end of the run.
    pub fn finish(&mut self) -> Option<Evaluated> {
        let last = self.pending.take()?;
        let before = self.before?;
        Some(self.evaluate(last, (last.alpha - before) / self.dt))
    }

    fn evaluate(&mut self, report: StepReport, alpha_dot: Vec3) -> Evaluated {
        let f = self.plant.unknown_f(&report.nu, &alpha_dot);
        let k = report.step;
        if (self.window.0..=self.window.1).contains(&k)
            && (k - self.window.0).is_multiple_of(self.every)
        {
            self.samples.push((report.nu, f));
        }
        Evaluated { report, f }
    }

    /// Number of (Z, F) samples kept.
    pub fn samples(&self) -> usize {
        self.samples.len()
    }

    /// RMS(wₖᵀS(Z) − fₖ)/RMS(fₖ) over the samples, for weights `w` (output-major).
    pub fn approx_rel_rms(&self, lattice: &Lattice, w: &[f64]) -> [f64; 3] {
        let mut act = lattice.activation();
        let (mut err, mut norm) = ([0.0f64; 3], [0.0f64; 3]);
        for (z, f) in &self.samples {
            lattice.activate(z, &mut act);
            let y = act.dot3(w);
            for k in 0..3 {
                let e = y[k] - f[k];
                err[k] += e * e;
                norm[k] += f[k] * f[k];
            }
        }
        std::array::from_fn(|k| (err[k] / norm[k]).sqrt())
    }
}

/// One agent's line of `summary.json`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct AgentSummary {
    /// Agent id.
    pub id: u32,
    /// RMS planar distance to η₀ + dᵢ* over the metrics window, m.
    pub tracking_rms_m: f64,
    /// Max planar distance over the metrics window, m.
    pub tracking_max_m: f64,
    /// RMS of ψ − (ψ₀ + d_ψ) over the metrics window, rad.
    pub heading_rms_rad: f64,
    /// max |χ̂ᵢ − χ₀| at the end.
    pub observer_error_final: f64,
    /// RMS(W̄ₖᵀS − fₖ)/RMS(fₖ), k = 1..3.
    pub approx_rel_rms: [f64; 3],
    /// How often this agent was restarted.
    #[serde(default)]
    pub restarts: u32,
    /// Over this agent's own restarts, the longest time from rejoin until its tracking error
    /// was back under the recovery threshold, simulated s; `null` without restarts or if it
    /// did not recover before the next restart or the end (see `restarts`).
    #[serde(default)]
    pub recovery_s: Option<f64>,
    /// Over this agent's own restarts, the largest planar tracking error after a rejoin, m.
    #[serde(default)]
    pub peak_error_after_rejoin_m: Option<f64>,
    /// Mean over the steps of the age of its stalest in-neighbour estimate, s (`null`: some
    /// in-neighbour was never heard), over the steps where every in-neighbour of the epoch
    /// had been heard ([`crate::world::channel::Monitor`]).
    #[serde(default)]
    pub stalest_age_mean_s: Option<f64>,
    /// The largest such age, s.
    #[serde(default)]
    pub stalest_age_max_s: Option<f64>,
    /// Steps at which some in-neighbour of the epoch had not been heard yet.
    #[serde(default)]
    pub unheard_steps: u64,
    /// The first step boundary t_k from which on its planar distance to the true reference
    /// stays under `metrics.convergence_threshold_m` to the end, s (`null`: it is not under it
    /// at the end).
    #[serde(default)]
    pub convergence_s: Option<f64>,
    /// The largest |τ| the controller commanded over the run, per component (N, N, N·m).
    #[serde(default)]
    pub tau_peak: [f64; 3],
    /// IAE, the integral of the planar tracking error over the run, m·s ([`Kpis`]).
    #[serde(default)]
    pub iae_m_s: f64,
    /// ITAE, the integral of t times that error, m·s².
    #[serde(default)]
    pub itae_m_s2: f64,
    /// The control effort, the integral of ‖τ‖² over the run (N²·s, the yaw moment's
    /// (N·m)² counted alike).
    #[serde(default)]
    pub effort_n2_s: f64,
    /// The RMS of the planar tracking error from `convergence_s` to the end, m (`null`: it
    /// never settled, as `convergence_s`).
    #[serde(default)]
    pub settled_rms_m: Option<f64>,
    /// The RMS over the run of max |χ̂ᵢ − χ₀| (the observer's error along the way).
    #[serde(default)]
    pub observer_error_rms: f64,
    /// The `mpc` law's QP solve time, s: the median over the steps of each step's mean
    /// solve (`null` under a law that solves nothing). Wall clock, not simulation: it differs
    /// from run to run and machine to machine, and nothing else depends on it.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub solve_time_median_s: Option<f64>,
    /// The longest of those step means, s (`null` as `solve_time_median_s`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub solve_time_max_s: Option<f64>,
}

/// The integrals a comparison of controllers needs, for one agent over the whole run (issue
/// 34): the rectangle rule on the step boundaries t_k = k·h, k = 0..K−1, each step's value
/// held over it (telemetry.csv's rows at its default interval, so a reader recomputes them
/// from there), and the RMS of the tracking error over those boundaries since it last was at
/// or above the convergence threshold (from what [`Convergence`] times on; `None` when the
/// final boundary, t_K, is above it, as `convergence_s` is then `null`).
#[derive(Debug, Clone)]
pub struct Kpis {
    h: f64,
    /// Each step's mean solve time of a sampling law (`StepReport::law_s`), s.
    solve_s: Vec<f64>,
    threshold_m: f64,
    iae: f64,
    itae: f64,
    effort: f64,
    observer_sq: f64,
    steps: u64,
    settled_sq: f64,
    settled_n: u64,
    settled: bool,
}

impl Kpis {
    /// For steps of `h` s and the convergence threshold `threshold_m`.
    pub fn new(h: f64, threshold_m: f64) -> Self {
        Self {
            h,
            solve_s: Vec::new(),
            threshold_m,
            iae: 0.0,
            itae: 0.0,
            effort: 0.0,
            observer_sq: 0.0,
            steps: 0,
            settled_sq: 0.0,
            settled_n: 0,
            settled: true,
        }
    }

    /// Step k's values at t_k: the planar error, the commanded τ, the observer's error.
    pub fn add(&mut self, k: u64, error_m: f64, tau: &Vec3, observer_error: f64) {
        let t = k as f64 * self.h;
        self.iae += error_m * self.h;
        self.itae += t * error_m * self.h;
        self.effort += tau.norm_squared() * self.h;
        self.observer_sq += observer_error * observer_error;
        self.steps += 1;
        self.settle(error_m);
    }

    /// A step's mean solve time of a sampling law, s (the `mpc` law's QP).
    pub fn solve(&mut self, seconds: f64) {
        self.solve_s.push(seconds);
    }

    /// The median and the largest of the steps' solve times, s (`None`: nothing solved).
    pub fn solve_times(&self) -> Option<(f64, f64)> {
        let mut s = self.solve_s.clone();
        s.sort_by(f64::total_cmp);
        let n = s.len();
        let median = match n {
            0 => return None,
            _ if n % 2 == 1 => s[n / 2],
            _ => 0.5 * (s[n / 2 - 1] + s[n / 2]),
        };
        Some((median, s[n - 1]))
    }

    /// The final boundary's error: no step follows it, so it only decides whether the run
    /// ended settled.
    pub fn end(&mut self, error_m: f64) {
        if !(error_m < self.threshold_m) {
            self.settled = false;
        }
    }

    fn settle(&mut self, error_m: f64) {
        // NaN counts as above, as in Convergence.
        if error_m < self.threshold_m {
            self.settled_sq += error_m * error_m;
            self.settled_n += 1;
            self.settled = true;
        } else {
            self.settled_sq = 0.0;
            self.settled_n = 0;
            self.settled = false;
        }
    }

    /// IAE (m·s), ITAE (m·s²), effort (N²·s).
    pub fn integrals(&self) -> (f64, f64, f64) {
        (self.iae, self.itae, self.effort)
    }

    /// The settled RMS, m (`None`: not settled at the end).
    pub fn settled_rms_m(&self) -> Option<f64> {
        (self.settled && self.settled_n > 0)
            .then(|| (self.settled_sq / self.settled_n as f64).sqrt())
    }

    /// The observer error's RMS over the steps (NaN with no step).
    pub fn observer_rms(&self) -> f64 {
        (self.observer_sq / self.steps as f64).sqrt()
    }
}

/// The fleet's tracking error over the run, sampled for a figure of errors over time (the
/// benchmark's median and band over seeds, [`crate::sweep::benchmark`]): the mean over the
/// agents of the planar error at every `every`-th step boundary and at the last, t_K, with
/// `every` = ⌈K / [`ErrorSeries::POINTS`]⌉.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct ErrorSeries {
    /// The boundaries' times, s.
    pub t_s: Vec<f64>,
    /// The mean over the agents of the planar tracking error there, m.
    pub mean_m: Vec<f64>,
}

impl ErrorSeries {
    /// About how many points a run's series has (at most one more).
    pub const POINTS: u64 = 200;

    /// Every how many steps a run of `steps` steps samples.
    pub fn every(steps: u64) -> u64 {
        steps.div_ceil(Self::POINTS).max(1)
    }

    /// Adds the boundary at `t_s` with the agents' errors `errors_m`.
    pub fn push(&mut self, t_s: f64, errors_m: impl ExactSizeIterator<Item = f64>) {
        let n = errors_m.len().max(1) as f64;
        self.t_s.push(t_s);
        self.mean_m.push(errors_m.sum::<f64>() / n);
    }

    /// Whether it holds no point.
    pub fn is_empty(&self) -> bool {
        self.t_s.is_empty()
    }
}

/// When an agent's tracking error last was at or above a threshold: its convergence time
/// ([`AgentSummary::convergence_s`]).
#[derive(Debug, Clone, Copy)]
pub struct Convergence {
    threshold_m: f64,
    /// The last step whose error was ≥ the threshold (or NaN).
    last_above: Option<u64>,
    last_step: u64,
}

impl Convergence {
    /// For errors measured against `threshold_m`.
    pub fn new(threshold_m: f64) -> Self {
        Self {
            threshold_m,
            last_above: None,
            last_step: 0,
        }
    }

    /// The planar error at step k (steps in order).
    pub fn add(&mut self, k: u64, error_m: f64) {
        // NaN counts as above.
        if !(error_m < self.threshold_m) {
            self.last_above = Some(k);
        }
        self.last_step = k;
    }

    /// t of the first boundary after which every error was under the threshold; `None` if
    /// the last one was not.
    pub fn time_s(&self, dt: f64) -> Option<f64> {
        match self.last_above {
            None => Some(0.0),
            Some(k) if k == self.last_step => None,
            Some(k) => Some((k + 1) as f64 * dt),
        }
    }
}

/// One restart of `summary.json`'s `restarts`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RestartRecord {
    /// The agent.
    pub agent: u32,
    /// The step boundary k it rejoined at.
    pub step: u64,
    /// t_k, s.
    pub t_s: f64,
    /// `"scheduled"` (a `--kill`) or `"crashed"`.
    pub reason: Reason,
    /// Wall time from the kill (or the detected death) until the agent had rejoined, ms.
    pub downtime_wall_ms: f64,
    /// Processes started until one rejoined.
    pub attempts: u32,
    /// How its observer restarted.
    pub rejoin_observer: RejoinObserver,
    /// Every agent's error from this rejoin until the next one (or the end).
    pub effects: Vec<Effect>,
}

/// One agent's error after a rejoin.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Effect {
    /// The agent.
    pub agent: u32,
    /// The largest planar distance to the true reference, m.
    pub peak_error_m: f64,
    /// Simulated s until the error is back under the threshold for good; `null` if it was
    /// still above at the end of the span.
    pub recovery_s: Option<f64>,
}

/// The errors after each rejoin (see the module docs).
#[derive(Debug, Clone)]
pub struct Recovery {
    threshold_m: f64,
    dt: f64,
    rounds: Vec<Round>,
}

#[derive(Debug, Clone)]
struct Round {
    step: u64,
    restarts: Vec<RestartRecord>,
    peak: Vec<f64>,
    last_bad: Vec<Option<u64>>,
}

impl Recovery {
    /// A tracker with `threshold_m`, steps of `dt`.
    pub fn new(threshold_m: f64, dt: f64) -> Self {
        Self {
            threshold_m,
            dt,
            rounds: Vec::new(),
        }
    }

    /// Agents rejoined at step `k` (one round: `restarts`' `effects` are filled in at the
    /// end), for a run of `agents` agents.
    pub fn rejoined(&mut self, k: u64, agents: usize, restarts: Vec<RestartRecord>) {
        match self.rounds.last_mut() {
            Some(r) if r.step == k => r.restarts.extend(restarts),
            _ => self.rounds.push(Round {
                step: k,
                restarts,
                peak: vec![0.0; agents],
                last_bad: vec![None; agents],
            }),
        }
    }

    /// Agent index `idx`'s planar error at step k.
    pub fn add(&mut self, idx: usize, k: u64, error_m: f64) {
        if let Some(r) = self.rounds.last_mut() {
            r.peak[idx] = r.peak[idx].max(error_m);
            if !(error_m < self.threshold_m) {
                r.last_bad[idx] = Some(k);
            }
        }
    }

    /// Whether any agent restarted.
    pub fn any(&self) -> bool {
        !self.rounds.is_empty()
    }

    /// The restarts with their effects, for a run whose last recorded step is `k_end`;
    /// and per agent index what [`AgentSummary`] reports of them.
    pub fn finish(self, k_end: u64) -> (Vec<RestartRecord>, Vec<AgentRecovery>) {
        let agents = self.rounds.first().map_or(0, |r| r.peak.len());
        let mut per_agent: Vec<(u32, Option<f64>, Option<f64>, bool)> =
            vec![(0, None, None, true); agents];
        let mut all = Vec::new();
        for (i, r) in self.rounds.iter().enumerate() {
            let last = self.rounds.get(i + 1).map_or(k_end, |n| n.step - 1);
            let effects: Vec<Effect> = (0..agents)
                .map(|idx| Effect {
                    agent: idx as u32 + 1,
                    peak_error_m: r.peak[idx],
                    recovery_s: match r.last_bad[idx] {
                        None => Some(0.0),
                        Some(b) if b >= last => None,
                        Some(b) => Some((b + 1 - r.step) as f64 * self.dt),
                    },
                })
                .collect();
            for rs in &r.restarts {
                let idx = rs.agent as usize - 1;
                let e = &effects[idx];
                let a = &mut per_agent[idx];
                a.0 += 1;
                a.2 = Some(a.2.map_or(e.peak_error_m, |p: f64| p.max(e.peak_error_m)));
                match (e.recovery_s, a.3) {
                    (Some(t), true) => a.1 = Some(a.1.map_or(t, |p: f64| p.max(t))),
                    _ => {
                        a.1 = None;
                        a.3 = false;
                    }
                }
                let mut rec = rs.clone();
                rec.effects = effects.clone();
                all.push(rec);
            }
        }
        (
            all,
            per_agent
                .into_iter()
                .map(|(restarts, recovery_s, peak, _)| AgentRecovery {
                    restarts,
                    recovery_s,
                    peak_error_after_rejoin_m: peak,
                })
                .collect(),
        )
    }
}

/// One agent's restarts, as [`AgentSummary`] reports them.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct AgentRecovery {
    /// [`AgentSummary::restarts`].
    pub restarts: u32,
    /// [`AgentSummary::recovery_s`].
    pub recovery_s: Option<f64>,
    /// [`AgentSummary::peak_error_after_rejoin_m`].
    pub peak_error_after_rejoin_m: Option<f64>,
}

/// `summary.json`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Summary {
    /// `"learn"` or `"recall"`.
    pub mode: String,
    /// The topology file as given.
    pub topology: String,
    /// Simulated duration, s.
    pub duration_s: f64,
    /// Communication step h, s.
    pub dt_s: f64,
    /// RK4 substeps per step.
    pub substeps: u32,
    /// Wall-clock time of the simulation, s.
    pub wall_s: f64,
    /// The metrics window [a, b], s.
    pub metrics_window_s: [f64; 2],
    /// Per agent, in id order.
    pub agents: Vec<AgentSummary>,
    /// SHA-256 of every agent's final η, ν, χ̂, Â, Ŵ (see [`crate::model::agent::Agent::final_state`]).
    pub final_state_sha256: String,
    /// The planar error under which an agent counts as recovered after a rejoin, m.
    #[serde(default)]
    pub recovery_threshold_m: f64,
    /// The planar error under which an agent counts as converged, m (`convergence_s`).
    #[serde(default)]
    pub convergence_threshold_m: f64,
    /// Every restart, in order.
    #[serde(default)]
    pub restarts: Vec<RestartRecord>,
    /// Multi-process runs: each agent process's peak resident memory (VmHWM), KiB, read
    /// when the run ended (a restarted agent's last process); empty in-process.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub agent_peak_rss_kib: Vec<u64>,
    /// The scenario seed.
    #[serde(default)]
    pub seed: u64,
    /// Every link j → i (by i, then j): messages sent, delivered, lost, and the age of what
    /// i held ([`crate::world::channel::LinkSummary`]).
    #[serde(default)]
    pub links: Vec<crate::world::channel::LinkSummary>,
    /// Multi-host runs with a key file: the messages refused (forged, altered, replayed,
    /// from a sender that may not send there) and dropped; absent otherwise.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub rejected_messages: Option<RejectedMessages>,
    /// The fleet's mean tracking error over the run, sampled ([`ErrorSeries`]).
    #[serde(default, skip_serializing_if = "ErrorSeries::is_empty")]
    pub tracking_error_series: ErrorSeries,
    /// Bits of one estimate message: header and payload of its encoding
    /// ([`crate::world::modem::ModemParams::message_bits`]).
    #[serde(default)]
    pub message_bits: u32,
    /// The shared medium's counts (`[channel] medium = "shared"`); absent otherwise.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub medium: Option<crate::world::medium::MediumSummary>,
}

/// The messages a multi-host run refused ([`crate::wire::sealed`]): how many, and where.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct RejectedMessages {
    /// Every refused message.
    pub total: u64,
    /// By key expression and reason.
    pub by_key: Vec<RejectedCount>,
}

/// Messages refused on one key expression for one reason.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RejectedCount {
    /// The zenoh key expression they arrived on.
    pub key: String,
    /// Why (`forged`, `replayed`, `malformed`, `wrong_mode`, `wrong_sender`,
    /// `faked_token_end`).
    pub why: String,
    /// How many.
    pub count: u64,
}

impl RejectedMessages {
    /// The line `supervisor` prints: `rejected messages: 0`, or the total and each key's.
    pub fn line(&self) -> String {
        let mut s = format!("rejected messages: {}", self.total);
        if !self.by_key.is_empty() {
            let each: Vec<String> = self
                .by_key
                .iter()
                .map(|c| format!("{} {} on {}", c.count, c.why, c.key))
                .collect();
            s.push_str(&format!(" ({})", each.join(", ")));
        }
        s
    }
}

impl Summary {
    /// The run's metrics as a table, one line per agent, then a line per restart and the
    /// `final_state_sha256` line: what `supervisor` prints at the end of a run.
    pub fn table(&self) -> String {
        use std::fmt::Write as _;
        let mut s = format!(
            "{:>5} {:>14} {:>14} {:>15} {:>14}  approx_rel_rms\n",
            "agent", "tracking_rms_m", "tracking_max_m", "heading_rms_rad", "observer_err"
        );
        for a in &self.agents {
            let _ = writeln!(
                s,
                "{:>5} {:>14.3e} {:>14.3e} {:>15.3e} {:>14.3e}  [{:.3}, {:.3}, {:.3}]",
                a.id,
                a.tracking_rms_m,
                a.tracking_max_m,
                a.heading_rms_rad,
                a.observer_error_final,
                a.approx_rel_rms[0],
                a.approx_rel_rms[1],
                a.approx_rel_rms[2]
            );
        }
        for r in &self.restarts {
            let own = &r.effects[r.agent as usize - 1];
            let _ = writeln!(
                s,
                "restart: agent {} at t = {:.3} s ({}, {} attempt(s), down {:.0} ms wall): peak error {:.3} m, recovered {}",
                r.agent,
                r.t_s,
                r.reason.as_str(),
                r.attempts,
                r.downtime_wall_ms,
                own.peak_error_m,
                own.recovery_s
                    .map_or("not within the span".to_string(), |t| format!(
                        "after {t:.3} s"
                    )),
            );
        }
        if let Some(r) = &self.rejected_messages {
            let _ = writeln!(s, "{}", r.line());
        }
        if let Some(m) = &self.medium {
            let _ = writeln!(s, "{}", m.line());
        }
        let _ = write!(s, "final_state_sha256 {}", self.final_state_sha256);
        s
    }

    /// How fast the run went: `wall 9.95 s for 300 simulated s (33.2 ms per simulated s,
    /// 30.1x real time)`.
    pub fn speed(&self) -> String {
        format!(
            "wall {:.2} s for {} simulated s ({:.1} ms per simulated s, {:.1}x real time)",
            self.wall_s,
            self.duration_s,
            1e3 * self.wall_s / self.duration_s,
            self.duration_s / self.wall_s
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn restart(agent: u32, step: u64) -> RestartRecord {
        RestartRecord {
            agent,
            step,
            t_s: step as f64 * 0.1,
            reason: Reason::Scheduled,
            downtime_wall_ms: 1.0,
            attempts: 1,
            rejoin_observer: RejoinObserver::Zero,
            effects: Vec::new(),
        }
    }

    #[test]
    fn the_kpis_are_the_rectangle_rule_and_the_settled_rms_starts_after_the_last_excursion() {
        let mut k = Kpis::new(0.5, 1.0);
        let tau = Vec3::new(1.0, 2.0, 2.0);
        for (step, e) in [2.0, 0.5, 3.0, 0.6, 0.8].into_iter().enumerate() {
            k.add(step as u64, e, &tau, 0.1);
        }
        k.end(0.0);
        let (iae, itae, effort) = k.integrals();
        assert_eq!(iae, (2.0 + 0.5 + 3.0 + 0.6 + 0.8) * 0.5);
        assert_eq!(itae, (0.5 * 0.5 + 1.0 * 3.0 + 1.5 * 0.6 + 2.0 * 0.8) * 0.5);
        assert_eq!(effort, 5.0 * 9.0 * 0.5);
        // After the 3.0 at step 2: 0.6 and 0.8 (the final boundary only says it settled).
        let want = ((0.36 + 0.64) / 2.0f64).sqrt();
        assert_eq!(k.settled_rms_m(), Some(want));
        assert!((k.observer_rms() - 0.1).abs() < 1e-15);
        k.end(5.0);
        assert_eq!(k.settled_rms_m(), None, "not settled at the end");
    }

    #[test]
    fn convergence_is_the_first_boundary_after_the_last_excursion() {
        let mut c = Convergence::new(1.0);
        for (k, e) in [2.0, 0.5, 1.0, 0.9, 0.2].iter().enumerate() {
            c.add(k as u64, *e);
        }
        assert_eq!(c.time_s(0.5), Some(1.5));
        let mut c = Convergence::new(1.0);
        c.add(0, 0.1);
        c.add(1, 0.2);
        assert_eq!(c.time_s(0.5), Some(0.0));
        c.add(2, f64::NAN);
        assert_eq!(c.time_s(0.5), None);
    }

    #[test]
    fn recovery_is_measured_per_rejoin_until_the_next() {
        let mut r = Recovery::new(1.0, 0.1);
        assert!(!r.any());
        // Agent 1 restarts at step 10: agent 1 is above the threshold at 10..=12, agent 2
        // never.
        r.rejoined(10, 2, vec![restart(1, 10)]);
        for k in 10..20 {
            r.add(0, k, if k <= 12 { 3.0 } else { 0.2 });
            r.add(1, k, 0.5);
        }
        // Agent 2 restarts at step 20 and is still above at the end (step 25).
        r.rejoined(20, 2, vec![restart(2, 20)]);
        for k in 20..=25 {
            r.add(0, k, 0.1);
            r.add(1, k, 2.0 + k as f64);
        }
        let (all, per) = r.finish(25);
        assert_eq!(all.len(), 2);
        let e = &all[0].effects;
        assert_eq!((e[0].peak_error_m, e[1].peak_error_m), (3.0, 0.5));
        assert!((e[0].recovery_s.unwrap() - 0.3).abs() < 1e-12);
        assert_eq!(e[1].recovery_s, Some(0.0));
        let e = &all[1].effects;
        assert_eq!(e[1].peak_error_m, 27.0);
        assert_eq!(e[1].recovery_s, None);
        assert_eq!(per[0].restarts, 1);
        assert!((per[0].recovery_s.unwrap() - 0.3).abs() < 1e-12);
        assert_eq!(per[1].recovery_s, None);
        assert_eq!(per[1].peak_error_after_rejoin_m, Some(27.0));
    }

    #[test]
    fn the_probe_does_not_difference_alpha_across_a_restart() {
        let plant = Plant::new(&crate::config::scenario::Scenario::paper().vehicles[0]);
        let mut p = FunctionProbe::new(plant, 0.1, (0, 100), 1);
        let report = |step: u64, a: f64| {
            let mut r = StepReport::zero(step, step as f64 * 0.1);
            r.alpha = Vec3::repeat(a);
            r
        };
        assert!(p.push(report(0, 0.0)).is_none());
        p.push(report(1, 1.0)).unwrap();
        p.restart();
        // Step 2's α jumps to 100 after the restart; step 1 is evaluated backwards (α̇ = 10).
        let ev = p.push(report(2, 100.0)).unwrap();
        let expected = p.plant.unknown_f(&Vec3::zeros(), &Vec3::repeat(10.0));
        assert_eq!(ev.f, expected);
    }
}
