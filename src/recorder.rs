//! Everything a run writes, fed step by step by the run loop ([`crate::lockstep::run`]),
//! whichever backend computed the steps: so every backend writes the same files from the same
//! reports.
//!
//! Outputs in `OUT/` (one run per directory; a new run replaces the previous run's files):
//! * `resolved.toml`: the scenario and topology actually used (written first);
//! * `telemetry.csv` (this and the next two unless [`crate::plan::Outputs`] leaves them out):
//!   one row per agent every `output.telemetry_interval_s` (columns in
//!   [`TELEMETRY_COLUMNS`]), flushed even when the run stops on divergence;
//! * `weights_sample.csv`: eight individual weights per output and agent (the neurons around
//!   Z = 0, [`weights_sample_header`]) every `output.weights_sample_interval_s`;
//! * `weights/agent-<i>.wbar` (unless [`crate::plan::Outputs`] leaves them out): W̄ per
//!   agent (learning runs that complete; an agent that was
//!   restarted has learned nothing of its own and writes none). They are written into
//!   `weights.partial/` first, which becomes `weights/` only when the run completes, so an
//!   interrupted run leaves no new weights or all of them;
//! * `links.csv`: on a channel that is not ideal (delay, period, loss, or a switching graph),
//!   one row per link every `output.telemetry_interval_s`: `t_s`, `agent` (the receiving
//!   i), `from` (j), `age_s` (age of the estimate i holds from j, s; `inf` if none has
//!   arrived yet), and the link's running counts `sent`, `delivered`, `lost` (a loss shows as
//!   a step of `lost`); only the links of the epoch at t_k;
//! * `summary.json`: the [`Summary`] (runs that complete), with every restart and link;
//! * `run.mcap` (unless [`crate::plan::Outputs`] leaves it out) and the live view
//!   (`--foxglove`): [`crate::viewer`], fed the same telemetry rows, the links and the
//!   restarts, finished whichever way the run ends.
//!
//! Files other than the telemetry are written atomically (temporary file and rename).

use std::fs::File;
use std::io::{BufWriter, Write};
use std::path::{Path, PathBuf};
use std::time::Instant;

use crate::agent::{AgentError, StepReport, hash_final_states};
use crate::channel::Monitor;
use crate::controller::Mode;
use crate::environment::Environment;
use crate::error::RunError;
use crate::metrics::{
    AgentSummary, Convergence, Evaluated, FunctionProbe, Recovery, RestartRecord, Summary,
    TrackingStats, observer_error, planar_error,
};
use crate::plan::{Plan, Resolved};
use crate::plant::Plant;
use crate::rbf::LatticeSpec;
use crate::scenario::{whole_steps, window_steps};
use crate::viewer::{Columns as ViewerColumns, Live, Viewer};
use crate::weights::{Knowledge, STAGING_DIR, discard_staged, publish_staged, write_atomic};
use crate::{Vec3, Vec6};

/// Columns of `telemetry.csv`, in order, with units.
pub const TELEMETRY_COLUMNS: [(&str, &str); 34] = [
    ("t_s", "simulated time t_k, s"),
    ("agent", "agent id i"),
    ("x_m", "x, earth frame, m"),
    ("y_m", "y, earth frame, m"),
    ("psi_rad", "heading psi, rad (not wrapped)"),
    ("u_m_s", "surge velocity u, m/s"),
    ("v_m_s", "sway velocity v, m/s"),
    ("r_rad_s", "yaw rate r, rad/s"),
    ("est_x_m", "observer estimate of the leader's x0, m"),
    ("est_y_m", "observer estimate of the leader's y0, m"),
    ("est_psi_rad", "observer estimate of the leader's psi0, rad"),
    ("ref_x_m", "tracked reference eta_hat_d = eta_hat + d: x, m"),
    ("ref_y_m", "tracked reference: y, m"),
    ("ref_psi_rad", "tracked reference: psi, rad"),
    ("leader_x_m", "true leader x0, m"),
    ("leader_y_m", "true leader y0, m"),
    ("leader_psi_rad", "true leader psi0, rad"),
    ("tau_u_n", "control surge force, N"),
    ("tau_v_n", "control sway force, N"),
    ("tau_r_nm", "control yaw moment, N m"),
    ("alpha_u_m_s", "virtual control alpha_1, m/s"),
    ("alpha_v_m_s", "virtual control alpha_2, m/s"),
    ("alpha_r_rad_s", "virtual control alpha_3, rad/s"),
    (
        "nn_1",
        "network output W^T S(Z), k = 1 (N); W_hat learning, W_bar recall",
    ),
    ("nn_2", "network output, k = 2 (N)"),
    ("nn_3", "network output, k = 3 (N m)"),
    (
        "f_1",
        "true unknown F_1 = (M alpha_dot + C nu + D nu + Delta)_1, N",
    ),
    ("f_2", "true F_2, N"),
    ("f_3", "true F_3, N m"),
    ("w_abs_sum_1", "sum of |W_hat_1|"),
    ("w_abs_sum_2", "sum of |W_hat_2|"),
    ("w_abs_sum_3", "sum of |W_hat_3|"),
    (
        "tracking_error_m",
        "planar distance to the true reference eta0 + d, m",
    ),
    (
        "age_s",
        "age of the stalest estimate held from an in-neighbour of the step's epoch, s (inf: one not heard yet; 0 on the ideal channel)",
    ),
];

