"""A PettingZoo ``ParallelEnv`` of the formation: one agent per vehicle.

:class:`FormationEnv` steps a :class:`shoal.Sim` whose every vehicle is external: each
PettingZoo agent ``auv_<i>`` gives its vehicle's τ for the next communication step. The
cooperative estimator (layer 1) runs as in the paper, so every vehicle knows the
reference its neighbours' estimates give it; the policy replaces the controller (layer 2),
or, with ``residual=True``, adds to the paper's τ (the paper's controller and its learning
go on).

Spaces (the same for every agent):

- action: ``Box(-action_bound, action_bound, (3,), float64)``, τ = (τ_u N, τ_v N, τ_r N·m)
  in the body frame (clipped to the box, then to the vehicle's thrust limits if it has
  them). ``action_bound`` defaults to the vehicle's thrust limits where the scenario has
  them, else 50 in every component.
- observation: ``Box(-inf, inf, (9,), float64)``: the vehicle's own η = (x m, y m, ψ rad),
  ν = (u m/s, v m/s, r rad/s), and its layer-1 estimate of its reference
  η̂ᵢ + dᵢ* (x m, y m, ψ rad), all at the step's start t_k.
- reward: −‖(x, y) − the true reference's (x, y)‖ (m) at the step's end.
- episode: ``duration_s / dt_s`` steps, then every agent is truncated (no termination
  before; a divergence raises :class:`shoal.Diverged`).
"""

from __future__ import annotations

from typing import Any, Dict, List, Mapping, Optional, Sequence, Tuple

import numpy as np

try:
    from gymnasium import spaces
    from gymnasium.vector import AutoresetMode, VectorEnv
    from gymnasium.vector.utils import batch_space
    from pettingzoo import ParallelEnv
except ImportError as e:  # pragma: no cover - depends on the environment
    raise ImportError(
        "shoal.env needs pettingzoo and gymnasium: pip install pettingzoo gymnasium"
    ) from e

from . import Sim, VecSim

__all__ = ["FormationEnv", "FormationVecEnv"]


def _bounds(probe: Sim, action_bound: Optional[Sequence[float]]) -> List[np.ndarray]:
    """Each vehicle's action half-width: ``action_bound`` (one number or three), else its
    thrust limits, else 50 in every component."""
    out = []
    for lim in probe.tau_limits():
        if action_bound is not None:
            b = np.broadcast_to(np.asarray(action_bound, dtype=np.float64), (3,)).copy()
        elif lim is not None and all(np.isfinite(lim)):
            b = np.asarray(lim, dtype=np.float64)
        else:
            b = np.full(3, 50.0)
        out.append(b)
    return out


