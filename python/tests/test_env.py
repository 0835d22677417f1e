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


def test_the_vector_env_is_gymnasiums_with_next_step_autoreset_and_seeds_reproduce():
    import gymnasium
    from gymnasium.vector import AutoresetMode

    from conftest import ROOT
    from shoal.env import FormationVecEnv

    env = FormationVecEnv(3, str(ROOT / "topologies/ring.toml"), duration_s=0.1, seed=11)
    assert isinstance(env, gymnasium.vector.VectorEnv)
    assert env.metadata["autoreset_mode"] == AutoresetMode.NEXT_STEP
    obs, info = env.reset(seed=11)
    assert obs.shape == (3, 5, 9) and env.observation_space.contains(obs)
    assert env.action_space.shape == (3, 5, 3)
    steps = round(0.1 / env.vec.dt_s)
    actions = [env.action_space.sample() for _ in range(steps + 2)]
    trace = []
    for k in range(steps + 1):
        obs, reward, terminated, truncated, info = env.step(actions[k])
        trace.append(obs.copy())
        assert obs.shape == (3, 5, 9) and reward.shape == (3,)
        assert not terminated.any()
        if k < steps - 1:
            assert not truncated.any() and (reward < 0).all()
        elif k == steps - 1:
            assert truncated.all(), "the episode's last step truncates every env"
        else:
            # The next step resets: reward 0, neither flag, the new episode's first obs.
            assert not truncated.any() and (reward == 0).all()
            assert (info["episode"] == 1).all()
    # The reset observation is episode 1's start: environment b's episode 1 runs seed
    # 11 + b + 3, which a fresh batch with base seed 14 runs as its episode 0.
    fresh = FormationVecEnv(3, str(ROOT / "topologies/ring.toml"), duration_s=0.1, seed=14)
    first, _ = fresh.reset(seed=14)
    assert np.array_equal(trace[-1], first)
    # The same seed and actions reproduce the episode.
    again = FormationVecEnv(3, str(ROOT / "topologies/ring.toml"), duration_s=0.1, seed=11)
    again.reset(seed=11)
    for k in range(steps + 1):
        obs, *_ = again.step(actions[k])
        assert np.array_equal(obs, trace[k]), k
