//! The run directory's files, a [`Sink`] ([`Files`]). In `OUT/` (one run per directory; a
//! new run replaces the previous run's files):
//! * `resolved.toml`: the scenario and topology actually used (written first);
//! * `telemetry.csv` (this and the next two with [`crate::output::Outputs::telemetry`]):
//!   one row per agent every `output.telemetry_interval_s` (columns in
//!   [`crate::output::columns::TELEMETRY_COLUMNS`]), flushed even when the run stops early;
//! * `weights_sample.csv`: eight individual weights per output and agent (the neurons around
//!   Z = 0, [`crate::output::columns::weights_sample_header`]) every
//!   `output.weights_sample_interval_s`;
//! * `links.csv`: on a channel that is not ideal (delay, period, loss, or a switching graph),
//!   one row per link every `output.telemetry_interval_s`: `t_s`, `agent` (the receiving
//!   i), `from` (j), `age_s` (age of the estimate i holds from j, s; `inf` if none has
//!   arrived yet), and the link's running counts `sent`, `delivered`, `lost` (a loss shows as
//!   a step of `lost`); only the links of the epoch at t_k;
//! * `weights/agent-<i>.wbar` (with [`crate::output::Outputs::weights`]): W̄ per agent
//!   (learning runs that complete; an agent that was restarted has learned nothing of its
//!   own and writes none). They are written into `weights.partial/` first, which becomes
//!   `weights/` only when the run completes, so an interrupted run leaves no new weights or
//!   all of them;
//! * `summary.json`: the [`crate::output::metrics::Summary`] (runs that complete), with every
//!   restart and link.
//!
//! Files other than the telemetry are written atomically (temporary file and rename).

use std::fs::File;
use std::io::{BufWriter, Write};
use std::path::{Path, PathBuf};

use crate::check::whole_steps;
use crate::config::plan::Plan;
use crate::model::agent::StepReport;
use crate::model::controller::Mode;
use crate::model::weights::{STAGING_DIR, discard_staged, publish_staged, write_atomic};
use crate::output::columns::{LINKS_COLUMNS, telemetry_header, weights_sample_header};
use crate::output::sink::{End, OutputError, Row, Sink, write_err};
use crate::world::channel::Monitor;

