"""shoal.env.FormationEnv passes PettingZoo's own conformance tests."""

import numpy as np
import pytest

pytest.importorskip("pettingzoo", reason="pettingzoo is installed by the README's test command")
from pettingzoo.test import parallel_api_test, parallel_seed_test  # noqa: E402

from shoal.env import FormationEnv  # noqa: E402


def test_parallel_api_test_passes():
    parallel_api_test(FormationEnv("ring:5", duration_s=4.0), num_cycles=300)


def test_parallel_seed_test_passes():
    parallel_seed_test(lambda: FormationEnv("ring:5", duration_s=2.0, seed=0))


def test_the_spaces_rewards_and_the_end_of_an_episode_are_as_documented():
    env = FormationEnv("ring:5", duration_s=0.2)
    obs, infos = env.reset(seed=1)
    assert env.agents == ["auv_1", "auv_2", "auv_3", "auv_4", "auv_5"]
    assert obs["auv_1"].shape == (9,) and obs["auv_1"].dtype == np.float64
    assert env.action_space("auv_2").shape == (3,)
    steps = 0
    while env.agents:
        actions = {a: np.zeros(3) for a in env.agents}
        obs, rew, term, trunc, infos = env.step(actions)
        steps += 1
        s = env.sim.state()
        assert rew["auv_1"] == pytest.approx(-s.tracking_error[0])
        assert not any(term.values())
    assert steps == 10 and all(trunc.values())


def test_residual_actions_of_zero_give_the_papers_run():
    import shoal

    env = FormationEnv("ring:5", duration_s=1.0, residual=True)
    env.reset()
    while env.agents:
        env.step({a: np.zeros(3) for a in env.agents})
    got = env.sim.finish()
    ref = shoal.run(topology="ring:5", duration_s=1.0)
    assert got.summary["final_state_sha256"] == ref.summary["final_state_sha256"]
