"""shoal.Policy and ``controller.kind = "policy"`` (issue 36): what trains in Python is what
runs in a scenario, bit for bit; the policy file round-trips and bad input is named; the
training example runs a short smoke and its policy runs."""

import json
import os
import subprocess
import sys

import numpy as np
import pytest

import shoal
from conftest import ROOT

RING = str(ROOT / "topologies/ring.toml")
ACOUSTIC = str(ROOT / "scenarios/acoustic.toml")


def small_policy(residual: bool) -> shoal.Policy:
    p = shoal.Policy((8,), residual=residual)
    rng = np.random.default_rng(7)
    return p.with_params(rng.normal(0.0, 0.05, p.num_params))


@pytest.mark.parametrize("residual", [False, True])
def test_a_policy_run_is_the_sim_driven_by_policy_act_bit_for_bit(tmp_path, residual):
    pol = small_policy(residual)
    f = tmp_path / "p.json"
    pol.save(f, {"algorithm": "none"})
    kw = dict(scenario=ACOUSTIC, duration_s=3.0, seed=3)
    a = shoal.Sim(RING, set={"controller.kind": "policy", "controller.policy.file": str(f)}, **kw)
    b = shoal.Sim(RING, external=[1, 2, 3, 4, 5], residual=residual, **kw)
    while a.steps_left:
        s = b.state()
        # What layer 2 sees: the sensors' η and ν (noisy in this world), and its reference.
        assert not np.array_equal(s.eta_sensed, s.eta)
        obs = np.concatenate([s.eta_sensed, s.nu_sensed, s.eta_ref], axis=1)
        tau = pol.act(obs)
        b.step(tau={i + 1: tau[i] for i in range(5)})
        a.step()
    ha = a.finish().summary["final_state_sha256"]
    hb = b.finish().summary["final_state_sha256"]
    assert ha == hb


def test_act_gives_each_environment_its_own_parameters_and_refuses_bad_shapes():
    pol = small_policy(False)
    rng = np.random.default_rng(1)
    obs = rng.normal(0.0, 3.0, (4, 5, 9))
    params = rng.normal(0.0, 0.2, (4, pol.num_params))
    tau = pol.act(obs, params)
    assert tau.shape == (4, 5, 3)
    for b in range(4):
        assert np.array_equal(tau[b], pol.with_params(params[b]).act(obs[b]))
    assert np.all(np.abs(tau) <= np.array(pol.action_scale))
    with pytest.raises(shoal.InputError, match=r"obs has shape \[4, 5, 8\]"):
        pol.act(obs[..., :8])
    with pytest.raises(shoal.InputError, match=r"params has shape \[3, 83\]"):
        pol.act(obs, params[:3])
    bad = params.copy()
    bad[2, 5] = np.nan
    with pytest.raises(shoal.InputError, match="must be finite"):
        pol.act(obs, bad)
    with pytest.raises(shoal.InputError, match=r"input_scale\[1\]"):
        shoal.Policy((4,), input_scale=(1.0, 0.0, 1.0, 1.0, 1.0, 1.0))


def test_a_policy_file_round_trips_and_a_bad_one_is_named(tmp_path):
    pol = small_policy(True)
    f = tmp_path / "p.json"
    pol.save(f, {"env_steps": 12, "algorithm": "x"})
    back = shoal.Policy.load(f)
    assert np.array_equal(back.params, pol.params)
    assert back.residual and back.hidden == [8] and back.training["env_steps"] == 12
    text = json.loads(f.read_text())
    text["network"]["params"] = text["network"]["params"][:-1]
    (tmp_path / "short.json").write_text(json.dumps(text))
    with pytest.raises(shoal.InputError, match=r"(?s)short.json.*params has 82 numbers; hidden = \[8\] needs 83"):
        shoal.Policy.load(tmp_path / "short.json")
    with pytest.raises(shoal.InputError, match=r"short.json"):
        shoal.run(RING, duration_s=0.1, set={"controller.kind": "policy", "controller.policy.file": str(tmp_path / "short.json")})


def test_the_training_example_runs_a_smoke_and_its_policy_runs(tmp_path):
    pytest.importorskip("cma", reason="the training example needs pycma (the test extra installs it)")
    out = tmp_path / "smoke.json"
    r = subprocess.run(
        [
            sys.executable,
            str(ROOT / "examples/train_formation.py"),
            "--mode", "residual",
            "--generations", "2",
            "--popsize", "4",
            "--worlds", "1",
            "--episode-s", "5",
            "--threads", "1",
            "--quiet",
            "--out", str(out),
        ],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert r.returncode == 0, r.stderr
    pol = shoal.Policy.load(out)
    t = pol.training
    # Two generations of (4 + 1) candidates, one world each, 50 steps an episode.
    assert t["env_steps"] == 2 * 5 * 50 and t["generations"] == 2 and t["mode"] == "residual"
    assert pol.residual and t["algorithm"].startswith("CMA-ES")
    rows = (tmp_path / "smoke.csv").read_text().splitlines()
    assert len(rows) == 3 and rows[0].startswith("generation,env_steps")
    assert (tmp_path / "smoke.png").stat().st_size > 1000
    # Its cost went into the file as the curve's last mean; the policy runs in a scenario.
    res = shoal.run(
        RING,
        scenario=ACOUSTIC,
        duration_s=1.0,
        set={"controller.kind": "policy", "controller.policy.file": str(out)},
    )
    assert res.summary["agents"][0]["tracking_rms_m"] > 0
    assert os.path.exists(out)