/// Columns `telemetry.csv` adds after [`TELEMETRY_COLUMNS`] when the scenario has
/// measurement noise: the state the controller saw (the true one is in `x_m` … `r_rad_s`).
pub const NOISE_COLUMNS: [(&str, &str); 6] = [
    (
        "meas_x_m",
        "measured x (true + noise), as the controller saw it, m",
    ),
    ("meas_y_m", "measured y, m"),
    ("meas_psi_rad", "measured psi, rad"),
    ("meas_u_m_s", "measured u, m/s"),
    ("meas_v_m_s", "measured v, m/s"),
    ("meas_r_rad_s", "measured r, rad/s"),
];

/// Columns `telemetry.csv` adds (after any [`NOISE_COLUMNS`]) when a vehicle has thrust
/// limits: τ as the thrusters delivered it (`tau_*` is the controller's command).
pub const SATURATION_COLUMNS: [(&str, &str); 3] = [
    (
        "tau_applied_u_n",
        "surge force delivered (clamped to tau_limit), N",
    ),
    ("tau_applied_v_n", "sway force delivered, N"),
    ("tau_applied_r_nm", "yaw moment delivered, N m"),
];

/// The header of `links.csv` (module docs).
pub const LINKS_COLUMNS: [&str; 7] = ["t_s", "agent", "from", "age_s", "sent", "delivered", "lost"];

/// Most extra telemetry values per row (age, noise, saturation).
const MAX_EXTRA: usize = 1 + NOISE_COLUMNS.len() + SATURATION_COLUMNS.len();

fn out_err(file: &Path) -> impl FnOnce(std::io::Error) -> RunError + '_ {
    move |source| RunError::Output {
        file: file.to_path_buf(),
        source,
    }
}

/// Removes the files a previous run left in `out` that this run will replace, so the
/// directory never mixes two runs.
fn clear_previous_run(out: &Path, mode: Mode) -> Result<(), RunError> {
    for name in [
        "summary.json",
        "telemetry.csv",
        "weights_sample.csv",
        "resolved.toml",
        "report.md",
        "links.csv",
        crate::viewer::MCAP_FILE,
    ] {
        let p = out.join(name);
        if p.exists() {
            std::fs::remove_file(&p).map_err(out_err(&p))?;
        }
    }
    discard_staged(out);
    let fdir = out.join("figures");
    if fdir.is_dir() {
        for e in std::fs::read_dir(&fdir).map_err(out_err(&fdir))? {
            let p = e.map_err(out_err(&fdir))?.path();
            if p.extension().is_some_and(|x| x == "png" || x == "svg") {
                std::fs::remove_file(&p).map_err(out_err(&p))?;
            }
        }
    }
    let wdir = out.join("weights");
    if mode == Mode::Learn && wdir.is_dir() {
        for e in std::fs::read_dir(&wdir).map_err(out_err(&wdir))? {
            let p = e.map_err(out_err(&wdir))?.path();
            if p.extension().is_some_and(|x| x == "wbar") {
                std::fs::remove_file(&p).map_err(out_err(&p))?;
            }
        }
    }
    Ok(())
}

/// A CSV output written as the run goes: a row every `every` steps, flushed and synced at
/// the end (also when the run stops early).
struct CsvOut {
    file: PathBuf,
    w: BufWriter<File>,
    every: u64,
}

