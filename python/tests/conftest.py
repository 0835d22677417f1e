"""Shared fixtures: the repository's root, the CLI binaries (built if missing: the README's
test command builds them before it runs these tests), CLI runs into temporary directories,
and a check that a test left nothing in /dev/shm.

The README's test command runs these tests on a worker per core (pytest-xdist, `-n auto`): a
test that checks /dev/shm as a whole (`no_shm_left`) runs alone, holding a lock every other
test holds shared, so what it finds there is its own."""

import fcntl
import os
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[2]


def pytest_configure(config):
    config.addinivalue_line(
        "markers",
        "features: a docs page with an example that needs a Cargo feature (.ci/run runs these "
        "again against the build of every feature: pytest -m features)",
    )


def _binary(name: str) -> Path:
    path = ROOT / "target" / "release" / name
    if not path.is_file():
        # Loud, not skipped: build what the tests compare against.
        print(f"conftest: {path} is missing, building it", file=sys.stderr)
        subprocess.run(
            ["cargo", "build", "--release", "-p", "shoal-supervisor", "-p", "shoal-agent"],
            cwd=ROOT,
            check=True,
        )
    return path


@pytest.fixture(scope="session")
def root() -> Path:
    return ROOT


@pytest.fixture(scope="session")
def supervisor() -> Path:
    _binary("agent")
    return _binary("supervisor")


@pytest.fixture
def cli(supervisor, tmp_path):
    """Runs `supervisor ARGS --out DIR --quiet` (cwd: the repository) and returns DIR."""

    counter = [0]

    def run(*args: str) -> Path:
        counter[0] += 1
        out = tmp_path / f"cli{counter[0]}"
        proc = subprocess.run(
            [str(supervisor), *args, "--out", str(out), "--quiet"],
            cwd=ROOT,
            capture_output=True,
            text=True,
        )
        assert proc.returncode == 0, f"supervisor {' '.join(args)}: {proc.stderr}"
        return out

    return run


def read_telemetry(run_dir: Path):
    """telemetry.csv as (header, array of rows)."""
    path = Path(run_dir) / "telemetry.csv"
    with open(path) as f:
        header = f.readline().strip().split(",")
    return header, np.loadtxt(path, delimiter=",", skiprows=1, ndmin=2)


def shm_entries():
    return set(os.listdir("/dev/shm"))


#: The lock of the /dev/shm checks, one file for every worker of a session (and for every
#: session of the machine: two sessions' tests then never see each other's entries either).
SHM_LOCK = Path(tempfile.gettempdir()) / f"shoal-pytest-shm-{os.getuid()}.lock"


@pytest.fixture(autouse=True)
def _shm_lock(request):
    """Shared for every test, exclusive for a test that checks /dev/shm as a whole."""
    mode = fcntl.LOCK_EX if "no_shm_left" in request.fixturenames else fcntl.LOCK_SH
    with open(SHM_LOCK, "a") as f:
        fcntl.flock(f, mode)
        try:
            yield
        finally:
            fcntl.flock(f, fcntl.LOCK_UN)


@pytest.fixture
def no_shm_left(_shm_lock):
    """Fails the test if it leaves an entry in /dev/shm (it runs alone: `_shm_lock`)."""
    before = shm_entries()
    yield
    left = shm_entries() - before
    assert not left, f"left in /dev/shm: {sorted(left)}"
