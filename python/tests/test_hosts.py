"""shoal.run on the multi-host backend: two shoal-host daemons on 127.0.0.1, the in-process
bits. Needs the package built with the `hosts` feature (.ci/run builds it so, with
MATURIN_PEP517_ARGS="--features hosts", and sets SHOAL_REQUIRE_HOSTS=1 so that this test
fails rather than skips there) and target/release/shoal-host."""

import os
import shutil
import socket
import subprocess
import tempfile
import time
from pathlib import Path

import numpy as np
import pytest

import shoal
from conftest import ROOT, shm_entries

HOSTS_BUILT = bool(shoal._shoal.HOSTS)
REQUIRED = os.environ.get("SHOAL_REQUIRE_HOSTS") == "1"

if not HOSTS_BUILT and REQUIRED:
    raise RuntimeError("SHOAL_REQUIRE_HOSTS=1 but the package was built without the hosts feature")

pytestmark = pytest.mark.skipif(
    not HOSTS_BUILT,
    reason="the package was built without the `hosts` feature (MATURIN_PEP517_ARGS=\"--features hosts\" pip install ./python); .ci/run builds it so and runs this test",
)


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class Daemon:
    def __init__(self, name: str, tmp, key_file=None):
        # iceoryx2's events are Unix sockets under the root: a path of at most 108 bytes,
        # so a short directory rather than pytest's long tmp_path.
        tmp = Path(tempfile.mkdtemp(prefix="shp"))
        self.dir = tmp
        self.name = name
        self.endpoint = f"tcp/127.0.0.1:{free_port()}"
        self.prefix = f"shoal_py{os.getpid()}_{name}_"
        binary = ROOT / "target/release/shoal-host"
        assert binary.is_file(), f"{binary} is missing: cargo build --release --features hosts"
        self.proc = subprocess.Popen(
            [
                str(binary),
                "--listen", self.endpoint,
                "--iox-prefix", self.prefix,
                "--iox-root", str(tmp / f"{name}-iox"),
                "--work-dir", str(tmp / f"{name}-work"),
            ]
            + (["--key-file", str(key_file)] if key_file else []),
            stdin=subprocess.DEVNULL,
            stdout=subprocess.DEVNULL,
            stderr=subprocess.PIPE,
        )
        port = int(self.endpoint.rsplit(":", 1)[1])
        t0 = time.monotonic()
        while True:
            try:
                socket.create_connection(("127.0.0.1", port), timeout=0.2).close()
                break
            except OSError:
                assert time.monotonic() - t0 < 20, f"host {name} does not listen on {self.endpoint}"
                time.sleep(0.02)

    def stop(self) -> None:
        self.proc.terminate()
        self.proc.wait(timeout=10)
        shutil.rmtree(self.dir, ignore_errors=True)


def test_two_hosts_give_the_in_process_bits(tmp_path):
    before = shm_entries()
    hosts = [Daemon("a", tmp_path), Daemon("b", tmp_path)]
    try:
        file = tmp_path / "hosts.toml"
        file.write_text(
            "".join(f'[[hosts]]\nname = "{h.name}"\nendpoint = "{h.endpoint}"\n' for h in hosts)
        )
        ring = ROOT / "topologies/ring.toml"
        reference = shoal.run(topology=ring, duration_s=2)
        across = shoal.run(topology=ring, duration_s=2, backend="multi-host", hosts=file)
        assert across.summary["final_state_sha256"] == reference.summary["final_state_sha256"]
        assert np.array_equal(across.telemetry, reference.telemetry, equal_nan=True)
        assert np.array_equal(across.weights, reference.weights)
    finally:
        for h in hosts:
            h.stop()
    left = {e for e in shm_entries() - before if f"shoal_py{os.getpid()}_" in e}
    assert not left, f"left in /dev/shm: {sorted(left)}"


def test_a_keyed_encrypted_run_gives_the_in_process_bits_and_counts_no_forgery(tmp_path):
    key = tmp_path / "run.key"
    key.write_bytes(os.urandom(32).hex().encode())
    key.chmod(0o600)
    before = shm_entries()
    hosts = [Daemon("a", tmp_path, key), Daemon("b", tmp_path, key)]
    try:
        file = tmp_path / "hosts.toml"
        file.write_text(
            "".join(f'[[hosts]]\nname = "{h.name}"\nendpoint = "{h.endpoint}"\n' for h in hosts)
        )
        reference = shoal.run(topology="ring:5", duration_s=2)
        sealed = shoal.run(
            topology="ring:5", duration_s=2, backend="multi-host", hosts=file, key_file=key, encrypt=True
        )
        assert sealed.summary["final_state_sha256"] == reference.summary["final_state_sha256"]
        assert sealed.summary["rejected_messages"]["total"] == 0, sealed.summary["rejected_messages"]
        assert "rejected_messages" not in reference.summary
        # Without the key the daemons' link gate refuses the supervisor: nothing runs.
        with pytest.raises(shoal.RunFailed):
            shoal.run(topology="ring:5", duration_s=1, backend="multi-host", hosts=file, step_timeout_s=3)
    finally:
        for h in hosts:
            h.stop()
    left = {e for e in shm_entries() - before if f"shoal_py{os.getpid()}_" in e}
    assert not left, f"left in /dev/shm: {sorted(left)}"


@pytest.mark.parametrize(
    "options, message",
    [
        ({"encrypt": True}, "encrypt=True needs key_file="),
        ({"link_auth": False}, "link_auth=False needs key_file="),
    ],
)
def test_the_guard_options_need_a_key(tmp_path, options, message):
    file = tmp_path / "hosts.toml"
    file.write_text('[[hosts]]\nname = "a"\nendpoint = "tcp/127.0.0.1:9"\n')
    with pytest.raises(shoal.InputError, match=message):
        shoal.run(topology="ring:5", duration_s=1, backend="multi-host", hosts=file, **options)


def test_the_guard_options_are_for_the_multi_host_backend():
    with pytest.raises(shoal.InputError, match="encrypt=True is for backend=\"multi-host\""):
        shoal.run(topology="ring:5", duration_s=1, encrypt=True)


def test_the_multi_host_backend_needs_a_hosts_file():
    with pytest.raises(shoal.InputError, match="hosts="):
        shoal.run(topology="ring:5", duration_s=1, backend="multi-host")
