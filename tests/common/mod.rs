//! Helpers shared by the integration tests.
#![allow(dead_code)]

use std::path::{Path, PathBuf};

use shoal::controller::Mode;
use shoal::runner::Plan;
use shoal::scenario::{PAPER_SOURCE, Scenario};
use shoal::topology::Topology;

/// The repository root.
pub fn root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

/// A shipped topology, e.g. `"ring"`.
pub fn topology(name: &str) -> (Topology, String) {
    let path = root().join("topologies").join(format!("{name}.toml"));
    (
        Topology::load(&path).expect("shipped topology is valid"),
        path.display().to_string(),
    )
}

/// A plan for `scenario` on a shipped topology.
pub fn plan(scenario: Scenario, topo: &str, mode: Mode, weights: Option<&Path>) -> Plan {
    let (t, tsrc) = topology(topo);
    Plan::new(scenario, PAPER_SOURCE, t, &tsrc, mode, weights).expect("valid plan")
}
