//! What a sweep shows while it runs: a progress bar over the runs with an ETA on a terminal,
//! a plain line per finished run otherwise, nothing when quiet.

use std::io::{IsTerminal, Write};
use std::time::Instant;

use super::table::{RunResult, Status};

/// Told what a sweep does, as it does it.
pub trait Progress {
    /// `runs` in all, `skipped` of them complete already, `work` units to do (agent-steps
    /// weighted by the network size).
    fn started(&mut self, runs: usize, skipped: usize, work: u64);
    /// `done` units of work done so far (a few times a second).
    fn tick(&mut self, done: u64);
    /// A run finished; `what` names its parameters.
    fn finished(&mut self, outcome: &RunResult, what: &str);
    /// The last run finished (or the sweep was stopped).
    fn done(&mut self);
}

/// Shows nothing.
pub struct Silent;

impl Progress for Silent {
    fn started(&mut self, _: usize, _: usize, _: u64) {}
    fn tick(&mut self, _: u64) {}
    fn finished(&mut self, _: &RunResult, _: &str) {}
    fn done(&mut self) {}
}

/// On stderr: a bar redrawn in place on a terminal, else one line per finished run.
pub struct Console {
    terminal: bool,
    started: Instant,
    runs: usize,
    finished: usize,
    work: u64,
    done: u64,
    bad: usize,
}

impl Default for Console {
    fn default() -> Self {
        Self::new()
    }
}

/// `h:mm:ss`.
pub fn clock(s: f64) -> String {
    let s = s.max(0.0).round() as u64;
    format!("{}:{:02}:{:02}", s / 3600, s / 60 % 60, s % 60)
}

impl Console {
    /// A bar if stderr is a terminal, lines otherwise.
    pub fn new() -> Self {
        Self {
            terminal: std::io::stderr().is_terminal(),
            started: Instant::now(),
            runs: 0,
            finished: 0,
            work: 0,
            done: 0,
            bad: 0,
        }
    }

    fn eta(&self) -> String {
        if self.done == 0 {
            return "--:--:--".into();
        }
        let t = self.started.elapsed().as_secs_f64();
        clock(t * (self.work.saturating_sub(self.done)) as f64 / self.done as f64)
    }

    fn bar(&self) {
        if !self.terminal {
            return;
        }
        let frac = if self.work == 0 {
            1.0
        } else {
            (self.done as f64 / self.work as f64).min(1.0)
        };
        let width = 30;
        let full = (frac * width as f64) as usize;
        let mut e = std::io::stderr().lock();
        let _ = write!(
            e,
            "\r\x1b[2K[{}{}] {}/{} runs{} {:.0}%  elapsed {}  ETA {}",
            "#".repeat(full),
            "-".repeat(width - full),
            self.finished,
            self.runs,
            if self.bad > 0 {
                format!(" ({} not ok)", self.bad)
            } else {
                String::new()
            },
            100.0 * frac,
            clock(self.started.elapsed().as_secs_f64()),
            self.eta()
        );
        let _ = e.flush();
    }
}

impl Progress for Console {
    fn started(&mut self, runs: usize, skipped: usize, work: u64) {
        self.runs = runs;
        self.finished = skipped;
        self.work = work;
        self.started = Instant::now();
        if skipped > 0 {
            eprintln!(
                "sweep: {skipped} of {runs} runs are complete already; running the other {}",
                runs - skipped
            );
        }
        self.bar();
    }

    fn tick(&mut self, done: u64) {
        self.done = done;
        self.bar();
    }

    fn finished(&mut self, o: &RunResult, what: &str) {
        self.finished += 1;
        if o.status != Status::Ok {
            self.bad += 1;
        }
        let line = format!(
            "run {}/{} [{}] {} in {:.1} s: {what}{}",
            self.finished,
            self.runs,
            o.index,
            o.status.as_str(),
            o.wall_s,
            match (&o.kpi, o.status) {
                (Some(k), _) => format!(
                    " -> worst tracking RMS {:.3e} m, observer {:.2e}",
                    k.tracking_rms_m_max, k.observer_error_final_max
                ),
                (None, _) => format!(" -> {}", o.reason),
            }
        );
        if self.terminal {
            if o.status != Status::Ok {
                eprintln!("\r\x1b[2K{line}");
            }
            self.bar();
        } else {
            eprintln!("sweep: {line}");
        }
    }

    fn done(&mut self) {
        if self.terminal {
            eprintln!();
        }
    }
}
