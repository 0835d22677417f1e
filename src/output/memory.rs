//! The telemetry in memory, a [`Sink`] ([`Memory`]): for a caller that wants the numbers
//! (a notebook, the Python package, another program) rather than files.
//!
//! [`TelemetryArray`] holds every telemetry row of the run as one array of shape (K, N, C),
//! row-major: K telemetry steps (every `output.telemetry_interval_s`, as telemetry.csv), N
//! agents in id order, C columns ([`TelemetryArray::columns`]). The columns are telemetry.csv's
//! after `t_s` and `agent`, the same values to the bit, with the rest of the observer's
//! estimate beside its first three (so that χ̂ is six adjacent columns) and ‖Âᵢ − A₀‖_F
//! after it:
//!
//! ```text
//! x_m y_m psi_rad u_m_s v_m_s r_rad_s                      η, ν
//! est_x_m est_y_m est_psi_rad est_u_m_s est_v_m_s est_r_rad_s   χ̂ (6)
//! a_hat_error                                              ‖Âᵢ(t_k) − A₀‖_F
//! ref_x_m … tracking_error_m age_s [meas_* …] [tau_applied_* …]  as telemetry.csv
//! ```
//!
//! A quantity of w adjacent columns starting at column c is the view `[:, :, c..c + w]`, so
//! every group (η, ν, χ̂, τ, …) can be handed on without a copy ([`TelemetryArray::group`]). A
//! step at which some agent has no row (its last row after a restart at the very end) holds
//! NaN there. [`Memory`] also keeps every agent's W̄ at the end, one array (N, 3, P³).

use crate::model::weights::Knowledge;
use crate::output::columns::telemetry_columns;
use crate::output::figures::FigureError;
use crate::output::figures::run_dir::RunDir;
use crate::output::sink::{End, OutputError, Row, Sink};

/// The in-memory columns of the observer's estimate beyond telemetry.csv's three.
const EST_REST: [&str; 3] = ["est_u_m_s", "est_v_m_s", "est_r_rad_s"];
/// The column of ‖Âᵢ − A₀‖_F.
pub const A_HAT_ERROR: &str = "a_hat_error";

/// The quantities [`TelemetryArray::group`] knows, each a run of adjacent columns.
pub const GROUPS: [&str; 15] = [
    "eta",
    "nu",
    "chi_hat",
    "a_hat_error",
    "eta_ref",
    "leader_eta",
    "tau",
    "alpha",
    "nn",
    "f",
    "w_abs_sum",
    "tracking_error",
    "age",
    "measured",
    "tau_applied",
];

/// The telemetry of a run as an array (K, N, C) (module docs).
#[derive(Debug, Clone, PartialEq, Default)]
pub struct TelemetryArray {
    /// N.
    pub agents: usize,
    /// The column names, C of them.
    pub columns: Vec<String>,
    /// The step k of each of the K rows.
    pub steps: Vec<u64>,
    /// t_k of each of the K rows, s.
    pub t_s: Vec<f64>,
    /// K·N·C values, row-major (step, agent, column).
    pub values: Vec<f64>,
    /// Columns with no values (NaN throughout): those telemetry.csv does not hold, when
    /// read from a run directory ([`Memory::from_run`]); empty for a run's own.
    pub absent: Vec<String>,
}

impl TelemetryArray {
    /// K.
    pub fn rows(&self) -> usize {
        self.steps.len()
    }

    /// The index of column `name`.
    pub fn column(&self, name: &str) -> Option<usize> {
        self.columns.iter().position(|c| c == name)
    }

