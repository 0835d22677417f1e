//! The run's evaluation and the hub of its outputs: the [`Recorder`], fed step by step by the
//! run loop ([`crate::run::lockstep`]) whichever backend computed the steps, measures every
//! report against the truth (the true reference η₀ + dᵢ, the unknown F one step late, the
//! links' ages, the measured state and the delivered τ; [`crate::output::metrics`]) and hands
//! what came out to its [`Sink`]s ([`crate::output::Outputs`] chooses them): so every backend
//! writes the same files and columns from the same reports. At the end it makes the
//! [`Summary`].

use std::time::Instant;

use crate::check::{whole_steps, window_steps};
use crate::config::plan::{Plan, Resolved};
use crate::model::agent::{StepReport, hash_final_states};
use crate::model::controller::Mode;
use crate::model::plant::Plant;
use crate::model::weights::Knowledge;
use crate::output::Outputs;
use crate::output::columns::{NOISE_COLUMNS, SATURATION_COLUMNS, TELEMETRY_COLUMNS};
use crate::output::files::{Files, Layout};
use crate::output::memory::Memory;
use crate::output::metrics::{
    AgentSummary, Convergence, ErrorSeries, Evaluated, FunctionProbe, Kpis, Recovery,
    RestartRecord, Summary, TrackingStats, observer_error, planar_error,
};
use crate::output::ros2;
use crate::output::sink::{End, FinalAgent, OutputError, Row, Sink};
use crate::output::viewer::{LiveServer, OptionalColumns, Viewer};
use crate::world::channel::Monitor;
use crate::world::environment::Environment;
use crate::{Mat6, Vec3, Vec6};

/// Most extra telemetry values per row (age, noise, saturation).
const MAX_EXTRA: usize = 1 + NOISE_COLUMNS.len() + SATURATION_COLUMNS.len();

/// The values of an evaluated report's telemetry row after `t_s` and `agent`, into `row`:
/// the report's groups, the planar error, then `extra` (the values after
/// `tracking_error_m`).
fn telemetry_values(
    row: &mut Vec<f64>,
    e: &Evaluated,
    leader: &Vec6,
    offset: &Vec3,
    extra: &[f64],
) {
    let r: &StepReport = &e.report;
    let leader_eta = leader.fixed_rows::<3>(0).into_owned();
    let groups: [&[f64]; 10] = [
        r.eta.as_slice(),
        r.nu.as_slice(),
        &r.chi_hat.as_slice()[..3],
        r.eta_ref.as_slice(),
        leader_eta.as_slice(),
        r.tau.as_slice(),
        r.alpha.as_slice(),
        r.nn.as_slice(),
        e.f.as_slice(),
        r.w_abs_sum.as_slice(),
    ];
    row.clear();
    row.extend(groups.iter().flat_map(|g| g.iter()));
    row.push(planar_error(&r.eta, &leader_eta, offset));
    row.extend_from_slice(extra);
}

/// The evaluation of a run and its sinks (module docs).
pub struct Recorder {
    mode: Mode,
    /// The file and log sinks, in the order they were created (finished in reverse).
    sinks: Vec<Box<dyn Sink>>,
    /// The in-memory sink, if asked for (handed back at the end).
    memory: Option<Memory>,
    /// Steps between telemetry rows.
    telemetry_every: u64,
    /// Whether any sink takes telemetry rows.
    rows: bool,
    /// A telemetry row's values after `agent`.
    row: Vec<f64>,
    a0: Mat6,
    tracking: Vec<TrackingStats>,
    convergence: Vec<Convergence>,
    tau_peak: Vec<[f64; 3]>,
    kpis: Vec<Kpis>,
    probes: Vec<FunctionProbe>,
    offsets: Vec<Vec3>,
    lattice: crate::model::rbf::Lattice,
    /// χ₀ of the previous step: the probe returns step k − 1 evaluated.
    previous_leader: Vec6,
    this_leader: Vec6,
    recovery: Recovery,
    agent_peak_rss_kib: Vec<u64>,
    rejected_messages: Option<crate::output::metrics::RejectedMessages>,
    medium_summary: Option<crate::world::medium::MediumSummary>,
    started: Instant,
    /// The links as the agents see them.
    monitor: Monitor,
    envs: Vec<Environment>,
    /// Values after `tracking_error_m` of the report the probe holds (written when it comes
    /// out); [`Recorder::extra_len`] of them are used.
    extra_pending: Vec<[f64; MAX_EXTRA]>,
    /// Whether the telemetry has the [`NOISE_COLUMNS`] and the [`SATURATION_COLUMNS`].
    noise: bool,
    saturation: bool,
    positions: Vec<[f64; 2]>,
    /// Whether each node's message of the step went out (index = node).
    sent: Vec<bool>,
    /// The last step recorded.
    last_k: u64,
    /// The fleet's mean error, every `series_every` steps.
    series: ErrorSeries,
    series_every: u64,
    dt_s: f64,
    /// The session of the live ROS 2 topics (`--ros2`), which a vehicle's driver shares.
    ros2: Option<ros2::Session>,
}

