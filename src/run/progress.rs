//! What a run shows on stderr while it goes ([`Progress`]): a bar with simulated time,
//! steps/s, the real-time factor and an ETA on a terminal, a plain line every few seconds
//! otherwise, nothing when quiet. It reads the wall clock for the display only; the run
//! never does.

use std::io::IsTerminal;
use std::time::{Duration, Instant};

use crate::config::plan::Plan;

/// The progress display of one run (module docs); call [`Progress::step`] after every step.
pub struct Progress {
    bar: Option<indicatif::ProgressBar>,
    plain: bool,
    steps: u64,
    dt: f64,
    started: Instant,
    last_line: Instant,
    every: Duration,
}

impl Progress {
    /// The display of `plan`'s run: nothing if `quiet`; a bar on a terminal; else a line
    /// every `every_s` seconds.
    pub fn new(plan: &Plan, quiet: bool, every_s: f64) -> Self {
        let steps = plan.scenario.steps();
        let terminal = std::io::stderr().is_terminal();
        let bar = (!quiet && terminal).then(|| {
            let b = indicatif::ProgressBar::new(steps);
            b.set_style(
                indicatif::ProgressStyle::with_template(
                    "{bar:30.cyan/blue} {msg}, {per_sec}, ETA {eta}",
                )
                .expect("a valid template")
                .progress_chars("=> "),
            );
            b
        });
        Self {
            bar,
            plain: !quiet && !terminal,
            steps,
            dt: plan.scenario.dt_s,
            started: Instant::now(),
            last_line: Instant::now(),
            every: Duration::from_secs_f64(every_s.max(0.0)),
        }
    }

    /// Step k is done.
    pub fn step(&mut self, k: u64) {
        if !k.is_multiple_of(64) && k + 1 != self.steps {
            return;
        }
        let done = k + 1;
        let sim = done as f64 * self.dt;
        let wall = self.started.elapsed().as_secs_f64();
        let rtf = sim / wall.max(1e-9);
        if let Some(b) = &self.bar {
            b.set_position(done);
            b.set_message(format!(
                "t = {sim:.1}/{:.0} s, {rtf:.1}x real time",
                self.steps as f64 * self.dt
            ));
        } else if self.plain && self.last_line.elapsed() >= self.every {
            self.last_line = Instant::now();
            let eta = (self.steps - done) as f64 * self.dt / rtf;
            eprintln!(
                "supervisor: t = {sim:.1}/{:.0} s ({:.0} %), {:.0} steps/s, {rtf:.1}x real time, ETA {eta:.0} s",
                self.steps as f64 * self.dt,
                100.0 * done as f64 / self.steps as f64,
                done as f64 / wall.max(1e-9),
            );
        }
    }

    /// The run is over: the bar goes.
    pub fn finish(&self) {
        if let Some(b) = &self.bar {
            b.finish_and_clear();
        }
    }
}