    /// The columns of the quantity `name` (`eta`, `nu`, `chi_hat`, `eta_ref`, `leader_eta`,
    /// `tau`, `alpha`, `nn`, `f`, `w_abs_sum`, `tracking_error`, `age`, `a_hat_error`,
    /// `measured` with noise, `tau_applied` with thrust limits): (first column, width).
    pub fn group(&self, name: &str) -> Option<(usize, usize)> {
        let (first, width) = match name {
            "eta" => ("x_m", 3),
            "nu" => ("u_m_s", 3),
            "chi_hat" => ("est_x_m", 6),
            "a_hat_error" => (A_HAT_ERROR, 1),
            "eta_ref" => ("ref_x_m", 3),
            "leader_eta" => ("leader_x_m", 3),
            "tau" => ("tau_u_n", 3),
            "alpha" => ("alpha_u_m_s", 3),
            "nn" => ("nn_1", 3),
            "f" => ("f_1", 3),
            "w_abs_sum" => ("w_abs_sum_1", 3),
            "tracking_error" => ("tracking_error_m", 1),
            "age" => ("age_s", 1),
            "measured" => ("meas_x_m", 6),
            "tau_applied" => ("tau_applied_u_n", 3),
            _ => return None,
        };
        Some((self.column(first)?, width))
    }

    /// The value of column `c` of agent index `a` at row `k`.
    pub fn get(&self, k: usize, a: usize, c: usize) -> f64 {
        let n = self.columns.len();
        self.values[(k * self.agents + a) * n + c]
    }
}

/// The in-memory sink (module docs).
#[derive(Debug, Clone, Default)]
pub struct Memory {
    /// The telemetry.
    pub telemetry: TelemetryArray,
    /// Every agent's W̄ at the end, (N, 3, P³) row-major: the learned one (learning), the one
    /// it ran on (recall, and agents that restarted); empty unless the run completed.
    pub wbar: Vec<f64>,
    /// P³, the neurons per output.
    pub neurons: usize,
    /// Where telemetry.csv's columns go: for each of its columns after `agent`, its column
    /// here.
    map: Vec<usize>,
    /// The column of `est_psi_rad` (the rest of χ̂ and ‖Â − A₀‖ follow it).
    est: usize,
}

impl Memory {
    /// An empty memory for `agents` agents whose telemetry has the noise and saturation
    /// columns as said.
    pub fn new(agents: usize, noise: bool, saturation: bool) -> Self {
        // telemetry.csv's columns after `t_s` and `agent`.
        let csv: Vec<&str> = telemetry_columns(noise, saturation).skip(2).collect();
        let mut columns: Vec<String> = Vec::with_capacity(csv.len() + EST_REST.len() + 1);
        for c in &csv {
            columns.push(c.to_string());
            if *c == "est_psi_rad" {
                columns.extend(EST_REST.iter().map(|s| s.to_string()));
                columns.push(A_HAT_ERROR.to_string());
            }
        }
        let map = csv
            .iter()
            .map(|c| columns.iter().position(|m| m == c).expect("a column"))
            .collect();
        let est = columns
            .iter()
            .position(|c| c == "est_psi_rad")
            .expect("a column");
        Self {
            telemetry: TelemetryArray {
                agents,
                columns,
                ..TelemetryArray::default()
            },
            wbar: Vec::new(),
            neurons: 0,
            map,
            est,
        }
    }

    /// The slab of row `step`: a new one (NaN) if `step` is later than the last.
    fn slab(&mut self, step: u64, t_s: f64) -> &mut [f64] {
        let t = &mut self.telemetry;
        let width = t.agents * t.columns.len();
        if t.steps.last() != Some(&step) {
            t.steps.push(step);
            t.t_s.push(t_s);
            t.values.resize(t.values.len() + width, f64::NAN);
        }
        let at = t.values.len() - width;
        &mut t.values[at..]
    }
}

