"""Redraws the paper's Fig. 6 (the formation: every vehicle's path and the leader's) and
Fig. 7 (the tracking errors) with matplotlib from ``shoal.run``, no files in between.

    pip install ./python matplotlib
    python examples/paper_figures.py [--duration-s 300] [--out figures-py]

writes ``fig6_formation.png`` and ``fig7_tracking_errors.png`` into ``--out``.
"""

import argparse
import os

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

import shoal  # noqa: E402

HERE = os.path.dirname(os.path.abspath(__file__))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--topology", default=os.path.join(HERE, "..", "topologies", "ring.toml"))
    ap.add_argument("--duration-s", type=float, default=300.0)
    ap.add_argument("--out", default="figures-py")
    args = ap.parse_args()
    os.makedirs(args.out, exist_ok=True)

    r = shoal.run(topology=args.topology, duration_s=args.duration_s)
    n = r.agents
    print(f"{n} agents, {len(r.t)} rows, final_state_sha256 {r.summary['final_state_sha256']}")

    # Fig. 6: the formation in the plane, with snapshots of the formation's shape.
    fig, ax = plt.subplots(figsize=(7, 7))
    leader = r.leader_eta[:, 0, :]
    ax.plot(leader[:, 0], leader[:, 1], "k--", lw=1, label="leader")
    for i in range(n):
        ax.plot(r.eta[:, i, 0], r.eta[:, i, 1], lw=1, label=f"AUV {i + 1}")
    for k in np.linspace(0, len(r.t) - 1, 6).astype(int):
        pts = r.eta[k, :, :2]
        ring = np.vstack([pts, pts[:1]])
        ax.plot(ring[:, 0], ring[:, 1], "o-", color="0.5", ms=3, lw=0.5)
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_aspect("equal")
    ax.set_title("Fig. 6: formation control (learning)")
    ax.legend(loc="upper right", fontsize=8)
    fig.savefig(os.path.join(args.out, "fig6_formation.png"), dpi=120, bbox_inches="tight")

    # Fig. 7: each vehicle's tracking error to its true reference, log scale.
    fig, ax = plt.subplots(figsize=(8, 4))
    for i in range(n):
        ax.semilogy(r.t, np.maximum(r.tracking_error[:, i], 1e-12), lw=1, label=f"AUV {i + 1}")
    ax.set_xlabel("t (s)")
    ax.set_ylabel("tracking error (m)")
    ax.set_title("Fig. 7: tracking errors")
    ax.legend(fontsize=8)
    fig.savefig(os.path.join(args.out, "fig7_tracking_errors.png"), dpi=120, bbox_inches="tight")
    print(f"figures in {args.out}/")


if __name__ == "__main__":
    main()
