//! Why a sweep did not complete ([`SweepError`]), and its exit status.

use std::path::PathBuf;

use crate::output::figures::FigureError;
use crate::run::signals::Signal;

/// Why a sweep did not complete.
#[derive(Debug, thiserror::Error)]
pub enum SweepError {
    /// The sweep file could not be read.
    #[error("{file}: cannot read the sweep: {source}")]
    Read {
        /// The file.
        file: String,
        /// The I/O error.
        source: std::io::Error,
    },
    /// Not TOML, or not the schema.
    #[error("{file}: {message}")]
    Parse {
        /// The file.
        file: String,
        /// The parser's message.
        message: String,
    },
    /// Keys, values or runs that cannot be run; nothing was written.
    #[error("{file}: invalid sweep:{}", crate::check::bullet_list(problems))]
    Invalid {
        /// The file.
        file: String,
        /// One line per problem, naming the axis or the run.
        problems: Vec<String>,
    },
    /// The output directory holds a sweep already.
    #[error("{dir} holds a sweep already: --resume to finish it, --fresh to replace it, or another --out", dir = dir.display())]
    Exists {
        /// The directory.
        dir: PathBuf,
    },
    /// `--resume` with another sweep file than the one the directory was started with.
    #[error("{dir} was started with another sweep file than {file} (its copy is {dir}/sweep.toml): resume with that one, or --fresh", dir = dir.display(), file = file.display())]
    Changed {
        /// The directory.
        dir: PathBuf,
        /// The sweep file given.
        file: PathBuf,
    },
    /// Options that do not go together, or a run or shard that is not the sweep's; nothing
    /// was run or written. The message names the option and the value.
    #[error("{0}")]
    Conflict(String),
    /// `--collect` in a directory that holds no sweep.
    #[error("{dir} holds no sweep (no {dir}/sweep.toml): run the sweep, or its parts, into it first", dir = dir.display())]
    NoSweep {
        /// The directory.
        dir: PathBuf,
    },
    /// `--collect` found runs without a complete result: the outputs were written from the
    /// others, and the missing runs are named.
    #[error("{count} of {total} runs have no result yet in {dir}: {missing}; sweep.csv, the figures and report.md have the other runs (run the missing ones with --runs {missing}, then --collect again)", dir = dir.display())]
    Incomplete {
        /// The missing runs, as `--runs` takes them (`3,5-9`).
        missing: String,
        /// How many.
        count: usize,
        /// The runs in all.
        total: usize,
        /// The directory.
        dir: PathBuf,
    },
    /// Writing an output failed.
    #[error("{file}: {source}", file = file.display())]
    Output {
        /// The file.
        file: PathBuf,
        /// The I/O error.
        source: std::io::Error,
    },
    /// Drawing the figures failed.
    #[error(transparent)]
    Figure(#[from] FigureError),
    /// SIGINT or SIGTERM stopped the sweep; the finished runs and their rows are kept.
    #[error("stopped by {signal}: {finished} of {total} runs finished (sweep.csv has their rows); `--resume` runs the rest into {dir}", dir = dir.display())]
    Interrupted {
        /// Which signal.
        signal: Signal,
        /// Runs finished.
        finished: usize,
        /// Runs in all.
        total: usize,
        /// The output directory.
        dir: PathBuf,
    },
}

impl SweepError {
    /// The process exit status ([`crate::exit`]).
    pub fn exit_status(&self) -> u8 {
        use crate::exit;
        match self {
            SweepError::Read { .. }
            | SweepError::Parse { .. }
            | SweepError::Invalid { .. }
            | SweepError::Exists { .. }
            | SweepError::Changed { .. }
            | SweepError::Conflict(_)
            | SweepError::NoSweep { .. } => exit::BAD_INPUT,
            SweepError::Incomplete { .. } => exit::INCOMPLETE,
            SweepError::Output { .. } => exit::FAILURE,
            SweepError::Figure(f) => f.exit_status(),
            SweepError::Interrupted {
                signal: Signal::Int,
                ..
            } => exit::SIGINT,
            SweepError::Interrupted { .. } => exit::SIGTERM,
        }
    }
}
