"""Trains one policy shared by every vehicle of the acoustic scenario's formation, in
randomised worlds, on ``shoal.env.FormationVecEnv`` (docs/learning.md).

    pip install "./python[train]"
    python examples/train_formation.py --mode replace  --out policies/acoustic-replace.json
    python examples/train_formation.py --mode residual --out policies/acoustic-residual.json

``--mode replace``: the policy's τ replaces layer 2 (the DDL law neither acts nor learns);
``--mode residual``: its τ adds to the DDL law's, which goes on learning. The policy is
``shoal.Policy``: an MLP from the vehicle's sensed η, ν and its layer-1 reference (through
its six body-frame features) to τ, the network ``controller.kind = "policy"`` runs in every
backend, so the file it writes goes straight into a scenario or a sweep (the yardstick's
``policy`` rows, docs/benchmark.md).

The algorithm is CMA-ES (pycma): a standard, derivative-free policy search (Salimans et al.
2017 showed evolution strategies competitive with PPO on MuJoCo control) whose CPU-only
install is one 0.4 MB pure-Python wheel on top of numpy, where PPO's libraries bring PyTorch
(PyPI's default wheel pulls several GB of CUDA libraries). It also suits a batched
simulator: each generation is one ``FormationVecEnv`` of ``popsize × worlds`` environments,
each candidate flying ``worlds`` randomised worlds, stepped together on every core.

Each generation's worlds are new (environment seeds from ``--seed`` on, 1000 by default: the
benchmark's evaluation seeds 1 to 10 are never trained on); each draws the vehicles' mass
and damping (±20 %), the current (±0.1 m/s on each axis), the channel's loss (10–30 %) and
the start (a 2 m disc, as the benchmark's). A candidate's cost is its vehicles' mean tracking
error over the episode (m) plus 0.01 × the mean of (τ / action scale)², and 100 m for an
environment that diverged. It writes the policy file (the distribution's mean after the last
generation, with the training budget: environment steps, wall time), the learning curve as
CSV and a PNG beside it.
"""

import argparse
import csv
import os
import time

import numpy as np

import shoal
from shoal.env import FormationVecEnv

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.join(HERE, "..")

#: What each world draws (``shoal.VecSim``'s ``randomize``).
RANDOMIZE = {
    "vehicles[*].mass_kg": ("uniform", 0.8, 1.2, "scale"),
    "vehicles[*].x_u": ("uniform", 0.8, 1.2, "scale"),
    "vehicles[*].y_v": ("uniform", 0.8, 1.2, "scale"),
    "vehicles[*].x_uu": ("uniform", 0.8, 1.2, "scale"),
    "vehicles[*].y_vv": ("uniform", 0.8, 1.2, "scale"),
    "environment.current_m_s[0]": ("uniform", -0.1, 0.1, "add"),
    "environment.current_m_s[1]": ("uniform", -0.1, 0.1, "add"),
    "channel.loss": ("uniform", 0.1, 0.3, "set"),
}

#: The start every world spreads from its seed (the benchmark's, sweeps/benchmark.toml).
START = {
    "start.position_spread_m": 2.0,
    "start.heading_spread_rad": 0.1,
    "start.surge_spread_m_s": 0.2,
    "start.sway_spread_m_s": 0.2,
    "start.yaw_rate_spread_rad_s": 0.02,
}

#: The acoustic world's thrusters (N, N, N·m): the policy's τ range when it replaces layer 2;
#: a residual gets a fifth of it.
THRUST = np.array([150.0, 100.0, 40.0])

#: A diverged environment's cost, m.
DIVERGED_COST_M = 100.0


