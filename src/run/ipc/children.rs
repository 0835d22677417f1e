//! The supervisor's agent processes: starting them (each in its own process group, so a
//! Ctrl-C in the terminal reaches the supervisor alone, which then stops them itself),
//! noticing the ones that went, killing, reaping and measuring them, and cleaning up the
//! iceoryx2 resources dead ones leave.

use std::path::PathBuf;
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use iceoryx2::prelude::*;

use super::service::{Svc, WakeService, remove_dead};
use crate::exit::AgentExit;
use crate::run::coordinator::Gone;
use crate::run::error::BackendError;
use crate::wire::AgentCommand;

/// The pause between two looks at a process that is given time to exit by itself.
const EXIT_POLL: Duration = Duration::from_millis(5);

/// Every agent's process (agent i at index i − 1; `None` while it has none).
pub struct Children {
    bin: PathBuf,
    /// Arguments before the agent's own (e.g. `-m shoal._agent` when `bin` is Python).
    pre_args: Vec<std::ffi::OsString>,
    procs: Vec<Option<Child>>,
    /// The run's iceoryx2 configurations (its services, its wake events).
    cfg: Config,
    wake_cfg: Config,
    /// A process has gone (killed or exited) since the last sweep of dead nodes.
    unswept: bool,
}

impl Children {
    /// No processes yet for `n` agents started as `bin pre_args… <the agent's arguments>`;
    /// `cfg` and `wake_cfg` are the run's iceoryx2 configurations (for their dead-node
    /// lists).
    pub fn new(
        bin: PathBuf,
        pre_args: Vec<std::ffi::OsString>,
        n: usize,
        cfg: Config,
        wake_cfg: Config,
    ) -> Self {
        Self {
            bin,
            pre_args,
            procs: (0..n).map(|_| None).collect(),
            cfg,
            wake_cfg,
            unswept: false,
        }
    }

    /// Starts agent `cmd.id`'s process.
    pub fn spawn(&mut self, cmd: &AgentCommand) -> Result<(), BackendError> {
        let mut c = Command::new(&self.bin);
        c.args(&self.pre_args)
            .args(cmd.to_args())
            .stdin(Stdio::null());
        std::os::unix::process::CommandExt::process_group(&mut c, 0);
        let child = c.spawn().map_err(|source| BackendError::Spawn {
            bin: self.bin.clone(),
            source,
        })?;
        self.procs[cmd.id as usize - 1] = Some(child);
        Ok(())
    }

    /// Whether agent `id` has a process.
    pub fn has(&self, id: u32) -> bool {
        self.procs[id as usize - 1].is_some()
    }

    /// SIGKILLs agent `id`'s process (if it has one) and reaps it.
    pub fn kill(&mut self, id: u32) {
        if let Some(mut c) = self.procs[id as usize - 1].take() {
            let _ = c.kill();
            let _ = c.wait();
            self.unswept = true;
        }
    }

    /// The processes that have exited since the last call (reaped).
    pub fn exited(&mut self) -> Vec<Gone> {
        let mut gone = Vec::new();
        for (idx, c) in self.procs.iter_mut().enumerate() {
            if let Some(child) = c
                && let Ok(Some(status)) = child.try_wait()
            {
                *c = None;
                gone.push(Gone {
                    agent: idx as u32 + 1,
                    exit: AgentExit::of(status),
                    at: Instant::now(),
                });
            }
        }
        self.unswept |= !gone.is_empty();
        gone
    }

    /// Removes the stale iceoryx2 resources of dead nodes of this run's prefixes and root
    /// (errors listing them are left for the next sweep).
    pub fn sweep_dead_nodes(&mut self) {
        let _ = remove_dead::<Svc>(&self.cfg);
        let _ = remove_dead::<WakeService>(&self.wake_cfg);
        self.unswept = false;
    }

    /// [`Self::sweep_dead_nodes`] if a process has gone since the last sweep. A sweep walks
    /// every service of the run (≈ 20 ms for 5 agents), so the supervisor does it once the
    /// replacements are started: a new process opens its ports meanwhile on the spare ones
    /// (`ports::SPARE`).
    pub fn sweep_if_any_went(&mut self) {
        if self.unswept {
            self.sweep_dead_nodes();
        }
    }

    /// VmHWM of agent `id`'s process, KiB (Linux `/proc`), if it runs and it is readable.
    pub fn peak_rss_kib(&self, id: u32) -> Option<u64> {
        let pid = self.procs[id as usize - 1].as_ref()?.id();
        let status = std::fs::read_to_string(format!("/proc/{pid}/status")).ok()?;
        let line = status.lines().find(|l| l.starts_with("VmHWM:"))?;
        line.split_whitespace().nth(1)?.parse().ok()
    }

    /// Waits up to `grace` for every process to exit by itself, then kills the rest, reaps
    /// all, and removes what they left in iceoryx2.
    pub fn stop_all(&mut self, grace: Duration) {
        let until = Instant::now() + grace;
        for c in self.procs.iter_mut().flatten() {
            while Instant::now() < until {
                if let Ok(Some(_)) = c.try_wait() {
                    break;
                }
                std::thread::sleep(EXIT_POLL);
            }
            let _ = c.kill();
            let _ = c.wait();
        }
        for c in &mut self.procs {
            *c = None;
        }
        self.sweep_dead_nodes();
    }

    /// Whether any agent has a process.
    pub fn any(&self) -> bool {
        self.procs.iter().any(Option::is_some)
    }
}
