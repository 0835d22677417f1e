"""Redraws the paper's Fig. 6 (the formation: every vehicle's path and the leader's) and Fig. 7
(the norms of the learned weights, Σ|Ŵₖ|, as shoal's ``weights_norm`` figure), and the tracking
errors (shoal's ``tracking_error`` figure; the paper has none), with matplotlib from
``shoal.run``, no files in between.

    pip install ./python matplotlib
    python examples/paper_figures.py [--duration-s 300] [--out figures-py]

writes ``fig6_formation.png``, ``fig7_weight_norms.png`` and ``tracking_errors.png`` into ``--out``.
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

    # Fig. 7: the norms of the learned weights, Σ|Ŵₖ| for k = 1, 2, 3, every vehicle.
    fig, axes = plt.subplots(3, 1, figsize=(8, 7), sharex=True)
    for k, ax in enumerate(axes):
        for i in range(n):
            ax.plot(r.t, r.w_abs_sum[:, i, k], lw=1, label=f"AUV {i + 1}")
        ax.set_ylabel(f"Σ|Ŵ{k + 1}|")
    axes[0].set_title("Fig. 7: norms of the learned weights")
    axes[0].legend(fontsize=8)
    axes[-1].set_xlabel("t (s)")
    fig.savefig(os.path.join(args.out, "fig7_weight_norms.png"), dpi=120, bbox_inches="tight")

    # Each vehicle's tracking error to its true reference, log scale (not one of the paper's).
    fig, ax = plt.subplots(figsize=(8, 4))
    for i in range(n):
        ax.semilogy(r.t, np.maximum(r.tracking_error[:, i], 1e-12), lw=1, label=f"AUV {i + 1}")
    ax.set_xlabel("t (s)")
    ax.set_ylabel("tracking error (m)")
    ax.set_title("tracking errors")
    ax.legend(fontsize=8)
    fig.savefig(os.path.join(args.out, "tracking_errors.png"), dpi=120, bbox_inches="tight")
    print(f"figures in {args.out}/")


if __name__ == "__main__":
    main()