impl CsvOut {
    fn create(file: PathBuf, every: u64, header: &[String]) -> Result<Self, RunError> {
        let f = File::create(&file).map_err(out_err(&file))?;
        let mut t = Self {
            w: BufWriter::with_capacity(1 << 16, f),
            file,
            every,
        };
        writeln!(t.w, "{}", header.join(",")).map_err(out_err(&t.file))?;
        Ok(t)
    }

    /// Whether step `k` gets a row.
    fn due(&self, k: u64) -> bool {
        k.is_multiple_of(self.every)
    }

    /// A row: t_k, the agent id, then `values`.
    fn row<'a>(
        &mut self,
        t_s: f64,
        id: u32,
        values: impl IntoIterator<Item = &'a f64>,
    ) -> Result<(), RunError> {
        let mut num = ryu::Buffer::new();
        let mut line = String::with_capacity(640);
        line.push_str(num.format(t_s));
        line.push(',');
        line.push_str(&id.to_string());
        for v in values {
            line.push(',');
            line.push_str(num.format(*v));
        }
        writeln!(self.w, "{line}").map_err(out_err(&self.file))
    }

    /// A row written out as it is.
    fn line(&mut self, line: &str) -> Result<(), RunError> {
        writeln!(self.w, "{line}").map_err(out_err(&self.file))
    }

    fn finish(mut self) -> Result<(), RunError> {
        self.w.flush().map_err(out_err(&self.file))?;
        self.w.get_ref().sync_all().map_err(out_err(&self.file))
    }
}

/// The header of `telemetry.csv`: [`TELEMETRY_COLUMNS`], then the optional columns the run has.
fn telemetry_header(noise: bool, saturation: bool) -> Vec<String> {
    TELEMETRY_COLUMNS
        .iter()
        .chain(if noise { &NOISE_COLUMNS[..] } else { &[] })
        .chain(if saturation {
            &SATURATION_COLUMNS[..]
        } else {
            &[]
        })
        .map(|(c, _)| c.to_string())
        .collect()
}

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

/// The header of `weights_sample.csv`: `t_s`, `agent`, then `w<k>_n<neuron>` for the
/// sampled neurons of output k = 1..3 (the same neurons for every agent).
pub fn weights_sample_header(lattice: &crate::rbf::Lattice) -> Vec<String> {
    let neurons = lattice.neurons_around(&Vec3::zeros());
    let mut h = vec!["t_s".to_string(), "agent".to_string()];
    for k in 1..=3 {
        h.extend(neurons.iter().map(|n| format!("w{k}_n{n}")));
    }
    h
}

/// One agent at the end of a run, as the outputs need it.
#[derive(Debug, Clone, PartialEq)]
pub struct FinalAgent {
    /// [`Agent::final_state`].
    pub state: Vec<f64>,
    /// The W̄ the approximation error is taken with: the learned mean (learning) or the
    /// loaded one (recall).
    pub wbar: Vec<f64>,
}

/// Everything a run writes, fed step by step. The in-process and the multi-process runner
/// both drive one, so they write the same outputs from the same reports.
pub struct Recorder {
    plan_mode: Mode,
    out: PathBuf,
    /// `telemetry.csv` and `weights_sample.csv`, unless the plan leaves them out.
    telemetry: Option<CsvOut>,
    /// Steps between telemetry rows (of the CSV and the log).
    telemetry_every: u64,
    /// `run.mcap` and the live view, when the plan asks for either.
    viewer: Option<Viewer>,
    /// A telemetry row's values after `agent`.
    row: Vec<f64>,
    weights_sample: Option<CsvOut>,
    /// Whether `weights/` is written (learning runs).
    keep_weights: bool,
    tracking: Vec<TrackingStats>,
    convergence: Vec<Convergence>,
    tau_peak: Vec<[f64; 3]>,
    probes: Vec<FunctionProbe>,
    offsets: Vec<Vec3>,
    lattice: crate::rbf::Lattice,
    /// χ₀ of the previous step: the probe returns step k − 1 evaluated.
    previous_leader: Vec6,
    this_leader: Vec6,
    recovery: Recovery,
    agent_peak_rss_kib: Vec<u64>,
    started: Instant,
    /// The links as the agents see them.
    monitor: Monitor,
    links_csv: Option<CsvOut>,
    envs: Vec<Environment>,
    /// Values after `tracking_error_m` of the report the probe holds (written when it comes
    /// out); [`Recorder::extra_len`] of them are used.
    extra_pending: Vec<[f64; MAX_EXTRA]>,
    /// Whether the telemetry has the [`NOISE_COLUMNS`] and the [`SATURATION_COLUMNS`].
    noise: bool,
    saturation: bool,
    positions: Vec<[f64; 2]>,
    dt: f64,
    /// The last step recorded.
    last_k: u64,
}