impl Recorder {
    /// The evaluation of `plan`'s run with the sinks `outputs` asks for: the live server
    /// first (a busy address is refused before anything is written), then the run directory
    /// (replacing a previous run's files, `resolved.toml` first), then `run.mcap`. Starts the
    /// wall clock.
    pub fn create(plan: &Plan, outputs: &Outputs) -> Result<Self, OutputError> {
        let s = &plan.scenario;
        let live = match outputs.live {
            Some(addr) => Some(LiveServer::start(addr, &s.name)?),
            None => None,
        };
        let ros2 = match &outputs.ros2 {
            Some(r) => Some(ros2::Session::open(r)?),
            None => None,
        };
        let dt = s.dt_s;
        let msteps = window_steps(s.metrics_window_s(), dt);
        let every = |v: f64| whole_steps(v, dt).expect("validated interval");
        let vehicles: Vec<&crate::model::plant::VehicleConfig> = (1..=plan.topology.agents())
            .map(|i| s.vehicle(i).expect("validated"))
            .collect();
        let envs: Vec<Environment> = vehicles
            .iter()
            .map(|v| Environment::of(&s.environment, v.tau_limit, s.seed))
            .collect();
        let noise = envs.iter().any(|e| e.noise.is_some());
        let saturation = envs.iter().any(|e| e.tau_limit.is_some());
        let monitor = Monitor::new(&plan.links, s.seed, dt, plan.modems.shared.is_some());
        let mut sinks: Vec<Box<dyn Sink>> = Vec::new();
        let mut rows = false;
        // The links are written unless every message arrives at once, every step: an ideal
        // channel with today's plain modems.
        let links = !monitor.is_ideal() || !plan.modems.is_plain();
        let resolved = toml::to_string(&Resolved::of(plan)).expect("the resolved run serialises");
        if let Some(out) = &outputs.dir {
            let layout = Layout {
                telemetry: outputs.telemetry,
                weights: outputs.weights,
                noise,
                saturation,
                links,
            };
            sinks.push(Box::new(Files::create(plan, out, &resolved, layout)?));
            rows |= outputs.telemetry;
        }
        let mcap = outputs.dir.as_deref().filter(|_| outputs.mcap);
        if mcap.is_some() || live.is_some() {
            let columns = OptionalColumns {
                noise,
                saturation,
                links,
            };
            sinks.push(Box::new(Viewer::create(
                plan, mcap, &resolved, columns, live,
            )?));
            rows = true;
        }
        if let (Some(r), Some(link)) = (&outputs.ros2, &ros2) {
            sinks.push(link.sink(plan, &r.external)?);
            rows = true;
        }
        if let Some(out) = &outputs.dir
            && (outputs.ros2_bag || s.output.ros2_bag)
        {
            let bag = ros2::bag::Bag::create(out, plan.topology.agents())?;
            sinks.push(Box::new(ros2::Topics::new(plan, bag, &[])));
            rows = true;
        }
        let memory = outputs
            .memory
            .then(|| Memory::new(vehicles.len(), noise, saturation));
        rows |= memory.is_some();
        let approx_every = every(s.metrics.approx_sample_interval_s);
        let chi0 = Vec6::from(s.leader.chi0);
        Ok(Self {
            mode: plan.mode,
            sinks,
            memory,
            telemetry_every: every(s.output.telemetry_interval_s),
            rows,
            row: Vec::with_capacity(TELEMETRY_COLUMNS.len() + MAX_EXTRA),
            a0: crate::model::leader::a0_matrix(&s.leader.a0),
            tracking: vec![TrackingStats::new(msteps); vehicles.len()],
            convergence: vec![Convergence::new(s.metrics.convergence_threshold_m); vehicles.len()],
            tau_peak: vec![[0.0; 3]; vehicles.len()],
            kpis: vec![Kpis::new(s.dt_s, s.metrics.convergence_threshold_m); vehicles.len()],
            probes: vehicles
                .iter()
                .map(|v| FunctionProbe::new(Plant::new(v), dt, msteps, approx_every))
                .collect(),
            offsets: vehicles.iter().map(|v| Vec3::from(v.offset)).collect(),
            lattice: crate::model::rbf::Lattice::new(s.lattice),
            previous_leader: chi0,
            this_leader: chi0,
            recovery: Recovery::new(s.metrics.recovery_threshold_m, dt),
            agent_peak_rss_kib: Vec::new(),
            rejected_messages: None,
            medium_summary: None,
            started: Instant::now(),
            monitor,
            extra_pending: vec![[0.0; MAX_EXTRA]; vehicles.len()],
            noise,
            saturation,
            positions: vec![[0.0; 2]; vehicles.len() + 1],
            sent: vec![true; vehicles.len() + 1],
            envs,
            last_k: 0,
            series: ErrorSeries::default(),
            series_every: ErrorSeries::every(s.steps()),
            dt_s: dt,
            ros2,
        })
    }

