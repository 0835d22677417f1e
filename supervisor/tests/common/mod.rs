//! Helpers shared by the `supervisor` tests: the workspace's test-support crate, and the
//! supervisor binary of this package.
#![allow(dead_code, unused_imports)]

use std::path::Path;
use std::process::Output;

pub use shoal_test_support::{
    check_mcap, check_rerun, free_port, free_udp_port, root, shm_files, stderr, wait_for_lines,
};

/// Runs `supervisor ARGS` in the repository root.
pub fn supervisor(args: &[&str]) -> Output {
    shoal_test_support::command_output(Path::new(env!("CARGO_BIN_EXE_supervisor")), args)
}
