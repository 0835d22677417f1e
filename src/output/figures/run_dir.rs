//! A run directory (`OUT/`), loaded from its files alone for the paper's figures (Figs. 4–10),
//! the animation, `report.md` and `compare`: `resolved.toml` and `telemetry.csv` are
//! required; `summary.json` (restarts), `weights_sample.csv` (Fig. 8) and `links.csv` (the
//! `links` figure) are read when present (`weights/`, W̄ for Fig. 9, is read where it is
//! drawn).

use std::path::{Path, PathBuf};

use super::FigureError;
use super::csv::CsvTable;
use crate::config::plan::Resolved;
use crate::output::metrics::Summary;

/// A run directory, loaded.
#[derive(Debug, Clone)]
pub struct RunDir {
    /// The directory.
    pub dir: PathBuf,
    /// Its `resolved.toml`.
    pub resolved: Resolved,
    /// Its `summary.json`, if the run completed.
    pub summary: Option<Summary>,
    /// `telemetry.csv`.
    pub telemetry: CsvTable,
    /// `weights_sample.csv`, if present.
    pub weights_sample: Option<CsvTable>,
    /// `links.csv`, if present (a channel that is not ideal).
    pub links: Option<CsvTable>,
}

/// The text of `file`.
fn read(file: &Path) -> Result<String, FigureError> {
    std::fs::read_to_string(file).map_err(|source| FigureError::Read {
        file: file.to_path_buf(),
        source,
    })
}

impl RunDir {
    /// Loads `dir`: `resolved.toml` and `telemetry.csv` are required.
    pub fn load(dir: &Path) -> Result<Self, FigureError> {
        let not_a_run = |why: &str| FigureError::NotARun {
            dir: dir.to_path_buf(),
            why: why.into(),
        };
        if !dir.is_dir() {
            return Err(not_a_run("no such directory"));
        }
        for f in ["resolved.toml", "telemetry.csv"] {
            if !dir.join(f).is_file() {
                return Err(not_a_run(&format!("it has no {f}")));
            }
        }
        let (resolved, _) =
            Resolved::load(&dir.join("resolved.toml")).map_err(|e| FigureError::Parse {
                file: dir.join("resolved.toml"),
                why: e.to_string(),
            })?;
        let tfile = dir.join("telemetry.csv");
        let telemetry = CsvTable::parse(&read(&tfile)?, &tfile)?;
        if telemetry.agents().is_empty() {
            return Err(not_a_run("telemetry.csv holds no rows"));
        }
        let summary = match dir.join("summary.json") {
            f if f.is_file() => {
                Some(
                    serde_json::from_str(&read(&f)?).map_err(|e| FigureError::Parse {
                        file: f.clone(),
                        why: e.to_string(),
                    })?,
                )
            }
            _ => None,
        };
        let wfile = dir.join("weights_sample.csv");
        let weights_sample = match wfile.is_file() {
            true => Some(CsvTable::parse(&read(&wfile)?, &wfile)?),
            false => None,
        };
        let lfile = dir.join("links.csv");
        let links = match lfile.is_file() {
            true => Some(CsvTable::parse(&read(&lfile)?, &lfile)?),
            false => None,
        };
        Ok(Self {
            dir: dir.to_path_buf(),
            resolved,
            summary,
            telemetry,
            weights_sample,
            links,
        })
    }

    /// The agents in the telemetry, ascending.
    pub fn agents(&self) -> Vec<u32> {
        self.telemetry.agents()
    }
}
