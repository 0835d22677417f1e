"""Benchmarks of the Python package (figures printed, nothing asserted):

1. ``Sim.step()`` overhead per call: K calls of ``sim.step()`` against one ``sim.step(K)``
   on the same run, alternating, the difference per step (median of pairs);
2. the handover of the arrays: ``Sim.finish()`` (the summary, and the (K, N, C) telemetry
   to numpy) and reading every quantity's view, for runs of 60 s and 300 s, with the default
   metrics window and with one of 1 s (``finish`` also evaluates the learned network over the
   metrics window): with no copy the handover does not grow with the run's length.

    python3 python/benches/bench.py [--pairs 7]
"""

import argparse
import statistics
import time

import shoal

RING = "topologies/ring.toml"


def step_overhead(pairs: int, k: int, label: str, overrides: dict) -> None:
    per_call, bulk = [], []
    for _ in range(pairs):
        a = shoal.Sim(RING, duration_s=k * 0.02 + 1, set=overrides)
        t0 = time.perf_counter()
        for _ in range(k):
            a.step()
        per_call.append((time.perf_counter() - t0) / k)
        b = shoal.Sim(RING, duration_s=k * 0.02 + 1, set=overrides)
        t0 = time.perf_counter()
        b.step(k)
        bulk.append((time.perf_counter() - t0) / k)
    diffs = [(x - y) * 1e6 for x, y in zip(per_call, bulk)]
    print(f"Sim.step(): {k} calls of step() against step({k}), {pairs} pairs, {label}, 5 agents")
    print(f"  per step, one call each: median {statistics.median(per_call) * 1e6:.1f} us")
    print(f"  per step, one call for all: median {statistics.median(bulk) * 1e6:.1f} us")
    print(f"  overhead of a call: median {statistics.median(diffs):.1f} us (min {min(diffs):.1f}, max {max(diffs):.1f})")


def handover(pairs: int, fixed_window: bool) -> None:
    what = "a 1 s metrics window" if fixed_window else "the default metrics window (the last 20 %)"
    print(f"the arrays: Sim.finish() and every quantity's view, by run length, {what}")
    for duration in (60.0, 300.0):
        fin, views = [], []
        overrides = {"metrics.window_s": [duration - 1.0, duration]} if fixed_window else None
        for _ in range(pairs):
            sim = shoal.Sim(RING, duration_s=duration, set=overrides)
            sim.step(sim.steps_left)
            t0 = time.perf_counter()
            r = sim.finish()
            fin.append(time.perf_counter() - t0)
            t0 = time.perf_counter()
            for q in shoal.QUANTITIES:
                try:
                    r.quantity(q)
                except KeyError:
                    pass
            views.append(time.perf_counter() - t0)
        size = r.telemetry.nbytes / 1e6
        print(
            f"  {duration:5.0f} s: telemetry {r.telemetry.shape} ({size:.1f} MB): finish() median {statistics.median(fin) * 1e3:.2f} ms,"
            f" every view {statistics.median(views) * 1e6:.0f} us; numpy owns a copy: {r.telemetry.flags.owndata}"
        )


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--pairs", type=int, default=7)
    ap.add_argument("--steps", type=int, default=2000)
    a = ap.parse_args()
    step_overhead(a.pairs, a.steps, "the paper scenario (16^3 neurons)", {})
    step_overhead(a.pairs, a.steps, "a 4^3 lattice (a cheap step)", {"lattice.points_per_axis": 4})
    # finish() evaluates the learned network over the metrics window (summary.json's
    # approx_rel_rms): that grows with the window; with a window of 1 s what is left is the
    # summary and the handover of the arrays.
    handover(a.pairs, fixed_window=False)
    handover(a.pairs, fixed_window=True)


if __name__ == "__main__":
    main()
