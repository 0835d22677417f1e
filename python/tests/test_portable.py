"""The wheel runs on any x86-64 CPU with the same bits (decision B25): its module gives a short
default run's native final_state_sha256 under `qemu-x86_64 -cpu Nehalem` (a CPU without AVX),
and the installed wheel is tagged for the manylinux glibc it needs, not `linux_x86_64`."""

import importlib.metadata
import os
import subprocess
import sys

import shoal

QEMU = "qemu-x86_64"
CPU_WITHOUT_AVX = "Nehalem"
RUN = (
    "import shoal; "
    "r = shoal.run(topology='topologies/ring.toml', duration_s=0.2); "
    "print(r.summary['final_state_sha256'])"
)


def qemu_here() -> bool:
    """Whether the emulator is installed; says so loudly if not (fatal with
    SHOAL_REQUIRE_QEMU=1, as in CI, which installs Debian's qemu-user)."""
    try:
        here = subprocess.run([QEMU, "--version"], capture_output=True).returncode == 0
    except FileNotFoundError:
        here = False
    if not here:
        why = (f"NOT RUN: {QEMU} (Debian's qemu-user) is not installed, so the module is not run on a "
               "CPU without AVX here; .ci/run installs it and runs this test")
        assert os.environ.get("SHOAL_REQUIRE_QEMU") != "1", why
        print(why, file=sys.stderr)
    return here


# Under qemu-user, numpy's bundled OpenBLAS reads the emulated CPUID as "Haswell" and runs its
# AVX2 kernels on the AVX-less CPU (SIGILL in `import numpy`, every numpy from 1.26 to 2.4 here);
# on a real Nehalem it picks its Nehalem kernels. Naming the core makes it do so under the
# emulator too; shoal's own kernels do not go through OpenBLAS and still choose at run time.
EMULATED_ENV = {**os.environ, "OPENBLAS_CORETYPE": CPU_WITHOUT_AVX}


def sha_of(cmd, root, env=None) -> str:
    p = subprocess.run(cmd, cwd=root, capture_output=True, text=True, timeout=600, env=env)
    assert p.returncode == 0, f"{cmd}: {p.stderr}"
    return p.stdout.strip().splitlines()[-1]


def test_the_module_on_a_cpu_without_avx_gives_the_native_bits(root):
    native = sha_of([sys.executable, "-c", RUN], root)
    assert len(native) == 64
    assert native == shoal.run(topology=root / "topologies/ring.toml", duration_s=0.2).summary["final_state_sha256"]
    if not qemu_here():
        return
    assert sha_of([QEMU, "-cpu", CPU_WITHOUT_AVX, sys.executable, "-c", RUN], root, EMULATED_ENV) == native


def test_the_installed_wheel_is_tagged_manylinux():
    wheel = importlib.metadata.distribution("shoal").read_text("WHEEL")
    tags = [line.split(":", 1)[1].strip() for line in wheel.splitlines() if line.startswith("Tag:")]
    assert tags, wheel
    for tag in tags:
        python, abi, platform = tag.split("-")
        assert (python, abi) == ("cp39", "abi3"), tag
        assert platform.startswith("manylinux_") and platform.endswith("_x86_64"), tag