impl Recorder {
    /// Prepares `out` (replacing a previous run's files), writes `resolved.toml` and the
    /// telemetry header. Starts the wall clock.
    pub fn create(plan: &Plan, out: &Path) -> Result<Self, RunError> {
        let s = &plan.scenario;
        // The live server first: a busy address is refused before anything is written.
        let live = match plan.outputs.live {
            Some(addr) => Some(Live::start(addr, &s.name)?),
            None => None,
        };
        std::fs::create_dir_all(out).map_err(out_err(out))?;
        clear_previous_run(out, plan.mode)?;
        let resolved_path = out.join("resolved.toml");
        let text = toml::to_string(&Resolved::of(plan)).expect("the resolved run serialises");
        write_atomic(&resolved_path, text.as_bytes()).map_err(out_err(&resolved_path))?;
        let dt = s.dt_s;
        let msteps = window_steps(s.metrics_window_s(), dt);
        let every = |v: f64| whole_steps(v, dt).expect("validated interval");
        let vehicles: Vec<&crate::scenario::VehicleConfig> = (1..=plan.topology.agents())
            .map(|i| s.vehicle(i).expect("validated"))
            .collect();
        let envs: Vec<Environment> = vehicles.iter().map(|v| Environment::of(s, v.id)).collect();
        let noise = envs.iter().any(|e| e.noise.is_some());
        let saturation = envs.iter().any(|e| e.tau_limit.is_some());
        let keep = plan.outputs.telemetry;
        let telemetry_every = every(s.output.telemetry_interval_s);
        let telemetry = if keep {
            Some(CsvOut::create(
                out.join("telemetry.csv"),
                telemetry_every,
                &telemetry_header(noise, saturation),
            )?)
        } else {
            None
        };
        let monitor = Monitor::new(&plan.links, s.seed, dt);
        let viewer = if plan.outputs.mcap || live.is_some() {
            let columns = ViewerColumns {
                noise,
                saturation,
                links: !monitor.is_ideal(),
            };
            Some(Viewer::create(plan, out, &text, columns, live)?)
        } else {
            None
        };
        let links_csv = if monitor.is_ideal() || !keep {
            None
        } else {
            let header: Vec<String> = LINKS_COLUMNS.iter().map(|c| c.to_string()).collect();
            Some(CsvOut::create(
                out.join("links.csv"),
                every(s.output.telemetry_interval_s),
                &header,
            )?)
        };
        let approx_every = every(s.metrics.approx_sample_interval_s);
        let lattice = crate::rbf::Lattice::new(LatticeSpec::from(&s.lattice));
        let weights_sample = if keep {
            Some(CsvOut::create(
                out.join("weights_sample.csv"),
                every(s.output.weights_sample_interval_s),
                &weights_sample_header(&lattice),
            )?)
        } else {
            None
        };
        let chi0 = Vec6::from(s.leader.chi0);
        Ok(Self {
            plan_mode: plan.mode,
            out: out.to_path_buf(),
            telemetry,
            telemetry_every,
            viewer,
            row: Vec::with_capacity(TELEMETRY_COLUMNS.len() + MAX_EXTRA),
            weights_sample,
            keep_weights: plan.outputs.weights,
            tracking: vec![TrackingStats::new(msteps); vehicles.len()],
            convergence: vec![Convergence::new(s.metrics.convergence_threshold_m); vehicles.len()],
            tau_peak: vec![[0.0; 3]; vehicles.len()],
            probes: vehicles
                .iter()
                .map(|v| FunctionProbe::new(Plant::new(v), dt, msteps, approx_every))
                .collect(),
            offsets: vehicles.iter().map(|v| Vec3::from(v.offset)).collect(),
            lattice,
            previous_leader: chi0,
            this_leader: chi0,
            recovery: Recovery::new(s.metrics.recovery_threshold_m, dt),
            agent_peak_rss_kib: Vec::new(),
            started: Instant::now(),
            monitor,
            links_csv,
            extra_pending: vec![[0.0; MAX_EXTRA]; vehicles.len()],
            noise,
            saturation,
            positions: vec![[0.0; 2]; vehicles.len() + 1],
            dt,
            envs,
            last_k: 0,
        })
    }