class FormationEnv(ParallelEnv):
    """The formation as a PettingZoo parallel environment (module docs).

    Args:
        topology: a topology file or a generated graph (``"ring:5"``).
        scenario, set, mode, weights: as :func:`shoal.run`.
        duration_s: the episode's simulated length, s (default 60).
        residual: actions are added to the paper's τ instead of replacing it.
        action_bound: the action box's half-width, one number or three.
        seed: the scenario seed when :meth:`reset` is given none.
    """

    metadata = {"render_modes": [], "name": "shoal_formation_v0", "is_parallelizable": True}

    def __init__(
        self,
        topology: str = "ring:5",
        *,
        scenario: Optional[str] = None,
        duration_s: float = 60.0,
        set: Optional[Mapping[str, Any]] = None,
        mode: str = "learn",
        weights: Optional[str] = None,
        residual: bool = False,
        action_bound: Optional[Sequence[float]] = None,
        seed: Optional[int] = None,
    ) -> None:
        self._kw = dict(
            scenario=scenario,
            duration_s=duration_s,
            set=set,
            mode=mode,
            weights=weights,
            residual=residual,
        )
        self._topology = topology
        self._seed = seed
        probe = Sim(topology, **self._kw)
        n = probe.agents
        self.possible_agents: List[str] = [f"auv_{i}" for i in range(1, n + 1)]
        self.agents: List[str] = []
        self._action_spaces: Dict[str, spaces.Box] = {
            name: spaces.Box(-b, b, shape=(3,), dtype=np.float64)
            for name, b in zip(self.possible_agents, _bounds(probe, action_bound))
        }
        self._observation_spaces = {
            name: spaces.Box(-np.inf, np.inf, shape=(9,), dtype=np.float64)
            for name in self.possible_agents
        }
        self._sim: Optional[Sim] = None

    def observation_space(self, agent: str) -> spaces.Box:
        return self._observation_spaces[agent]

    def action_space(self, agent: str) -> spaces.Box:
        return self._action_spaces[agent]

    def _observe(self) -> Tuple[Dict[str, np.ndarray], Any]:
        assert self._sim is not None
        s = self._sim.state()
        obs = {
            name: np.concatenate([s.eta[i], s.nu[i], s.eta_ref[i]])
            for i, name in enumerate(self.possible_agents)
            if name in self.agents
        }
        return obs, s

    def reset(
        self, seed: Optional[int] = None, options: Optional[dict] = None
    ) -> Tuple[Dict[str, np.ndarray], Dict[str, dict]]:
        if seed is None:
            seed = self._seed
        n = len(self.possible_agents)
        self._sim = Sim(
            self._topology,
            seed=seed,
            external=list(range(1, n + 1)),
            **self._kw,
        )
        if seed is not None:
            for i, name in enumerate(self.possible_agents):
                self._action_spaces[name].seed(seed + i)
        self.agents = list(self.possible_agents)
        obs, s = self._observe()
        return obs, {name: {"t_s": s.t} for name in self.agents}

    def step(self, actions: Mapping[str, Any]) -> Tuple[
        Dict[str, np.ndarray],
        Dict[str, float],
        Dict[str, bool],
        Dict[str, bool],
        Dict[str, dict],
    ]:
        if self._sim is None or not self.agents:
            raise RuntimeError("FormationEnv.step() before reset() or after the episode ended")
        tau = {}
        for i, name in enumerate(self.possible_agents, start=1):
            box = self._action_spaces[name]
            a = actions.get(name)
            a = np.zeros(3) if a is None else np.asarray(a, dtype=np.float64).reshape(3)
            tau[i] = np.clip(a, box.low, box.high)
        self._sim.step(1, tau)
        obs, s = self._observe()
        rewards = {
            name: -float(s.tracking_error[i])
            for i, name in enumerate(self.possible_agents)
            if name in self.agents
        }
        over = self._sim.steps_left == 0
        terminations = {name: False for name in self.agents}
        truncations = {name: over for name in self.agents}
        infos = {name: {"t_s": s.t} for name in self.agents}
        if over:
            self.agents = []
        return obs, rewards, terminations, truncations, infos

    def render(self) -> None:
        return None

    def close(self) -> None:
        self._sim = None

    @property
    def sim(self) -> Optional[Sim]:
        """The episode's :class:`shoal.Sim` (``None`` before :meth:`reset`)."""
        return self._sim