def rollout(env, policy, params, worlds, seed):
    """Each candidate's cost: ``params`` (C, P) flown in ``worlds`` environments each, one
    episode. Returns (C,) costs and the environment steps taken."""
    c = params.shape[0]
    per_env = np.repeat(params, worlds, axis=0)
    obs, _ = env.reset(seed=seed)
    scale = np.asarray(policy.action_scale)
    err = np.zeros(env.num_envs)
    effort = np.zeros(env.num_envs)
    diverged = np.zeros(env.num_envs, dtype=bool)
    done = np.zeros(env.num_envs, dtype=bool)
    steps = 0
    while not done.all():
        tau = policy.act(obs, per_env)
        obs, reward, term, trunc, _ = env.step(tau)
        live = ~done
        err[live] -= reward[live]
        effort[live] += np.mean((tau[live] / scale) ** 2, axis=(1, 2))
        diverged |= term & live
        done |= term | trunc
        steps += 1
    n = steps
    cost = err / n + 0.01 * effort / n
    cost[diverged] = DIVERGED_COST_M
    return cost.reshape(c, worlds).mean(axis=1), env.num_envs * steps


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--mode", choices=["replace", "residual"], default="replace")
    ap.add_argument("--out", default="policies/acoustic-replace.json")
    ap.add_argument("--scenario", default=os.path.join(ROOT, "scenarios", "acoustic.toml"))
    ap.add_argument("--topology", default=os.path.join(ROOT, "topologies", "ring.toml"))
    ap.add_argument("--generations", type=int, default=40)
    ap.add_argument("--popsize", type=int, default=16)
    ap.add_argument("--worlds", type=int, default=2, help="randomised worlds per candidate")
    ap.add_argument("--episode-s", type=float, default=120.0)
    ap.add_argument("--hidden", type=int, default=8, help="hidden units (one layer; 0: linear)")
    ap.add_argument("--sigma0", type=float, default=0.3)
    ap.add_argument("--seed", type=int, default=1000)
    ap.add_argument("--threads", type=int, default=None)
    ap.add_argument("--quiet", action="store_true")
    args = ap.parse_args()
    try:
        import cma
    except ImportError:
        raise SystemExit('train_formation.py needs pycma: pip install "./python[train]"') from None

    residual = args.mode == "residual"
    policy = shoal.Policy(
        [args.hidden] if args.hidden > 0 else [],
        action_scale=THRUST / 5 if residual else THRUST,
        residual=residual,
    )
    c = args.popsize
    # One more candidate each generation: the distribution's mean, for the learning curve.
    env = FormationVecEnv(
        (c + 1) * args.worlds,
        args.topology,
        scenario=args.scenario,
        duration_s=args.episode_s,
        set=START,
        residual=residual,
        randomize=RANDOMIZE,
        sensors=True,
        threads=args.threads,
    )
    es = cma.CMAEvolutionStrategy(
        np.zeros(policy.num_params),
        args.sigma0,
        {"popsize": c, "seed": args.seed, "verbose": -9},
    )
    curve = []
    env_steps = 0
    started = time.perf_counter()
    for g in range(args.generations):
        xs = np.asarray(es.ask())
        cand = np.vstack([xs, es.mean[None, :]])
        seed = args.seed + g * env.num_envs
        costs, n = rollout(env, policy, cand, args.worlds, seed)
        es.tell(list(xs), list(costs[:c]))
        env_steps += n
        wall = time.perf_counter() - started
        row = {
            "generation": g + 1,
            "env_steps": env_steps,
            "wall_s": round(wall, 2),
            "mean_cost": float(costs[c]),
            "best_cost": float(costs[:c].min()),
            "median_cost": float(np.median(costs[:c])),
            "sigma": float(es.sigma),
        }
        curve.append(row)
        if not args.quiet:
            print(
                f"gen {g + 1:3d}  env-steps {env_steps:9d}  {wall:7.1f} s  "
                f"mean {row['mean_cost']:.3f}  best {row['best_cost']:.3f}  sigma {es.sigma:.3f}",
                flush=True,
            )
    wall = time.perf_counter() - started
    trained = policy.with_params(es.mean)
    out = args.out
    os.makedirs(os.path.dirname(os.path.abspath(out)), exist_ok=True)
    trained.save(
        out,
        {
            "algorithm": f"CMA-ES (pycma {cma.__version__})",
            "mode": args.mode,
            "scenario": os.path.relpath(args.scenario, ROOT),
            "topology": os.path.relpath(args.topology, ROOT),
            "randomize": {k: list(v) for k, v in RANDOMIZE.items()},
            "generations": args.generations,
            "popsize": c,
            "worlds_per_candidate": args.worlds,
            "episode_s": args.episode_s,
            "seeds_from": args.seed,
            "env_steps": env_steps,
            "agent_steps": env_steps * env.vec.agents if env.vec is not None else None,
            "wall_s": round(wall, 1),
            "final_mean_cost": curve[-1]["mean_cost"] if curve else None,
            "shoal": "examples/train_formation.py",
        },
    )
    stem = os.path.splitext(out)[0]
    with open(stem + ".csv", "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(curve[0].keys()) if curve else ["generation"])
        w.writeheader()
        w.writerows(curve)
    draw(curve, stem + ".png", args.mode)
    print(f"{out}: {env_steps} environment steps in {wall:.0f} s; learning curve {stem}.png")


def draw(curve, path, mode) -> None:
    """The learning curve: the mean's cost and the population's best and median against
    environment steps."""
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        print("matplotlib is not installed: no learning-curve figure (pip install matplotlib)")
        return
    x = [r["env_steps"] for r in curve]
    fig, ax = plt.subplots(figsize=(7, 4), dpi=110)
    ax.plot(x, [r["mean_cost"] for r in curve], label="the distribution's mean", lw=2)
    ax.plot(x, [r["median_cost"] for r in curve], label="population median", lw=1)
    ax.plot(x, [r["best_cost"] for r in curve], label="population best", lw=1, ls="--")
    ax.set_yscale("log")
    ax.set_xlabel("environment steps (one fleet of five, 0.1 s)")
    ax.set_ylabel("cost: mean tracking error + effort, m")
    ax.set_title(f"CMA-ES on FormationVecEnv, acoustic world, {mode}")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend()
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


if __name__ == "__main__":
    main()
