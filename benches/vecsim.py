"""Agent-steps per second of shoal.VecSim against B separate shoal.Sims stepped in a Python loop
and against the same plant and observer vectorised over B in numpy (issue 36; BENCHMARKS.md,
"Thousands of fleets per call"). Prints a table of medians; also the Python call's overhead per
batch step and the memory per environment.

    python3 benches/vecsim.py [--sizes 1,16,256,4096] [--repeats 3]

The scenario is the paper's on the ring (Table 1's five vehicles, 20 ms steps of 20 RK4 substeps,
the ideal channel) with ``neighbour_hold = "zoh"``, so that the numpy version, written as a Python
researcher would (Fossen's 3-DOF plant and the cooperative estimator's χ̂ and Â, RK4 over (B, N)
arrays, the neighbours' estimates of t_k held over the step), does the same arithmetic per
substep; its vehicles have no Δ (shoal's vehicles 2 to 5 do, so shoal does more). "τ from the
caller": every vehicle external, τ = 0 (layer 2 replaced); "DDL": the paper's law learning (8³
neurons per vehicle: the network is most of the work). Timings alternate the contenders within
each repeat; the medians are over repeats.
"""

import argparse
import os
import resource
import statistics
import time

import numpy as np

import shoal

ROOT = os.path.join(os.path.dirname(os.path.abspath(__file__)), "..")
RING = os.path.join(ROOT, "topologies", "ring.toml")
SET = {"neighbour_hold": "zoh"}
ALL = [1, 2, 3, 4, 5]


def shoal_batch(b, steps, external):
    v = shoal.VecSim(b, RING, duration_s=1000.0, set=SET, seed=1, external=ALL if external else [])
    tau = np.zeros((b, len(v.external), 3))
    v.step(tau)  # the first step outside the timing
    t = time.perf_counter()
    for _ in range(steps):
        v.step(tau)
    return time.perf_counter() - t


def python_loop(b, steps):
    sims = [shoal.Sim(RING, duration_s=1000.0, set=SET, seed=1 + i, external=ALL) for i in range(b)]
    zero = {i: (0.0, 0.0, 0.0) for i in ALL}
    for s in sims:
        s.step(1, zero)
    t = time.perf_counter()
    for _ in range(steps):
        for s in sims:
            s.step(1, zero)
    return time.perf_counter() - t


class NumpyFleet:
    """B fleets of the ring's five vehicles: Fossen's plant and the observer, RK4, numpy."""

    def __init__(self, b):
        n = 5
        m, iz, xud, yvd, nrd = 23.8, 1.76, -2.0, -10.0, -1.0
        self.m11, self.m22, self.m23, self.m33 = m - xud, m - yvd, 0.0, iz - nrd
        self.d = np.array([0.72, 0.89, 0.03, 0.0, 1.9])  # d11, d22, d23, d32, d33
        minv = np.linalg.inv(np.array([[self.m11, 0, 0], [0, self.m22, self.m23], [0, self.m23, self.m33]]))
        self.minv = minv
        w = 0.1
        a0 = np.zeros((6, 6))
        a0[0, 3] = a0[1, 4] = a0[2, 5] = 1.0
        a0[3, 0], a0[4, 1] = -w * w, -w * w
        self.eta = np.zeros((b, n, 3))
        self.nu = np.zeros((b, n, 3))
        self.chi = np.zeros((b, n, 6))
        self.a = np.zeros((b, n, 6, 6))
        self.leader = np.tile(np.array([0.0, 40.0, 0.0, 4.0, 0.0, 0.1]), (b, 1))
        self.a0 = a0
        # The ring 1→2→…→5→1, agent 1 also hears the leader.
        self.adj = np.zeros((n, n))
        for i in range(n):
            self.adj[i, (i - 1) % n] = 1.0
        self.pin = np.zeros(n)
        self.pin[0] = 1.0
        self.beta = 5.0
        self.h, self.sub = 0.001, 20

    def plant(self, eta, nu, tau):
        u, v, r = nu[..., 0], nu[..., 1], nu[..., 2]
        psi = eta[..., 2]
        c, s = np.cos(psi), np.sin(psi)
        deta = np.stack([c * u - s * v, s * u + c * v, r], axis=-1)
        cnu = np.stack(
            [
                -(self.m22 * v + self.m23 * r) * r,
                self.m11 * u * r,
                (self.m22 * v + self.m23 * r) * u - self.m11 * u * v,
            ],
            axis=-1,
        )
        d11, d22, d23, d32, d33 = self.d
        dnu = np.stack([d11 * u, d22 * v + d23 * r, d32 * v + d33 * r], axis=-1)
        dnu_dt = (tau - cnu - dnu) @ self.minv.T
        return deta, dnu_dt

    def observer(self, chi, a, chi_sum, a_sum, deg):
        dchi = np.einsum("bnij,bnj->bni", a, chi) + self.beta * (chi_sum - chi * deg[None, :, None])
        da = self.beta * (a_sum - a * deg[None, :, None, None])
        return dchi, da

    def step(self, tau):
        # The neighbours' estimates (and the leader's state) at t_k, held over the step.
        chi_sum = np.einsum("ij,bjk->bik", self.adj, self.chi) + self.pin[None, :, None] * self.leader[:, None, :]
        a_sum = np.einsum("ij,bjkl->bikl", self.adj, self.a) + self.pin[None, :, None, None] * self.a0
        deg = self.adj.sum(axis=1) + self.pin
        h = self.h
        for _ in range(self.sub):
            x = (self.eta, self.nu, self.chi, self.a)

            def f(s):
                de, dn = self.plant(s[0], s[1], tau)
                dc, da = self.observer(s[2], s[3], chi_sum, a_sum, deg)
                return (de, dn, dc, da)

            k1 = f(x)
            k2 = f(tuple(xi + 0.5 * h * ki for xi, ki in zip(x, k1)))
            k3 = f(tuple(xi + 0.5 * h * ki for xi, ki in zip(x, k2)))
            k4 = f(tuple(xi + h * ki for xi, ki in zip(x, k3)))
            self.eta, self.nu, self.chi, self.a = (
                xi + h / 6.0 * (a1 + 2 * a2 + 2 * a3 + a4) for xi, a1, a2, a3, a4 in zip(x, k1, k2, k3, k4)
            )
        # The leader moves on (its own RK4 would be the same order of work; one Euler here).
        self.leader = self.leader + 0.02 * self.leader @ self.a0.T


