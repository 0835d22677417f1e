//! Helpers shared by the `supervisor` tests.
#![allow(dead_code)]

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

/// The repository root (where the commands run).
pub fn root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .parent()
        .unwrap()
        .to_path_buf()
}

/// Runs `supervisor ARGS` in the repository root.
pub fn supervisor(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_supervisor"))
        .current_dir(root())
        .args(args)
        .output()
        .expect("supervisor runs")
}

/// What a command printed on stderr.
pub fn stderr(o: &Output) -> String {
    String::from_utf8_lossy(&o.stderr).into_owned()
}

/// The files in /dev/shm whose names start with `prefix`.
pub fn shm_files(prefix: &str) -> Vec<String> {
    std::fs::read_dir("/dev/shm")
        .unwrap()
        .filter_map(|e| e.ok().map(|e| e.file_name().to_string_lossy().into_owned()))
        .filter(|n| n.starts_with(prefix))
        .collect()
}

/// Runs tests/check_mcap.py on a run directory with `args` (`--status S`, `--log TEXT`);
/// panics with what it printed unless it passes, and returns its report line.
pub fn check_mcap(run: &Path, args: &[&str]) -> String {
    python_check("check_mcap.py", run, args, "the mcap packages")
}

/// Runs tests/check_rerun.py on a completed run's directory: what Rerun's own MCAP importer
/// makes of run.mcap; panics with what it printed unless it passes, and returns its report.
pub fn check_rerun(run: &Path) -> String {
    python_check("check_rerun.py", run, &[], "rerun-sdk")
}

fn python_check(script: &str, run: &Path, args: &[&str], packages: &str) -> String {
    let o = Command::new("python3")
        .arg(root().join("supervisor/tests").join(script))
        .arg(run)
        .args(args)
        .output()
        .expect("python3 runs");
    let out = String::from_utf8_lossy(&o.stdout).into_owned();
    assert!(
        o.status.success(),
        "{script} {} {args:?}: {out}{}\n({packages} come with the README's test command)",
        run.display(),
        String::from_utf8_lossy(&o.stderr)
    );
    out
}

/// Waits until `file` has at least `lines` lines (a run's CSV as it is written), for at most
/// `timeout_s`.
pub fn wait_for_lines(file: &Path, lines: usize, timeout_s: u64) {
    let t0 = std::time::Instant::now();
    let count = || {
        std::fs::read_to_string(file)
            .map(|t| t.lines().count())
            .unwrap_or(0)
    };
    while count() < lines && t0.elapsed().as_secs() < timeout_s {
        std::thread::sleep(std::time::Duration::from_millis(10));
    }
}

/// A TCP port on 127.0.0.1 that nobody listened on a moment ago.
pub fn free_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port()
}

/// A UDP port on 127.0.0.1 that nobody used a moment ago (a QUIC endpoint's).
pub fn free_udp_port() -> u16 {
    std::net::UdpSocket::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port()
}
