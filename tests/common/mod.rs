//! Helpers shared by the integration tests.
#![allow(dead_code)]

use std::path::{Path, PathBuf};

use shoal::controller::Mode;
use shoal::plan::Plan;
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

/// `s` with §16's lockstep as first decided (`scenarios/paper-zoh.toml`): one 1 ms step of
/// one substep, zero-order hold, outputs every 10 ms. For tests of the lockstep's own
/// mechanics at h = 1 ms.
pub fn zoh_1ms(mut s: Scenario) -> Scenario {
    s.dt_s = 0.001;
    s.substeps = 1;
    s.neighbour_hold = shoal::scenario::NeighbourHold::Zoh;
    s.output.telemetry_interval_s = 0.01;
    s.metrics.approx_sample_interval_s = 0.01;
    s
}

/// W̄ = 0 for agent 1 on `s`'s lattice: the constant-weight law with no network, for tests
/// that start an agent with `Agent::rejoin` at a chosen observer state.
pub fn zero_knowledge(s: &Scenario) -> shoal::weights::Knowledge {
    let n = 3 * (s.lattice.points_per_axis as usize).pow(3);
    shoal::weights::Knowledge {
        agent: 1,
        lattice: shoal::rbf::LatticeSpec::from(&s.lattice),
        window_s: [0.0, 1.0],
        samples: 1,
        weights: vec![0.0; n],
    }
}
