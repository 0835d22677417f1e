"""shoal.VecSim (issue 36): every environment is the Sim of its seed bit for bit, the state
arrays share the batch's memory, ends and resets are reported, bad input is named."""

import numpy as np
import pytest

import shoal
from conftest import ROOT

RING = str(ROOT / "topologies/ring.toml")
ACOUSTIC = str(ROOT / "scenarios/acoustic.toml")


def tau_of(b: int, k: int) -> np.ndarray:
    return np.array([10.0 * b - 20.0, 5.0 - k, 0.5 * b])


@pytest.mark.parametrize("threads", [1, 2])
def test_every_environment_is_the_sim_of_its_seed_bit_for_bit(threads):
    v = shoal.VecSim(4, RING, scenario=ACOUSTIC, duration_s=2.0, seed=40, external=[2], threads=threads)
    assert (v.num_envs, v.agents, v.external, v.threads) == (4, 5, [2], threads)
    for k in range(8):
        v.step(np.stack([tau_of(b, k)[None, :] for b in range(4)]))
    for b in range(4):
        sim = shoal.Sim(RING, scenario=ACOUSTIC, duration_s=2.0, seed=40 + b, external=[2])
        for k in range(8):
            sim.step(1, {2: tau_of(b, k)})
        s = sim.state()
        for key in ["eta", "nu", "chi_hat", "a_hat", "eta_ref", "reference", "tau", "tracking_error"]:
            assert np.array_equal(v.state[key][b], getattr(s, key)), (b, key)
    # The environments differ (their seeds draw their noise).
    assert not np.array_equal(v.state["eta"][0], v.state["eta"][1])


def test_the_state_arrays_share_the_batch_memory_and_change_in_place():
    v = shoal.VecSim(2, RING, duration_s=1.0)
    eta = v.state["eta"]
    assert eta.shape == (2, 5, 3) and v.state["a_hat"].shape == (2, 5, 6, 6)
    before = eta.copy()
    v.step(np.zeros((2, 0, 3)))
    assert v.state["eta"] is eta
    assert not np.array_equal(eta, before), "the same array holds the new state"
    assert not eta.flags.writeable and not eta.flags.owndata
    assert v.steps == [1, 1]


def test_an_environment_ends_and_is_reset_to_its_next_episode():
    v = shoal.VecSim(2, RING, duration_s=0.1, seed=5)
    steps = round(0.1 / v.dt_s)
    for _ in range(steps - 1):
        v.step(np.zeros((2, 0, 3)))
        assert v.ended() == [("no", "")] * 2
    v.step(np.zeros((2, 0, 3)))
    assert v.ended() == [("truncated", "")] * 2
    v.step(np.zeros((2, 0, 3)))
    assert v.ended() == [("reset", "")] * 2
    assert v.episodes == [1, 1] and v.steps == [0, 0]


@pytest.mark.parametrize(
    "kwargs, pattern",
    [
        ({"num_envs": 0}, r"num_envs = 0: a batch takes an int of at least 1"),
        ({"num_envs": -3}, r"num_envs = -3"),
        ({"num_envs": True}, r"num_envs = True"),
        ({"num_envs": 2.0}, r"num_envs = 2.0"),
        ({"seed": -1}, r"seed = -1: a seed is an int from 0 to 2\*\*64 - 1"),
        ({"seed": 2**64}, r"seed = 18446744073709551616"),
        ({"threads": 0}, r"threads = 0"),
        ({"external": [9]}, r"external vehicle 9"),
    ],
)
def test_bad_batch_inputs_raise_input_error_naming_them(kwargs, pattern):
    args = {"num_envs": 2, "topology": RING, "duration_s": 1.0, **kwargs}
    with pytest.raises(shoal.InputError, match=pattern):
        shoal.VecSim(**args)


def test_a_bad_tau_is_refused_naming_it_and_nothing_is_done():
    v = shoal.VecSim(2, RING, duration_s=1.0, external=[2])
    before = v.state["eta"].copy()
    with pytest.raises(shoal.InputError, match=r"tau has shape \[2, 3\]; this batch takes .* \[2, 1, 3\]"):
        v.step(np.zeros((2, 3)))
    bad = np.zeros((2, 1, 3))
    bad[1, 0, 2] = np.nan
    with pytest.raises(shoal.InputError, match=r"tau\[1, 0, 2\] = NaN.*environment 1, vehicle 2"):
        v.step(bad)
    assert np.array_equal(v.state["eta"], before) and v.steps == [0, 0]


RANDOM = {
    "vehicles[*].mass_kg": ("uniform", 0.8, 1.2, "scale"),
    "environment.current_m_s[0]": ("normal", 0.2, 0.05, "set"),
}


def test_a_randomised_environment_is_the_sim_of_its_seed_and_draws():
    v = shoal.VecSim(3, RING, scenario=ACOUSTIC, duration_s=2.0, seed=7, randomize=RANDOM, threads=2)
    for _ in range(6):
        v.step(np.zeros((3, 0, 3)))
    drawn = [v.drawn(b) for b in range(3)]
    assert [s for s, _ in drawn] == [7, 8, 9]
    keys = [k for k, _ in drawn[0][1]]
    assert keys == [f"vehicles[{i}].mass_kg" for i in range(5)] + ["environment.current_m_s[0]"]
    assert drawn[0][1] != drawn[1][1]
    for b, (seed, values) in enumerate(drawn):
        sim = shoal.Sim(RING, scenario=ACOUSTIC, duration_s=2.0, seed=seed, set=dict(values))
        sim.step(6)
        assert np.array_equal(v.state["eta"][b], sim.state().eta), b
    # The same seeds draw the same worlds.
    again = shoal.VecSim(3, RING, scenario=ACOUSTIC, duration_s=2.0, seed=7, randomize=RANDOM)
    assert [again.drawn(b) for b in range(3)] == drawn


@pytest.mark.parametrize(
    "randomize, pattern",
    [
        ({"vehicles[*].mas": ("uniform", 0.8, 1.2, "scale")}, r"randomize vehicles\[\*\]\.mas: .*no such key"),
        ({"channel.loss": ("uniform", 0.5, 0.1, "set")}, r"randomize channel.loss: uniform needs a <= b"),
        ({"dt_s": ("beta", 1.0, 2.0, "set")}, r'randomize dt_s: unknown distribution "beta"'),
        ({"dt_s": ("uniform", 1.0, 2.0, "times")}, r'randomize dt_s: unknown way to apply it "times"'),
        ({"dt_s": 0.5}, r"randomize dt_s: 0.5 is not a distribution"),
    ],
)
def test_a_bad_randomisation_is_refused_naming_the_key(randomize, pattern):
    with pytest.raises(shoal.InputError, match=pattern):
        shoal.VecSim(2, RING, scenario=ACOUSTIC, duration_s=1.0, randomize=randomize)