    /// The live ROS 2 topics' session (`--ros2`), if the run has them.
    pub fn ros2(&self) -> Option<&ros2::Session> {
        self.ros2.as_ref()
    }

    /// Every sink, the in-memory one last.
    fn each_sink(
        &mut self,
        mut f: impl FnMut(&mut dyn Sink) -> Result<(), OutputError>,
    ) -> Result<(), OutputError> {
        for s in &mut self.sinks {
            f(s.as_mut())?;
        }
        if let Some(m) = self.memory.as_mut() {
            f(m)?;
        }
        Ok(())
    }

    /// Step k on the shared medium (after [`Recorder::step`] of k): the transmissions that
    /// started in it, and the fates decided after it, as the agents are told them.
    pub fn medium(
        &mut self,
        k: u64,
        transmissions: &[crate::world::medium::Transmission],
        decisions: &[crate::world::medium::Decision],
    ) -> Result<(), OutputError> {
        for d in decisions {
            self.monitor.decide(d.to, d.from, d.step, d.fate.arrival());
        }
        if transmissions.is_empty() && decisions.is_empty() {
            return Ok(());
        }
        let positions = std::mem::take(&mut self.positions);
        let done = self.each_sink(|s| s.medium(k, &positions, transmissions, decisions));
        self.positions = positions;
        done
    }

    /// Every node's true (x, y) at t_k of the last [`Recorder::step`] and whether its t_k
    /// message went out (index = node, 0 the leader): the shared medium's input.
    pub fn nodes(&self) -> (&[[f64; 2]], &[bool]) {
        (&self.positions, &self.sent)
    }

