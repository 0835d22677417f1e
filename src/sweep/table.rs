//! `sweep.csv`: one row per finished run, its parameters, status and KPIs aggregated over
//! the agents (module docs of [`crate::sweep`] list the columns).

use std::fmt::Write as _;

use serde::{Deserialize, Serialize};

use super::spec::{Point, Sweep, show};
use crate::output::metrics::{ErrorSeries, Summary};

/// How a run ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Status {
    /// Every step, summary.json written.
    Ok,
    /// A vehicle diverged (the run stopped; no summary).
    Diverged,
    /// Anything else stopped it (an agent that could not be restarted, a panic, writing).
    Failed,
}

impl Status {
    /// Its name in `sweep.csv`.
    pub fn as_str(self) -> &'static str {
        match self {
            Status::Ok => "ok",
            Status::Diverged => "diverged",
            Status::Failed => "failed",
        }
    }
}

/// A run's KPIs, over its agents (`Default`: all zero).
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct Kpi {
    /// N.
    pub agents: u32,
    /// Mean over agents of the tracking RMS (metrics window), m.
    pub tracking_rms_m_mean: f64,
    /// Its max.
    pub tracking_rms_m_max: f64,
    /// Max over agents of the max tracking error (metrics window), m.
    pub tracking_max_m_max: f64,
    /// Mean over agents of the convergence time, s (inf if one never converged; `null` in
    /// JSON).
    #[serde(with = "inf_as_null")]
    pub convergence_s_mean: f64,
    /// Its max.
    #[serde(with = "inf_as_null")]
    pub convergence_s_max: f64,
    /// Mean over agents of the final max |χ̂ᵢ − χ₀|.
    pub observer_error_final_mean: f64,
    /// Its max.
    pub observer_error_final_max: f64,
    /// Max over agents and outputs of the approximation's relative RMS.
    pub approx_rel_rms_max: f64,
    /// Max over agents of the peak commanded |τ|: surge, N; sway, N; yaw, N·m.
    pub tau_peak: [f64; 3],
    /// Mean over agents of the IAE, m·s.
    #[serde(default)]
    pub iae_m_s_mean: f64,
    /// Mean over agents of the ITAE, m·s².
    #[serde(default)]
    pub itae_m_s2_mean: f64,
    /// Mean over agents of the control effort ∫‖τ‖² dt, N²·s.
    #[serde(default)]
    pub effort_n2_s_mean: f64,
    /// Max over agents of the settled RMS, m (inf if one never settled; `null` in JSON).
    #[serde(default, with = "inf_as_null")]
    pub settled_rms_m_max: f64,
    /// Max over agents of the median QP solve time of the `mpc` law, s (0 under a law that
    /// solves nothing). Wall clock: it differs from rerun to rerun.
    #[serde(default)]
    pub solve_time_median_s_max: f64,
    /// Max over agents of the longest step-mean solve time, s (0 as above).
    #[serde(default)]
    pub solve_time_max_s: f64,
    /// Messages sent: transmissions on the shared medium (each reaches every vehicle), sends
    /// on a link summed over the links on the per-link medium.
    #[serde(default)]
    pub messages_sent: f64,
    /// Their bits.
    #[serde(default)]
    pub bits_sent: f64,
    /// Messages received from in-neighbours (summed over the receivers).
    #[serde(default)]
    pub messages_received: f64,
    /// Messages lost (to the SNR, collisions and the half-duplex modem on the shared
    /// medium; to the links' loss on the per-link one).
    #[serde(default)]
    pub messages_lost: f64,
    /// Of them, lost to collisions (shared medium; 0 otherwise).
    #[serde(default)]
    pub lost_collision: f64,
    /// Of them, lost because the receiver was transmitting (shared medium; 0 otherwise).
    #[serde(default)]
    pub lost_half_duplex: f64,
    /// The shared medium's utilisation (Σ airtime / duration; 0 on the per-link medium).
    #[serde(default)]
    pub medium_utilisation: f64,
    /// The run's final_state_sha256.
    pub final_state_sha256: String,
    /// The fleet's mean tracking error over the run, sampled (summary.json's
    /// `tracking_error_series`; in result.json, not in sweep.csv).
    #[serde(default, skip_serializing_if = "ErrorSeries::is_empty")]
    pub error_series: ErrorSeries,
}

