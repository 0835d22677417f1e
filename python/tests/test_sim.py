"""shoal.Sim: stepping gives shoal.run's bits; state; kill as --kill; external vehicles."""

import json
from pathlib import Path

import numpy as np
import pytest

import shoal
from conftest import ROOT

RING = ROOT / "topologies/ring.toml"


def test_stepping_to_the_end_gives_the_runs_bits():
    r = shoal.run(topology=RING, duration_s=20)
    sim = shoal.Sim(RING, duration_s=20)
    assert sim.steps_left == 1000 and sim.agents == 5
    sim.step()
    sim.step(49)
    while sim.steps_left:
        sim.step(min(137, sim.steps_left))
    s = sim.finish()
    assert s.summary["final_state_sha256"] == r.summary["final_state_sha256"]
    assert np.array_equal(s.telemetry, r.telemetry, equal_nan=True)
    assert np.array_equal(s.weights, r.weights)
    with pytest.raises(shoal.InputError, match="ended"):
        sim.finish()


def test_state_has_the_documented_shapes_and_the_telemetrys_values():
    r = shoal.run(topology=RING, duration_s=4)
    sim = shoal.Sim(RING, duration_s=4)
    s0 = sim.state()
    assert s0.step == 0 and s0.t == 0.0
    assert s0.eta.shape == s0.nu.shape == s0.tau.shape == s0.eta_ref.shape == (5, 3)
    assert s0.chi_hat.shape == (5, 6) and s0.a_hat.shape == (5, 6, 6)
    assert s0.tracking_error.shape == (5,) and s0.leader.shape == (6,)
    assert not s0.tau.any()
    sim.step(100)
    s = sim.state()
    assert s.step == 100 and s.t == pytest.approx(2.0)
    # the paper scenario has a telemetry row every step: row k is the state at t_k
    k = int(np.flatnonzero(r.steps == 100)[0])
    assert np.array_equal(s.eta, r.eta[k]) and np.array_equal(s.nu, r.nu[k])
    assert np.array_equal(s.chi_hat, r.chi_hat[k])
    assert np.array_equal(s.tracking_error, r.tracking_error[k])
    assert np.array_equal(s.eta_ref, r.eta_ref[k])
    # τ of the last step taken (k = 99), as telemetry's row 99
    assert np.array_equal(s.tau, r.tau[int(np.flatnonzero(r.steps == 99)[0])])
    assert np.array_equal(s.leader[:3], r.leader_eta[k, 0])
    with pytest.raises(shoal.InputError, match="100 steps left"):
        sim.step(101)
    assert sim.next_step == 100  # nothing done


def test_kill_gives_the_cli_kill_schedules_bits(cli, tmp_path):
    learned = tmp_path / "learn"
    shoal.run(topology=RING, duration_s=60, out=learned, mcap=False)
    weights = learned / "weights"
    d = cli(
        "--topology", "topologies/ring.toml", "--duration-s", "60", "--in-process",
        "--weights", str(weights), "--kill", "3@20",
    )
    cli_sha = json.loads((d / "summary.json").read_text())["final_state_sha256"]
    sim = shoal.Sim(RING, duration_s=60, weights=weights)
    sim.step(1000)  # t = 20 s
    sim.kill(3)
    sim.step(sim.steps_left)
    s = sim.finish()
    assert s.summary["final_state_sha256"] == cli_sha
    assert [x["agent"] for x in s.summary["restarts"]] == [3]
    plain = shoal.run(topology=RING, duration_s=60, weights=weights)
    assert plain.summary["final_state_sha256"] != cli_sha
    with pytest.raises(shoal.InputError, match="W-bar"):
        shoal.Sim(RING, duration_s=60).kill(3)
    with pytest.raises(shoal.InputError, match="agent 9"):
        sim2 = shoal.Sim(RING, duration_s=60, weights=weights)
        sim2.kill(9)


ACOUSTIC = ROOT / "scenarios/acoustic.toml"