    /// Step k: every agent's report for t_k (index = id − 1), the leader's χ₀(t_k) and
    /// whether node 0's message of t_k went out. The links first (they need every vehicle's
    /// position at t_k), then each report.
    pub fn step(
        &mut self,
        k: u64,
        reports: &[StepReport],
        chi0: &Vec6,
        leader_sent: bool,
    ) -> Result<(), OutputError> {
        self.last_k = k;
        self.positions[0] = [chi0[0], chi0[1]];
        self.sent[0] = leader_sent;
        for ((p, sent), r) in self.positions[1..]
            .iter_mut()
            .zip(&mut self.sent[1..])
            .zip(reports)
        {
            *p = [r.eta.x, r.eta.y];
            *sent = r.sent;
        }
        self.monitor.observe(k, &self.positions, &self.sent);
        let (positions, monitor) = (&self.positions, &self.monitor);
        for s in &mut self.sinks {
            s.links(k, positions, monitor)?;
        }
        for (idx, report) in reports.iter().enumerate() {
            self.record(idx, idx as u32 + 1, *report, chi0)?;
        }
        if k.is_multiple_of(self.series_every) {
            let leader_eta = chi0.fixed_rows::<3>(0).into_owned();
            let offsets = &self.offsets;
            let errors = reports
                .iter()
                .zip(offsets)
                .map(|(r, d)| planar_error(&r.eta, &leader_eta, d));
            self.series.push(k as f64 * self.dt_s, errors);
        }
        Ok(())
    }

    /// Agent index `idx`'s report for step k, with the leader's χ₀(t_k).
    fn record(
        &mut self,
        idx: usize,
        id: u32,
        report: StepReport,
        chi0: &Vec6,
    ) -> Result<(), OutputError> {
        self.this_leader = *chi0;
        let leader_eta = chi0.fixed_rows::<3>(0).into_owned();
        self.tracking[idx].add(report.step, &report.eta, &leader_eta, &self.offsets[idx]);
        let e = planar_error(&report.eta, &leader_eta, &self.offsets[idx]);
        self.convergence[idx].add(report.step, e);
        let chi0_err = observer_error(&report.chi_hat, chi0);
        self.kpis[idx].add(report.step, e, &report.tau, chi0_err);
        if report.law_s > 0.0 {
            self.kpis[idx].solve(report.law_s);
        }
        if self.recovery.any() {
            self.recovery.add(idx, report.step, e);
        }
        for (peak, t) in self.tau_peak[idx].iter_mut().zip(report.tau.iter()) {
            // NaN-safe: a NaN command stays visible.
            if !(t.abs() <= *peak) {
                *peak = t.abs();
            }
        }
        for s in &mut self.sinks {
            s.report(id, &report)?;
        }
        let extra = self.extra(idx, id, &report);
        let r = match self.probes[idx].push(report) {
            Some(ev) => self.telemetry_row(idx, &ev),
            None => Ok(()),
        };
        self.extra_pending[idx] = extra;
        r
    }

    /// Agent index `idx`'s telemetry row of an evaluated report (when its step is due), to
    /// every sink: the extra values are the ones held for it.
    fn telemetry_row(&mut self, idx: usize, ev: &Evaluated) -> Result<(), OutputError> {
        let r = &ev.report;
        if !self.rows || !r.step.is_multiple_of(self.telemetry_every) {
            return Ok(());
        }
        let extra_len = self.extra_len();
        let mut values = std::mem::take(&mut self.row);
        telemetry_values(
            &mut values,
            ev,
            &self.previous_leader,
            &self.offsets[idx],
            &self.extra_pending[idx][..extra_len],
        );
        let leader = self.previous_leader;
        let row = Row {
            step: r.step,
            t_s: r.t_s,
            id: idx as u32 + 1,
            values: &values,
            report: r,
            a_hat_error: (r.a_hat - self.a0).norm(),
            leader: &leader,
        };
        let written = self.each_sink(|s| s.row(&row));
        self.row = values;
        written
    }

    /// How many values follow `tracking_error_m` in a telemetry row.
    fn extra_len(&self) -> usize {
        1 + NOISE_COLUMNS.len() * usize::from(self.noise)
            + SATURATION_COLUMNS.len() * usize::from(self.saturation)
    }