/// "Never" (inf) as JSON's `null`, which is how serde_json writes it.
mod inf_as_null {
    use serde::{Deserialize, Deserializer, Serializer};

    pub fn serialize<S: Serializer>(v: &f64, s: S) -> Result<S::Ok, S::Error> {
        if v.is_finite() {
            s.serialize_f64(*v)
        } else {
            s.serialize_none()
        }
    }

    pub fn deserialize<'de, D: Deserializer<'de>>(d: D) -> Result<f64, D::Error> {
        Ok(Option::<f64>::deserialize(d)?.unwrap_or(f64::INFINITY))
    }
}

/// NaN-safe max (NaN wins: it must show).
fn max(a: f64, b: f64) -> f64 {
    if a.is_nan() || b.is_nan() {
        f64::NAN
    } else {
        a.max(b)
    }
}

impl Kpi {
    /// The KPIs of a completed run.
    pub fn of(s: &Summary) -> Self {
        let n = s.agents.len().max(1) as f64;
        let (mut k, mut conv_sum, mut obs_sum, mut rms_sum) = (
            Kpi {
                agents: s.agents.len() as u32,
                tracking_rms_m_mean: 0.0,
                tracking_rms_m_max: 0.0,
                tracking_max_m_max: 0.0,
                convergence_s_mean: 0.0,
                convergence_s_max: 0.0,
                observer_error_final_mean: 0.0,
                observer_error_final_max: 0.0,
                approx_rel_rms_max: 0.0,
                tau_peak: [0.0; 3],
                iae_m_s_mean: 0.0,
                itae_m_s2_mean: 0.0,
                effort_n2_s_mean: 0.0,
                settled_rms_m_max: 0.0,
                solve_time_median_s_max: 0.0,
                solve_time_max_s: 0.0,
                messages_sent: 0.0,
                bits_sent: 0.0,
                messages_received: 0.0,
                messages_lost: 0.0,
                lost_collision: 0.0,
                lost_half_duplex: 0.0,
                medium_utilisation: 0.0,
                final_state_sha256: s.final_state_sha256.clone(),
                error_series: s.tracking_error_series.clone(),
            },
            0.0,
            0.0,
            0.0,
        );
        let mean = |f: fn(&crate::output::metrics::AgentSummary) -> f64| {
            s.agents.iter().map(f).sum::<f64>() / n
        };
        k.iae_m_s_mean = mean(|a| a.iae_m_s);
        k.itae_m_s2_mean = mean(|a| a.itae_m_s2);
        k.effort_n2_s_mean = mean(|a| a.effort_n2_s);
        for a in &s.agents {
            rms_sum += a.tracking_rms_m;
            k.tracking_rms_m_max = max(k.tracking_rms_m_max, a.tracking_rms_m);
            k.tracking_max_m_max = max(k.tracking_max_m_max, a.tracking_max_m);
            let c = a.convergence_s.unwrap_or(f64::INFINITY);
            conv_sum += c;
            k.convergence_s_max = max(k.convergence_s_max, c);
            obs_sum += a.observer_error_final;
            k.observer_error_final_max = max(k.observer_error_final_max, a.observer_error_final);
            for x in a.approx_rel_rms {
                k.approx_rel_rms_max = max(k.approx_rel_rms_max, x);
            }
            for (p, t) in k.tau_peak.iter_mut().zip(a.tau_peak) {
                *p = max(*p, t);
            }
            k.settled_rms_m_max = max(
                k.settled_rms_m_max,
                a.settled_rms_m.unwrap_or(f64::INFINITY),
            );
            k.solve_time_median_s_max = max(
                k.solve_time_median_s_max,
                a.solve_time_median_s.unwrap_or(0.0),
            );
            k.solve_time_max_s = max(k.solve_time_max_s, a.solve_time_max_s.unwrap_or(0.0));
        }
        k.tracking_rms_m_mean = rms_sum / n;
        k.convergence_s_mean = conv_sum / n;
        k.observer_error_final_mean = obs_sum / n;
        match &s.medium {
            Some(m) => {
                let t = m.totals();
                k.messages_sent = t.sent as f64;
                k.bits_sent = t.bits_sent as f64;
                k.messages_received = t.received as f64;
                k.messages_lost = (t.lost_snr + t.lost_collision + t.lost_half_duplex) as f64;
                k.lost_collision = t.lost_collision as f64;
                k.lost_half_duplex = t.lost_half_duplex as f64;
                k.medium_utilisation = m.utilisation;
            }
            None => {
                let sent: u64 = s.links.iter().map(|l| l.sent).sum();
                k.messages_sent = sent as f64;
                k.bits_sent = sent as f64 * f64::from(s.message_bits);
                k.messages_received = s.links.iter().map(|l| l.delivered).sum::<u64>() as f64;
                k.messages_lost = s.links.iter().map(|l| l.lost).sum::<u64>() as f64;
            }
        }
        k
    }
}