    /// Step k: every agent's report for t_k (index = id − 1) and the leader's χ₀(t_k). The
    /// links first (they need every vehicle's position at t_k), then each report.
    pub fn step(&mut self, k: u64, reports: &[StepReport], chi0: &Vec6) -> Result<(), RunError> {
        self.last_k = k;
        self.positions[0] = [chi0[0], chi0[1]];
        for (p, r) in self.positions[1..].iter_mut().zip(reports) {
            *p = [r.eta.x, r.eta.y];
        }
        self.monitor.observe(k, &self.positions);
        if let Some(v) = self.viewer.as_mut()
            && v.due(k)
        {
            let leader = [chi0[0], chi0[1]];
            let refs: Vec<[f64; 2]> = self
                .offsets
                .iter()
                .map(|d| [leader[0] + d.x, leader[1] + d.y])
                .collect();
            let mut links = Vec::new();
            for idx in 0..reports.len() {
                links.extend(
                    self.monitor
                        .edges(idx)
                        .map(|(j, age, _)| (j, idx as u32 + 1, age)),
                );
                if v.logs_links() {
                    v.links(k, idx, self.monitor.edges(idx));
                }
            }
            v.scene(k, &refs, &self.positions, &links);
        }
        if let Some(csv) = self.links_csv.as_mut()
            && csv.due(k)
        {
            let t = k as f64 * self.dt;
            let (mut num, mut age_buf) = (ryu::Buffer::new(), ryu::Buffer::new());
            for idx in 0..reports.len() {
                for (j, age, st) in self.monitor.edges(idx) {
                    let line = format!(
                        "{},{},{j},{},{},{},{}",
                        num.format(t),
                        idx + 1,
                        age_buf.format(age),
                        st.sent,
                        st.delivered,
                        st.lost
                    );
                    csv.line(&line)?;
                }
            }
        }
        for (idx, report) in reports.iter().enumerate() {
            self.record(idx, idx as u32 + 1, *report, chi0)?;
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
    ) -> Result<(), RunError> {
        self.this_leader = *chi0;
        let leader_eta = chi0.fixed_rows::<3>(0).into_owned();
        self.tracking[idx].add(report.step, &report.eta, &leader_eta, &self.offsets[idx]);
        let e = planar_error(&report.eta, &leader_eta, &self.offsets[idx]);
        self.convergence[idx].add(report.step, e);
        if self.recovery.any() {
            self.recovery.add(idx, report.step, e);
        }
        for (peak, t) in self.tau_peak[idx].iter_mut().zip(report.tau.iter()) {
            // NaN-safe: a NaN command stays visible.
            if !(t.abs() <= *peak) {
                *peak = t.abs();
            }
        }
        if let Some(w) = self.weights_sample.as_mut()
            && w.due(report.step)
        {
            w.row(report.t_s, id, report.w_sample.iter())?;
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
    /// telemetry.csv and the log: the extra values are the ones held for it.
    fn telemetry_row(&mut self, idx: usize, ev: &Evaluated) -> Result<(), RunError> {
        let r = &ev.report;
        if !r.step.is_multiple_of(self.telemetry_every)
            || (self.telemetry.is_none() && self.viewer.is_none())
        {
            return Ok(());
        }
        let extra_len = self.extra_len();
        telemetry_values(
            &mut self.row,
            ev,
            &self.previous_leader,
            &self.offsets[idx],
            &self.extra_pending[idx][..extra_len],
        );
        let id = idx as u32 + 1;
        if let Some(v) = self.viewer.as_mut() {
            v.row(r.step, r.t_s, id, &self.row);
        }
        match self.telemetry.as_mut() {
            Some(t) => t.row(r.t_s, id, &self.row),
            None => Ok(()),
        }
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
        if let Some(v) = &self.viewer {
            v.restarted(k, &restarts);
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

    /// Closes a step whose every report was recorded.
    pub fn end_step(&mut self) {
        self.previous_leader = self.this_leader;
    }

    /// The run stopped on `error`: flush the telemetry and pass the error on.
    pub fn failed(self, error: RunError) -> RunError {
        discard_staged(&self.out);
        let status = match error {
            RunError::Interrupted { .. }
            | RunError::Ipc(crate::lockstep::ipc::IpcError::Interrupted { .. }) => "interrupted",
            _ => "failed",
        };
        match self.flush(status, &error.to_string()) {
            Ok(()) => error,
            Err(e) => e,
        }
    }

    /// Flushes the telemetry and finishes the log with `status` and `text`.
    fn flush(mut self, status: &str, text: &str) -> Result<(), RunError> {
        let t = self.telemetry.map_or(Ok(()), CsvOut::finish);
        if let Some(w) = self.weights_sample {
            w.finish()?;
        }
        if let Some(l) = self.links_csv {
            l.finish()?;
        }
        if let Some(v) = self.viewer.take() {
            v.finish(self.last_k, status, text, &[])?;
        }
        t
    }

    /// The run stopped on divergence: flush the telemetry and build the error.
    pub fn diverged(self, source: AgentError) -> RunError {
        discard_staged(&self.out);
        let out = self.out.clone();
        let text = source.to_string();
        match self.flush("diverged", &text) {
            Ok(()) => RunError::Diverged { source, out },
            Err(e) => e,
        }
    }

    /// Ends the run: the last telemetry rows, the metrics with the final states (agents in
    /// id order) and the leader at the end, `weights/` (learning; from `learned`) and
    /// `summary.json`.
    pub fn finish(
        mut self,
        plan: &Plan,
        k_end: u64,
        chi0_end: &Vec6,
        finals: &[FinalAgent],
        learned: &[Knowledge],
    ) -> Result<Summary, RunError> {
        let s = &plan.scenario;
        for idx in 0..self.probes.len() {
            if let Some(ev) = self.probes[idx].finish() {
                self.telemetry_row(idx, &ev)?;
            }
        }
        let wall_s = self.started.elapsed().as_secs_f64();
        if let Some(t) = self.telemetry.take() {
            t.finish()?;
        }
        if let Some(w) = self.weights_sample.take() {
            w.finish()?;
        }
        if let Some(l) = self.links_csv.take() {
            l.finish()?;
        }
        let leader_eta = chi0_end.fixed_rows::<3>(0).into_owned();
        let mut summaries = Vec::with_capacity(finals.len());
        for (idx, f) in finals.iter().enumerate() {
            let eta = Vec3::from_column_slice(&f.state[0..3]);
            let chi_hat = Vec6::from_column_slice(&f.state[6..12]);
            self.tracking[idx].add(k_end, &eta, &leader_eta, &self.offsets[idx]);
            let e = planar_error(&eta, &leader_eta, &self.offsets[idx]);
            self.convergence[idx].add(k_end, e);
            if self.recovery.any() {
                self.recovery.add(idx, k_end, e);
            }
            let (rms, max, heading) = self.tracking[idx].result();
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
                stalest_age_mean_s: None,
                stalest_age_max_s: None,
                unheard_steps: 0,
                convergence_s: self.convergence[idx].time_s(s.dt_s),
                tau_peak: self.tau_peak[idx],
            });
            let (mean, max, unheard) = self.monitor.stalest_summary(idx);
            let a = summaries.last_mut().expect("pushed");
            a.stalest_age_mean_s = mean;
            a.stalest_age_max_s = max;
            a.unheard_steps = unheard;
        }
        let recovery = std::mem::replace(&mut self.recovery, Recovery::new(0.0, s.dt_s));
        let (restarts, per_agent) = recovery.finish(k_end);
        for (a, r) in summaries.iter_mut().zip(per_agent) {
            a.restarts = r.restarts;
            a.recovery_s = r.recovery_s;
            a.peak_error_after_rejoin_m = r.peak_error_after_rejoin_m;
        }
        if self.plan_mode == Mode::Learn && !self.keep_weights {
            discard_staged(&self.out);
        } else if self.plan_mode == Mode::Learn {
            // Every W̄ goes into the staging directory first (an agent process has written
            // its own there already), then the whole set becomes weights/ at once.
            let staging = self.out.join(STAGING_DIR);
            std::fs::create_dir_all(&staging).map_err(out_err(&staging))?;
            for k in learned {
                k.save(&staging)?;
            }
            publish_staged(&self.out).map_err(out_err(&self.out.join("weights")))?;
        }
        let final_state_sha256 = hash_final_states(finals.iter().map(|f| f.state.as_slice()));
        if let Some(v) = self.viewer.take() {
            v.finish(
                k_end,
                "completed",
                &format!("completed at step {k_end}: final_state_sha256 {final_state_sha256}"),
                &[("final_state_sha256", final_state_sha256.clone())],
            )?;
        }
        let summary = Summary {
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
        };
        let path = self.out.join("summary.json");
        let json = serde_json::to_string_pretty(&summary).expect("the summary serialises");
        write_atomic(&path, format!("{json}\n").as_bytes()).map_err(out_err(&path))?;
        Ok(summary)
    }
}