impl Sink for Memory {
    fn row(&mut self, row: &Row<'_>) -> Result<(), OutputError> {
        let c = self.telemetry.columns.len();
        let idx = row.id as usize - 1;
        let map = std::mem::take(&mut self.map);
        let est = self.est;
        let slab = self.slab(row.step, row.t_s);
        let at = &mut slab[idx * c..(idx + 1) * c];
        for (&to, &v) in map.iter().zip(row.values) {
            at[to] = v;
        }
        at[est + 1..est + 4].copy_from_slice(&row.report.chi_hat.as_slice()[3..6]);
        at[est + 4] = row.a_hat_error;
        self.map = map;
        Ok(())
    }

    fn finish(&mut self, end: &End<'_>) -> Result<(), OutputError> {
        if let End::Completed { finals, .. } = end {
            self.neurons = finals.first().map_or(0, |f| f.wbar.len() / 3);
            self.wbar = finals.iter().flat_map(|f| f.wbar.iter().copied()).collect();
        }
        Ok(())
    }
}

impl Memory {
    /// The in-memory outputs of a run directory (`telemetry.csv` and, if present,
    /// `weights/`): the same array as the run's own [`Memory`], value for value (the CSV's
    /// numbers read back to the bit), except the columns telemetry.csv does not hold, which
    /// are NaN and listed in [`TelemetryArray::absent`] (the rest of χ̂ and ‖Â − A₀‖). W̄ is the
    /// learned one a learning run saved; empty for a recall run (it ran on another run's).
    pub fn from_run(run: &RunDir) -> Result<Self, FigureError> {
        let names = run.telemetry.names();
        let has = |c: &str| names.iter().any(|n| n == c);
        let agents = run.resolved.scenario.vehicles.len();
        let (noise, saturation) = (has("meas_x_m"), has("tau_applied_u_n"));
        let mut m = Memory::new(agents, noise, saturation);
        let dt = run.resolved.scenario.dt_s;
        // Every step that some agent has a row of, ascending.
        let mut steps: Vec<u64> = Vec::new();
        for a in run.telemetry.agents() {
            steps.extend(
                run.telemetry
                    .col(a, "t_s")
                    .iter()
                    .map(|t| (t / dt).round() as u64),
            );
        }
        steps.sort_unstable();
        steps.dedup();
        let c = m.telemetry.columns.len();
        let width = agents * c;
        m.telemetry.values = vec![f64::NAN; steps.len() * width];
        m.telemetry.t_s = steps.iter().map(|&k| k as f64 * dt).collect();
        let csv: Vec<&str> = telemetry_columns(noise, saturation).skip(2).collect();
        for a in run.telemetry.agents() {
            let idx = a as usize - 1;
            if idx >= agents {
                continue;
            }
            let t = run.telemetry.col(a, "t_s");
            // Each CSV row's row here, by its step.
            let rows: Vec<usize> = t
                .iter()
                .map(|tr| {
                    steps
                        .binary_search(&((tr / dt).round() as u64))
                        .expect("a step of the rows")
                })
                .collect();
            for (name, &to) in csv.iter().zip(&m.map) {
                for (&row, &v) in rows.iter().zip(run.telemetry.col(a, name)) {
                    m.telemetry.values[row * width + idx * c + to] = v;
                }
            }
            // t_k as the run computed it (k·h), the CSV's own where it has one.
            for (&row, &tr) in rows.iter().zip(t) {
                m.telemetry.t_s[row] = tr;
            }
        }
        m.telemetry.steps = steps;
        m.telemetry.absent = EST_REST
            .iter()
            .chain(std::iter::once(&A_HAT_ERROR))
            .map(|s| s.to_string())
            .collect();
        let wdir = run.dir.join("weights");
        if run.resolved.mode == crate::model::controller::Mode::Learn && wdir.is_dir() {
            let spec = run.resolved.scenario.lattice;
            let mut wbar = Vec::new();
            for i in 1..=agents as u32 {
                wbar.extend(Knowledge::load(&wdir, i, &spec)?.weights);
            }
            m.neurons = wbar.len() / (3 * agents.max(1));
            m.wbar = wbar;
        }
        Ok(m)
    }
}