    /// The values after `tracking_error_m` of agent index `idx`'s report: the stalest age,
    /// then (with noise) the measured state, then (with limits) the delivered τ.
    fn extra(&self, idx: usize, id: u32, r: &StepReport) -> [f64; MAX_EXTRA] {
        let mut v = [0.0; MAX_EXTRA];
        v[0] = self.monitor.stalest_s(idx);
        let env = &self.envs[idx];
        let mut at = 1;
        if self.noise {
            let n = env.noise_at(id, r.step);
            let (ne, nn) = n.map_or((Vec3::zeros(), Vec3::zeros()), |n| (n.eta, n.nu));
            for (i, x) in (r.eta + ne).iter().chain((r.nu + nn).iter()).enumerate() {
                v[at + i] = *x;
            }
            at += 6;
        }
        if self.saturation {
            for (i, x) in env.saturate(r.tau).iter().enumerate() {
                v[at + i] = *x;
            }
        }
        v
    }

    /// Agents rejoined at step boundary `k`, before that step's reports (one call per
    /// round; `effects` are filled in at the end).
    pub fn restarted(&mut self, k: u64, restarts: Vec<RestartRecord>) {
        for s in &mut self.sinks {
            s.restarted(k, &restarts);
        }
        for r in &restarts {
            self.probes[r.agent as usize - 1].restart();
            self.monitor.restart(r.agent as usize - 1);
        }
        self.recovery.rejoined(k, self.probes.len(), restarts);
    }

    /// The agent processes' peak resident memory, KiB (multi-process runs), for the summary.
    pub fn agent_memory(&mut self, peak_rss_kib: Vec<u64>) {
        self.agent_peak_rss_kib = peak_rss_kib;
    }

    /// The messages the run refused (multi-host runs with a key file), for the summary.
    pub fn rejected_messages(&mut self, r: crate::output::metrics::RejectedMessages) {
        self.rejected_messages = Some(r);
    }

    /// The shared medium's counts over the run, for the summary.
    pub fn medium_summary(&mut self, m: crate::world::medium::MediumSummary) {
        self.medium_summary = Some(m);
    }

    /// Closes a step whose every report was recorded.
    pub fn end_step(&mut self) {
        self.previous_leader = self.this_leader;
    }

    /// The run stopped early (`status`: diverged, interrupted, failed; `text`: why): every
    /// sink keeps what it has (the telemetry flushed, the log finished). Returns the
    /// in-memory outputs so far, if asked for.
    pub fn stopped(
        mut self,
        status: &'static str,
        text: &str,
    ) -> Result<Option<Memory>, OutputError> {
        let end = End::Stopped {
            step: self.last_k,
            status,
            text,
        };
        self.finish_sinks(&end)?;
        Ok(self.memory.take())
    }

    /// Finishes every sink, in the reverse order of their creation (the log before the
    /// files, summary.json last), the first error kept.
    fn finish_sinks(&mut self, end: &End<'_>) -> Result<(), OutputError> {
        let mut first = None;
        if let Some(m) = self.memory.as_mut()
            && let Err(e) = m.finish(end)
        {
            first.get_or_insert(e);
        }
        for s in self.sinks.iter_mut().rev() {
            if let Err(e) = s.finish(end) {
                first.get_or_insert(e);
            }
        }
        first.map_or(Ok(()), Err)
    }

