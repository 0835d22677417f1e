//! SIGINT and SIGTERM as a request to stop, seen by every run of the process.
//!
//! Until [`catch_termination_signals`] is called the signals keep their default action (the
//! process dies, leaving what it had flushed; `supervisor` calls it for every run, so that a
//! stopped run finishes its outputs and run.mcap). From then on iceoryx2's
//! handler catches them and [`stop_requested`] reports the first one, every time it is asked
//! and to every caller (it is latched, not consumed), so several runs in one process (a sweep's
//! jobs) all stop: the multi-process backend while it waits for its agents, and the run loop
//! ([`crate::run::lockstep::drive`]) at the next step boundary, with
//! [`crate::run::error::RunError::Interrupted`].

use std::sync::atomic::{AtomicBool, AtomicU8, Ordering};

/// A signal that stopped a run.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Signal {
    /// SIGINT.
    Int,
    /// SIGTERM.
    Term,
}

impl std::fmt::Display for Signal {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            Signal::Int => "SIGINT",
            Signal::Term => "SIGTERM",
        })
    }
}

static CAUGHT: AtomicBool = AtomicBool::new(false);
/// 0: none yet; 1: SIGINT; 2: SIGTERM.
static LATCH: AtomicU8 = AtomicU8::new(0);

/// Installs iceoryx2's SIGINT/SIGTERM handler now (it is otherwise installed on first use):
/// from then on the signals only stop runs in order ([`stop_requested`]) instead of killing
/// the process.
pub fn catch_termination_signals() {
    // The first call of the handler's singleton installs it; nothing has arrived yet.
    let _ = iceoryx2_bb_posix::signal::SignalHandler::termination_requested();
    CAUGHT.store(true, Ordering::SeqCst);
}

/// The first SIGINT or SIGTERM caught since [`catch_termination_signals`], if any (always
/// `None` before it).
pub fn stop_requested() -> Option<Signal> {
    use iceoryx2_bb_posix::signal::{NonFatalFetchableSignal as Sig, SignalHandler};
    let latched = |v| match v {
        1 => Some(Signal::Int),
        2 => Some(Signal::Term),
        _ => None,
    };
    if let Some(s) = latched(LATCH.load(Ordering::SeqCst)) {
        return Some(s);
    }
    if !CAUGHT.load(Ordering::Relaxed) {
        return None;
    }
    let v = match SignalHandler::last_signal() {
        Some(Sig::Interrupt) => 1,
        Some(Sig::Terminate) => 2,
        _ => return None,
    };
    // The first one seen wins.
    let _ = LATCH.compare_exchange(0, v, Ordering::SeqCst, Ordering::SeqCst);
    latched(LATCH.load(Ordering::SeqCst))
}

/// A stop request made by the caller, from any thread: what a front that keeps the
/// process's signal handlers (the Python package: Ctrl-C is Python's) uses to stop a run
/// at its next step, as SIGINT would.
#[derive(Debug, Clone, Default)]
pub struct StopFlag(std::sync::Arc<AtomicU8>);

impl StopFlag {
    /// A flag nobody has raised.
    pub fn new() -> Self {
        Self::default()
    }

    /// Asks the run to stop as if `signal` had arrived (the first request wins).
    pub fn request(&self, signal: Signal) {
        let v = match signal {
            Signal::Int => 1,
            Signal::Term => 2,
        };
        let _ = self
            .0
            .compare_exchange(0, v, Ordering::SeqCst, Ordering::SeqCst);
    }

    /// The request, if one was made.
    pub fn requested(&self) -> Option<Signal> {
        match self.0.load(Ordering::SeqCst) {
            1 => Some(Signal::Int),
            2 => Some(Signal::Term),
            _ => None,
        }
    }
}

/// Where a run learns that it should stop.
#[derive(Debug, Clone, Default)]
pub enum Watch {
    /// SIGINT and SIGTERM of the process, caught from the run's start on
    /// ([`catch_termination_signals`]; the CLI).
    #[default]
    Signals,
    /// Only the caller's flag: the process's signal handlers are left as they are.
    Flag(StopFlag),
}

impl Watch {
    /// Makes the watch ready before a run starts (catches the signals it watches).
    pub fn arm(&self) {
        if let Watch::Signals = self {
            catch_termination_signals();
        }
    }

    /// The stop asked for, if any ([`stop_requested`] or the flag).
    pub fn requested(&self) -> Option<Signal> {
        match self {
            Watch::Signals => stop_requested(),
            Watch::Flag(f) => f.requested(),
        }
    }
}
