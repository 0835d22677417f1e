"""shoal.run and shoal.load against the CLI: the same bits, the same columns."""

import json
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

import shoal
from conftest import ROOT, read_telemetry


def summary_of(run_dir: Path) -> dict:
    return json.loads((Path(run_dir) / "summary.json").read_text())


def assert_columns_equal(result: shoal.Result, run_dir: Path) -> None:
    """Every telemetry.csv column equals the result's, bit for bit."""
    header, rows = read_telemetry(run_dir)
    n = result.agents
    assert rows.shape[0] == result.telemetry.shape[0] * n
    assert np.array_equal(rows[::n, 0], result.t)
    for j, name in enumerate(header[2:], start=2):
        csv = rows[:, j].reshape(-1, n)
        mine = result[name]
        assert np.array_equal(csv, mine, equal_nan=True), name


def test_the_paper_scenario_gives_the_cli_bits_and_columns(cli, no_shm_left):
    d = cli("--topology", "topologies/ring.toml", "--duration-s", "60", "--in-process")
    r = shoal.run(topology=ROOT / "topologies/ring.toml", duration_s=60)
    assert r.summary["final_state_sha256"] == summary_of(d)["final_state_sha256"]
    k = r.telemetry.shape[0]
    assert r.t.shape == (k,)
    assert r.eta.shape == r.nu.shape == r.tau.shape == (k, 5, 3)
    assert r.chi_hat.shape == (k, 5, 6)
    assert r.tracking_error.shape == (k, 5)
    assert r.weights.shape[:2] == (5, 3) and r.weights.shape[2] > 0
    assert_columns_equal(r, d)
    # the arrays are views of one buffer, not copies
    assert np.shares_memory(r.eta, r.telemetry) and np.shares_memory(r.chi_hat, r.telemetry)
    # W̄ equals the CLI's weights/ (read back by shoal.load)
    loaded = shoal.load(d)
    assert np.array_equal(loaded.weights, r.weights)
    for name in r.columns:
        if name not in loaded.absent:
            assert np.array_equal(loaded[name], r[name], equal_nan=True), name
    assert loaded.summary["final_state_sha256"] == r.summary["final_state_sha256"]
    assert np.array_equal(loaded.t, r.t)
    with pytest.raises(KeyError, match="est_u_m_s"):
        loaded.chi_hat
    assert not hasattr(r, "measured")  # the paper scenario has no sensor noise


def test_a_lossy_acoustic_scenario_with_a_seed_gives_the_cli_bits_also_by_seed_and_set_flags(cli, tmp_path):
    text = (ROOT / "scenarios/acoustic.toml").read_text()
    text, seeds = re.subn(r"(?m)^seed = 1$", "seed = 3", text)
    assert seeds == 1
    text, losses = re.subn(r"(?m)^loss = [0-9.]+", "loss = 0.3", text)
    assert losses == 1
    scenario = tmp_path / "acoustic-3.toml"
    scenario.write_text(text)
    d = cli("--scenario", str(scenario), "--topology", "topologies/ring.toml", "--duration-s", "30", "--in-process")
    r = shoal.run(
        scenario=ROOT / "scenarios/acoustic.toml",
        topology=ROOT / "topologies/ring.toml",
        duration_s=30,
        seed=3,
        set={"channel.loss": 0.3},
    )
    assert r.summary["final_state_sha256"] == summary_of(d)["final_state_sha256"]
    assert r.summary["seed"] == 3
    assert_columns_equal(r, d)
    # The CLI's own --seed and --set give the same run as seed= and set=.
    flags = cli("--scenario", "scenarios/acoustic.toml", "--topology", "topologies/ring.toml",
                "--duration-s", "30", "--in-process", "--seed", "3", "--set", "channel.loss=0.3")
    assert summary_of(flags)["final_state_sha256"] == r.summary["final_state_sha256"]
    assert r.measured.shape[2] == 6 and r.tau_applied.shape[2] == 3
    other = shoal.run(
        scenario=ROOT / "scenarios/acoustic.toml",
        topology=ROOT / "topologies/ring.toml",
        duration_s=30,
        seed=4,
        set={"channel.loss": 0.3},
    )
    assert other.summary["final_state_sha256"] != r.summary["final_state_sha256"]