def numpy_vectorised(b, steps):
    fleet = NumpyFleet(b)
    tau = np.zeros((b, 5, 3))
    fleet.step(tau)
    t = time.perf_counter()
    for _ in range(steps):
        fleet.step(tau)
    return time.perf_counter() - t


def call_overhead(repeats):
    """The Python call's cost per batch step: VecSim.step's wall from Python minus the
    library's own wall of the step (``_native.last_step_s``, timed inside the call), at B = 1
    and B = 256, one thread."""
    out = {}
    for b in (1, 256):
        v = shoal.VecSim(b, RING, duration_s=1000.0, set=SET, seed=1, external=ALL, threads=1)
        tau = np.zeros((b, 5, 3))
        v.step(tau)
        d = []
        for _ in range(repeats * 50):
            t = time.perf_counter()
            v.step(tau)
            wall = time.perf_counter() - t
            d.append(wall - v._native.last_step_s)
        out[b] = statistics.median(d)
    return out


def rss_kib():
    with open("/proc/self/status") as f:
        for line in f:
            if line.startswith("VmRSS:"):
                return int(line.split()[1])
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sizes", default="1,16,256,4096")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--agent-steps", type=int, default=40_000, help="agent-steps per timing")
    args = ap.parse_args()
    sizes = [int(x) for x in args.sizes.split(",")]
    # Memory first, in a process that has freed nothing yet (freed pages would be reused).
    shoal.Sim(RING, duration_s=0.02).finish()
    before = rss_kib()
    v = shoal.VecSim(1024, RING, duration_s=1000.0, set=SET, seed=1, external=ALL)
    v.step(np.zeros((1024, 5, 3)))
    memory = (rss_kib() - before) / 1024
    del v
    print(f"{'B':>6} {'shoal tau':>12} {'shoal DDL':>12} {'Sim loop':>12} {'numpy':>12} {'tau/numpy':>10} {'tau/loop':>9}")
    print(f"{'':>6} {'agent-steps/s (median over ' + str(args.repeats) + ' repeats, alternated)':>70}")
    for b in sizes:
        steps = max(3, args.agent_steps // (5 * b))
        ddl_steps = max(2, steps // 20)
        res = {"tau": [], "ddl": [], "loop": [], "numpy": []}
        for _ in range(args.repeats):
            res["tau"].append(5 * b * steps / shoal_batch(b, steps, True))
            res["ddl"].append(5 * b * ddl_steps / shoal_batch(b, ddl_steps, False))
            if b <= 256:
                res["loop"].append(5 * b * steps / python_loop(b, steps))
            res["numpy"].append(5 * b * steps / numpy_vectorised(b, steps))
        med = {k: (statistics.median(v) if v else float("nan")) for k, v in res.items()}
        print(
            f"{b:>6} {med['tau']:>12.0f} {med['ddl']:>12.0f} {med['loop']:>12.0f} {med['numpy']:>12.0f}"
            f" {med['tau'] / med['numpy']:>10.1f} {med['tau'] / med['loop']:>9.1f}"
        )
    for b, o in call_overhead(args.repeats).items():
        print(f"the Python call's overhead per batch step, B = {b}: {o * 1e6:.1f} us (median)")
    print(f"memory: {memory:.0f} KiB per environment of five agents (RSS over a B = 1024 batch)")


if __name__ == "__main__":
    main()
