//! The multi-process lockstep with real `agent` processes: the same bits as in-process,
//! and nothing left behind. Each test has its own iceoryx2 prefix and root.

use std::path::{Path, PathBuf};
use std::time::Duration;

use shoal::controller::Mode;
use shoal::lockstep::ipc::{IpcOptions, MultiProcess, run_multi_process};
use shoal::runner::{Plan, run_in_process};
use shoal::scenario::{PAPER_SOURCE, Scenario};
use shoal::topology::Topology;

fn root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .parent()
        .unwrap()
        .to_path_buf()
}

fn plan(s: Scenario, topo: &str) -> Plan {
    let path = root().join("topologies").join(format!("{topo}.toml"));
    let t = Topology::load(&path).unwrap();
    Plan::new(
        s,
        PAPER_SOURCE,
        t,
        &path.display().to_string(),
        Mode::Learn,
        None,
    )
    .unwrap()
}

/// An isolated iceoryx2 environment: a unique prefix and root, checked empty and removed
/// at the end.
struct Iox {
    opts: IpcOptions,
    _root: tempfile::TempDir,
}

impl Iox {
    fn new(tag: &str) -> Self {
        let root = tempfile::tempdir().unwrap();
        let opts = IpcOptions {
            run_id: format!("test-{tag}"),
            prefix: Some(format!("shoal_t{}_{tag}_", std::process::id())),
            root: Some(root.path().join("iox")),
        };
        Self { opts, _root: root }
    }

    fn mp(&self) -> MultiProcess {
        MultiProcess {
            agent_bin: PathBuf::from(env!("CARGO_BIN_EXE_agent")),
            ipc: self.opts.clone(),
            step_timeout: Duration::from_secs(20),
            weights_dir: None,
        }
    }

    /// Shared-memory files of this prefix other than iceoryx2's per-prefix management segment.
    fn leftovers(&self) -> Vec<String> {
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
        let cfg = self.opts.config().unwrap();
        // SAFETY: every process of this prefix has exited.
        let removed = unsafe {
            iceoryx2::testing::remove_global_mgmt_segment::<iceoryx2::prelude::ipc::Service>(&cfg)
        };
        if !std::thread::panicking() {
            removed.expect("remove the prefix's management segment");
        }
    }
}

fn same_bits(topo: &str, substeps: u32, tag: &str) {
    let mut s = Scenario::paper();
    s.duration_s = 0.5;
    s.substeps = substeps;
    let p = plan(s, topo);
    let dir = tempfile::tempdir().unwrap();
    let inproc = run_in_process(&p, &dir.path().join("in")).unwrap();
    let iox = Iox::new(tag);
    let multi = run_multi_process(&p, &dir.path().join("multi"), &iox.mp()).unwrap();
    assert_eq!(
        multi.final_state_sha256, inproc.final_state_sha256,
        "{topo}, {substeps} substeps"
    );
    assert_eq!(multi.agents, inproc.agents, "{topo}: metrics");
    // The same outputs, byte for byte (but the wall time in summary.json).
    for f in [
        "telemetry.csv",
        "weights/agent-1.wbar",
        "weights/agent-5.wbar",
    ] {
        let a = std::fs::read(dir.path().join("in").join(f)).unwrap();
        let b = std::fs::read(dir.path().join("multi").join(f)).unwrap();
        assert!(a == b, "{topo}: {f} differs");
    }
    assert_eq!(
        iox.leftovers(),
        Vec::<String>::new(),
        "{topo}: iceoryx2 resources left behind"
    );
}

#[test]
fn ring_gives_the_same_bits_as_in_process() {
    same_bits("ring", 1, "ring");
}

#[test]
fn chain_gives_the_same_bits_as_in_process() {
    same_bits("chain", 1, "chain");
}

#[test]
fn star_with_substeps_gives_the_same_bits_as_in_process() {
    same_bits("star", 4, "star");
}