def test_the_multi_process_backend_gives_the_in_process_bits_and_writes_the_cli_files(tmp_path, no_shm_left):
    ring = ROOT / "topologies/ring.toml"
    a = shoal.run(topology=ring, duration_s=20)
    out = tmp_path / "mp"
    b = shoal.run(
        topology=ring,
        duration_s=20,
        backend="multi-process",
        out=out,
        iox_prefix=f"shoal_pytest_{__import__('os').getpid()}_",
    )
    assert b.summary["final_state_sha256"] == a.summary["final_state_sha256"]
    assert np.array_equal(a.telemetry, b.telemetry, equal_nan=True)
    for f in ["telemetry.csv", "summary.json", "resolved.toml", "run.mcap"]:
        assert (out / f).is_file(), f
    assert summary_of(out)["final_state_sha256"] == a.summary["final_state_sha256"]
    assert len(b.summary["agent_peak_rss_kib"]) == 5


def test_to_pandas_has_a_row_per_step_and_agent():
    pd = pytest.importorskip("pandas", reason="pandas is installed by the README's test command")
    r = shoal.run(topology="ring:5", duration_s=2)
    f = r.to_pandas()
    assert list(f.columns[:2]) == ["t_s", "agent"]
    assert len(f) == r.telemetry.shape[0] * 5
    assert np.array_equal(f["x_m"].to_numpy().reshape(-1, 5), r["x_m"])


@pytest.mark.parametrize(
    "kwargs, pattern",
    [
        ({"set": {"channel.losss": 0.3}}, r"channel\.losss.*0\.3|losss"),
        ({"set": {"vehicles[9].mass_kg": 1.0}}, r"vehicles.*no \[9\]"),
        ({"duration_s": -5.0}, r"duration_s.*-5"),
        ({"scenario": "no/such/scenario.toml"}, r"no/such/scenario\.toml"),
        ({"topology": "no/such/ring.toml"}, r"no/such/ring\.toml"),
        ({"mode": "recal"}, r"recal"),
        ({"backend": "gpu"}, r"gpu"),
        ({"kill": ["3@oops"]}, r"3@oops"),
        ({"backend": "multi-process", "iox_root": "/tmp/" + "r" * 80}, r"too long together"),
        ({"seed": -1}, r"seed = -1: a seed is an int from 0 to 2\*\*64 - 1"),
        ({"seed": 2**64}, r"seed = 18446744073709551616: a seed"),
        ({"seed": "3"}, r"seed = '3': a seed"),
        ({"seed": True}, r"seed = True: a seed"),
        ({"seed": 2.0}, r"seed = 2.0: a seed"),
    ],
)
def test_bad_inputs_raise_input_error_naming_key_and_value(kwargs, pattern, tmp_path):
    args = {"topology": str(ROOT / "topologies/ring.toml"), "duration_s": 1.0, **kwargs}
    with pytest.raises(shoal.InputError, match=pattern) as e:
        shoal.run(**args)
    assert isinstance(e.value, ValueError)


def test_a_topology_without_a_spanning_tree_is_refused_naming_it(tmp_path):
    topo = tmp_path / "split.toml"
    topo.write_text(
        "agents = 3\n"
        "[[edges]]\nfrom = 0\nto = 1\n"
        "[[edges]]\nfrom = 2\nto = 3\n"
    )
    with pytest.raises(shoal.InputError, match="split.toml") as e:
        shoal.run(topology=topo, duration_s=1.0)
    assert "spanning tree" in str(e.value)


def test_divergence_raises_diverged_with_the_run_so_far():
    # The paper's early transient turns the yaw rate past 200 rad/s after a few seconds:
    # with divergence_limit = 200 that is a divergence, some hundreds of rows in.
    with pytest.raises(shoal.Diverged) as e:
        shoal.run(topology="ring:5", duration_s=20, set={"divergence_limit": 200.0})
    d = e.value
    assert 1 <= d.agent <= 5 and d.t_s > 0 and d.quantity
    assert isinstance(d.result, shoal.Result)
    assert d.result.telemetry.shape[0] >= 100
    assert "diverged" in str(d) and d.quantity in str(d)
    assert d.result.t[-1] <= d.t_s
    assert d.result.summary is None