pub use super::columns::KPI_COLUMNS;

impl Kpi {
    /// All twenty-four KPI values, in [`KPI_COLUMNS`] order.
    pub fn all(&self) -> [f64; 24] {
        [
            self.tracking_rms_m_mean,
            self.tracking_rms_m_max,
            self.tracking_max_m_max,
            self.convergence_s_mean,
            self.convergence_s_max,
            self.observer_error_final_mean,
            self.observer_error_final_max,
            self.approx_rel_rms_max,
            self.tau_peak[0],
            self.tau_peak[1],
            self.tau_peak[2],
            self.iae_m_s_mean,
            self.itae_m_s2_mean,
            self.effort_n2_s_mean,
            self.settled_rms_m_max,
            self.solve_time_median_s_max,
            self.solve_time_max_s,
            self.messages_sent,
            self.bits_sent,
            self.messages_received,
            self.messages_lost,
            self.lost_collision,
            self.lost_half_duplex,
            self.medium_utilisation,
        ]
    }
}

/// The result of a finished run (`runs/<index>/result.json`; a row of `sweep.csv`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RunResult {
    /// The run's index.
    pub index: usize,
    /// Each axis's value as shown (in axis order), for checking on `--resume`.
    pub params: Vec<String>,
    /// Its seed (`None`: the scenario's).
    pub seed: Option<u64>,
    /// How it ended.
    pub status: Status,
    /// Why it did not complete (empty when it did).
    pub reason: String,
    /// Wall time of the run, s.
    pub wall_s: f64,
    /// Its KPIs (completed runs).
    pub kpi: Option<Kpi>,
}

/// The parameters of `point` as shown.
pub fn params(point: &Point) -> Vec<String> {
    point.values.iter().map(show).collect()
}

/// A CSV field: quoted when it holds a comma, a quote or a line break.
fn field(s: &str) -> String {
    if s.contains([',', '"', '\n', '\r']) {
        format!("\"{}\"", s.replace('"', "\"\""))
    } else {
        s.to_string()
    }
}

/// `sweep.csv` of `outcomes` (sorted by index).
pub fn csv(sweep: &Sweep, outcomes: &[RunResult]) -> String {
    let mut header: Vec<String> = vec!["index".into()];
    header.extend(sweep.axes.iter().map(|a| field(&a.key)));
    header.extend(
        ["seed", "status", "reason", "wall_s", "agents"]
            .iter()
            .map(|s| s.to_string()),
    );
    header.extend(KPI_COLUMNS.iter().map(|(c, _)| c.to_string()));
    header.push("final_state_sha256".into());
    let mut out = header.join(",");
    out.push('\n');
    let mut num = ryu::Buffer::new();
    for o in outcomes {
        let _ = write!(out, "{}", o.index);
        for p in &o.params {
            let _ = write!(out, ",{}", field(p));
        }
        let _ = write!(
            out,
            ",{},{},{},{}",
            o.seed.map_or(String::new(), |s| s.to_string()),
            o.status.as_str(),
            field(&o.reason),
            num.format(o.wall_s)
        );
        match &o.kpi {
            Some(k) => {
                let _ = write!(out, ",{}", k.agents);
                for v in k.all() {
                    let _ = write!(out, ",{}", num.format(v));
                }
                let _ = write!(out, ",{}", k.final_state_sha256);
            }
            None => out.push_str(&",".repeat(KPI_COLUMNS.len() + 2)),
        }
        out.push('\n');
    }
    out
}