class FormationVecEnv(VectorEnv):
    """B formations as one Gymnasium vector environment (``gymnasium.vector.VectorEnv``),
    stepped together by :class:`shoal.VecSim`: every vehicle of every environment external,
    one shared policy's (B, N, 3) actions in, (B, N, 9) observations out.

    Spaces: ``single_observation_space`` ``Box(-inf, inf, (N, 9))`` (per vehicle η, ν and its
    layer-1 reference η̂ᵢ + dᵢ*, as :class:`FormationEnv`'s), ``single_action_space``
    ``Box(-b, b, (N, 3))`` (τ in the body frame, b as :class:`FormationEnv`'s), and their
    batched ``observation_space`` and ``action_space``. Reward per environment: −(the mean
    over its vehicles of the tracking error, m) after the step. An environment is truncated
    after ``duration_s`` of steps and terminated when it diverges (``infos["diverged"]`` says
    why); Gymnasium 1.x's next-step autoreset: the step after that resets it (its action
    ignored, reward 0, neither terminated nor truncated) and returns its new episode's first
    observation. Environment b's episode e has seed ``seed + b + e·B``; ``randomize`` as
    :class:`shoal.VecSim`'s. ``sensors=True`` observes η and ν as the vehicles' sensors give
    them (``eta_sensed``, ``nu_sensed``: what layer 2 and a ``controller.kind = "policy"``
    run see) instead of the truth.
    """

    metadata = {"render_modes": [], "autoreset_mode": AutoresetMode.NEXT_STEP}

    def __init__(
        self,
        num_envs: int,
        topology: str = "ring:5",
        *,
        scenario: Optional[str] = None,
        duration_s: float = 60.0,
        set: Optional[Mapping[str, Any]] = None,
        mode: str = "learn",
        weights: Optional[str] = None,
        residual: bool = False,
        action_bound: Optional[Sequence[float]] = None,
        seed: Optional[int] = None,
        randomize: Optional[Mapping[str, Tuple[str, float, float, str]]] = None,
        threads: Optional[int] = None,
        sensors: bool = False,
    ) -> None:
        self._sensors = bool(sensors)
        self._kw = dict(
            scenario=scenario,
            duration_s=duration_s,
            set=set,
            mode=mode,
            weights=weights,
            residual=residual,
            randomize=randomize,
            threads=threads,
        )
        self._topology = topology
        self._seed = seed
        probe = Sim(topology, scenario=scenario, duration_s=duration_s, set=set, mode=mode, weights=weights)
        n = probe.agents
        high = np.stack(_bounds(probe, action_bound))
        self.num_envs = int(num_envs)
        self.single_observation_space = spaces.Box(-np.inf, np.inf, shape=(n, 9), dtype=np.float64)
        self.single_action_space = spaces.Box(-high, high, shape=(n, 3), dtype=np.float64)
        self.observation_space = batch_space(self.single_observation_space, self.num_envs)
        self.action_space = batch_space(self.single_action_space, self.num_envs)
        self._agents = n
        self._vec: Optional[VecSim] = None

    def _obs(self) -> np.ndarray:
        assert self._vec is not None
        s = self._vec.state
        if self._sensors:
            return np.concatenate([s["eta_sensed"], s["nu_sensed"], s["eta_ref"]], axis=2)
        return np.concatenate([s["eta"], s["nu"], s["eta_ref"]], axis=2)

    def reset(
        self, *, seed: Optional[int] = None, options: Optional[dict] = None
    ) -> Tuple[np.ndarray, Dict[str, Any]]:
        """Every environment at the start of its episode 0 (``seed``: the batch's base seed)."""
        if seed is None:
            seed = self._seed
        self._vec = VecSim(
            self.num_envs,
            self._topology,
            seed=seed,
            external=list(range(1, self._agents + 1)),
            **self._kw,
        )
        if seed is not None:
            self.action_space.seed(seed)
            self.observation_space.seed(seed)
        return self._obs(), {"episode": np.array(self._vec.episodes)}

    def step(
        self, actions: Any
    ) -> Tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, Dict[str, Any]]:
        if self._vec is None:
            raise RuntimeError("FormationVecEnv.step() before reset()")
        a = np.asarray(actions, dtype=np.float64).reshape(self.num_envs, self._agents, 3)
        a = np.clip(a, self.single_action_space.low, self.single_action_space.high)
        self._vec.step(a)
        ended = self._vec.ended()
        kinds = np.array([k for k, _ in ended])
        reward = -self._vec.state["tracking_error"].mean(axis=1)
        reward = np.where(kinds == "reset", 0.0, reward)
        terminated = kinds == "diverged"
        truncated = kinds == "truncated"
        infos = {
            "episode": np.array(self._vec.episodes),
            "diverged": np.array([why for _, why in ended], dtype=object),
        }
        return self._obs(), reward, terminated, truncated, infos

    def close(self, **kwargs: Any) -> None:
        self._vec = None

    @property
    def vec(self) -> Optional[VecSim]:
        """The batch (``None`` before :meth:`reset`)."""
        return self._vec