# Python's own Ctrl-C handler, whatever the child inherited: started from a background job
# a process begins with SIGINT ignored, and Python then keeps it ignored.
CHILD = r"""
import signal, sys, shoal
signal.signal(signal.SIGINT, signal.default_int_handler)
print("started", flush=True)
try:
    shoal.run(topology=sys.argv[1], duration_s=300, backend=sys.argv[2], iox_prefix=sys.argv[3])
except KeyboardInterrupt:
    print("interrupted", flush=True)
    sys.exit(42)
"""


@pytest.mark.parametrize("backend", ["in-process", "multi-process"])
def test_ctrl_c_interrupts_a_300_s_run_within_half_a_second_leaving_nothing(backend, tmp_path, no_shm_left):
    prefix = f"shoal_pyint_{backend[:2]}_{__import__('os').getpid()}_"
    child = subprocess.Popen(
        [sys.executable, "-c", CHILD, str(ROOT / "topologies/ring.toml"), backend, prefix],
        stdout=subprocess.PIPE,
        text=True,
    )
    assert child.stdout.readline().strip() == "started"
    time.sleep(1.5)  # well into the run
    assert child.poll() is None, "the run ended before it was interrupted"
    sent = time.monotonic()
    child.send_signal(signal.SIGINT)
    out, _ = child.communicate(timeout=10)
    took = time.monotonic() - sent
    assert child.returncode == 42, out
    assert "interrupted" in out
    assert took < 0.5, f"took {took:.3f} s to stop"
    agents = [p for p in Path("/proc").iterdir() if p.name.isdigit() and prefix in _cmdline(p)]
    assert not agents, f"agent processes left: {agents}"


def _cmdline(proc: Path) -> str:
    try:
        return (proc / "cmdline").read_bytes().replace(b"\0", b" ").decode(errors="replace")
    except OSError:
        return ""


def test_a_run_releases_the_gil():
    import threading

    done = threading.Event()
    out = {}

    def work():
        out["r"] = shoal.run(topology=ROOT / "topologies/ring.toml", duration_s=30)
        done.set()

    t = threading.Thread(target=work)
    t.start()
    spins = 0
    while not done.is_set():
        spins += 1  # pure Python: runs only while the run does not hold the GIL
    t.join()
    assert out["r"].summary["final_state_sha256"]
    assert spins > 100_000, spins


@pytest.mark.parametrize("kind", ["pid", "smc", "adaptive", "mpc"])
def test_a_baseline_controller_gives_the_cli_bits_in_every_backend(cli, tmp_path, kind):
    d = cli("--topology", "topologies/ring.toml", "--duration-s", "1", "--in-process", "--controller", kind)
    ring = ROOT / "topologies/ring.toml"
    a = shoal.run(topology=ring, duration_s=1, controller=kind)
    b = shoal.run(
        topology=ring,
        duration_s=1,
        controller=kind,
        backend="multi-process",
        iox_prefix=f"shoal_pyctl_{kind}_{__import__('os').getpid()}_",
    )
    sim = shoal.Sim(ring, duration_s=1, controller=kind)
    while sim.steps_left:
        sim.step()
    c = sim.finish()
    want = summary_of(d)["final_state_sha256"]
    assert a.summary["final_state_sha256"] == b.summary["final_state_sha256"] == want
    assert c.summary["final_state_sha256"] == want
    assert shoal.run(topology=ring, duration_s=1).summary["final_state_sha256"] != want
    # Only the law that solves a QP reports a solve time.
    solves = [x.get("solve_time_median_s") for x in a.summary["agents"]]
    assert all((s is not None and s > 0) == (kind == "mpc") for s in solves), solves


def test_an_unknown_controller_kind_is_refused_naming_it():
    ring = ROOT / "topologies/ring.toml"
    with pytest.raises(shoal.InputError, match=r'controller: unknown controller kind "lqr"'):
        shoal.run(topology=ring, duration_s=1, controller="lqr")