def pd_law(s, i, kp=(50.0, 50.0, 20.0), kd=(80.0, 80.0, 30.0)):
    """A PD law in the body frame towards the layer-1 reference η̂ᵢ + dᵢ*, with its
    velocity (Âᵢ χ̂ᵢ)[0:3] as feedforward: all from vehicle i's own state and estimate."""
    psi = s.eta[i, 2]
    c, sn = np.cos(psi), np.sin(psi)
    rot = np.array([[c, -sn, 0.0], [sn, c, 0.0], [0.0, 0.0, 1.0]])
    e = s.eta_ref[i] - s.eta[i]
    e[2] = np.arctan2(np.sin(e[2]), np.cos(e[2]))
    v_ref = rot.T @ (s.a_hat[i] @ s.chi_hat[i])[:3]
    return np.asarray(kp) * (rot.T @ e) + np.asarray(kd) * (v_ref - s.nu[i])


def test_an_external_vehicle_drifts_with_zero_tau_and_holds_with_a_pd_law():
    # The acoustic scenario: AUV speeds (1.5 m/s), thrust limits, a lossy modem, noise and
    # a current. Its own controller keeps vehicle 2 within 0.6 m of its reference after
    # 150 s; the bound for the PD law is 1.5 m.
    T = 300.0
    free = shoal.Sim(RING, scenario=ACOUSTIC, duration_s=T, external=[2])
    free.step(free.steps_left, tau={2: [0.0, 0.0, 0.0]})
    drift = free.finish().tracking_error[:, 1]
    held = shoal.Sim(RING, scenario=ACOUSTIC, duration_s=T, external=[2])
    worst = 0.0
    while held.steps_left:
        s = held.state()
        if s.t >= 150.0:
            worst = max(worst, float(s.tracking_error[1]))
        held.step(1, tau={2: pd_law(s, 1)})
    r = held.finish()
    # τ = 0: the vehicle is left behind by the moving formation
    assert drift[-1] > 20.0, drift[-1]
    # the PD law keeps it within 1.5 m of its true reference from 150 s on
    assert worst < 1.5, worst
    # and the τ it ran on is the caller's (within the thrusters' limits as applied)
    assert np.abs(r.tau_applied[:, 1, 0]).max() <= 150.0


def test_who_drives_a_vehicle_does_not_change_its_neighbours_layer_1():
    # Layer 1 of every agent depends only on its in-neighbours' estimates, never on a
    # vehicle's motion: the estimates are the same bits whoever drives vehicle 2.
    T = 10.0
    a = shoal.run(topology=RING, duration_s=T)
    sim = shoal.Sim(RING, duration_s=T, external=[2])
    while sim.steps_left:
        sim.step(25, tau={2: [5.0, -3.0, 1.0]})
    b = sim.finish()
    assert np.array_equal(a.chi_hat, b.chi_hat)
    assert np.array_equal(a["a_hat_error"], b["a_hat_error"])
    assert not np.array_equal(a.eta[:, 1], b.eta[:, 1])
    assert np.array_equal(a.eta[:, 0], b.eta[:, 0])


def test_bad_external_inputs_are_refused_naming_the_vehicle():
    with pytest.raises(shoal.InputError, match="external vehicle 7"):
        shoal.Sim(RING, duration_s=1, external=[7])
    sim = shoal.Sim(RING, duration_s=1, external=[2])
    with pytest.raises(shoal.InputError, match="vehicle 2 is external"):
        sim.step()
    with pytest.raises(shoal.InputError, match="vehicle 3: it is not external"):
        sim.step(tau={2: [0, 0, 0], 3: [0, 0, 0]})
    with pytest.raises(shoal.InputError, match="three numbers"):
        sim.step(tau={2: [0, 0]})
    with pytest.raises(shoal.InputError, match="finite"):
        sim.step(tau={2: [0, float("nan"), 0]})
    assert sim.next_step == 0


@pytest.mark.parametrize("seed", [-1, 2**64])
def test_a_sim_refuses_a_seed_out_of_range_naming_it(seed):
    with pytest.raises(shoal.InputError, match=f"seed = {seed}: a seed is an int"):
        shoal.Sim(str(ROOT / "topologies/ring.toml"), duration_s=1.0, seed=seed)
    # The largest seed is one.
    shoal.Sim(str(ROOT / "topologies/ring.toml"), duration_s=0.1, seed=2**64 - 1)