/// Removes the files a previous run left in `out` that this run will replace, so the
/// directory never mixes two runs.
fn clear_previous_run(out: &Path, mode: Mode) -> Result<(), OutputError> {
    for name in [
        "summary.json",
        "telemetry.csv",
        "weights_sample.csv",
        "resolved.toml",
        "report.md",
        "links.csv",
        crate::output::viewer::MCAP_FILE,
    ] {
        let p = out.join(name);
        if p.exists() {
            std::fs::remove_file(&p).map_err(write_err(&p))?;
        }
    }
    discard_staged(out);
    crate::output::ros2::bag::remove(out)?;
    let fdir = out.join("figures");
    if fdir.is_dir() {
        for e in std::fs::read_dir(&fdir).map_err(write_err(&fdir))? {
            let p = e.map_err(write_err(&fdir))?.path();
            if p.extension().is_some_and(|x| x == "png" || x == "svg") {
                std::fs::remove_file(&p).map_err(write_err(&p))?;
            }
        }
    }
    let wdir = out.join("weights");
    if mode == Mode::Learn && wdir.is_dir() {
        for e in std::fs::read_dir(&wdir).map_err(write_err(&wdir))? {
            let p = e.map_err(write_err(&wdir))?.path();
            if p.extension().is_some_and(|x| x == "wbar") {
                std::fs::remove_file(&p).map_err(write_err(&p))?;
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
    fn create(file: PathBuf, every: u64, header: &[String]) -> Result<Self, OutputError> {
        let f = File::create(&file).map_err(write_err(&file))?;
        let mut t = Self {
            w: BufWriter::with_capacity(1 << 16, f),
            file,
            every,
        };
        writeln!(t.w, "{}", header.join(",")).map_err(write_err(&t.file))?;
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
    ) -> Result<(), OutputError> {
        let mut num = ryu::Buffer::new();
        let mut line = String::with_capacity(640);
        line.push_str(num.format(t_s));
        line.push(',');
        line.push_str(&id.to_string());
        for v in values {
            line.push(',');
            line.push_str(num.format(*v));
        }
        writeln!(self.w, "{line}").map_err(write_err(&self.file))
    }

    /// A row written out as it is.
    fn line(&mut self, line: &str) -> Result<(), OutputError> {
        writeln!(self.w, "{line}").map_err(write_err(&self.file))
    }

    fn finish(mut self) -> Result<(), OutputError> {
        self.w.flush().map_err(write_err(&self.file))?;
        self.w.get_ref().sync_all().map_err(write_err(&self.file))
    }
}

/// The run directory's files (module docs).
pub struct Files {
    out: PathBuf,
    mode: Mode,
    dt: f64,
    telemetry: Option<CsvOut>,
    weights_sample: Option<CsvOut>,
    links: Option<CsvOut>,
    /// Whether `weights/` is written (learning runs).
    keep_weights: bool,
}

/// What the files of a run look like.
#[derive(Debug, Clone, Copy)]
pub struct Layout {
    /// `telemetry.csv`, `weights_sample.csv` and (on a channel that is not ideal)
    /// `links.csv`.
    pub telemetry: bool,
    /// `weights/`.
    pub weights: bool,
    /// The telemetry has the noise columns.
    pub noise: bool,
    /// The telemetry has the saturation columns.
    pub saturation: bool,
    /// The channel is not ideal.
    pub links: bool,
}

impl Files {
    /// Prepares `out` (replacing a previous run's files), writes `resolved` as
    /// `resolved.toml` and the CSV headers.
    pub fn create(
        plan: &Plan,
        out: &Path,
        resolved: &str,
        layout: Layout,
    ) -> Result<Self, OutputError> {
        let s = &plan.scenario;
        std::fs::create_dir_all(out).map_err(write_err(out))?;
        clear_previous_run(out, plan.mode)?;
        let resolved_path = out.join("resolved.toml");
        write_atomic(&resolved_path, resolved.as_bytes()).map_err(write_err(&resolved_path))?;
        let every = |v: f64| whole_steps(v, s.dt_s).expect("validated interval");
        let keep = layout.telemetry;
        let telemetry = keep
            .then(|| {
                CsvOut::create(
                    out.join("telemetry.csv"),
                    every(s.output.telemetry_interval_s),
                    &telemetry_header(layout.noise, layout.saturation),
                )
            })
            .transpose()?;
        let links = (keep && layout.links)
            .then(|| {
                let header: Vec<String> = LINKS_COLUMNS.iter().map(|c| c.to_string()).collect();
                CsvOut::create(
                    out.join("links.csv"),
                    every(s.output.telemetry_interval_s),
                    &header,
                )
            })
            .transpose()?;
        // A law other than the DDL's has no network: no weights to sample or keep.
        let learns = plan.learns();
        let weights_sample = (keep && learns)
            .then(|| {
                let lattice = crate::model::rbf::Lattice::new(s.lattice);
                CsvOut::create(
                    out.join("weights_sample.csv"),
                    every(s.output.weights_sample_interval_s),
                    &weights_sample_header(&lattice),
                )
            })
            .transpose()?;
        Ok(Self {
            out: out.to_path_buf(),
            mode: plan.mode,
            dt: s.dt_s,
            telemetry,
            weights_sample,
            links,
            keep_weights: layout.weights && learns,
        })
    }

    /// Flushes and syncs the CSV files.
    fn close(&mut self) -> Result<(), OutputError> {
        for csv in [
            self.telemetry.take(),
            self.weights_sample.take(),
            self.links.take(),
        ]
        .into_iter()
        .flatten()
        {
            csv.finish()?;
        }
        Ok(())
    }
}

impl Sink for Files {
    fn links(
        &mut self,
        k: u64,
        _positions: &[[f64; 2]],
        monitor: &Monitor,
    ) -> Result<(), OutputError> {
        let Some(csv) = self.links.as_mut().filter(|c| c.due(k)) else {
            return Ok(());
        };
        let t = k as f64 * self.dt;
        let (mut num, mut age_buf) = (ryu::Buffer::new(), ryu::Buffer::new());
        for idx in 0..monitor.agents() {
            for (j, age, st) in monitor.edges(idx) {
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
        Ok(())
    }

    fn report(&mut self, id: u32, report: &StepReport) -> Result<(), OutputError> {
        match self.weights_sample.as_mut().filter(|w| w.due(report.step)) {
            Some(w) => w.row(report.t_s, id, report.w_sample.iter()),
            None => Ok(()),
        }
    }

    fn row(&mut self, row: &Row<'_>) -> Result<(), OutputError> {
        match self.telemetry.as_mut() {
            Some(t) => t.row(row.t_s, row.id, row.values),
            None => Ok(()),
        }
    }

    fn finish(&mut self, end: &End<'_>) -> Result<(), OutputError> {
        let End::Completed {
            summary, learned, ..
        } = end
        else {
            discard_staged(&self.out);
            return self.close();
        };
        self.close()?;
        if self.mode == Mode::Learn && !self.keep_weights {
            discard_staged(&self.out);
        } else if self.mode == Mode::Learn {
            // Every W̄ goes into the staging directory first, then the whole set becomes
            // weights/ at once.
            let staging = self.out.join(STAGING_DIR);
            std::fs::create_dir_all(&staging).map_err(write_err(&staging))?;
            for k in learned.iter() {
                k.save(&staging)?;
            }
            publish_staged(&self.out).map_err(write_err(&self.out.join("weights")))?;
        }
        let path = self.out.join("summary.json");
        let json = serde_json::to_string_pretty(summary).expect("the summary serialises");
        write_atomic(&path, format!("{json}\n").as_bytes()).map_err(write_err(&path))
    }
}
