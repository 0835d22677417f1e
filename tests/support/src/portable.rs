//! The portability tests' emulated CPU (decision B25): Debian's `qemu-user` running a binary
//! on a CPU model without AVX, and scripts that start a binary under it (an `--agent-bin`).

use std::os::unix::fs::PermissionsExt;
use std::path::{Path, PathBuf};
use std::process::Command;

/// Debian's `qemu-user` emulator of x86-64.
pub const QEMU: &str = "qemu-x86_64";
/// A CPU model without AVX (SSE4.2 and POPCNT: x86-64-v2).
pub const CPU_WITHOUT_AVX: &str = "Nehalem";
/// A command prefix that runs a binary on that CPU.
pub const EMULATED: [&str; 3] = [QEMU, "-cpu", CPU_WITHOUT_AVX];

/// Whether the emulator is here. Without it the test says so loudly (and fails with
/// `SHOAL_REQUIRE_QEMU=1`, as in CI, which installs it): `what` names what goes untested.
pub fn qemu_here(what: &str) -> bool {
    let here = Command::new(QEMU)
        .arg("--version")
        .output()
        .is_ok_and(|o| o.status.success());
    if !here {
        let why = format!(
            "NOT RUN: {QEMU} (Debian's qemu-user) is not installed, so {what} is not run on a CPU without AVX here; .ci/run installs it and runs this test"
        );
        assert_ne!(
            std::env::var("SHOAL_REQUIRE_QEMU").as_deref(),
            Ok("1"),
            "{why}"
        );
        eprintln!("{why}");
    }
    here
}

/// A script in `dir` that runs `bin` (with its arguments) on the emulated CPU: what a
/// supervisor or a daemon starts instead of `agent` (`--agent-bin`).
pub fn emulated_script(dir: &Path, bin: &Path) -> PathBuf {
    let name = bin.file_name().expect("a binary").to_string_lossy();
    let script = dir.join(format!("{name}-on-{CPU_WITHOUT_AVX}"));
    std::fs::write(
        &script,
        format!(
            "#!/bin/sh\nexec {} {} \"$@\"\n",
            EMULATED.join(" "),
            bin.display()
        ),
    )
    .unwrap();
    std::fs::set_permissions(&script, std::fs::Permissions::from_mode(0o755)).unwrap();
    script
}
