//! Tests of shoal's optional features, run against the workspace's binaries built with
//! them (`cargo nextest run --release --workspace --all-features`): `tests/hosts.rs`, runs
//! across host daemons over zenoh (TCP, QUIC with mutual TLS, failover); `tests/live.rs`,
//! the live Foxglove WebSocket view. The library of this package is empty.