/// How `--list` prints the planned runs.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum ListFormat {
    /// `index`, one column per axis, `seed`: sweep.csv's first columns.
    #[default]
    Csv,
    /// An array of `{"index", "params": {axis: value}, "seed"}`.
    Json,
}

impl std::str::FromStr for ListFormat {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        match s {
            "csv" => Ok(ListFormat::Csv),
            "json" => Ok(ListFormat::Json),
            other => Err(format!("{other:?} is not a list format (csv, json)")),
        }
    }
}

/// The runs of `sweep` (every point: index, axis values, seed) in `format`.
pub fn listing(sweep: &Sweep, format: ListFormat) -> String {
    let points = sweep.points();
    match format {
        ListFormat::Csv => {
            let mut header: Vec<String> = vec!["index".into()];
            header.extend(sweep.axes.iter().map(|a| field(&a.key)));
            header.push("seed".into());
            let mut out = header.join(",");
            out.push('\n');
            for p in &points {
                let _ = write!(out, "{}", p.index);
                for v in params(p) {
                    let _ = write!(out, ",{}", field(&v));
                }
                let _ = writeln!(out, ",{}", p.seed.map_or(String::new(), |s| s.to_string()));
            }
            out
        }
        ListFormat::Json => {
            let rows: Vec<serde_json::Value> = points
                .iter()
                .map(|p| {
                    let params: serde_json::Map<String, serde_json::Value> = sweep
                        .axes
                        .iter()
                        .zip(&p.values)
                        .map(|(a, v)| {
                            (
                                a.key.clone(),
                                serde_json::to_value(v).unwrap_or(serde_json::Value::Null),
                            )
                        })
                        .collect();
                    serde_json::json!({"index": p.index, "params": params, "seed": p.seed})
                })
                .collect();
            let mut out = serde_json::to_string_pretty(&rows).expect("a listing serialises");
            out.push('\n');
            out
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn an_outcome_reads_back_as_written_never_converged_included() {
        let o = RunResult {
            index: 3,
            params: vec!["a,b".into()],
            seed: Some(1),
            status: Status::Ok,
            reason: String::new(),
            wall_s: 0.5,
            kpi: Some(Kpi {
                agents: 2,
                tracking_rms_m_mean: 1.0,
                tracking_rms_m_max: 2.0,
                tracking_max_m_max: 3.0,
                convergence_s_mean: f64::INFINITY,
                convergence_s_max: f64::INFINITY,
                observer_error_final_mean: 0.1,
                observer_error_final_max: 0.2,
                approx_rel_rms_max: 0.3,
                tau_peak: [1.0, 2.0, 3.0],
                iae_m_s_mean: 4.0,
                itae_m_s2_mean: 5.0,
                effort_n2_s_mean: 6.0,
                settled_rms_m_max: f64::INFINITY,
                solve_time_median_s_max: 7e-4,
                solve_time_max_s: 2e-3,
                messages_sent: 10.0,
                bits_sent: 26880.0,
                messages_received: 9.0,
                messages_lost: 1.0,
                lost_collision: 0.0,
                lost_half_duplex: 0.0,
                medium_utilisation: 0.0,
                final_state_sha256: "ab".into(),
                error_series: ErrorSeries {
                    t_s: vec![0.0, 1.0],
                    mean_m: vec![2.0, 0.5],
                },
            }),
        };
        let json = serde_json::to_string(&o).unwrap();
        assert!(json.contains("\"convergence_s_max\":null"), "{json}");
        assert!(json.contains("\"settled_rms_m_max\":null"), "{json}");
        assert_eq!(serde_json::from_str::<RunResult>(&json).unwrap(), o);
        // A field with a comma is quoted in the CSV.
        assert_eq!(field("a,b"), "\"a,b\"");
        assert_eq!(field("say \"x\""), "\"say \"\"x\"\"\"");
        assert_eq!(field("plain"), "plain");
    }
}
