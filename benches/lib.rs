//! shoal's criterion benchmarks, a package of their own so that criterion is no dependency
//! of the tests: `cargo bench -p shoal-benches --bench agent` (and `rbf`, `lockstep`). The
//! multi-process latency and crash-storm benchmarks are the `shoal-agent` package's, beside
//! the `agent` binary they start.
