//! Helpers shared by the multi-process tests: plans on the shipped topologies and an
//! isolated iceoryx2 environment per test.
#![allow(dead_code)]

pub mod chaos;

use std::path::{Path, PathBuf};
use std::time::Duration;

use shoal::controller::Mode;
use shoal::lockstep::ipc::{IpcOptions, MultiProcess};
use shoal::plan::Plan;
use shoal::scenario::{PAPER_SOURCE, Scenario};
use shoal::topology::Topology;

/// The repository root.
pub fn root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .parent()
        .unwrap()
        .to_path_buf()
}

/// A learning plan for `s` on a shipped topology.
pub fn plan(s: Scenario, topo: &str) -> Plan {
    plan_in(s, topo, Mode::Learn, None)
}

/// A plan for `s` on a shipped topology in `mode`, with W̄ from `weights`.
pub fn plan_in(s: Scenario, topo: &str, mode: Mode, weights: Option<&Path>) -> Plan {
    let path = root().join("topologies").join(format!("{topo}.toml"));
    let t = Topology::load(&path).unwrap();
    Plan::new(
        s,
        PAPER_SOURCE,
        t,
        &path.display().to_string(),
        mode,
        weights,
    )
    .unwrap()
}

/// An isolated iceoryx2 environment: a unique prefix and root, checked empty and removed
/// at the end.
pub struct Iox {
    pub opts: IpcOptions,
    _root: tempfile::TempDir,
}

impl Iox {
    pub fn new(tag: &str) -> Self {
        let root = tempfile::tempdir().unwrap();
        let opts = IpcOptions {
            run_id: format!("test-{tag}"),
            prefix: Some(format!("shoal_t{}_{tag}_", std::process::id())),
            root: Some(root.path().join("iox")),
        };
        Self { opts, _root: root }
    }

    pub fn mp(&self) -> MultiProcess {
        let mut mp = MultiProcess::new(
            PathBuf::from(env!("CARGO_BIN_EXE_agent")),
            self.opts.clone(),
        );
        mp.step_timeout = Duration::from_secs(20);
        mp
    }

    /// Shared-memory files of this prefix other than iceoryx2's per-prefix management segment.
    pub fn leftovers(&self) -> Vec<String> {
        let prefix = self.opts.prefix.clone().unwrap();
        let mut left: Vec<String> = std::fs::read_dir("/dev/shm")
            .unwrap()
            .filter_map(|e| e.ok().map(|e| e.file_name().to_string_lossy().into_owned()))
            .filter(|n| n.starts_with(&prefix) && !n.ends_with("global_mgmt"))
            .collect();
        let root = self.opts.root.clone().unwrap();
        for sub in ["services", "nodes"] {
            if let Ok(rd) = std::fs::read_dir(root.join(sub)) {
                left.extend(rd.filter_map(|e| {
                    e.ok()
                        .map(|e| format!("{sub}/{}", e.file_name().to_string_lossy()))
                }));
            }
        }
        left.sort();
        left
    }
}

impl Drop for Iox {
    fn drop(&mut self) {
        // A failed test may leave its run's segments: remove them (the run is over).
        let _ = self.opts.remove_isolated_leftovers();
    }
}
