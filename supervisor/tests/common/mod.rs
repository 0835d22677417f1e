//! Helpers shared by the `supervisor` tests: the workspace's test-support crate, and the
//! supervisor binary of this package.
#![allow(dead_code, unused_imports)]

use std::path::{Path, PathBuf};
use std::process::Output;

pub use shoal_test_support::{
    check_mcap, check_rerun, free_port, free_udp_port, root, shm_files, stderr, wait_for_lines,
};

/// Runs `supervisor ARGS` in the repository root.
pub fn supervisor(args: &[&str]) -> Output {
    shoal_test_support::command_output(Path::new(env!("CARGO_BIN_EXE_supervisor")), args)
}

/// `sweep.csv` without the wall_s column: what must not depend on the machine's speed.
pub fn rows_without_wall_time(dir: &Path) -> Vec<String> {
    let text = std::fs::read_to_string(dir.join("sweep.csv"))
        .unwrap_or_else(|e| panic!("{}/sweep.csv: {e}", dir.display()));
    let mut lines = text.lines();
    let header: Vec<&str> = lines.next().unwrap().split(',').collect();
    let wall = header.iter().position(|c| *c == "wall_s").unwrap();
    text.lines()
        .map(|l| {
            l.split(',')
                .enumerate()
                .filter(|(i, _)| *i != wall)
                .map(|(_, f)| f)
                .collect::<Vec<_>>()
                .join(",")
        })
        .collect()
}

/// A sweep file in `dir` (its paths relative to the repository's `sweeps/`).
pub fn sweep_file(dir: &Path, name: &str, text: &str) -> PathBuf {
    let p = dir.join(format!("{name}.toml"));
    // Relative paths in a sweep file start at the file: point them at the repository.
    let text = text.replace("@root", &root().display().to_string());
    std::fs::write(&p, text).unwrap();
    p
}
