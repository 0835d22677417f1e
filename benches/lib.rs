//! shoal's criterion benchmarks, a package of their own so that criterion is no dependency
//! of the tests: `cargo bench -p shoal-benches --bench agent` (and `rbf`, `kernels`, `lockstep`). The
//! multi-process latency and crash-storm benchmarks are the `shoal-agent` package's, beside
//! the `agent` binary they start.

use shoal::model::rbf::{Lattice, LatticeSpec};

/// The paper's lattice geometry ([−100, 100]³, γ = 60) with `p` points per axis.
pub fn lattice(p: u32) -> Lattice {
    Lattice::new(LatticeSpec {
        points_per_axis: p,
        lower: [-100.0; 3],
        upper: [100.0; 3],
        width: 60.0,
    })
}
