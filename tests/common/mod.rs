//! Helpers shared by the library's integration tests: the workspace's test-support crate.
#![allow(unused_imports)]

pub use shoal_test_support::{plan, root, topology, zero_knowledge, zoh_1ms};
