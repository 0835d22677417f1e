//! Helpers shared by the multi-process tests: plans on the shipped topologies and an
//! isolated iceoryx2 environment per test (the workspace's test-support crate), and random
//! crash schedules ([`chaos`]).
#![allow(dead_code, unused_imports)]

pub mod chaos;

pub use shoal_test_support::{Iox, learn_plan as plan, plan as plan_in, root};