    /// Ends the run: the last telemetry rows, the metrics with the final states (agents in
    /// id order) and the leader at the end, then every sink (`learned`: the W̄ to save).
    /// Returns the summary and the in-memory outputs, if asked for.
    pub fn finish(
        mut self,
        plan: &Plan,
        k_end: u64,
        chi0_end: &Vec6,
        finals: &[FinalAgent],
        learned: &[Knowledge],
    ) -> Result<(Summary, Option<Memory>), OutputError> {
        let s = &plan.scenario;
        for idx in 0..self.probes.len() {
            if let Some(ev) = self.probes[idx].finish() {
                self.telemetry_row(idx, &ev)?;
            }
        }
        let wall_s = self.started.elapsed().as_secs_f64();
        let summaries = self.agent_summaries(k_end, chi0_end, finals, s.dt_s);
        let final_state_sha256 = hash_final_states(finals.iter().map(|f| f.state.as_slice()));
        let recovery = std::mem::replace(&mut self.recovery, Recovery::new(0.0, s.dt_s));
        let (restarts, per_agent) = recovery.finish(k_end);
        let mut summary = Summary {
            mode: plan.mode.as_str().to_string(),
            topology: plan.topology_source.clone(),
            duration_s: s.duration_s,
            dt_s: s.dt_s,
            substeps: s.substeps,
            wall_s,
            metrics_window_s: s.metrics_window_s(),
            agents: summaries,
            final_state_sha256,
            recovery_threshold_m: s.metrics.recovery_threshold_m,
            convergence_threshold_m: s.metrics.convergence_threshold_m,
            restarts,
            agent_peak_rss_kib: std::mem::take(&mut self.agent_peak_rss_kib),
            seed: s.seed,
            links: self.monitor.summary(),
            rejected_messages: self.rejected_messages.take(),
            tracking_error_series: std::mem::take(&mut self.series),
            message_bits: s.channel.modem.message_bits(),
            medium: self.medium_summary.take(),
        };
        for (a, r) in summary.agents.iter_mut().zip(per_agent) {
            a.restarts = r.restarts;
            a.recovery_s = r.recovery_s;
            a.peak_error_after_rejoin_m = r.peak_error_after_rejoin_m;
        }
        debug_assert!(self.mode == plan.mode);
        self.finish_sinks(&End::Completed {
            step: k_end,
            summary: &summary,
            finals,
            learned,
        })?;
        Ok((summary, self.memory.take()))
    }

    /// Every agent's line of the summary (restarts filled in by the caller).
    fn agent_summaries(
        &mut self,
        k_end: u64,
        chi0_end: &Vec6,
        finals: &[FinalAgent],
        dt_s: f64,
    ) -> Vec<AgentSummary> {
        let leader_eta = chi0_end.fixed_rows::<3>(0).into_owned();
        let mut summaries = Vec::with_capacity(finals.len());
        let mut errors = Vec::with_capacity(finals.len());
        for (idx, f) in finals.iter().enumerate() {
            let eta = Vec3::from_column_slice(&f.state[0..3]);
            let chi_hat = Vec6::from_column_slice(&f.state[6..12]);
            self.tracking[idx].add(k_end, &eta, &leader_eta, &self.offsets[idx]);
            let e = planar_error(&eta, &leader_eta, &self.offsets[idx]);
            errors.push(e);
            self.convergence[idx].add(k_end, e);
            self.kpis[idx].end(e);
            if self.recovery.any() {
                self.recovery.add(idx, k_end, e);
            }
            let kpis = &self.kpis[idx];
            let (iae, itae, effort) = kpis.integrals();
            let solve = kpis.solve_times();
            let (rms, max, heading) = self.tracking[idx].result();
            let (mean, stalest_max, unheard) = self.monitor.stalest_summary(idx);
            summaries.push(AgentSummary {
                id: idx as u32 + 1,
                tracking_rms_m: rms,
                tracking_max_m: max,
                heading_rms_rad: heading,
                observer_error_final: observer_error(&chi_hat, chi0_end),
                approx_rel_rms: self.probes[idx].approx_rel_rms(&self.lattice, &f.wbar),
                restarts: 0,
                recovery_s: None,
                peak_error_after_rejoin_m: None,
                stalest_age_mean_s: mean,
                stalest_age_max_s: stalest_max,
                unheard_steps: unheard,
                convergence_s: self.convergence[idx].time_s(dt_s),
                tau_peak: self.tau_peak[idx],
                iae_m_s: iae,
                itae_m_s2: itae,
                effort_n2_s: effort,
                settled_rms_m: kpis.settled_rms_m(),
                observer_error_rms: kpis.observer_rms(),
                solve_time_median_s: solve.map(|t| t.0),
                solve_time_max_s: solve.map(|t| t.1),
            });
        }
        self.series.push(k_end as f64 * dt_s, errors.into_iter());
        summaries
    }
}
