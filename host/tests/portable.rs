//! The daemon on a CPU without AVX (decision B25): a `shoal-host` and its agents under
//! `qemu-x86_64 -cpu Nehalem`, driven by a native supervisor over zenoh on loopback, give the
//! native in-process run's `final_state_sha256`.

use shoal_test_support::cluster::{Host, assert_clean, hosts_file, in_process, on_hosts};
use shoal_test_support::portable::{EMULATED, emulated_script, qemu_here};
use shoal_test_support::{bin, final_sha, stderr};

/// Simulated seconds: ten steps, a few seconds under the emulator.
const DURATION_S: &str = "0.2";

#[test]
fn a_daemon_on_a_cpu_without_avx_gives_the_native_bits() {
    if !qemu_here("the daemon") {
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    let reference = dir.path().join("in-process");
    in_process("topologies/ring.toml", DURATION_S, &reference);
    let agent = emulated_script(dir.path(), &bin("agent"));
    let mut hosts = [Host::start_under(
        "portable",
        "nehalem",
        &EMULATED,
        &["--agent-bin", agent.to_str().unwrap()],
    )];
    let file = hosts_file(dir.path(), &[(&hosts[0], None)]);
    let out = dir.path().join("on-nehalem");
    let o = on_hosts(
        "topologies/ring.toml",
        DURATION_S,
        &file,
        &out,
        &["--step-timeout-s", "120", "--quiet"],
    );
    assert!(o.status.success(), "{}", stderr(&o));
    assert_eq!(final_sha(&out), final_sha(&reference));
    let logs = assert_clean(&mut hosts);
    assert!(logs[0].contains("accepted"), "{}", logs[0]);
}
