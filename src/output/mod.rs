//! What a run produces. The run loop ([`crate::run::lockstep`]) hands every step to the
//! [`recorder::Recorder`], which evaluates it against the truth (tracking error to the true
//! reference, the unknown F one step late, the links' ages; [`metrics`]) and feeds what came
//! out to the [`Sink`]s the caller asked for ([`Outputs`]):
//!
//! * [`files::Files`]: the run directory's files (`telemetry.csv`, `weights_sample.csv`,
//!   `links.csv`, `summary.json`, `weights/`, `resolved.toml`);
//! * [`viewer::Viewer`]: `run.mcap` and the live Foxglove view;
//! * [`memory::Memory`]: the telemetry as columns in memory (and W̄ per agent), for a caller
//!   that wants the numbers rather than files;
//! * [`ros2::Topics`]: the ROS 2 bag `rosbag/` and the live ROS 2 topics.
//!
//! Every sink gets the same rows from the same reports, whichever backend computed them, so
//! every backend writes the same files and the same columns. The paper's figures and
//! `report.md` are drawn from the run directory afterwards ([`figures`], [`report`]).

pub mod columns;
pub mod figures;
pub mod files;
pub mod memory;
pub mod metrics;
pub mod recorder;
pub mod report;
pub mod ros2;
pub mod sink;
pub mod viewer;

use std::path::PathBuf;

pub use sink::{End, FinalAgent, OutputError, Row, Sink};

/// What a run produces besides its outcome (the summary and the final states, which every
/// run returns).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Outputs {
    /// The run directory (a new run replaces a previous run's files there): `resolved.toml`
    /// and `summary.json`, and the files below. `None`: nothing is written.
    pub dir: Option<PathBuf>,
    /// With `dir`: `telemetry.csv`, `weights_sample.csv` and `links.csv`.
    pub telemetry: bool,
    /// With `dir`: `weights/agent-<i>.wbar` (learning runs).
    pub weights: bool,
    /// With `dir`: `run.mcap` ([`viewer`]).
    pub mcap: bool,
    /// With `dir` and `telemetry`: the paper's figures (`figures/`) and `report.md`, drawn
    /// at the end for this agent's weight and approximation figures.
    pub figures: Option<u32>,
    /// Serve the run live over the Foxglove WebSocket protocol on this address (the `live`
    /// feature).
    pub live: Option<std::net::SocketAddr>,
    /// Keep the telemetry in memory ([`memory::Memory`], returned in the outcome).
    pub memory: bool,
    /// With `dir`: the ROS 2 bag `rosbag/` ([`ros2::bag`]; also when the scenario's
    /// `output.ros2_bag` is true).
    pub ros2_bag: bool,
    /// Publish the run's ROS 2 topics live over zenoh ([`ros2::live`], the `ros2` feature).
    pub ros2: Option<ros2::Ros2>,
}

impl Outputs {
    /// Every file of a run in `dir` (`supervisor` adds the figures and the report).
    pub fn files(dir: impl Into<PathBuf>) -> Self {
        Self {
            dir: Some(dir.into()),
            telemetry: true,
            weights: true,
            mcap: true,
            figures: None,
            live: None,
            memory: false,
            ros2_bag: false,
            ros2: None,
        }
    }

    /// Nothing on disk: the telemetry and W̄ in memory only.
    pub fn memory() -> Self {
        Self {
            dir: None,
            telemetry: false,
            weights: false,
            mcap: false,
            figures: None,
            live: None,
            memory: true,
            ros2_bag: false,
            ros2: None,
        }
    }

    /// `resolved.toml` and `summary.json` in `dir`, nothing else (a sweep adds what it keeps).
    pub fn summary_only(dir: impl Into<PathBuf>) -> Self {
        Self {
            dir: Some(dir.into()),
            telemetry: false,
            weights: false,
            mcap: false,
            figures: None,
            live: None,
            memory: false,
            ros2_bag: false,
            ros2: None,
        }
    }
}
